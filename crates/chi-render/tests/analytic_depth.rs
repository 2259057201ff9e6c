//! Ground truth against analytic geometry: planes and spheres with known distances.

mod common;

use chi_dataset::ViewData;
use chi_geometry::{look_at, Camera, StereoRig, View};
use chi_render::{render_view, Lighting, Sampling, Shader, Tracer};
use chi_scene::Scene;
use glam::{DMat4, DVec2, DVec3, Vec3};

const NO_JITTER: Sampling = Sampling { spp: 1, seed: 0 };

/// Both views of a 64x48 pinhole (90 deg) rig with a 0.25 m baseline at the origin looking
/// down -z (y up), without jitter: the rig, its pose and the views.
fn pinhole_frame(scene: &Scene) -> (StereoRig, DMat4, Vec<(View, ViewData)>) {
    let rig = StereoRig::new(Camera::pinhole_hfov(64, 48, 90.0).unwrap(), 0.25);
    let pose = look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let views = common::render_frame(scene, &rig, &[pose], 0, NO_JITTER, false);
    (rig, pose, views)
}

#[test]
fn plane_gives_exact_z_depth_and_range_d_over_cos() {
    let d: f64 = 4.0;
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-50.0, -50.0, -d as f32),
        Vec3::new(100.0, 0.0, 0.0),
        Vec3::new(0.0, 100.0, 0.0),
    );
    let scene = b.plain();
    let (rig, _, views) = pinhole_frame(&scene);
    let cam = rig.camera;
    let left = &views[0].1;
    assert!(left.foreground.is_none(), "no foreground marks, no mask");
    let (depth, disparity) = (
        left.depth.as_ref().unwrap(),
        left.disparity.as_ref().unwrap(),
    );
    for j in 0..48 {
        for i in 0..64 {
            let k = j * 64 + i;
            assert_eq!(left.mask[k], 255);
            assert!(
                (depth[k] as f64 - d).abs() <= 1e-6 * d,
                "z-depth {} at ({i},{j})",
                depth[k]
            );
            let dir = cam.unproject(DVec2::new(i as f64, j as f64)).unwrap();
            let expected = d / dir.z; // cos(angle to the axis) = dir.z
            assert!((left.range[k] as f64 - expected).abs() <= 1e-6 * expected);
            assert!((disparity[k] as f64 - cam.intrinsics.fx * 0.25 / d).abs() < 1e-5);
        }
    }
}

/// Whether the ray `origin + t dir` (t > 0) meets the box `[min, max]` (slab test).
fn ray_meets_box(origin: DVec3, dir: DVec3, min: DVec3, max: DVec3) -> bool {
    let (a, b) = ((min - origin) / dir, (max - origin) / dir);
    let near = a.min(b).max_element();
    let far = a.max(b).min_element();
    near <= far && far > 0.0
}

#[test]
fn foreground_mask_is_exactly_the_pixels_whose_ray_meets_the_marked_box() {
    let (min, max) = (DVec3::new(-0.9, -0.5, -3.0), DVec3::new(0.7, 0.7, -2.0));
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-50.0, -50.0, -4.0),
        Vec3::new(100.0, 0.0, 0.0),
        Vec3::new(0.0, 100.0, 0.0),
    );
    b.foreground(true).cuboid(min.as_vec3(), max.as_vec3());
    let scene = b.plain();
    assert!(scene.has_foreground());
    let (rig, pose, views) = pinhole_frame(&scene);
    let cam = rig.camera;
    let (mut checked, mut fg) = (0, 0);
    for (view, data) in &views {
        let to_world = rig.view_to_world(pose, *view);
        let origin = to_world.transform_point3(DVec3::ZERO);
        let mask = data
            .foreground
            .as_ref()
            .expect("the scene marks foreground");
        for j in 0..48 {
            for i in 0..64 {
                let d = cam.unproject(DVec2::new(i as f64, j as f64)).unwrap();
                let dir = to_world.transform_vector3(d);
                // Rays within 1 mm of an edge could go either way: skip them.
                let (inner, outer) = (DVec3::splat(1e-3), DVec3::splat(-1e-3));
                let sure_in = ray_meets_box(origin, dir, min + inner, max - inner);
                let sure_out = !ray_meets_box(origin, dir, min + outer, max - outer);
                let got = mask[j * 64 + i];
                if sure_in || sure_out {
                    assert_eq!(got, if sure_in { 255 } else { 0 }, "{view:?} ({i},{j})");
                    checked += 1;
                    fg += usize::from(sure_in);
                }
            }
        }
    }
    assert!(checked > 2 * 64 * 48 * 9 / 10 && fg > 500, "{checked} {fg}");
}

#[test]
fn sphere_range_error_is_below_1e4_relative_through_a_fisheye() {
    let (centre, radius) = (DVec3::new(0.3, -0.2, -3.0), 1.0);
    let mut b = common::Builder::default();
    b.sphere(centre.as_vec3(), radius as f32, 7);
    let scene = b.plain();
    let tracer = Tracer::new(&scene);
    let shader = Shader::new(&scene, &tracer, Lighting::default());
    let cam = Camera::equidistant_fov(96, 96, 190.0).unwrap();
    let pose = look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let img = render_view(&shader, &tracer, &cam, pose, NO_JITTER, 0);
    let mut hits = 0;
    for j in 0..96 {
        for i in 0..96 {
            let k = j * 96 + i;
            let Some(d_cam) = cam.unproject(DVec2::new(i as f64, j as f64)) else {
                assert_eq!(
                    (img.mask[k], img.range[k]),
                    (0, 0.0),
                    "outside the circle is invalid"
                );
                continue;
            };
            let d = pose.transform_vector3(d_cam);
            // Analytic ray-sphere: t^2 - 2 t (d . c) + |c|^2 - r^2 = 0.
            let (bq, cq) = (d.dot(centre), centre.length_squared() - radius * radius);
            let disc = bq * bq - cq;
            // cos(incidence) = sqrt(disc) / r; grazing hits (< 0.2) are dominated by the
            // tessellation of the mesh sphere, not by the tracer, and are not checked.
            if disc.sqrt() / radius > 0.2 {
                let t = bq - disc.sqrt();
                assert_eq!(img.mask[k], 255);
                let rel = (img.range[k] as f64 - t).abs() / t;
                assert!(rel < 1e-4, "relative range error {rel} at ({i},{j})");
                hits += 1;
            } else if disc < -1e-2 {
                assert_eq!(
                    (img.mask[k], img.range[k]),
                    (0, 0.0),
                    "miss is invalid at ({i},{j})"
                );
            }
        }
    }
    assert!(hits > 100, "the sphere covers {hits} pixels");
}
