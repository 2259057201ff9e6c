//! Ground truth beyond depth against independent computations: normals against finite
//! differences of the rendered point map, instance and class ids against a brute-force
//! ray-triangle search that does not use chi's BVH.

mod common;

use chi_dataset::{Box2d, ViewData};
use chi_geometry::{look_at, Camera, StereoRig, View};
use chi_render::Sampling;
use chi_scene::Scene;
use glam::{DMat4, DVec2, DVec3, Vec3};

fn repo_scene(name: &str) -> Scene {
    chi_scene::load(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../scenes")
            .join(name),
    )
    .unwrap()
}

/// One sample per pixel, at its centre.
const ONE_SAMPLE: Sampling = Sampling { spp: 1, seed: 0 };

/// The master view of `rig` at `pose`, one sample per pixel.
fn master_view(scene: &Scene, rig: &StereoRig, pose: DMat4) -> ViewData {
    let views = common::render_frame(scene, rig, &[pose], 0, ONE_SAMPLE, false);
    views
        .into_iter()
        .find(|(v, _)| *v == View::Master)
        .unwrap()
        .1
}

/// A pose inside the scene's free space looking along `dir` (world).
fn pose_in(scene: &Scene, dir: DVec3) -> DMat4 {
    let space = scene
        .free_space
        .expect("generated scenes record their free space");
    let eye = ((space.min + space.max) / 2.0).as_dvec3();
    look_at(eye, eye + dir, DVec3::Y).unwrap()
}

/// Camera-frame points of every valid pixel: range times the unit ray.
fn point_map(view: &ViewData, camera: &Camera) -> Vec<Option<DVec3>> {
    (0..view.range.len())
        .map(|k| {
            let (i, j) = (k % view.width as usize, k / view.width as usize);
            (view.mask[k] == 255).then(|| {
                camera.unproject(DVec2::new(i as f64, j as f64)).unwrap() * view.range[k] as f64
            })
        })
        .collect()
}

/// Checks the normals of `view` against the cross product of central differences of the
/// point map wherever the 3x3 neighbourhood is one instance and the differences are planar;
/// returns how many pixels were checked.
fn check_normals_by_finite_differences(view: &ViewData, camera: &Camera) -> usize {
    let labels = view.labels.as_ref().unwrap();
    let instance = labels.instance.as_ref().unwrap();
    let points = point_map(view, camera);
    let (w, h) = (view.width as usize, view.height as usize);
    let mut checked = 0;
    for j in 1..h - 1 {
        for i in 1..w - 1 {
            let k = j * w + i;
            let around = [
                k - w - 1,
                k - w,
                k - w + 1,
                k - 1,
                k + 1,
                k + w - 1,
                k + w,
                k + w + 1,
            ];
            if points[k].is_none()
                || around
                    .iter()
                    .any(|&a| points[a].is_none() || instance[a] != instance[k])
            {
                continue;
            }
            let n = DVec3::from_slice(
                &labels.normal[3 * k..3 * k + 3]
                    .iter()
                    .map(|&v| v as f64)
                    .collect::<Vec<_>>(),
            );
            assert!(
                (n.length() - 1.0).abs() < 1e-6,
                "pixel ({i},{j}): |n| = {}",
                n.length()
            );
            let p = |a: usize| points[a].unwrap();
            let fd = (p(k + 1) - p(k - 1)).cross(p(k + w) - p(k - w)).normalize();
            let fd = if fd.dot(p(k)) > 0.0 { -fd } else { fd };
            // planar neighbourhood (one triangle plane): every neighbour lies on the plane of
            // the finite-difference normal, so the difference quotient is the plane's tangent
            let dist = around
                .iter()
                .map(|&a| (p(a) - p(k)).dot(fd).abs())
                .fold(0.0, f64::max);
            if dist > 1e-5 * p(k).length() {
                continue;
            }
            assert!(
                (fd - n).length() < 1e-4,
                "pixel ({i},{j}): normal {n} vs finite differences {fd}"
            );
            assert!(
                n.dot(p(k)) <= 0.0,
                "pixel ({i},{j}): normal {n} faces away from the camera"
            );
            checked += 1;
        }
    }
    checked
}

#[test]
fn normals_agree_with_finite_differences_of_the_point_map_through_pinhole_and_fisheye() {
    for (name, dir) in [
        ("room-1.glb", DVec3::new(1.0, -0.3, 0.4)),
        ("street-1.glb", DVec3::new(0.2, -0.2, 1.0)),
    ] {
        let scene = repo_scene(name);
        let pose = pose_in(&scene, dir);
        for camera in [
            Camera::pinhole_hfov(96, 64, 90.0).unwrap(),
            Camera::equidistant_fov(96, 96, 190.0).unwrap(),
        ] {
            let rig = StereoRig::new(camera, 0.1);
            let view = master_view(&scene, &rig, pose);
            let checked = check_normals_by_finite_differences(&view, &rig.camera);
            let valid = view.mask.iter().filter(|&&m| m == 255).count();
            assert!(
                checked > valid / 3,
                "{name}: only {checked} of {valid} pixels checked"
            );
            // outside the mask every normal is zero
            let normal = &view.labels.as_ref().unwrap().normal;
            assert!(view
                .mask
                .iter()
                .enumerate()
                .all(|(k, &m)| m == 255 || normal[3 * k..3 * k + 3] == [0.0; 3]));
        }
    }
}

/// The nearest triangle hit by a ray, by testing every triangle (Moller-Trumbore, f64), and
/// whether the runner-up is within `1e-6` relative of it (a tie: an edge or a coplanar overlap).
fn brute_force_hit(scene: &Scene, origin: DVec3, dir: DVec3) -> Option<(usize, bool)> {
    let mut hits: Vec<(f64, usize)> = (0..scene.triangles.len())
        .filter_map(|t| {
            let [a, b, c] = scene.triangle_positions(t).map(|p| p.as_dvec3());
            let (e1, e2) = (b - a, c - a);
            let p = dir.cross(e2);
            let det = e1.dot(p);
            if det.abs() < 1e-14 {
                return None;
            }
            let s = origin - a;
            let u = s.dot(p) / det;
            let q = s.cross(e1);
            let v = dir.dot(q) / det;
            let d = e2.dot(q) / det;
            (u >= -1e-9 && v >= -1e-9 && u + v <= 1.0 + 1e-9 && d > 0.0).then_some((d, t))
        })
        .collect();
    hits.sort_by(|a, b| a.0.total_cmp(&b.0));
    let (d, t) = *hits.first()?;
    let tie = hits.get(1).is_some_and(|&(d2, _)| d2 - d < 1e-6 * d);
    Some((t, tie))
}

#[test]
fn instance_and_class_ids_are_those_of_the_nearest_triangle_found_by_brute_force() {
    let scene = repo_scene("room-1.glb");
    // one class for the furniture, none for the layout (the committed room's own labels name
    // wall, floor and furniture classes; this test sets its own)
    let scene = Scene {
        classes: vec!["object".into()],
        instances: scene
            .instances
            .iter()
            .map(|i| chi_scene::Instance {
                class: (i.name.starts_with("furniture")) as u16,
                ..i.clone()
            })
            .collect(),
        ..scene
    };
    assert!(
        scene.instances.len() > 3,
        "{} instances",
        scene.instances.len()
    );
    let rig = StereoRig::new(Camera::pinhole_hfov(48, 32, 100.0).unwrap(), 0.1);
    let pose = pose_in(&scene, DVec3::new(1.0, -0.4, 0.3));
    let view = master_view(&scene, &rig, pose);
    let labels = view.labels.as_ref().unwrap();
    let (instance, class) = (
        labels.instance.as_ref().unwrap(),
        labels.class.as_ref().unwrap(),
    );
    let origin = pose.transform_point3(DVec3::ZERO);
    let (mut agree, mut ties) = (0, 0);
    for k in 0..instance.len() {
        let (i, j) = (k % 48, k / 48);
        let d = rig
            .camera
            .unproject(DVec2::new(i as f64, j as f64))
            .unwrap();
        let hit = brute_force_hit(&scene, origin, pose.transform_vector3(d).normalize());
        let Some((t, tie)) = hit else {
            assert_eq!(
                (instance[k], view.mask[k]),
                (0, 0),
                "pixel ({i},{j}) hits nothing"
            );
            continue;
        };
        let expected = scene.triangles[t].instance as u16;
        if tie {
            ties += 1;
            continue;
        }
        assert_eq!(instance[k], expected, "pixel ({i},{j})");
        assert_eq!(
            class[k],
            scene.instances[expected as usize - 1].class,
            "pixel ({i},{j})"
        );
        agree += 1;
    }
    assert!(ties < instance.len() / 20, "{ties} ties");
    assert!(agree > 0 && class.iter().any(|&c| c == 1) && class.iter().any(|&c| c == 0));
    // the boxes are the pixel extents of the instance image, computed here by hand
    for b in &labels.boxes {
        let pixels: Vec<(u32, u32)> = (0..instance.len())
            .filter(|&k| instance[k] == b.instance)
            .map(|k| ((k % 48) as u32, (k / 48) as u32))
            .collect();
        let xs = pixels.iter().map(|p| p.0);
        let ys = pixels.iter().map(|p| p.1);
        assert_eq!(
            *b,
            Box2d {
                instance: b.instance,
                class: scene.instances[b.instance as usize - 1].class,
                x: [xs.clone().min().unwrap(), xs.max().unwrap()],
                y: [ys.clone().min().unwrap(), ys.max().unwrap()],
                pixels: pixels.len() as u32,
            }
        );
    }
    let visible: std::collections::BTreeSet<u16> =
        instance.iter().copied().filter(|&i| i > 0).collect();
    assert_eq!(labels.boxes.len(), visible.len());
}

/// Whether the segment from `a` to `b` crosses the box `[min, max]` (slab test), short of `b`.
fn segment_meets_box(a: DVec3, b: DVec3, min: DVec3, max: DVec3) -> bool {
    let d = b - a;
    let (t0, t1) = ((min - a) / d, (max - a) / d);
    let near = t0.min(t1).max_element().max(0.0);
    let far = t0.max(t1).min_element().min(1.0 - 1e-6);
    near <= far
}

#[test]
fn flow_of_a_sideways_step_is_f_delta_over_depth_and_the_box_hides_what_it_should() {
    // A plane 4 m in front of a pinhole camera at the origin looking down -z, a box between;
    // frame 1 is the camera moved 0.3 m along its own +x.
    let (d, step) = (4.0f64, 0.3f64);
    let (bmin, bmax) = (DVec3::new(-0.4, -0.3, -2.5), DVec3::new(0.2, 0.5, -2.0));
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-50.0, -50.0, -d as f32),
        Vec3::new(100.0, 0.0, 0.0),
        Vec3::new(0.0, 100.0, 0.0),
    )
    .cuboid(bmin.as_vec3(), bmax.as_vec3());
    let scene = b.plain();
    let rig = StereoRig::new(Camera::pinhole_hfov(64, 48, 90.0).unwrap(), 0.25);
    let pose = look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
    let poses = [
        pose,
        pose * DMat4::from_translation(DVec3::new(step, 0.0, 0.0)),
    ];
    let views = common::render_frame(&scene, &rig, &poses, 0, ONE_SAMPLE, true);
    let view = &views[0].1;
    let flow = view.labels.as_ref().unwrap().flow.as_ref().unwrap();
    let fx = rig.camera.intrinsics.fx;
    let eye = poses[1].transform_point3(DVec3::ZERO);
    let (mut hidden, mut seen) = (0, 0);
    for k in 0..64 * 48 {
        let (i, j) = (k % 64, k / 64);
        let z = view.depth.as_ref().unwrap()[k] as f64;
        // every point moves by -step in the camera frame: du = -fx step / z, dv = 0
        let du = flow.flow[2 * k] as f64;
        assert!(
            (du + fx * step / z).abs() < 1e-4,
            "pixel ({i},{j}): du {du} at z {z}"
        );
        assert!(flow.flow[2 * k + 1].abs() < 1e-4, "pixel ({i},{j})");
        assert_eq!(
            flow.scene_flow[3 * k..3 * k + 3]
                .iter()
                .map(|&v| (v as f64 * 1e4).round() / 1e4)
                .collect::<Vec<_>>(),
            [-step, 0.0, 0.0]
        );
        // visible: inside the next image and no box face between the next eye and the point
        let ray = rig
            .camera
            .unproject(DVec2::new(i as f64, j as f64))
            .unwrap();
        let point = pose.transform_point3(ray * view.range[k] as f64);
        let u = i as f64 + du;
        let on_box = [bmin, bmax].iter().any(|c| {
            (point.z - c.z).abs() < 1e-4
                || (point.x - c.x).abs() < 1e-4
                || (point.y - c.y).abs() < 1e-4
        });
        if on_box {
            continue; // the box's own faces graze the slab test
        }
        let expected = u >= -0.5 && u <= 63.5 && !segment_meets_box(eye, point, bmin, bmax);
        assert_eq!(
            flow.visible[k] == 255,
            expected,
            "pixel ({i},{j}) at {point}"
        );
        if expected {
            seen += 1;
        } else if u >= -0.5 && u <= 63.5 {
            hidden += 1;
        }
    }
    assert!(hidden > 10 && seen > 1000, "{hidden} hidden, {seen} seen");
    // the last frame has no next one: zero flow, nothing visible
    let last = common::render_frame(&scene, &rig, &poses, 1, ONE_SAMPLE, true);
    let flow = last[0].1.labels.as_ref().unwrap().flow.as_ref().unwrap();
    assert!(flow.visible.iter().all(|&v| v == 0) && flow.flow.iter().all(|&v| v == 0.0));
}
