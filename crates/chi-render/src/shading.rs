//! Shading: base colour x (ambient + Lambert from the sun and punctual lights, with hard shadows),
//! and a sky colour for rays that miss.

use chi_scene::{LightKind, Scene};
use glam::{DVec3, Vec3};
use serde::{Deserialize, Serialize};

use crate::{Hit, Tracer};

/// Light in the rendered images. Colours are linear RGB; the pixel value of a white Lambertian
/// surface facing the sun unshadowed is `ambient + sun`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lighting {
    /// Direction towards the sun in world coordinates (need not be unit).
    pub sun_direction: [f64; 3],
    /// Sun strength (irradiance in output units).
    pub sun: f64,
    /// Ambient term, unshadowed.
    pub ambient: f64,
    /// Linear RGB returned by rays that hit nothing.
    pub sky_color: [f64; 3],
    /// Multiplies KHR_lights_punctual intensities (lux / candela) into output units.
    pub punctual_scale: f64,
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            sun_direction: [0.35, 1.0, 0.25],
            sun: 0.75,
            ambient: 0.3,
            sky_color: [0.55, 0.7, 0.9],
            punctual_scale: 0.01,
        }
    }
}

/// Fraction of a spot light's intensity at `cos_angle` off its axis (KHR_lights_punctual).
fn spot_factor(cos_angle: f32, inner: f32, outer: f32) -> f32 {
    let (ci, co) = (inner.cos(), outer.cos());
    if ci <= co {
        return if cos_angle >= co { 1.0 } else { 0.0 };
    }
    ((cos_angle - co) / (ci - co)).clamp(0.0, 1.0).powi(2)
}

/// Range window recommended by KHR_lights_punctual: (1 - (d / range)^4) clamped to [0, 1].
fn range_window(d: f32, range: Option<f32>) -> f32 {
    range.map_or(1.0, |r| (1.0 - (d / r).powi(4)).clamp(0.0, 1.0))
}

/// Shades surfaces of one scene through one tracer.
pub struct Shader<'a> {
    /// The scene whose materials and lights are used.
    pub scene: &'a Scene,
    /// The BVH used for shadow rays.
    pub tracer: &'a Tracer,
    /// Sun, ambient and sky.
    pub lighting: Lighting,
}

impl Shader<'_> {
    /// Linear RGB seen along a unit ray `dir` from `origin` that hit `hit` (or the sky if `None`).
    pub fn radiance(&self, origin: DVec3, dir: DVec3, hit: Option<Hit>) -> Vec3 {
        let Some(hit) = hit else {
            return DVec3::from(self.lighting.sky_color).as_vec3();
        };
        let tri = &self.scene.triangles[hit.triangle as usize];
        let v = tri.indices.map(|i| &self.scene.vertices[i as usize]);
        let (bu, bv) = (hit.uv.0 as f32, hit.uv.1 as f32);
        let w = [1.0 - bu - bv, bu, bv];
        let uv = [0, 1].map(|s| v[0].uv[s] * w[0] + v[1].uv[s] * w[1] + v[2].uv[s] * w[2]);
        let color = v[0].color * w[0] + v[1].color * w[1] + v[2].color * w[2];
        let base = self.scene.materials[tri.material as usize]
            .base_color(uv, color, &self.scene.textures)
            .truncate();

        let p = origin + dir * hit.t;
        let [a, b, c] = v.map(|x| x.position.as_dvec3());
        let mut ng = (b - a).cross(c - a).normalize_or_zero();
        if ng.dot(dir) > 0.0 {
            ng = -ng;
        }
        let mut n = (v[0].normal * w[0] + v[1].normal * w[1] + v[2].normal * w[2])
            .as_dvec3()
            .normalize_or_zero();
        if n.dot(ng) < 0.0 {
            n = -n;
        }
        // Shadow rays start just off the surface, on the side the camera sees.
        let lift = p + ng * (1e-5 * p.abs().max_element().max(1.0));
        let irradiance_from = |to_light: DVec3, distance: f64| -> f64 {
            let cos = n.dot(to_light);
            if cos <= 0.0 || self.tracer.occluded(lift, to_light, 0.0, distance) {
                0.0
            } else {
                cos
            }
        };
        let sun_dir = DVec3::from(self.lighting.sun_direction).normalize_or_zero();
        let mut light = Vec3::splat(
            (self.lighting.ambient + self.lighting.sun * irradiance_from(sun_dir, f64::INFINITY))
                as f32,
        );
        for l in &self.scene.lights {
            let (to_light, distance, factor) = match l.kind {
                LightKind::Directional { direction } => (-direction.as_dvec3(), f64::INFINITY, 1.0),
                LightKind::Point { position } => {
                    let d = position.as_dvec3() - p;
                    let dist = d.length();
                    (
                        d / dist,
                        dist,
                        range_window(dist as f32, l.range) / (dist * dist) as f32,
                    )
                }
                LightKind::Spot {
                    position,
                    direction,
                    inner_cone,
                    outer_cone,
                } => {
                    let d = position.as_dvec3() - p;
                    let dist = d.length();
                    let cone =
                        spot_factor((-d / dist).as_vec3().dot(direction), inner_cone, outer_cone);
                    (
                        d / dist,
                        dist,
                        cone * range_window(dist as f32, l.range) / (dist * dist) as f32,
                    )
                }
            };
            let e = irradiance_from(to_light, distance) as f32
                * factor
                * l.intensity
                * self.lighting.punctual_scale as f32;
            light += l.color * e;
        }
        base * light
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spot_and_range_falloff_follow_the_extension() {
        assert_eq!(spot_factor(1.0, 0.2, 0.5), 1.0);
        assert_eq!(spot_factor(0.5f32.cos() - 0.01, 0.2, 0.5), 0.0);
        let mid = 0.5 * (0.2f32.cos() + 0.5f32.cos());
        assert!((spot_factor(mid, 0.2, 0.5) - 0.25).abs() < 1e-5);
        assert_eq!(range_window(5.0, None), 1.0);
        assert_eq!(range_window(10.0, Some(10.0)), 0.0);
        assert!((range_window(5.0, Some(10.0)) - (1.0 - 0.0625)).abs() < 1e-6);
    }
}
