//! Rendering one view: stratified supersampled colour, and ground truth from the pixel-centre ray.

use chi_geometry::Camera;
use glam::{DMat3, DMat4, DVec2, DVec3, Vec3};
use rayon::prelude::*;

use crate::random::{mix, unit};
use crate::{tiles, Hit, Shader, Tracer};

/// Colour samples per pixel and the seed of their jitter.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sampling {
    /// Samples per pixel for colour (stratified on a near-square grid, jittered).
    pub spp: u32,
    /// Seed of the jitter; images are a pure function of it.
    pub seed: u64,
}

/// One rendered view, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewImage {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// sRGB 8-bit colour, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Euclidean distance from the optical centre along the pixel-centre ray, metres; 0 where invalid.
    pub range: Vec<f32>,
    /// Distance along the optical axis (camera z, negative beyond 90 degrees), metres; 0 where invalid.
    pub z_depth: Vec<f32>,
    /// 255 where the pixel-centre ray is inside the FOV and hit geometry, else 0.
    pub mask: Vec<u8>,
    /// 255 where the pixel-centre ray hit a foreground triangle
    /// ([`chi_scene::Triangle::foreground`]), else 0.
    pub foreground: Vec<u8>,
    /// Unit geometric normal of the hit triangle in the camera frame (OpenCV axes), turned to
    /// face the camera, 3 values per pixel; 0 where invalid.
    pub normal: Vec<f32>,
    /// Instance id of the hit triangle ([`chi_scene::Triangle::instance`]); 0 where invalid.
    pub instance: Vec<u16>,
    /// Semantic class id of the hit triangle's instance ([`chi_scene::Instance::class`]); 0
    /// where invalid or unlabelled.
    pub class: Vec<u16>,
}

/// The unit normal of triangle `index` in the camera frame, facing a ray along the camera-frame
/// direction `d` (so that `n . d <= 0`), from the world-space vertices in double precision.
fn camera_normal(
    scene: &chi_scene::Scene,
    index: usize,
    world_to_camera: &DMat3,
    d: DVec3,
) -> DVec3 {
    let [a, b, c] = scene.triangle_positions(index).map(|p| p.as_dvec3());
    let n = (*world_to_camera * (b - a).cross(c - a)).normalize();
    if n.dot(d) > 0.0 {
        -n
    } else {
        n
    }
}

/// sRGB encoding of a linear value in [0, 1] to 8 bits.
pub fn linear_to_srgb8(c: f32) -> u8 {
    let c = c.clamp(0.0, 1.0);
    let s = if c <= 0.003_130_8 {
        12.92 * c
    } else {
        1.055 * c.powf(1.0 / 2.4) - 0.055
    };
    (s * 255.0 + 0.5) as u8
}

/// Offset in [-0.5, 0.5)^2 of colour sample `k` of `spp` in a pixel: cell k of an nx x ny grid
/// (nx = ceil(sqrt(spp))), jittered inside its cell.
fn stratified_offset(k: u32, spp: u32, key: u64) -> DVec2 {
    let nx = (spp as f64).sqrt().ceil() as u32;
    let ny = spp.div_ceil(nx);
    let (cx, cy) = (k % nx, k / nx);
    let h = mix(key ^ mix(k as u64));
    let jx = unit(h);
    let jy = unit(mix(h));
    DVec2::new(
        (cx as f64 + jx) / nx as f64 - 0.5,
        (cy as f64 + jy) / ny as f64 - 0.5,
    )
}

/// One band of [`crate::TILE`] rows (fewer at the bottom) of a view, row-major.
struct Band {
    rgb: Vec<u8>,
    range: Vec<f32>,
    z: Vec<f32>,
    mask: Vec<u8>,
    foreground: Vec<u8>,
    normal: Vec<f32>,
    instance: Vec<u16>,
    class: Vec<u16>,
}

impl Band {
    fn new(pixels: usize) -> Self {
        Self {
            rgb: vec![0; 3 * pixels],
            range: vec![0.0; pixels],
            z: vec![0.0; pixels],
            mask: vec![0; pixels],
            foreground: vec![0; pixels],
            normal: vec![0.0; 3 * pixels],
            instance: vec![0; pixels],
            class: vec![0; pixels],
        }
    }
}

/// Renders a view of the shader's scene from a camera with OpenCV-convention `camera_to_world`.
/// `stream` separates the jitter of different frames and views under one seed. Rays are traced
/// in packets, tile by tile; every pixel is a pure function of its own rays.
pub fn render_view(
    shader: &Shader,
    tracer: &Tracer,
    camera: &Camera,
    camera_to_world: DMat4,
    sampling: Sampling,
    stream: u64,
) -> ViewImage {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let origin = camera_to_world.transform_point3(DVec3::ZERO);
    let world_dir = |d: DVec3| camera_to_world.transform_vector3(d).normalize();
    // the pose is rigid: the inverse rotation is the transpose
    let world_to_camera = DMat3::from_mat4(camera_to_world).transpose();
    let scene = shader.scene;
    let spp = sampling.spp.max(1);
    let bands: Vec<Band> = (0..tiles::bands(h))
        .into_par_iter()
        .map(|band| {
            let rows = tiles::band_rows(band, h);
            let mut out = Band::new(rows.len() * w);
            // per tile: (pixel index in the band, (i, j)), the rays and their hits
            let mut pixels = Vec::with_capacity(crate::PACKET);
            let (mut rays, mut hits, mut slots) = (Vec::new(), Vec::new(), Vec::new());
            let (mut sun_rays, mut shadow_rays, mut shadow_of, mut blocked, mut known) =
                (Vec::new(), Vec::new(), Vec::new(), Vec::new(), Vec::new());
            let mut sample_keys = Vec::new();
            let trace = |rays: &Vec<(DVec3, DVec3)>, hits: &mut Vec<Option<Hit>>| {
                hits.clear();
                hits.resize(rays.len(), None);
                tracer.closest_hits(rays, 0.0, f64::INFINITY, hits);
            };
            for tile in tiles::band_tiles(rows.clone(), w) {
                pixels.clear();
                pixels.extend(tile.map(|(i, j)| ((j - rows.start) * w + i, (i, j))));
                // Ground truth from the pixel-centre rays.
                let centre = |&(i, j): &(usize, usize)| DVec2::new(i as f64, j as f64);
                let centre_rays: Vec<Option<DVec3>> = pixels
                    .iter()
                    .map(|(_, px)| camera.unproject(centre(px)))
                    .collect();
                rays.clear();
                slots.clear();
                for (slot, d) in centre_rays.iter().enumerate() {
                    if let Some(d) = d {
                        rays.push((origin, world_dir(*d)));
                        slots.push(slot);
                    }
                }
                trace(&rays, &mut hits);
                for (&slot, hit) in slots.iter().zip(&hits) {
                    let (Some(hit), Some(d)) = (hit, centre_rays[slot]) else {
                        continue;
                    };
                    let p = pixels[slot].0;
                    out.range[p] = hit.t as f32;
                    out.z[p] = (hit.t * d.z) as f32;
                    out.mask[p] = 255;
                    let t = hit.triangle as usize;
                    if scene.triangles[t].foreground {
                        out.foreground[p] = 255;
                    }
                    let n = camera_normal(scene, t, &world_to_camera, d);
                    out.normal[3 * p..3 * p + 3]
                        .copy_from_slice(&[n.x as f32, n.y as f32, n.z as f32]);
                    out.instance[p] = scene.triangles[t].instance as u16;
                    out.class[p] = scene.instance_of(t).map_or(0, |inst| inst.class);
                }
                // Colour: sample k of every pixel of the tile together.
                let keys: Vec<u64> = pixels
                    .iter()
                    .map(|&(_, (i, j))| mix(sampling.seed ^ mix(stream ^ mix((j * w + i) as u64))))
                    .collect();
                let mut sum = vec![Vec3::ZERO; pixels.len()];
                let mut inside = vec![false; pixels.len()];
                for k in 0..spp {
                    rays.clear();
                    slots.clear();
                    for (slot, (_, px)) in pixels.iter().enumerate() {
                        let offset = if sampling.spp > 1 {
                            stratified_offset(k, sampling.spp, keys[slot])
                        } else {
                            DVec2::ZERO
                        };
                        // Samples outside the lens's image circle stay black.
                        if let Some(d) = camera.unproject(centre(px) + offset) {
                            rays.push((origin, world_dir(d)));
                            slots.push(slot);
                        }
                    }
                    trace(&rays, &mut hits);
                    sample_keys.clear();
                    sample_keys.extend(slots.iter().map(|&slot| mix(keys[slot] ^ mix(k as u64))));
                    // The sun's shadow rays of the samples' hits, traced together.
                    sun_rays.clear();
                    shadow_of.clear();
                    for (n, ((&(o, dir), hit), &key)) in
                        rays.iter().zip(&hits).zip(&sample_keys).enumerate()
                    {
                        if let Some(ray) = hit.and_then(|h| shader.sun_shadow_ray(o, dir, &h, key))
                        {
                            sun_rays.push(ray);
                            shadow_of.push(n);
                        }
                    }
                    shadow_rays.clear();
                    shadow_rays.extend(sun_rays.iter().map(|r| (r.origin, r.dir)));
                    blocked.clear();
                    blocked.resize(shadow_rays.len(), false);
                    tracer.occluded_all(&shadow_rays, 0.0, f64::INFINITY, &mut blocked);
                    known.clear();
                    known.resize(rays.len(), None);
                    for ((&n, &ray), &blocked) in shadow_of.iter().zip(&sun_rays).zip(&blocked) {
                        known[n] = Some(ray.answered(!blocked));
                    }
                    for (n, (&slot, &(o, dir))) in slots.iter().zip(&rays).enumerate() {
                        inside[slot] = true;
                        sum[slot] += shader.radiance(o, dir, hits[n], sample_keys[n], known[n]);
                    }
                }
                for (slot, &(p, _)) in pixels.iter().enumerate() {
                    let mut c = sum[slot] / spp as f32;
                    // the sensor records every pixel that any sample reaches (black beyond the lens)
                    if inside[slot] && !shader.sensor.is_ideal() {
                        let cos = centre_rays[slot].map_or(0.0, |d| d.z / d.length());
                        c = shader.sensor.record(c, cos, mix(keys[slot] ^ 0x5e75_0a11));
                    }
                    out.rgb[3 * p..3 * p + 3]
                        .copy_from_slice(&[c.x, c.y, c.z].map(linear_to_srgb8));
                }
            }
            out
        })
        .collect();
    let mut image = ViewImage {
        width: camera.width,
        height: camera.height,
        rgb: Vec::with_capacity(3 * w * h),
        range: Vec::with_capacity(w * h),
        z_depth: Vec::with_capacity(w * h),
        mask: Vec::with_capacity(w * h),
        foreground: Vec::with_capacity(w * h),
        normal: Vec::with_capacity(3 * w * h),
        instance: Vec::with_capacity(w * h),
        class: Vec::with_capacity(w * h),
    };
    for band in bands {
        image.rgb.extend(band.rgb);
        image.range.extend(band.range);
        image.z_depth.extend(band.z);
        image.mask.extend(band.mask);
        image.foreground.extend(band.foreground);
        image.normal.extend(band.normal);
        image.instance.extend(band.instance);
        image.class.extend(band.class);
    }
    image
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stratified_samples_cover_every_cell_once() {
        let mut cells = std::collections::BTreeSet::new();
        for k in 0..9 {
            let o = stratified_offset(k, 9, 42);
            assert!(o.x >= -0.5 && o.x < 0.5 && o.y >= -0.5 && o.y < 0.5);
            cells.insert((((o.x + 0.5) * 3.0) as u32, ((o.y + 0.5) * 3.0) as u32));
        }
        assert_eq!(cells.len(), 9);
    }

    #[test]
    fn srgb_encoding_matches_reference_values() {
        assert_eq!(linear_to_srgb8(0.0), 0);
        assert_eq!(linear_to_srgb8(1.0), 255);
        assert_eq!(linear_to_srgb8(0.5029), 188);
        assert_eq!(linear_to_srgb8(2.0), 255);
    }
}
