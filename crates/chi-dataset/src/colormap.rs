//! The Turbo colormap (Google), as the polynomial fit of Mikhailov's table: the one colormap of
//! chi's colourised PNGs (inverse depth, error maps) and of its Rerun attention overlays.

/// Turbo colour of `x` in `[0, 1]` (clamped; NaN maps to 0) as sRGB bytes.
pub fn turbo(x: f32) -> [u8; 3] {
    let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) };
    let poly = |c: [f32; 6]| c.iter().rev().fold(0.0, |acc, &k| acc * x + k);
    let r = poly([
        0.135_721_38,
        4.615_392_6,
        -42.660_322,
        132.131_08,
        -152.942_39,
        59.286_38,
    ]);
    let g = poly([
        0.091_402_61,
        2.194_188_4,
        4.842_966_6,
        -14.185_033,
        4.277_298_6,
        2.829_566,
    ]);
    let b = poly([
        0.106_673_3,
        12.641_946,
        -60.582_05,
        110.362_77,
        -89.903_11,
        27.348_25,
    ]);
    [r, g, b].map(|v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
}

#[cfg(test)]
mod tests {
    use super::turbo;

    #[test]
    fn blue_at_the_low_end_red_at_the_high_end() {
        let [r0, _, b0] = turbo(0.15);
        let [r1, _, b1] = turbo(0.95);
        assert!(
            b0 > 200 && r0 < 100 && r1 > 150 && b1 < 30,
            "{:?} {:?}",
            turbo(0.15),
            turbo(0.95)
        );
        assert_eq!(turbo(f32::NAN), turbo(0.0));
        assert_eq!(turbo(2.0), turbo(1.0));
    }
}
