//! The glTF 2.0 metallic-roughness BRDF (the specification's Appendix B): a Lambertian diffuse
//! lobe of `c_diff = base (1 - metallic)` and a GGX / Trowbridge-Reitz specular lobe with the
//! separable Smith visibility and Schlick's Fresnel of `f0 = mix(0.04, base, metallic)`,
//! `alpha = roughness^2`, mixed by the Fresnel term. Values are `pi x BRDF`, the renderer's
//! convention in which a white Lambertian surface returns the irradiance.

use std::f32::consts::PI;

use glam::Vec3;

/// A surface point's metallic-roughness parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Surface {
    /// Linear base colour.
    pub base: Vec3,
    /// Metalness in [0, 1].
    pub metallic: f32,
    /// Perceptual roughness in [0, 1].
    pub roughness: f32,
}

/// The smallest `alpha` (a perfect mirror has no finite GGX peak).
const MIN_ALPHA: f32 = 1e-3;

impl Surface {
    /// Diffuse colour `base (1 - metallic)`.
    pub fn diffuse(&self) -> Vec3 {
        self.base * (1.0 - self.metallic)
    }

    /// Reflectance at normal incidence.
    pub fn f0(&self) -> Vec3 {
        Vec3::splat(0.04).lerp(self.base, self.metallic)
    }

    /// `alpha = roughness^2`, at least [`MIN_ALPHA`].
    pub fn alpha(&self) -> f32 {
        (self.roughness * self.roughness).max(MIN_ALPHA)
    }

    /// Schlick's Fresnel at `cos = v . h`.
    pub fn fresnel(&self, cos: f32) -> Vec3 {
        let f0 = self.f0();
        f0 + (Vec3::ONE - f0) * (1.0 - cos.clamp(0.0, 1.0)).powi(5)
    }

    /// `pi x BRDF` for unit normal `n`, direction to the viewer `v` and to the light `l`
    /// (zero below the horizon of either).
    pub fn reflect(&self, n: Vec3, v: Vec3, l: Vec3) -> Vec3 {
        let (nl, nv) = (n.dot(l), n.dot(v));
        if nl <= 0.0 || nv <= 0.0 {
            return Vec3::ZERO;
        }
        let h = (v + l).normalize();
        let f = self.fresnel(v.dot(h));
        let specular = PI * ggx(self.alpha(), n.dot(h)) * visibility(self.alpha(), nl, nv);
        (Vec3::ONE - f) * self.diffuse() + f * specular
    }
}

/// GGX normal distribution `D(h)` at `cos = n . h`.
pub fn ggx(alpha: f32, cos: f32) -> f32 {
    if cos <= 0.0 {
        return 0.0;
    }
    let a2 = alpha * alpha;
    let d = cos * cos * (a2 - 1.0) + 1.0;
    a2 / (PI * d * d)
}

/// Separable Smith visibility `V = G / (4 (n . l)(n . v))` with the GGX masking term, as the
/// glTF specification writes `V_GGX`:
/// `1 / ((n.l + sqrt(a^2 + (1 - a^2)(n.l)^2)) (n.v + sqrt(a^2 + (1 - a^2)(n.v)^2)))`.
pub fn visibility(alpha: f32, nl: f32, nv: f32) -> f32 {
    let a2 = alpha * alpha;
    let side = |c: f32| c + (a2 + (1.0 - a2) * c * c).sqrt();
    let d = side(nl) * side(nv);
    if d > 0.0 {
        1.0 / d
    } else {
        0.0
    }
}

/// A half vector drawn from the GGX distribution (density `D(h) (n . h)`) in the frame of
/// unit `n`, from two uniform numbers in [0, 1).
pub fn sample_ggx(alpha: f32, n: Vec3, (u1, u2): (f32, f32)) -> Vec3 {
    let cos2 = (1.0 - u1) / (1.0 + (alpha * alpha - 1.0) * u1);
    let (cos, sin) = (cos2.sqrt(), (1.0 - cos2).max(0.0).sqrt());
    let phi = 2.0 * PI * u2;
    let (t, b) = n.any_orthonormal_pair();
    (t * (sin * phi.cos()) + b * (sin * phi.sin()) + n * cos).normalize()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dielectric_at_normal_incidence_matches_the_hand_computed_lobes() {
        // roughness 1: alpha 1, D = 1 / pi, V = 1 / 4; F = f0 = 0.04 at v = l = h = n
        let s = Surface {
            base: Vec3::splat(0.5),
            metallic: 0.0,
            roughness: 1.0,
        };
        let r = s.reflect(Vec3::Z, Vec3::Z, Vec3::Z);
        // (1 - 0.04) 0.5 + 0.04 pi (1 / pi) (1 / 4) = 0.48 + 0.01
        assert!((r - Vec3::splat(0.49)).length() < 1e-6, "{r}");
    }

    #[test]
    fn a_metal_peaks_in_the_mirror_direction_as_the_formula_says() {
        // roughness 0.5: alpha 0.25; at h = n: D = 1 / (pi alpha^2), V = 1 / 4, F = base
        let s = Surface {
            base: Vec3::new(0.9, 0.6, 0.3),
            metallic: 1.0,
            roughness: 0.5,
        };
        let peak = s.reflect(Vec3::Z, Vec3::Z, Vec3::Z);
        let expected = s.base / (4.0 * 0.25 * 0.25);
        assert!((peak - expected).length() < 1e-4, "{peak} vs {expected}");
        // no diffuse lobe: far from the mirror direction almost nothing comes back
        // light 70 degrees off the view (half vector 35 degrees off the normal), by hand:
        // D = 0.14459, V = 0.66055, F(red) = 0.9 + 0.1 (1 - cos 35)^5 = 0.90002: 0.27006,
        // 7.5 % of the peak
        let l = Vec3::new(70f32.to_radians().sin(), 0.0, 70f32.to_radians().cos());
        let off = s.reflect(Vec3::Z, Vec3::Z, l);
        assert!((off.x - 0.27006).abs() < 1e-4, "{off} vs {peak}");
    }

    #[test]
    fn the_visibility_is_the_specifications_separable_smith_term() {
        // n.l = n.v = 0.5, alpha = 0.5: 1 / (0.5 + sqrt(0.25 + 0.75 x 0.25))^2 = 0.74132
        // (the height-correlated form would give 0.5 / (2 x 0.5 x 0.66144) = 0.75595)
        assert!((visibility(0.5, 0.5, 0.5) - 0.74132).abs() < 1e-5);
        // and the whole lobe off the normal: n = z, v and l 60 degrees off it on either side
        // (h = n): F(v . h = 0.5) = 0.04 + 0.96 / 32 = 0.07, D = 1 / (pi alpha^2) = 4 / pi, so
        // (1 - F) + pi F D V = 0.93 + 0.07 x 4 x 0.74132 = 1.13757
        let s = Surface {
            base: Vec3::ONE,
            metallic: 0.0,
            roughness: 0.5f32.sqrt(),
        };
        let (sn, cs) = (60f32.to_radians().sin(), 0.5);
        let r = s.reflect(Vec3::Z, Vec3::new(sn, 0.0, cs), Vec3::new(-sn, 0.0, cs));
        let expected = 0.93 + 0.07 * 4.0 * 0.74132;
        assert!((r.x - expected).abs() < 1e-4, "{r} vs {expected}");
    }

    #[test]
    fn ggx_is_normalised_and_its_samples_follow_it() {
        // int D(h) (n . h) dw = 1 over the hemisphere (midpoint rule in cos theta)
        for alpha in [0.1f32, 0.5, 1.0] {
            let steps = 200_000;
            let integral: f64 = (0..steps)
                .map(|i| {
                    let c = (i as f64 + 0.5) / steps as f64;
                    ggx(alpha, c as f32) as f64 * c * 2.0 * std::f64::consts::PI / steps as f64
                })
                .sum();
            assert!((integral - 1.0).abs() < 1e-3, "alpha {alpha}: {integral}");
            // the sampler's mean of cos theta equals the distribution's
            let expected: f64 = (0..steps)
                .map(|i| {
                    let c = (i as f64 + 0.5) / steps as f64;
                    ggx(alpha, c as f32) as f64 * c * c * 2.0 * std::f64::consts::PI / steps as f64
                })
                .sum();
            let n = 64;
            let mean: f64 = (0..n * n)
                .map(|k| {
                    let u = ((k / n) as f32 + 0.5) / n as f32;
                    let w = ((k % n) as f32 + 0.5) / n as f32;
                    sample_ggx(alpha, Vec3::Z, (u, w)).z as f64
                })
                .sum::<f64>()
                / (n * n) as f64;
            assert!(
                (mean - expected).abs() < 2e-3,
                "alpha {alpha}: {mean} vs {expected}"
            );
        }
    }
}
