//! Image-based lighting: an equirectangular (latitude-longitude) HDR environment map read from
//! a float EXR, seen by rays that miss the scene and lighting surfaces from every direction.
//!
//! Directions are in glTF world coordinates (+y up). Column `u = 0.5 + atan2(z, x) / 2 pi`:
//! the centre column looks along +x, `u = 0.75` along +z and `u = 0.25` along -z; row `v` is
//! the polar angle from +y (top row up, bottom row down). This is Blender's (Cycles'
//! `direction_to_equirectangular` in Blender's z-up axes, whose -y is glTF's +z) and three.js's
//! `equirectUv` layout, the one Poly Haven maps are made for.

use std::f64::consts::PI;
use std::path::Path;

use chi_dataset::DatasetError;
use glam::{DVec3, Vec3};

/// A linear RGB equirectangular map, with the tables that draw directions in proportion to
/// its light.
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    width: usize,
    height: usize,
    /// Row-major texels, top row first.
    texels: Vec<Vec3>,
    /// Multiplies every texel.
    strength: f32,
    /// Cumulative texel weights (luminance x the row's solid angle), row-major, normalised to
    /// end at 1; empty for a black map.
    cdf: Vec<f64>,
}

/// Why an environment map cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum EnvironmentError {
    /// The file is not a readable float EXR with R, G and B channels.
    #[error("environment map: {0} (give an equirectangular float EXR with R, G and B channels)")]
    Read(#[from] DatasetError),
    /// A texel is negative or not finite.
    #[error("environment map {path}: texel {index} is {value}; radiance must be finite and >= 0")]
    Texel {
        /// The file.
        path: String,
        /// Index of the offending value.
        index: usize,
        /// Its value.
        value: f32,
    },
    /// The file changed since the dataset recorded it.
    #[error("environment map {path}: its content changed (SHA-256 {found}, the dataset recorded {recorded}); restore the file or render into a new folder")]
    Changed {
        /// The file.
        path: String,
        /// The recorded hash.
        recorded: String,
        /// The file's hash now.
        found: String,
    },
    /// The map is not twice as wide as it is high.
    #[error(
        "environment map {path}: {width}x{height} is not equirectangular (width = 2 x height)"
    )]
    Shape {
        /// The file.
        path: String,
        /// Width in texels.
        width: u32,
        /// Height in texels.
        height: u32,
    },
}

impl Environment {
    /// A map from texels (row-major, top row first) of a `width x height` image.
    pub fn new(width: usize, height: usize, texels: Vec<Vec3>, strength: f32) -> Self {
        assert_eq!(texels.len(), width * height, "environment texels");
        // a texel's weight is the brightest luminance of its 3x3 neighbourhood (wrapping in
        // azimuth): the bilinear radiance inside a texel mixes those texels, so the density stays
        // in proportion to it and a bright texel's fringe is not a rare, heavy sample
        let lum: Vec<f64> = texels.iter().map(|t| luminance(*t)).collect();
        let mut cdf = Vec::with_capacity(texels.len());
        let mut total = 0.0;
        for r in 0..height {
            let polar = (r as f64 + 0.5) / height as f64 * PI;
            for c in 0..width {
                let mut brightest = 0f64;
                for dr in [-1i64, 0, 1] {
                    let rr = (r as i64 + dr).clamp(0, height as i64 - 1) as usize;
                    for dc in [-1i64, 0, 1] {
                        let cc = (c as i64 + dc).rem_euclid(width as i64) as usize;
                        brightest = brightest.max(lum[rr * width + cc]);
                    }
                }
                total += brightest * polar.sin();
                cdf.push(total);
            }
        }
        if total > 0.0 {
            cdf.iter_mut().for_each(|c| *c /= total);
        } else {
            cdf.clear();
        }
        Self {
            width,
            height,
            texels,
            strength,
            cdf,
        }
    }

    /// A direction drawn in proportion to the map's light (a texel by the brightest luminance
    /// around it times its solid angle, uniform inside the texel) and its density per
    /// steradian, from two uniform numbers; `None` for a black map.
    pub fn sample(&self, (u1, u2): (f64, f64)) -> Option<(DVec3, f64)> {
        let k = self
            .cdf
            .partition_point(|&c| c <= u1)
            .min(self.cdf.len().checked_sub(1)?);
        let (row, column) = (k / self.width, k % self.width);
        let u = (column as f64 + u2) / self.width as f64;
        // inside the texel's row: a second number from the remainder of the first
        let below = if k == 0 { 0.0 } else { self.cdf[k - 1] };
        let within = ((u1 - below) / (self.cdf[k] - below)).clamp(0.0, 1.0);
        let v = (row as f64 + within) / self.height as f64;
        let dir = Self::direction(u, v);
        Some((dir, self.pdf(dir)))
    }

    /// Density per steradian of [`Self::sample`] at a direction (0 for a black map).
    pub fn pdf(&self, dir: DVec3) -> f64 {
        if self.cdf.is_empty() {
            return 0.0;
        }
        let (u, v) = Self::coordinates(dir);
        let column = ((u * self.width as f64) as usize).min(self.width - 1);
        let row = ((v * self.height as f64) as usize).min(self.height - 1);
        let k = row * self.width + column;
        let p = self.cdf[k] - if k == 0 { 0.0 } else { self.cdf[k - 1] };
        // a texel spans (2 pi / width) x (pi / height) of (azimuth, polar): solid angle
        // sin(polar) of that, at the direction's polar angle
        let sin = (v * PI).sin().max(1e-12);
        p * (self.width * self.height) as f64 / (2.0 * PI * PI * sin)
    }

    /// Reads an equirectangular float EXR (channels R, G, B) and scales it by `strength`.
    pub fn read(path: &Path, strength: f32) -> Result<Self, EnvironmentError> {
        let (values, width, height) = chi_dataset::read_exr_vectors(path, &["R", "G", "B"])?;
        let name = || path.display().to_string();
        if width != 2 * height {
            return Err(EnvironmentError::Shape {
                path: name(),
                width,
                height,
            });
        }
        if let Some((index, &value)) = values
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(EnvironmentError::Texel {
                path: name(),
                index,
                value,
            });
        }
        let texels = values
            .chunks_exact(3)
            .map(|c| Vec3::new(c[0], c[1], c[2]))
            .collect();
        Ok(Self::new(width as usize, height as usize, texels, strength))
    }

    /// Map coordinates `(u, v)` in [0, 1) x [0, 1] of a world direction (need not be unit).
    pub fn coordinates(dir: DVec3) -> (f64, f64) {
        let d = dir.normalize();
        let u = (0.5 + d.z.atan2(d.x) / (2.0 * PI)).rem_euclid(1.0);
        let v = d.y.clamp(-1.0, 1.0).acos() / PI;
        (u, v)
    }

    /// The unit direction of map coordinates `(u, v)`: the inverse of [`Self::coordinates`].
    pub fn direction(u: f64, v: f64) -> DVec3 {
        let (azimuth, polar) = ((u - 0.5) * 2.0 * PI, v * PI);
        DVec3::new(
            polar.sin() * azimuth.cos(),
            polar.cos(),
            polar.sin() * azimuth.sin(),
        )
    }

    /// Radiance arriving along `-dir`, i.e. seen looking along `dir`: the bilinear texel
    /// (wrapping in azimuth, clamped at the poles) times the strength.
    pub fn radiance(&self, dir: DVec3) -> Vec3 {
        let (u, v) = Self::coordinates(dir);
        let x = u * self.width as f64 - 0.5;
        let y = (v * self.height as f64 - 0.5).clamp(0.0, (self.height - 1) as f64);
        let (x0, y0) = (x.floor(), y.floor());
        let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
        let column = |c: f64| (c as i64).rem_euclid(self.width as i64) as usize;
        let row = |r: f64| (r as usize).min(self.height - 1);
        let at = |r: usize, c: usize| self.texels[r * self.width + c];
        let (c0, c1, r0, r1) = (column(x0), column(x0 + 1.0), row(y0), row(y0 + 1.0));
        let top = at(r0, c0) * (1.0 - fx) + at(r0, c1) * fx;
        let bottom = at(r1, c0) * (1.0 - fx) + at(r1, c1) * fx;
        (top * (1.0 - fy) + bottom * fy) * self.strength
    }
}

/// Rec. 709 luminance of a linear RGB value.
fn luminance(c: Vec3) -> f64 {
    (0.2126 * c.x + 0.7152 * c.y + 0.0722 * c.z) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_maps_sampling_density_integrates_to_one_and_matches_its_draws() {
        // a dim sky with one bright texel
        let (w, h) = (16, 8);
        let mut texels = vec![Vec3::splat(0.2); w * h];
        texels[2 * w + 11] = Vec3::splat(50.0);
        let env = Environment::new(w, h, texels, 1.0);
        // midpoint rule over the sphere
        let (nu, nv) = (400, 200);
        let mut total = 0.0;
        for i in 0..nv {
            let v = (i as f64 + 0.5) / nv as f64;
            let polar = v * PI;
            for j in 0..nu {
                let d = Environment::direction((j as f64 + 0.5) / nu as f64, v);
                total += env.pdf(d) * polar.sin() * (PI / nv as f64) * (2.0 * PI / nu as f64);
            }
        }
        assert!((total - 1.0).abs() < 1e-3, "{total}");
        // the share of draws landing in the bright texel is its weight
        let n = 64;
        let mut hits = 0;
        for a in 0..n {
            for b in 0..n {
                let (d, pdf) = env
                    .sample(((a as f64 + 0.5) / n as f64, (b as f64 + 0.5) / n as f64))
                    .unwrap();
                assert!((pdf - env.pdf(d)).abs() < 1e-9 * pdf.max(1.0));
                let (u, v) = Environment::coordinates(d);
                if (u * w as f64) as usize == 11 && (v * h as f64) as usize == 2 {
                    hits += 1;
                }
            }
        }
        // weights: 50 on the bright texel's 3x3 neighbourhood (rows 1-3, columns 10-12), 0.2
        // elsewhere, times each row's sin(polar)
        let weight = |r: usize, c: usize| {
            let l = if r.abs_diff(2) <= 1 && c.abs_diff(11) <= 1 {
                50.0
            } else {
                0.2
            };
            l * ((r as f64 + 0.5) / h as f64 * PI).sin()
        };
        let all: f64 = (0..h)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| weight(r, c))
            .sum();
        let expected = weight(2, 11) / all;
        let share = hits as f64 / (n * n) as f64;
        assert!((share - expected).abs() < 0.01, "{share} vs {expected}");
        assert!(Environment::new(2, 1, vec![Vec3::ZERO; 2], 1.0)
            .sample((0.5, 0.5))
            .is_none());
    }

    #[test]
    fn directions_map_to_the_documented_columns_and_rows() {
        let close =
            |a: (f64, f64), b: (f64, f64)| (a.0 - b.0).abs() < 1e-12 && (a.1 - b.1).abs() < 1e-12;
        assert!(close(Environment::coordinates(DVec3::X), (0.5, 0.5)));
        assert!(close(Environment::coordinates(DVec3::Z), (0.75, 0.5)));
        assert!(close(Environment::coordinates(DVec3::NEG_Z), (0.25, 0.5)));
        assert!(close(
            Environment::coordinates(DVec3::new(1.0, 1.0, 0.0)),
            (0.5, 0.25)
        ));
        // Blender's (Cycles) formula in its z-up axes, u = 0.5 - atan2(y_b, x_b) / 2 pi with
        // x_b = x, y_b = -z, z_b = y, at an arbitrary direction
        let d = DVec3::new(0.3, -0.4, 0.8);
        let blender = 0.5 - (-d.z).atan2(d.x) / (2.0 * PI);
        assert!((Environment::coordinates(d).0 - blender).abs() < 1e-12);
        // and back
        let (u, v) = Environment::coordinates(d);
        assert!((Environment::direction(u, v) - d.normalize()).length() < 1e-12);
        assert_eq!(Environment::coordinates(DVec3::Y).1, 0.0);
        assert_eq!(Environment::coordinates(DVec3::NEG_Y).1, 1.0);
    }

    #[test]
    fn a_map_returns_its_texels_along_their_directions_times_the_strength() {
        // 8x4: texel (row r, column c) = (c, r, 1); texel centres at u = (c + 0.5) / 8
        let texels = (0..4)
            .flat_map(|r| (0..8).map(move |c| Vec3::new(c as f32, r as f32, 1.0)))
            .collect();
        let env = Environment::new(8, 4, texels, 2.0);
        // the centre of texel (1, 6): u = 6.5 / 8, v = 1.5 / 4
        let (azimuth, polar) = ((6.5 / 8.0 - 0.5) * 2.0 * PI, 1.5 / 4.0 * PI);
        let dir = DVec3::new(
            polar.sin() * azimuth.cos(),
            polar.cos(),
            polar.sin() * azimuth.sin(),
        );
        let l = env.radiance(dir);
        assert!((l - Vec3::new(12.0, 2.0, 2.0)).length() < 1e-4, "{l}");
        // halfway between columns 7 and 0 (the seam, along -x) blends them
        let dir = DVec3::new(-polar.sin(), polar.cos(), 0.0);
        let l = env.radiance(dir);
        assert!((l.x - 7.0).abs() < 1e-4, "{l}");
    }
}
