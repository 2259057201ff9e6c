//! Seeded, tileable procedural textures (value noise, bricks, checker, planks) encoded as PNG.

use glam::Vec3;
use image::codecs::png::{CompressionType, FilterType, PngEncoder};
use image::{ImageEncoder, RgbImage};
use rand::Rng;

/// Width and height of every texture, pixels.
pub(crate) const TEXTURE_SIZE: u32 = 128;

/// The layout drawn into a texture.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum Pattern {
    /// Fractal value noise blending two colours.
    Noise,
    /// Staggered bricks with mortar joints.
    Bricks,
    /// A checkerboard of two noisy colours.
    Checker,
    /// Boards with grain and staggered end joints.
    Planks,
}

/// Everything needed to draw one texture: pattern, colours and noise seed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TextureSpec {
    /// The layout.
    pub pattern: Pattern,
    /// Main colour, sRGB in 0..1.
    pub base: Vec3,
    /// Second colour (mortar, alternate checks, noise highlights), sRGB in 0..1.
    pub accent: Vec3,
    /// Seed of the noise lattices and per-cell variations.
    pub seed: u64,
}

impl TextureSpec {
    /// A texture of `pattern` with random, clearly distinct colours.
    pub fn random(pattern: Pattern, rng: &mut impl Rng) -> Self {
        let hue = rng.gen::<f32>();
        let value = rng.gen_range(0.35..0.85);
        let base = hsv(hue, rng.gen_range(0.15..0.7), value);
        let accent_value = if value > 0.6 {
            value - 0.3
        } else {
            value + 0.3
        };
        let accent = hsv(
            hue + rng.gen_range(-0.25..0.25),
            rng.gen_range(0.05..0.5),
            accent_value,
        );
        Self {
            pattern,
            base,
            accent,
            seed: rng.gen(),
        }
    }

    /// Draws the texture; it tiles seamlessly in both directions.
    pub fn render(&self) -> RgbImage {
        let coarse = Fbm::new(self.seed, 4, 4);
        let fine = Fbm::new(splitmix(self.seed ^ 1), 16, 3);
        let grain = PeriodicNoise::new(splitmix(self.seed ^ 2), 32, 4);
        RgbImage::from_fn(TEXTURE_SIZE, TEXTURE_SIZE, |x, y| {
            let (u, v) = (
                (x as f32 + 0.5) / TEXTURE_SIZE as f32,
                (y as f32 + 0.5) / TEXTURE_SIZE as f32,
            );
            let colour = match self.pattern {
                Pattern::Noise => self.base.lerp(self.accent, stretch(coarse.sample(u, v))),
                Pattern::Checker => {
                    let odd = ((u * 4.0) as u32 + (v * 4.0) as u32) % 2 == 1;
                    let c = if odd { self.accent } else { self.base };
                    c * (0.8 + 0.4 * coarse.sample(u, v))
                }
                Pattern::Bricks => self.brick(u, v) * (0.8 + 0.4 * coarse.sample(u, v)),
                Pattern::Planks => self.plank(u, v, grain.sample(u, v)),
            };
            let shade = 0.8 + 0.4 * fine.sample(u, v);
            let c = (colour * shade).clamp(Vec3::ZERO, Vec3::ONE) * 255.0;
            image::Rgb([c.x.round() as u8, c.y.round() as u8, c.z.round() as u8])
        })
    }

    /// Colour of the brick pattern at tile coordinates (u, v).
    fn brick(&self, u: f32, v: f32) -> Vec3 {
        const ROWS: f32 = 8.0;
        const PER_ROW: f32 = 4.0;
        const MORTAR: f32 = 0.08;
        let row = (v * ROWS).floor();
        let along = u * PER_ROW + if row as u32 % 2 == 1 { 0.5 } else { 0.0 };
        let column = along.floor() % PER_ROW;
        let (fu, fv) = (along.fract(), (v * ROWS).fract());
        let joint = MORTAR * 0.5;
        if fu < joint * 0.5 || fu > 1.0 - joint * 0.5 || fv < joint || fv > 1.0 - joint {
            return self.accent;
        }
        self.base * cell_variation(self.seed, row as u64 * 16 + column as u64)
    }

    /// Colour of the plank pattern at tile coordinates (u, v), with `grain` noise in 0..1.
    fn plank(&self, u: f32, v: f32, grain: f32) -> Vec3 {
        const BOARDS: f32 = 4.0;
        const GAP: f32 = 0.04;
        let board = (u * BOARDS).floor() as u64;
        let across = (u * BOARDS).fract();
        let joint = hash01(splitmix(self.seed ^ (board + 100)));
        let along = (v - joint).rem_euclid(1.0);
        if across < GAP || along < GAP * 0.5 {
            return self.accent * 0.6;
        }
        let stripe = 0.5 + 0.5 * (std::f32::consts::TAU * 6.0 * u + 6.0 * grain).sin();
        self.base.lerp(self.accent, 0.5 * stripe) * cell_variation(self.seed, board)
    }

    /// The texture as PNG bytes.
    pub fn png(&self) -> Result<Vec<u8>, image::ImageError> {
        let image = self.render();
        let mut bytes = Vec::new();
        PngEncoder::new_with_quality(&mut bytes, CompressionType::Best, FilterType::Adaptive)
            .write_image(
                image.as_raw(),
                image.width(),
                image.height(),
                image::ExtendedColorType::Rgb8,
            )?;
        Ok(bytes)
    }
}

/// Stretches noise values clustered around 0.5 towards 0 and 1.
fn stretch(t: f32) -> f32 {
    ((t - 0.5) * 2.2 + 0.5).clamp(0.0, 1.0)
}

/// A brightness factor in 0.75..1.2 for one brick or board.
fn cell_variation(seed: u64, cell: u64) -> f32 {
    0.75 + 0.45 * hash01(splitmix(seed ^ splitmix(cell)))
}

/// Colour from hue (wrapping), saturation and value, all in 0..1.
fn hsv(hue: f32, saturation: f32, value: f32) -> Vec3 {
    let h = hue.rem_euclid(1.0) * 6.0;
    let channel = |offset: f32| {
        let k = (offset + h) % 6.0;
        value - value * saturation * k.min(4.0 - k).clamp(0.0, 1.0)
    };
    Vec3::new(channel(5.0), channel(3.0), channel(1.0))
}

/// SplitMix64: a fast, well-mixed hash of a 64-bit value.
fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// Maps a hash to 0..1.
fn hash01(h: u64) -> f32 {
    (h >> 40) as f32 / (1u64 << 24) as f32
}

/// Value noise on a lattice that wraps every `columns` x `rows` cells, so it tiles over 0..1.
struct PeriodicNoise {
    columns: u32,
    rows: u32,
    values: Vec<f32>,
}

impl PeriodicNoise {
    /// A lattice of `columns` cells along u and `rows` along v with random values.
    fn new(seed: u64, columns: u32, rows: u32) -> Self {
        let values = (0..u64::from(columns * rows))
            .map(|i| hash01(splitmix(seed ^ splitmix(i))))
            .collect();
        Self {
            columns,
            rows,
            values,
        }
    }

    /// Smoothly interpolated value at tile coordinates (u, v), in 0..1.
    fn sample(&self, u: f32, v: f32) -> f32 {
        let (x, y) = (u * self.columns as f32, v * self.rows as f32);
        let (x0, y0) = (x.floor(), y.floor());
        let (tx, ty) = (smooth(x - x0), smooth(y - y0));
        let at = |i: f32, j: f32| {
            let i = (i as i64).rem_euclid(i64::from(self.columns)) as usize;
            let j = (j as i64).rem_euclid(i64::from(self.rows)) as usize;
            self.values[j * self.columns as usize + i]
        };
        let top = at(x0, y0) + (at(x0 + 1.0, y0) - at(x0, y0)) * tx;
        let bottom = at(x0, y0 + 1.0) + (at(x0 + 1.0, y0 + 1.0) - at(x0, y0 + 1.0)) * tx;
        top + (bottom - top) * ty
    }
}

/// Smoothstep fade for lattice interpolation.
fn smooth(t: f32) -> f32 {
    t * t * (3.0 - 2.0 * t)
}

/// Fractal sum of periodic noise octaves, each twice as fine and half as strong.
struct Fbm {
    octaves: Vec<PeriodicNoise>,
}

impl Fbm {
    /// `count` octaves starting at a lattice of `period` cells.
    fn new(seed: u64, period: u32, count: u32) -> Self {
        let octaves = (0..count)
            .map(|k| {
                let cells = period << k;
                PeriodicNoise::new(splitmix(seed.wrapping_add(u64::from(k))), cells, cells)
            })
            .collect();
        Self { octaves }
    }

    /// The normalised sum at tile coordinates (u, v), in 0..1.
    fn sample(&self, u: f32, v: f32) -> f32 {
        let (mut sum, mut weight, mut amplitude) = (0.0, 0.0, 1.0);
        for octave in &self.octaves {
            sum += amplitude * octave.sample(u, v);
            weight += amplitude;
            amplitude *= 0.5;
        }
        sum / weight
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    use super::*;

    const PATTERNS: [Pattern; 4] = [
        Pattern::Noise,
        Pattern::Bricks,
        Pattern::Checker,
        Pattern::Planks,
    ];

    #[test]
    fn textures_are_deterministic_varied_and_tile() {
        for pattern in PATTERNS {
            let spec = TextureSpec::random(pattern, &mut ChaCha8Rng::seed_from_u64(5));
            let image = spec.render();
            assert_eq!(image, spec.render());
            let other = TextureSpec::random(pattern, &mut ChaCha8Rng::seed_from_u64(6)).render();
            assert_ne!(image, other, "{pattern:?}");
            let lum: Vec<f32> = image
                .pixels()
                .map(|p| p.0.iter().map(|&c| c as f32).sum::<f32>() / 3.0)
                .collect();
            let mean = lum.iter().sum::<f32>() / lum.len() as f32;
            let std =
                (lum.iter().map(|l| (l - mean).powi(2)).sum::<f32>() / lum.len() as f32).sqrt();
            assert!(std > 8.0, "{pattern:?} too flat: std {std}");
            // Across the wrap seam, neighbouring pixels differ no more than typical neighbours.
            let step = |a: &image::Rgb<u8>, b: &image::Rgb<u8>| {
                a.0.iter()
                    .zip(b.0)
                    .map(|(&x, y)| (x as f32 - y as f32).abs())
                    .sum::<f32>()
            };
            let n = TEXTURE_SIZE;
            let seam: f32 = (0..n)
                .map(|y| step(image.get_pixel(n - 1, y), image.get_pixel(0, y)))
                .sum();
            let inner: f32 = (0..n)
                .map(|y| step(image.get_pixel(n / 2 - 1, y), image.get_pixel(n / 2, y)))
                .sum();
            assert!(
                seam < 3.0 * inner + 200.0,
                "{pattern:?} seam {seam} vs inner {inner}"
            );
        }
    }

    #[test]
    fn png_decodes_to_the_rendered_image() {
        let spec = TextureSpec::random(Pattern::Bricks, &mut ChaCha8Rng::seed_from_u64(1));
        let decoded = image::load_from_memory(&spec.png().unwrap())
            .unwrap()
            .to_rgb8();
        assert_eq!(decoded, spec.render());
    }
}
