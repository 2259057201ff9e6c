//! The plane sweep of a correlation model ([`chi_model::ChiConfig::correlation`]) on a rig:
//! for every stride-4 master cell and every step `k`, where the point of inverse depth
//! `k * step / (f B)` on the cell centre's ray lands in the reference image
//! ([`chi_geometry::StereoRig::reference_pixel`]). Built from the batch's own rig (after crop
//! and flip), so training, evaluation, inference and inspection sweep the same curves.

use candle_core::{Device, Result};
use chi_geometry::StereoRig;
use chi_model::correlation::{SweepGrid, CORRELATION_STRIDE};
use chi_model::ChiTransformer;
use glam::DVec2;

/// The [`SweepGrid`] of `rig` for a batch of `batch` pairs, or `None` for a model without the
/// correlation readout.
pub fn sweep_grid(
    model: &ChiTransformer,
    rig: &StereoRig,
    batch: usize,
    device: &Device,
) -> Result<Option<SweepGrid>> {
    let Some(corr) = model.config().correlation else {
        return Ok(None);
    };
    let s = CORRELATION_STRIDE;
    let (h, w) = (
        rig.camera.height as usize / s,
        rig.camera.width as usize / s,
    );
    // the stride-4 stem cell c is centred on pixel 4c (two stride-2, pad-1 convolutions)
    let centre = |c: usize| (c * s) as f64;
    let mut positions = Vec::with_capacity(corr.levels * h * w);
    for k in 0..corr.levels {
        let inverse_depth = step_inverse_depth(rig, corr.step, k);
        for i in 0..h {
            for j in 0..w {
                let px = DVec2::new(centre(j), centre(i));
                positions.push(rig.reference_pixel(px, inverse_depth).map(|q| (q.x, q.y)));
            }
        }
    }
    SweepGrid::from_pixels(&positions, corr.levels, (h, w), batch, device).map(Some)
}

/// The inverse depth of sweep step `k` for steps of `step` px of disparity on `rig`:
/// `k step / (f B)` (0: the point at infinity).
pub fn step_inverse_depth(rig: &StereoRig, step: usize, k: usize) -> f64 {
    k as f64 * (step as f64 / rig.focal_baseline())
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::Camera;

    fn model(levels: usize, step: usize, size: [usize; 2]) -> ChiTransformer {
        let mut cfg = chi_model::presets::micro();
        cfg.image_size = size;
        cfg.disparity_to_head = true;
        cfg.correlation = Some(chi_model::config::CorrelationConfig {
            levels,
            channels: 4,
            step,
            aggregate: 0,
            in_image_share: false,
            cosine: false,
        });
        ChiTransformer::fresh(&cfg, &Device::Cpu).unwrap().0
    }

    fn cells(t: &candle_core::Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    #[test]
    fn a_rectified_pinhole_sweep_is_the_row_shift_by_step_pixels_per_step() {
        // 90 deg over 64 px: f = 32, B = 0.5 m: f B = 16 px m; a step of s px is s / 16 per m
        let rig = StereoRig::new(Camera::pinhole_hfov(64, 32, 90.0).unwrap(), 0.5);
        let (h, w) = (8, 16);
        for step in [4, 2, 1] {
            let grid = sweep_grid(&model(5, step, [32, 64]), &rig, 2, &Device::Cpu)
                .unwrap()
                .unwrap();
            assert_eq!(grid.bias.dims(), [2, 5, h, w]);
            let (x, y, bias) = (cells(&grid.x), cells(&grid.y), cells(&grid.bias));
            for k in 0..5 {
                for i in 0..h {
                    for j in 0..w {
                        let n = (k * h + i) * w + j;
                        // cell j is pixel 4 j; step k looks k * step px to the left
                        let expected = (4 * j) as f32 / 4.0 - (k * step) as f32 / 4.0;
                        if expected >= 0.0 {
                            assert!(
                                (x[n] - expected).abs() < 1e-4,
                                "step {step} k {k} j {j}: {} for {expected}",
                                x[n]
                            );
                            assert!((y[n] - i as f32).abs() < 1e-4, "k {k} i {i}: y {}", y[n]);
                            assert_eq!(bias[n], 0.0);
                        } else {
                            assert!(bias[n] < -1e3, "step {k} of cell {j} leaves the image");
                        }
                    }
                }
            }
        }
        // a model without the readout has no sweep
        let plain = ChiTransformer::fresh(&chi_model::presets::micro(), &Device::Cpu)
            .unwrap()
            .0;
        assert!(sweep_grid(&plain, &rig, 1, &Device::Cpu).unwrap().is_none());
    }

    #[test]
    fn a_fisheye_sweep_starts_at_the_cell_itself_and_bends_off_the_row() {
        let rig = StereoRig::new(Camera::equidistant_fov(64, 64, 190.0).unwrap(), 0.5);
        let grid = sweep_grid(&model(4, 4, [64, 64]), &rig, 1, &Device::Cpu)
            .unwrap()
            .unwrap();
        let (x, y, bias) = (cells(&grid.x), cells(&grid.y), cells(&grid.bias));
        let (h, w) = (16, 16);
        // step 0 is the point at infinity: the same direction, the same cell
        let centre = (8 * w + 8, 8.0, 8.0);
        assert!((x[centre.0] - centre.1).abs() < 1e-4 && (y[centre.0] - centre.2).abs() < 1e-4);
        // off the horizon the curve leaves the row: step 3 of an upper-right cell moves in y
        let n = (3 * h + 3) * w + 12;
        assert_eq!(bias[n], 0.0);
        assert!(
            (y[n] - 3.0).abs() > 1e-3,
            "a fisheye epipolar curve is not a row: {}",
            y[n]
        );
    }
}
