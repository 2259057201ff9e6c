//! Poses (camera nodes, look-at orbits, random poses with clearance) and punctual-light shading
//! against hand-computed values.

mod common;

use chi_geometry::{look_at, Camera, GLTF_TO_OPENCV};
use chi_render::poses::{closest_point_on_triangle, make_poses, PoseError, PoseSource};
use chi_render::{render_view, Lighting, Sampling, Shader, Tracer};
use chi_scene::{Light, LightKind};
use glam::{DMat4, DVec2, DVec3, Vec3};

fn room() -> chi_scene::Scene {
    // A closed 6 x 3 x 6 m box room (faces inward) with a pillar, centred on the origin.
    let mut b = common::Builder::default();
    b.cuboid(Vec3::new(3.0, 0.0, 3.0), Vec3::new(-3.0, 3.0, -3.0))
        .cuboid(Vec3::new(0.5, 0.0, -0.5), Vec3::new(1.0, 3.0, 0.5));
    b.plain()
}

/// Distance from `p` to the nearest triangle, by brute force over every triangle.
fn distance_to_mesh(scene: &chi_scene::Scene, p: DVec3) -> f64 {
    (0..scene.triangles.len())
        .map(|i| {
            closest_point_on_triangle(p, scene.triangle_positions(i).map(|v| v.as_dvec3()))
                .distance(p)
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn random_poses_keep_their_clearance_and_are_seeded() {
    let scene = room();
    let source = PoseSource::Random {
        clearance: 0.6,
        max_pitch_deg: 10.0,
        max_roll_deg: 3.0,
    };
    let poses = make_poses(&source, &scene, 40, 11).unwrap();
    assert_eq!(poses, make_poses(&source, &scene, 40, 11).unwrap());
    assert_ne!(poses, make_poses(&source, &scene, 40, 12).unwrap());
    for pose in &poses {
        let eye = pose.transform_point3(DVec3::ZERO);
        let d = distance_to_mesh(&scene, eye);
        assert!(d >= 0.6, "pose at {eye} is {d} m from geometry");
        // Orthonormal rotation, image "down" close to world down (pitch, roll are small).
        let r = glam::DMat3::from_mat4(*pose);
        assert!((r.transpose() * r).abs_diff_eq(glam::DMat3::IDENTITY, 1e-12));
        assert!(r.y_axis.dot(DVec3::NEG_Y) > 15f64.to_radians().cos());
    }
    let impossible = PoseSource::Random {
        clearance: 5.0,
        max_pitch_deg: 0.0,
        max_roll_deg: 0.0,
    };
    assert!(matches!(
        make_poses(&impossible, &scene, 1, 0),
        Err(PoseError::NoClearance { .. })
    ));
}

#[test]
fn look_at_orbits_keep_distance_and_target() {
    let scene = room();
    let (eye, target) = ([2.0, 1.5, 0.0], [0.0, 1.0, 0.0]);
    let poses = make_poses(&PoseSource::LookAt { eye, target }, &scene, 4, 0).unwrap();
    let t = DVec3::from(target);
    for (k, pose) in poses.iter().enumerate() {
        let e = pose.transform_point3(DVec3::ZERO);
        assert!(((e - t).length() - (DVec3::from(eye) - t).length()).abs() < 1e-12);
        assert!(
            (pose.transform_vector3(DVec3::Z) - (t - e).normalize()).length() < 1e-12,
            "frame {k} looks at the target"
        );
    }
    // Quarter turns about +y: frame 1 sits at angle 90 degrees from frame 0.
    let e1 = poses[1].transform_point3(DVec3::ZERO);
    assert!((e1 - DVec3::new(0.0, 1.5, -2.0)).length() < 1e-12, "{e1}");
}

#[test]
fn camera_node_poses_convert_gltf_to_opencv() {
    let Some(dir) = std::env::var_os("CHI_GLTF_ASSETS")
        .map(std::path::PathBuf::from)
        .or_else(|| {
            Some(
                std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
                    .join("../../../shared/assets/gltf"),
            )
        })
        .filter(|d| d.is_dir())
    else {
        eprintln!("SKIPPED: glTF test assets not found (set CHI_GLTF_ASSETS)");
        return;
    };
    let scene = chi_scene::load(dir.join("cameras/Cameras.gltf")).unwrap();
    let poses = make_poses(&PoseSource::CameraNode { name: None }, &scene, 2, 0).unwrap();
    // The camera node is translated to (0.5, 0.5, 3) with no rotation: it looks down world -z.
    let expected = DMat4::from_translation(DVec3::new(0.5, 0.5, 3.0)) * GLTF_TO_OPENCV;
    assert!(poses.iter().all(|p| p.abs_diff_eq(expected, 1e-6)));
    assert!((poses[0].transform_vector3(DVec3::Z) - DVec3::NEG_Z).length() < 1e-6);
    let missing = make_poses(
        &PoseSource::CameraNode {
            name: Some("nope".into()),
        },
        &scene,
        1,
        0,
    )
    .unwrap_err();
    assert!(missing.to_string().contains("nope"));
}

#[test]
fn a_point_light_gives_lambert_irradiance_i_cos_over_d_squared() {
    // A white floor at y = 0, a 100 cd point light 2 m above the origin; no sun, no ambient.
    let mut b = common::Builder::default();
    b.quad(
        Vec3::new(-20.0, 0.0, 20.0),
        Vec3::new(40.0, 0.0, 0.0),
        Vec3::new(0.0, 0.0, -40.0),
    );
    let mut scene = b.plain();
    let h = 2.0f64;
    scene.lights.push(Light {
        kind: LightKind::Point {
            position: Vec3::new(0.0, h as f32, 0.0),
        },
        color: Vec3::ONE,
        intensity: 100.0,
        range: None,
    });
    let tracer = Tracer::new(&scene);
    let lighting = Lighting {
        sun: 0.0,
        ambient: 0.0,
        punctual_scale: 0.01,
        ..Lighting::default()
    };
    let shader = Shader::new(&scene, &tracer, lighting);
    // Look straight down from 1 m above the floor, off to the side of the light.
    let cam = Camera::pinhole_hfov(33, 33, 90.0).unwrap();
    let pose = look_at(
        DVec3::new(0.5, 1.0, 0.0),
        DVec3::new(0.5, 0.0, 0.0),
        DVec3::Z,
    )
    .unwrap();
    let img = render_view(
        &shader,
        &tracer,
        &cam,
        pose,
        Sampling { spp: 1, seed: 0 },
        0,
    );
    for (i, j) in [(16, 16), (4, 20), (28, 9)] {
        let d = cam.unproject(DVec2::new(i as f64, j as f64)).unwrap();
        let p = pose.transform_point3(d * (img.range[j * 33 + i] as f64));
        assert!(p.y.abs() < 1e-5, "the pixel sees the floor: {p}");
        let to_light = DVec3::new(0.0, h, 0.0) - p;
        let e = 0.01 * 100.0 * (to_light.y / to_light.length()) / to_light.length_squared();
        let expected = chi_render::linear_to_srgb8(e as f32);
        let got = img.rgb[3 * (j * 33 + i)];
        assert!(
            (got as i32 - expected as i32).abs() <= 1,
            "pixel ({i},{j}): {got} vs {expected}"
        );
    }
}

#[test]
fn a_path_is_followed_at_constant_speed_through_its_waypoints_looking_ahead() {
    let scene = room();
    let eye = |p: &DMat4| p.transform_point3(DVec3::ZERO);
    let forward = |p: &DMat4| p.transform_vector3(DVec3::Z);
    // straight: equal steps along +x at 1 m, looking along +x with a level horizon
    let straight = PoseSource::Path {
        waypoints: vec![[0.0, 1.0, 0.0], [5.0, 1.0, 0.0], [10.0, 1.0, 0.0]],
    };
    let poses = make_poses(&straight, &scene, 11, 0).unwrap();
    for (k, p) in poses.iter().enumerate() {
        assert!(
            (eye(p) - DVec3::new(k as f64, 1.0, 0.0)).length() < 1e-3,
            "{k}: {}",
            eye(p)
        );
        assert!(
            (forward(p) - DVec3::X).length() < 1e-6,
            "{k}: {}",
            forward(p)
        );
        // OpenCV y (down) stays vertical: no roll
        assert!((p.transform_vector3(DVec3::Y) - DVec3::NEG_Y).length() < 1e-6);
    }
    // a bend: the spline passes through every waypoint, steps are equal, the view is tangent
    let bend = PoseSource::Path {
        waypoints: vec![
            [0.0, 1.0, 0.0],
            [4.0, 1.0, 0.0],
            [4.0, 1.0, 4.0],
            [0.0, 1.5, 6.0],
        ],
    };
    let poses = make_poses(&bend, &scene, 600, 0).unwrap();
    let eyes: Vec<DVec3> = poses.iter().map(eye).collect();
    for w in [
        [0.0, 1.0, 0.0],
        [4.0, 1.0, 0.0],
        [4.0, 1.0, 4.0],
        [0.0, 1.5, 6.0],
    ] {
        let d = eyes
            .iter()
            .map(|e| (*e - DVec3::from(w)).length())
            .fold(f64::MAX, f64::min);
        assert!(d < 0.02, "waypoint {w:?} missed by {d} m");
    }
    let steps: Vec<f64> = eyes.windows(2).map(|w| (w[1] - w[0]).length()).collect();
    let mean = steps.iter().sum::<f64>() / steps.len() as f64;
    assert!(
        steps.iter().all(|s| (s - mean).abs() < 0.02 * mean),
        "steps vary around {mean}"
    );
    for k in 1..poses.len() - 1 {
        let chord = (eyes[k + 1] - eyes[k - 1]).normalize();
        let f = forward(&poses[k]);
        let level = DVec3::new(chord.x, chord.y, chord.z);
        assert!(f.dot(level) > 0.999, "frame {k}: looks {f}, moves {chord}");
    }
    // bad paths say what is wrong
    for (waypoints, says) in [
        (vec![[0.0, 1.0, 0.0]], "at least 2 waypoints"),
        (vec![[0.0, 1.0, 0.0], [0.0, 1.0, 0.0]], "coincide"),
        (vec![[0.0, 1.0, 0.0], [0.0, 3.0, 0.0]], "vertical"),
    ] {
        let err = make_poses(&PoseSource::Path { waypoints }, &scene, 3, 0).unwrap_err();
        assert!(err.to_string().contains(says), "{err}");
    }
}

#[test]
fn a_drive_follows_a_generated_streets_road_from_end_to_end_clear_of_everything() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("street.glb");
    chi_scenegen::write_glb(
        &chi_scenegen::SceneParams::new(chi_scenegen::SceneKind::Street, 4),
        &path,
    )
    .unwrap();
    let scene = chi_scene::load(&path).unwrap();
    let fs = scene.free_space.unwrap();
    let (min, max) = (fs.min.as_dvec3(), fs.max.as_dvec3());
    let frames = 9;
    let poses = make_poses(&PoseSource::Drive, &scene, frames, 0).unwrap();
    let eyes: Vec<DVec3> = poses
        .iter()
        .map(|p| p.transform_point3(DVec3::ZERO))
        .collect();
    // the street runs along x: from one end of the free space to the other on its centre line
    let (cy, cz) = ((min.y + max.y) / 2.0, (min.z + max.z) / 2.0);
    assert!(
        (eyes[0] - DVec3::new(min.x, cy, cz)).length() < 1e-6,
        "{}",
        eyes[0]
    );
    assert!((eyes[frames - 1] - DVec3::new(max.x, cy, cz)).length() < 1e-6);
    let step = (max.x - min.x) / (frames - 1) as f64;
    for (k, (p, e)) in poses.iter().zip(&eyes).enumerate() {
        assert!((e.x - (min.x + k as f64 * step)).abs() < 1e-3, "{k}: {e}");
        assert!((p.transform_vector3(DVec3::Z) - DVec3::X).length() < 1e-6);
        assert!((p.transform_vector3(DVec3::Y) - DVec3::NEG_Y).length() < 1e-6);
        // the road is clear: no geometry within half a metre of the eye (parked cars, poles)
        assert!(distance_to_mesh(&scene, *e) > 0.5, "{k}: {e}");
    }
    // a scene without a free space has nothing to drive along
    let err = make_poses(&PoseSource::Drive, &room(), 3, 0).unwrap_err();
    assert_eq!(err, PoseError::NoFreeSpace);
    assert!(err.to_string().contains("--waypoints"));
}
