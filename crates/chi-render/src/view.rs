//! Rendering one view: stratified supersampled colour, and ground truth from the pixel-centre ray.

use chi_geometry::Camera;
use glam::{DMat3, DMat4, DVec2, DVec3, Vec3};
use rayon::prelude::*;

use crate::random::{mix, unit};
use crate::{Shader, Tracer};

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

/// Renders a view of the shader's scene from a camera with OpenCV-convention `camera_to_world`.
/// `stream` separates the jitter of different frames and views under one seed.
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
    let rows: Vec<_> = (0..h)
        .into_par_iter()
        .map(|j| {
            let mut rgb = Vec::with_capacity(3 * w);
            let (mut range, mut z) = (vec![0f32; w], vec![0f32; w]);
            let (mut mask, mut foreground) = (vec![0u8; w], vec![0u8; w]);
            let mut normal = vec![0f32; 3 * w];
            let (mut instance, mut class) = (vec![0u16; w], vec![0u16; w]);
            for i in 0..w {
                let centre = DVec2::new(i as f64, j as f64);
                let centre_ray = camera.unproject(centre);
                if let Some(d) = centre_ray {
                    if let Some(hit) = tracer.closest_hit(origin, world_dir(d), 0.0, f64::INFINITY)
                    {
                        range[i] = hit.t as f32;
                        z[i] = (hit.t * d.z) as f32;
                        mask[i] = 255;
                        let t = hit.triangle as usize;
                        if scene.triangles[t].foreground {
                            foreground[i] = 255;
                        }
                        let n = camera_normal(scene, t, &world_to_camera, d);
                        normal[3 * i..3 * i + 3]
                            .copy_from_slice(&[n.x as f32, n.y as f32, n.z as f32]);
                        instance[i] = scene.triangles[t].instance as u16;
                        class[i] = scene.instance_of(t).map_or(0, |inst| inst.class);
                    }
                }
                let key = mix(sampling.seed ^ mix(stream ^ mix((j * w + i) as u64)));
                let (mut sum, mut inside) = (Vec3::ZERO, false);
                for k in 0..sampling.spp.max(1) {
                    let sample_key = mix(key ^ mix(k as u64));
                    let px = centre
                        + if sampling.spp > 1 {
                            stratified_offset(k, sampling.spp, key)
                        } else {
                            DVec2::ZERO
                        };
                    // Samples outside the lens's image circle stay black.
                    if let Some(d) = camera.unproject(px) {
                        inside = true;
                        let dir = world_dir(d);
                        sum += shader.radiance(
                            origin,
                            dir,
                            tracer.closest_hit(origin, dir, 0.0, f64::INFINITY),
                            sample_key,
                        );
                    }
                }
                let mut c = sum / sampling.spp.max(1) as f32;
                // the sensor records every pixel that any sample reaches (black beyond the lens)
                if inside && !shader.sensor.is_ideal() {
                    let cos = centre_ray.map_or(0.0, |d| d.z / d.length());
                    c = shader.sensor.record(c, cos, mix(key ^ 0x5e75_0a11));
                }
                rgb.extend([c.x, c.y, c.z].map(linear_to_srgb8));
            }
            (rgb, range, z, mask, foreground, normal, instance, class)
        })
        .collect();
    let mut image = ViewImage {
        width: camera.width,
        height: camera.height,
        rgb: Vec::new(),
        range: Vec::new(),
        z_depth: Vec::new(),
        mask: Vec::new(),
        foreground: Vec::new(),
        normal: Vec::new(),
        instance: Vec::new(),
        class: Vec::new(),
    };
    for (rgb, range, z, mask, foreground, normal, instance, class) in rows {
        image.rgb.extend(rgb);
        image.range.extend(range);
        image.z_depth.extend(z);
        image.mask.extend(mask);
        image.foreground.extend(foreground);
        image.normal.extend(normal);
        image.instance.extend(instance);
        image.class.extend(class);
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
