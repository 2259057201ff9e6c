//! Optional sensor effects on the colour image: exposure, natural vignetting and noise. All are
//! off by default, and none touches the ground truth (depth, range, labels, flow).

use glam::Vec3;
use serde::{Deserialize, Serialize};

use crate::random::pair;

/// How the sensor records linear radiance (before the sRGB encoding).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Sensor {
    /// Exposure in stops: values times `2^exposure_ev` (0: none).
    pub exposure_ev: f64,
    /// Vignetting strength `s`: values times `1 - s (1 - cos^4 theta)`, theta the pixel ray's
    /// angle from the optical axis, clamped to 90 degrees (0: none; 1: a thin lens's natural
    /// cos^4 fall-off).
    pub vignetting: f64,
    /// Standard deviation of Gaussian read noise, linear units (0: none).
    pub read_noise: f64,
    /// Shot-noise gain: the noise variance grows by `shot_noise x value` (0: none).
    pub shot_noise: f64,
}

impl Sensor {
    /// Whether it records radiance as it is (no effect on).
    pub fn is_ideal(&self) -> bool {
        *self == Self::default()
    }

    /// A pixel's recorded linear value from its radiance `c`, for a pixel ray at `cos_theta`
    /// from the optical axis; `key` seeds its noise (one draw a channel).
    pub fn record(&self, c: Vec3, cos_theta: f64, key: u64) -> Vec3 {
        let cos2 = cos_theta.clamp(0.0, 1.0).powi(2);
        let gain = 2f64.powf(self.exposure_ev) * (1.0 - self.vignetting * (1.0 - cos2 * cos2));
        let c = c * gain as f32;
        if self.read_noise == 0.0 && self.shot_noise == 0.0 {
            return c;
        }
        // Box-Muller: two standard normals from each pair of uniforms
        let normals = |which: u64| {
            let (u1, u2) = pair(key, which);
            let r = (-2.0 * (1.0 - u1).ln()).sqrt();
            let phi = std::f64::consts::TAU * u2;
            [r * phi.cos(), r * phi.sin()]
        };
        let [g0, g1] = normals(100);
        let [g2, _] = normals(101);
        let noisy = |v: f32, g: f64| -> f32 {
            let sigma = (self.read_noise.powi(2) + self.shot_noise * v.max(0.0) as f64).sqrt();
            v + (sigma * g) as f32
        };
        Vec3::new(noisy(c.x, g0), noisy(c.y, g1), noisy(c.z, g2))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_ideal_sensor_records_radiance_unchanged() {
        let c = Vec3::new(0.2, 0.5, 0.9);
        assert!(Sensor::default().is_ideal());
        assert_eq!(Sensor::default().record(c, 0.3, 7), c);
    }

    #[test]
    fn exposure_and_vignetting_follow_their_formulas() {
        let c = Vec3::splat(0.25);
        let one_stop = Sensor {
            exposure_ev: 1.0,
            ..Sensor::default()
        };
        assert_eq!(one_stop.record(c, 1.0, 0), Vec3::splat(0.5));
        // cos^4 at 60 degrees: 1 / 16; half strength: 1 - 0.5 (1 - 1 / 16)
        let half = Sensor {
            vignetting: 0.5,
            ..Sensor::default()
        };
        let v = half.record(Vec3::ONE, 0.5, 0);
        assert!((v.x - (1.0 - 0.5 * 15.0 / 16.0)).abs() < 1e-6, "{v}");
        // on the axis nothing changes; beyond 90 degrees the fall-off stops at 1 - s
        assert_eq!(half.record(Vec3::ONE, 1.0, 0), Vec3::ONE);
        assert_eq!(half.record(Vec3::ONE, -0.3, 0), Vec3::splat(0.5));
    }

    #[test]
    fn noise_has_the_stated_spread_and_is_reproducible() {
        let s = Sensor {
            read_noise: 0.02,
            shot_noise: 0.001,
            ..Sensor::default()
        };
        let c = Vec3::splat(0.4);
        let draws: Vec<f32> = (0..20_000u64)
            .map(|k| s.record(c, 1.0, k).x - 0.4)
            .collect();
        let mean = draws.iter().sum::<f32>() / draws.len() as f32;
        let var = draws.iter().map(|d| (d - mean).powi(2)).sum::<f32>() / draws.len() as f32;
        // variance 0.02^2 + 0.001 x 0.4 = 0.0008
        assert!(mean.abs() < 1e-3, "mean {mean}");
        assert!((var / 0.0008 - 1.0).abs() < 0.05, "variance {var}");
        assert_eq!(s.record(c, 1.0, 5), s.record(c, 1.0, 5));
        assert_ne!(s.record(c, 1.0, 5), s.record(c, 1.0, 6));
    }
}
