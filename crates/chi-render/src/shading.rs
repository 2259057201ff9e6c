//! Shading. Surfaces reflect the sun, the scene's punctual lights (shadow rays, hard or from a
//! sun disc) and an ambient term; with an environment map rays that miss see it and the
//! ambient term becomes its occluded image-based light. Materials are read as base colour
//! with a Lambertian response (the default, chi's images since the start) or as glTF
//! metallic-roughness ([`MaterialModel::Pbr`]: the glTF BRDF of [`crate::brdf`], normal maps
//! and emission). Random decisions (sun-disc and environment directions) come from the
//! colour sample's hash, one of each a sample.

use std::path::{Path, PathBuf};

use chi_scene::{LightKind, NormalMap, Scene, Vertex};
use glam::{DVec3, Vec2, Vec3};
use serde::{Deserialize, Serialize};

use crate::brdf::{sample_ggx, Surface};
use crate::environment::{Environment, EnvironmentError};
use crate::random::pair;
use crate::sensor::Sensor;
use crate::{Hit, Tracer};

/// A sample's shadow ray towards the sun, made by [`Shader::sun_shadow_ray`] so that a renderer
/// can trace those of many samples together and answer them with [`Self::answered`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SunShadowRay {
    /// Start of the shadow ray: just off the hit surface, on the side the camera ray sees.
    pub origin: DVec3,
    /// Its unit direction, towards the sun (the ray is unbounded).
    pub dir: DVec3,
    /// The hit triangle's unit geometric normal on that side.
    pub normal: DVec3,
}

impl SunShadowRay {
    /// This ray with its answer: whether nothing blocks it.
    pub fn answered(self, visible: bool) -> KnownVisibility {
        KnownVisibility { ray: self, visible }
    }
}

/// The answer to a sample's sun shadow ray traced ahead.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KnownVisibility {
    /// The ray, as [`Shader::sun_shadow_ray`] made it for the sample.
    pub ray: SunShadowRay,
    /// Whether nothing blocks it.
    pub visible: bool,
}

/// How surface materials are read.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MaterialModel {
    /// Base colour with a Lambertian response; metalness, roughness, normal maps and emission
    /// ignored (the default).
    #[default]
    BaseColor,
    /// glTF metallic-roughness: the glTF BRDF (Lambert + GGX), normal maps and emission.
    Pbr,
}

impl MaterialModel {
    fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// An environment map file, as recorded in a manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EnvironmentSource {
    /// The equirectangular float EXR.
    pub path: PathBuf,
    /// Multiplies its texels.
    pub strength: f64,
    /// SHA-256 of the file (hex), so a resumed dataset lights with the same map.
    pub sha256: String,
}

impl EnvironmentSource {
    /// Describes the map at `path` (hashing the file) and checks that it loads.
    pub fn new(path: &Path, strength: f64) -> Result<Self, EnvironmentError> {
        Environment::read(path, strength as f32)?;
        Ok(Self {
            path: path.to_path_buf(),
            strength,
            sha256: file_sha256(path)?,
        })
    }

    /// Reads the map, refusing a file whose content is no longer the one described.
    pub fn load(&self) -> Result<Environment, EnvironmentError> {
        let found = file_sha256(&self.path)?;
        if found != self.sha256 {
            return Err(EnvironmentError::Changed {
                path: self.path.display().to_string(),
                recorded: self.sha256.clone(),
                found,
            });
        }
        Environment::read(&self.path, self.strength as f32)
    }
}

/// SHA-256 of a file's bytes, hex.
fn file_sha256(path: &Path) -> Result<String, EnvironmentError> {
    use sha2::Digest;
    let bytes = std::fs::read(path).map_err(|e| {
        EnvironmentError::Read(chi_dataset::DatasetError::Io {
            path: path.to_path_buf(),
            source: e,
        })
    })?;
    Ok(sha2::Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect())
}

/// Light in the rendered images. Colours are linear RGB; the pixel value of a white Lambertian
/// surface facing the sun unshadowed is `ambient + sun`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Lighting {
    /// Direction towards the sun in world coordinates (need not be unit).
    pub sun_direction: [f64; 3],
    /// Sun strength (irradiance in output units).
    pub sun: f64,
    /// Ambient term, unshadowed (replaced by the environment's occluded light when there is
    /// one).
    pub ambient: f64,
    /// Linear RGB returned by rays that hit nothing (without an environment map).
    pub sky_color: [f64; 3],
    /// Multiplies KHR_lights_punctual intensities (lux / candela) into output units.
    pub punctual_scale: f64,
    /// How materials are read.
    #[serde(default, skip_serializing_if = "MaterialModel::is_default")]
    pub materials: MaterialModel,
    /// Angular diameter of the sun, degrees: 0 (default) casts hard shadows, more casts soft
    /// ones from a disc of that size (the real sun: 0.53).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub sun_angle_deg: f64,
    /// Image-based light from an equirectangular HDR map, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub environment: Option<EnvironmentSource>,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for Lighting {
    fn default() -> Self {
        Self {
            sun_direction: [0.35, 1.0, 0.25],
            sun: 0.75,
            ambient: 0.3,
            sky_color: [0.55, 0.7, 0.9],
            punctual_scale: 0.01,
            materials: MaterialModel::BaseColor,
            sun_angle_deg: 0.0,
            environment: None,
        }
    }
}

/// The unit direction whose angle from unit `axis` has cosine `cos` and sine `sin`, at
/// azimuth `TAU * u` about it.
fn around(axis: DVec3, (cos, sin): (f64, f64), u: f64) -> DVec3 {
    let phi = std::f64::consts::TAU * u;
    let (t, b) = axis.any_orthonormal_pair();
    (t * (sin * phi.cos()) + b * (sin * phi.sin()) + axis * cos).normalize()
}

/// A direction drawn uniformly inside the cone of half-angle `half` (radians) about unit `axis`.
fn in_cone(axis: DVec3, half: f64, (u1, u2): (f64, f64)) -> DVec3 {
    let cos = 1.0 - u1 * (1.0 - half.cos());
    around(axis, (cos, (1.0 - cos * cos).max(0.0).sqrt()), u2)
}

/// A cosine-weighted direction about unit `n` (density `cos / pi`).
fn cosine_weighted(n: DVec3, (u1, u2): (f64, f64)) -> DVec3 {
    around(n, ((1.0 - u1).max(0.0).sqrt(), u1.sqrt()), u2)
}

/// The shading normal `n` bent by a tangent-space normal map. The tangent frame is the
/// triangle's: tangent along increasing u, bitangent towards decreasing v (the map's +Y is up
/// on a texture seen the right way round), both from the texture coordinates of the map's set
/// (the file's TANGENT attribute is not read).
fn normal_mapped(
    map: &NormalMap,
    v: [&Vertex; 3],
    uv: [Vec2; 2],
    n: DVec3,
    scene: &Scene,
) -> DVec3 {
    let set = map.texture.tex_coord.min(1);
    let [a, b, c] = v.map(|x| x.position.as_dvec3());
    let (e1, e2) = (b - a, c - a);
    let (d1, d2) = (
        (v[1].uv[set] - v[0].uv[set]).as_dvec2(),
        (v[2].uv[set] - v[0].uv[set]).as_dvec2(),
    );
    let det = d1.x * d2.y - d2.x * d1.y;
    if det.abs() < 1e-20 {
        return n;
    }
    let along_u = (e1 * d2.y - e2 * d1.y) / det;
    let along_v = (e2 * d1.x - e1 * d2.x) / det;
    let t = (along_u - n * n.dot(along_u)).normalize_or_zero();
    if t == DVec3::ZERO {
        return n;
    }
    let up = n.cross(t);
    let bitangent = if up.dot(along_v) <= 0.0 { up } else { -up };
    let texel = map
        .texture
        .sample(uv, &scene.textures)
        .truncate()
        .as_dvec3()
        * 2.0
        - 1.0;
    let scale = map.scale as f64;
    let bent =
        (t * (texel.x * scale) + bitangent * (texel.y * scale) + n * texel.z).normalize_or_zero();
    if bent == DVec3::ZERO {
        n
    } else {
        bent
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
    /// Sun, ambient, sky and the material model.
    pub lighting: Lighting,
    /// The loaded map of `lighting.environment`, if any.
    pub environment: Option<&'a Environment>,
    /// Exposure, vignetting and noise of the colour image (none by default).
    pub sensor: Sensor,
}

impl<'a> Shader<'a> {
    /// A shader with the given lighting, no environment map and an ideal sensor.
    pub fn new(scene: &'a Scene, tracer: &'a Tracer, lighting: Lighting) -> Self {
        Self {
            scene,
            tracer,
            lighting,
            environment: None,
            sensor: Sensor::default(),
        }
    }

    /// Linear RGB arriving along `-dir` from the sky or the environment.
    pub fn sky(&self, dir: DVec3) -> Vec3 {
        match self.environment {
            Some(env) => env.radiance(dir),
            None => DVec3::from(self.lighting.sky_color).as_vec3(),
        }
    }

    /// The sun's shadow ray (start, unit direction towards the sun; it is unbounded) that
    /// [`Self::radiance`] of the same arguments traces, when the sun lights the hit triangle's
    /// side the ray sees, so that a renderer can trace the rays of many samples together (in
    /// packets) and hand each answer to `radiance` as [`KnownVisibility`].
    pub fn sun_shadow_ray(
        &self,
        origin: DVec3,
        dir: DVec3,
        hit: &Hit,
        key: u64,
    ) -> Option<SunShadowRay> {
        let sun_dir = self.sun_direction(key);
        if self.lighting.sun <= 0.0 || sun_dir == DVec3::ZERO {
            return None;
        }
        let (lift, ng) = self.shadow_origin(origin, dir, hit);
        (ng.dot(sun_dir) > 0.0).then_some(SunShadowRay {
            origin: lift,
            dir: sun_dir,
            normal: ng,
        })
    }

    /// Where shadow rays from `hit` of the ray (`origin`, `dir`) start: just off the surface, on
    /// the side the camera sees; and the geometric normal of that side.
    fn shadow_origin(&self, origin: DVec3, dir: DVec3, hit: &Hit) -> (DVec3, DVec3) {
        let p = origin + dir * hit.t;
        let [a, b, c] = self
            .scene
            .triangle_positions(hit.triangle as usize)
            .map(|x| x.as_dvec3());
        let mut ng = (b - a).cross(c - a).normalize_or_zero();
        if ng.dot(dir) > 0.0 {
            ng = -ng;
        }
        (p + ng * (1e-5 * p.abs().max_element().max(1.0)), ng)
    }

    /// The unit direction towards the sun (a point of its disc for sample `key` when it has an
    /// angular size), or zero without a sun direction.
    fn sun_direction(&self, key: u64) -> DVec3 {
        let sun_dir = DVec3::from(self.lighting.sun_direction).normalize_or_zero();
        if self.lighting.sun_angle_deg > 0.0 && sun_dir != DVec3::ZERO {
            let half = 0.5 * self.lighting.sun_angle_deg.to_radians();
            return in_cone(sun_dir, half, pair(key, 1));
        }
        sun_dir
    }

    /// Linear RGB seen along a unit ray `dir` from `origin` that hit `hit` (or the sky if
    /// `None`); `key` is the colour sample's hash (sun-disc and environment directions).
    /// `known` answers its sun shadow ray traced ahead (made by [`Self::sun_shadow_ray`] of the
    /// same arguments, whose start and normal it reuses); the other shadow rays it traces itself.
    pub fn radiance(
        &self,
        origin: DVec3,
        dir: DVec3,
        hit: Option<Hit>,
        key: u64,
        known: Option<KnownVisibility>,
    ) -> Vec3 {
        let Some(hit) = hit else {
            return self.sky(dir);
        };
        let scene = self.scene;
        let tri = &scene.triangles[hit.triangle as usize];
        let v = tri.indices.map(|i| &scene.vertices[i as usize]);
        let (bu, bv) = (hit.uv.0 as f32, hit.uv.1 as f32);
        let w = [1.0 - bu - bv, bu, bv];
        let uv = [0, 1].map(|s| v[0].uv[s] * w[0] + v[1].uv[s] * w[1] + v[2].uv[s] * w[2]);
        let color = v[0].color * w[0] + v[1].color * w[1] + v[2].color * w[2];
        let material = &scene.materials[tri.material as usize];
        let base = material.base_color(uv, color, &scene.textures).truncate();

        let p = origin + dir * hit.t;
        let (lift, ng) = match known {
            Some(k) => (k.ray.origin, k.ray.normal),
            None => self.shadow_origin(origin, dir, &hit),
        };
        let mut n = (v[0].normal * w[0] + v[1].normal * w[1] + v[2].normal * w[2])
            .as_dvec3()
            .normalize_or_zero();
        if n.dot(ng) < 0.0 {
            n = -n;
        }
        let surface = if self.lighting.materials == MaterialModel::Pbr {
            if let Some(map) = &material.normal_texture {
                n = normal_mapped(map, v, uv, n, scene);
            }
            let (metallic, roughness) = material.metallic_roughness(uv, &scene.textures);
            Some(Surface {
                base,
                metallic,
                roughness,
            })
        } else {
            None
        };
        let visible = |to: DVec3, distance: f64| match known {
            Some(k) if (k.ray.dir, distance) == (to, f64::INFINITY) => k.visible,
            _ => !self.tracer.occluded(lift, to, 0.0, distance),
        };
        // cos of the light's direction where it is visible, else 0
        let cos_visible = |to_light: DVec3, distance: f64| -> f64 {
            let cos = n.dot(to_light);
            if cos <= 0.0 || !visible(to_light, distance) {
                0.0
            } else {
                cos
            }
        };
        let sun_dir = known.map_or_else(|| self.sun_direction(key), |k| k.ray.dir);
        let sun = self.lighting.sun * cos_visible(sun_dir, f64::INFINITY);
        // each punctual light: its direction and its irradiance at normal incidence (colour)
        let punctual = scene.lights.iter().map(|l| {
            let (to_light, distance, factor) = self.punctual(l.kind, l.range, p);
            let e = cos_visible(to_light, distance) as f32
                * factor
                * l.intensity
                * self.lighting.punctual_scale as f32;
            (to_light, l.color * e)
        });
        let Some(s) = surface else {
            // Lambert: base x irradiance, summed as chi always has
            let mut light = match self.environment {
                None => Vec3::splat((self.lighting.ambient + sun) as f32),
                Some(_) => Vec3::splat(sun as f32) + self.ambient(None, n, dir, &visible, key),
            };
            for (_, e) in punctual {
                light += e;
            }
            return base * light;
        };
        let (nf, vf) = (n.as_vec3(), (-dir).as_vec3());
        // pi x BRDF x irradiance (which holds the cosine; 0 below the horizon or in shadow)
        let reflected = |to_light: DVec3, irradiance: Vec3| -> Vec3 {
            if irradiance == Vec3::ZERO {
                Vec3::ZERO
            } else {
                s.reflect(nf, vf, to_light.as_vec3()) * irradiance
            }
        };
        let mut light = reflected(sun_dir, Vec3::splat(sun as f32));
        for (to_light, e) in punctual {
            light += reflected(to_light, e);
        }
        light
            + self.ambient(Some(&s), n, dir, &visible, key)
            + material.emission(uv, &scene.textures)
    }

    /// A punctual light seen from `p`: the unit direction towards it, its distance and the
    /// factor (spot cone, range window, inverse square) on its intensity.
    fn punctual(&self, kind: LightKind, range: Option<f32>, p: DVec3) -> (DVec3, f64, f32) {
        match kind {
            LightKind::Directional { direction } => (-direction.as_dvec3(), f64::INFINITY, 1.0),
            LightKind::Point { position } => {
                let d = position.as_dvec3() - p;
                let dist = d.length();
                (
                    d / dist,
                    dist,
                    range_window(dist as f32, range) / (dist * dist) as f32,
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
                    cone * range_window(dist as f32, range) / (dist * dist) as f32,
                )
            }
        }
    }

    /// The ambient term or the environment's light: for a Lambertian surface (`None`) the
    /// cosine-weighted incoming radiance ([`Self::diffuse_environment`]; the caller multiplies
    /// by the base colour); for a metallic-roughness surface the reflected light of that direction for the
    /// diffuse lobe, weighted by `1 - F(n . v)`, plus one GGX half vector for the specular lobe.
    /// Directions towards the environment are occluded by the scene; the plain ambient term is
    /// unshadowed, as it always was.
    fn ambient(
        &self,
        surface: Option<&Surface>,
        n: DVec3,
        dir: DVec3,
        visible: &dyn Fn(DVec3, f64) -> bool,
        key: u64,
    ) -> Vec3 {
        let diffuse_in = match self.environment {
            Some(env) => self.diffuse_environment(env, n, visible, key),
            None => Vec3::splat(self.lighting.ambient as f32),
        };
        let Some(s) = surface else {
            return diffuse_in;
        };
        let (nf, vf) = (n.as_vec3(), (-dir).as_vec3());
        let nv = nf.dot(vf).max(1e-4);
        let diffuse = (Vec3::ONE - s.fresnel(nv)) * s.diffuse() * diffuse_in;
        let (u1, u2) = pair(key, 3);
        let h = sample_ggx(s.alpha(), nf, (u1 as f32, u2 as f32));
        let vh = vf.dot(h);
        let l = h * (2.0 * vh) - vf;
        let nl = nf.dot(l);
        if vh <= 0.0 || nl <= 0.0 {
            return diffuse;
        }
        // F G (v . h) / ((n . h)(n . v)) with G = 4 (n . l)(n . v) V: the GGX-sampled estimator
        let weight = s.fresnel(vh)
            * (crate::brdf::visibility(s.alpha(), nl, nv) * 4.0 * nl * vh / nf.dot(h).max(1e-6));
        diffuse + weight * self.sky_light(l.as_dvec3(), visible)
    }

    /// Radiance arriving from direction `l` at a shaded point: the environment where `visible`
    /// says nothing is in the way (else 0), or the unshadowed ambient term without a map.
    fn sky_light(&self, l: DVec3, visible: &dyn Fn(DVec3, f64) -> bool) -> Vec3 {
        match self.environment {
            Some(env) if visible(l, f64::INFINITY) => env.radiance(l),
            Some(_) => Vec3::ZERO,
            None => Vec3::splat(self.lighting.ambient as f32),
        }
    }

    /// The environment's cosine-weighted irradiance over pi at a point with normal `n`,
    /// estimated from two occluded directions combined by the balance heuristic (multiple
    /// importance sampling): one drawn by the cosine, one from the map in proportion to its
    /// light, so that small bright sources (a sun in the map) are found as well as broad sky.
    fn diffuse_environment(
        &self,
        env: &Environment,
        n: DVec3,
        visible: &dyn Fn(DVec3, f64) -> bool,
        key: u64,
    ) -> Vec3 {
        let pdf_cosine = |l: DVec3| n.dot(l).max(0.0) / std::f64::consts::PI;
        let seen = |l: DVec3| self.sky_light(l, visible);
        let by_cosine = cosine_weighted(n, pair(key, 2));
        let (pc, pe) = (pdf_cosine(by_cosine), env.pdf(by_cosine));
        let mut sum = if pc > 0.0 {
            seen(by_cosine) * (pc / (pc + pe)) as f32
        } else {
            Vec3::ZERO
        };
        if let Some((by_map, pe)) = env.sample(pair(key, 4)) {
            let pc = pdf_cosine(by_map);
            if pc > 0.0 && pe > 0.0 {
                sum += seen(by_map) * (pc / (pc + pe)) as f32;
            }
        }
        sum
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
