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

/// A linear RGB equirectangular map.
#[derive(Debug, Clone, PartialEq)]
pub struct Environment {
    width: usize,
    height: usize,
    /// Row-major texels, top row first.
    texels: Vec<Vec3>,
    /// Multiplies every texel.
    strength: f32,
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
        Self {
            width,
            height,
            texels,
            strength,
        }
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

#[cfg(test)]
mod tests {
    use super::*;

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
