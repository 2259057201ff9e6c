//! End-to-end checks of generated scenes, read back with the `gltf` crate.

use chi_scenegen::{generate, write_glb, Detail, SceneGenError, SceneKind, SceneParams};
use glam::Vec3;

/// Triangles of one loaded scene with their stored vertex normals.
struct Loaded {
    triangles: Vec<[Vec3; 3]>,
    normals: Vec<[Vec3; 3]>,
    extras: serde_json::Value,
    camera_eye: Vec3,
    point_lights: usize,
}

/// Loads a .glb with the gltf crate's validation and checks every structural requirement.
fn load(bytes: &[u8]) -> Loaded {
    let (doc, buffers, images) = gltf::import_slice(bytes).expect("gltf crate rejects the scene");
    assert_eq!(images.len(), doc.textures().count());
    for image in &images {
        assert!(image.width > 0 && image.height > 0 && !image.pixels.is_empty());
    }
    let scene = doc.default_scene().expect("default scene");
    let extras: serde_json::Value =
        serde_json::from_str(scene.extras().as_ref().expect("scene extras").get()).unwrap();
    let (mut triangles, mut normals) = (Vec::new(), Vec::new());
    let mut camera_eye = None;
    let mut point_lights = 0;
    for node in scene.nodes() {
        if let Some(light) = node.light() {
            assert!(matches!(
                light.kind(),
                gltf::khr_lights_punctual::Kind::Point
            ));
            point_lights += 1;
        }
        if node.camera().is_some() {
            camera_eye = Some(Vec3::from(node.transform().decomposed().0));
        }
        let Some(mesh) = node.mesh() else { continue };
        for prim in mesh.primitives() {
            assert_eq!(prim.mode(), gltf::mesh::Mode::Triangles);
            let material = prim.material();
            let texture = material
                .pbr_metallic_roughness()
                .base_color_texture()
                .expect("textured");
            assert_eq!(
                texture.texture().sampler().wrap_s(),
                gltf::texture::WrappingMode::Repeat
            );
            let reader = prim.reader(|b| Some(&buffers[b.index()]));
            let positions: Vec<Vec3> = reader.read_positions().unwrap().map(Vec3::from).collect();
            let vertex_normals: Vec<Vec3> =
                reader.read_normals().unwrap().map(Vec3::from).collect();
            let uvs: Vec<[f32; 2]> = reader.read_tex_coords(0).unwrap().into_f32().collect();
            assert_eq!(positions.len(), vertex_normals.len());
            assert_eq!(positions.len(), uvs.len());
            assert!(positions.iter().all(|p| p.is_finite()));
            assert!(uvs.iter().flatten().all(|u| u.is_finite()));
            assert!(vertex_normals
                .iter()
                .all(|n| (n.length() - 1.0).abs() < 1e-4));
            let indices: Vec<u32> = reader.read_indices().unwrap().into_u32().collect();
            assert_eq!(indices.len() % 3, 0);
            assert!(
                indices.iter().all(|&i| (i as usize) < positions.len()),
                "index out of range"
            );
            for tri in indices.chunks(3) {
                let p = [0, 1, 2].map(|k| positions[tri[k] as usize]);
                let n = [0, 1, 2].map(|k| vertex_normals[tri[k] as usize]);
                let geometric = (p[1] - p[0]).cross(p[2] - p[0]);
                assert!(geometric.length() > 0.0, "degenerate triangle");
                assert!(
                    n.iter().all(|n| n.dot(geometric) > 0.0),
                    "normal disagrees with winding"
                );
                triangles.push(p);
                normals.push(n);
            }
        }
    }
    Loaded {
        triangles,
        normals,
        extras,
        camera_eye: camera_eye.expect("camera node"),
        point_lights,
    }
}

fn corner(v: &serde_json::Value) -> Vec3 {
    let c: Vec<f32> = serde_json::from_value(v.clone()).unwrap();
    Vec3::new(c[0], c[1], c[2])
}

/// Gap each kind keeps between its free space and any geometry, metres (minus rounding).
fn clearance(kind: SceneKind) -> f32 {
    match kind {
        SceneKind::Room => 0.25,
        SceneKind::Street => 0.2,
        SceneKind::Clutter => 0.49,
    }
}

#[test]
fn every_kind_loads_valid_textured_geometry_with_clear_free_space() {
    for kind in SceneKind::ALL {
        for seed in [0, 1, 7] {
            let bytes = generate(&SceneParams::new(kind, seed)).unwrap();
            assert!(
                bytes.len() < 1_500_000,
                "{kind} {seed}: {} bytes",
                bytes.len()
            );
            let scene = load(&bytes);
            let chi = &scene.extras["chi"];
            assert_eq!(chi["kind"], kind.name());
            assert_eq!(chi["seed"], seed);
            assert_eq!(chi["triangles"], scene.triangles.len() as u64);
            assert_eq!(scene.normals.len(), scene.triangles.len());
            assert_eq!(
                scene.point_lights,
                usize::from(kind == SceneKind::Room),
                "{kind}"
            );
            let (min, max) = (
                corner(&chi["free_space"]["min"]),
                corner(&chi["free_space"]["max"]),
            );
            assert!(min.cmplt(max).all(), "{kind} {seed}: empty free space");
            assert!(
                scene.camera_eye.cmpge(min).all() && scene.camera_eye.cmple(max).all(),
                "{kind} {seed}: camera outside the free space"
            );
            let (lo, hi) = (min - clearance(kind), max + clearance(kind));
            for tri in &scene.triangles {
                let (tmin, tmax) = (
                    tri[0].min(tri[1]).min(tri[2]),
                    tri[0].max(tri[1]).max(tri[2]),
                );
                let overlaps = tmin.cmplt(hi).all() && lo.cmplt(tmax).all();
                assert!(
                    !overlaps,
                    "{kind} {seed}: triangle {tri:?} near free space {min}..{max}"
                );
            }
        }
    }
}

#[test]
fn room_encloses_its_free_space() {
    // Every axis direction from the free space's centre meets a wall, floor or ceiling.
    let scene = load(&generate(&SceneParams::new(SceneKind::Room, 3)).unwrap());
    let centre = 0.5
        * (corner(&scene.extras["chi"]["free_space"]["min"])
            + corner(&scene.extras["chi"]["free_space"]["max"]));
    for axis in [
        Vec3::X,
        Vec3::NEG_X,
        Vec3::Y,
        Vec3::NEG_Y,
        Vec3::Z,
        Vec3::NEG_Z,
    ] {
        let hit = scene.triangles.iter().any(|t| {
            let n = (t[1] - t[0]).cross(t[2] - t[0]);
            let denom = n.dot(axis);
            if denom >= 0.0 {
                return false; // only surfaces facing back towards the centre
            }
            let s = n.dot(t[0] - centre) / denom;
            let p = centre + s * axis;
            let inside = |a: Vec3, b: Vec3| (b - a).cross(p - a).dot(n) >= 0.0;
            s > 0.0 && inside(t[0], t[1]) && inside(t[1], t[2]) && inside(t[2], t[0])
        });
        assert!(hit, "no inward-facing surface along {axis}");
    }
}

#[test]
fn same_seed_same_bytes_other_seed_other_bytes() {
    for kind in SceneKind::ALL {
        let a = generate(&SceneParams::new(kind, 11)).unwrap();
        assert_eq!(a, generate(&SceneParams::new(kind, 11)).unwrap(), "{kind}");
        assert_ne!(a, generate(&SceneParams::new(kind, 12)).unwrap(), "{kind}");
    }
}

#[test]
fn triangle_target_is_reached_within_twenty_percent() {
    for kind in SceneKind::ALL {
        let params = SceneParams {
            detail: Detail::Triangles(100_000),
            ..SceneParams::new(kind, 5)
        };
        let count = load(&generate(&params).unwrap()).triangles.len() as f64;
        assert!((count / 1e5 - 1.0).abs() < 0.2, "{kind}: {count} triangles");
    }
}

#[test]
fn million_triangle_clutter_for_the_renderer_benchmark() {
    let params = SceneParams {
        detail: Detail::Triangles(1_000_000),
        ..SceneParams::new(SceneKind::Clutter, 1)
    };
    let start = std::time::Instant::now();
    let count = load(&generate(&params).unwrap()).triangles.len() as f64;
    assert!((count / 1e6 - 1.0).abs() < 0.2, "{count} triangles");
    assert!(start.elapsed().as_secs() < 60, "took {:?}", start.elapsed());
}

#[test]
fn triangle_target_out_of_range_is_an_error() {
    let params = SceneParams {
        detail: Detail::Triangles(10),
        ..SceneParams::new(SceneKind::Clutter, 0)
    };
    let err = generate(&params).unwrap_err();
    assert!(
        matches!(err, SceneGenError::TriangleTarget { requested: 10, .. }),
        "{err}"
    );
}

#[test]
fn write_glb_replaces_atomically_and_names_bad_paths() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("room.glb");
    let params = SceneParams::new(SceneKind::Room, 2);
    write_glb(&params, &path).unwrap();
    write_glb(&params, &path).unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), generate(&params).unwrap());
    let names: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names, vec![std::ffi::OsString::from("room.glb")]);

    // missing folders are created (issue 20); a parent that is a file is an error naming the path
    let nested = dir.path().join("new-folder").join("room.glb");
    write_glb(&params, &nested).unwrap();
    assert_eq!(std::fs::read(&nested).unwrap(), generate(&params).unwrap());
    let bad = path.join("room.glb");
    let err = write_glb(&params, &bad).unwrap_err();
    assert!(matches!(err, SceneGenError::Io { .. }));
    assert!(
        err.to_string().contains(&bad.display().to_string()),
        "{err}"
    );
}

#[test]
fn kind_names_round_trip() {
    for kind in SceneKind::ALL {
        assert_eq!(kind.to_string().parse::<SceneKind>().unwrap(), kind);
    }
    let err = "forest".parse::<SceneKind>().unwrap_err();
    assert!(err.to_string().contains("forest"));
}

#[test]
fn objects_are_marked_foreground_and_every_node_has_its_class() {
    // objects are named after their class, the layout after its material
    let objects = ["furniture", "object", "car"];
    fn class_of(base: &str) -> &str {
        match base {
            "asphalt" | "marking" => "road",
            "paving" => "sidewalk",
            "facade" | "window" => "building",
            "metal" => "pole",
            other => other,
        }
    }
    for kind in SceneKind::ALL {
        let bytes = generate(&SceneParams::new(kind, 3)).unwrap();
        let (doc, _, _) = gltf::import_slice(&bytes).unwrap();
        let (mut fg, mut bg) = (0, 0);
        for node in doc.nodes().filter(|n| n.mesh().is_some()) {
            let name = node.name().unwrap();
            // "<material>-<index>" (layout) or "<class>#<object>"
            let base = name.rsplit_once(['-', '#']).map_or(name, |(b, _)| b);
            let chi: serde_json::Value = node
                .extras()
                .as_ref()
                .map(|raw| {
                    serde_json::from_str::<serde_json::Value>(raw.get()).unwrap()["chi"].clone()
                })
                .unwrap_or_default();
            assert_eq!(
                chi["class"],
                serde_json::json!(class_of(base)),
                "{kind}: {name}"
            );
            if objects.contains(&base) {
                assert_eq!(chi["foreground"], serde_json::json!(true), "{kind}: {name}");
                fg += 1;
            } else {
                assert_eq!(chi.get("foreground"), None, "{kind}: {name}");
                bg += 1;
            }
        }
        assert!(
            fg > 0 && bg > 0,
            "{kind}: {fg} foreground, {bg} background nodes"
        );
        // chi_scene reads the labels back: every instance has a class
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.glb");
        std::fs::write(&path, &bytes).unwrap();
        let scene = chi_scene::load(&path).unwrap();
        assert!(scene.instances.iter().all(|i| i.class > 0), "{kind}");
        assert!(scene.classes.contains(&"wall".to_string()) || kind != SceneKind::Room);
    }
}

/// World boxes (min, max) of the object instances of class `class` of a generated scene (nodes
/// named "<class>#<k>"; layout nodes carry their material's name), from the triangles
/// `chi_scene` loads (each triangle carries its node's instance id).
fn instance_boxes(kind: SceneKind, seed: u64, class: &str) -> Vec<(Vec3, Vec3)> {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("s.glb");
    write_glb(&SceneParams::new(kind, seed), &path).unwrap();
    let scene = chi_scene::load(&path).unwrap();
    let class_id = 1 + scene.classes.iter().position(|c| c == class).unwrap() as u16;
    let mut boxes = std::collections::BTreeMap::new();
    for t in &scene.triangles {
        let instance = &scene.instances[t.instance as usize - 1];
        if instance.class != class_id || !instance.name.starts_with(&format!("{class}#")) {
            continue;
        }
        let b = boxes
            .entry(t.instance)
            .or_insert((Vec3::splat(f32::MAX), Vec3::splat(f32::MIN)));
        for &i in &t.indices {
            let p = scene.vertices[i as usize].position;
            *b = (b.0.min(p), b.1.max(p));
        }
    }
    boxes.into_values().collect()
}

#[test]
fn every_object_is_its_own_instance() {
    let overlap = |a: &(Vec3, Vec3), b: &(Vec3, Vec3)| (a.0.cmplt(b.1) & b.0.cmplt(a.1)).all();
    for seed in [3, 8] {
        // cars: body, cabin and wheels in one instance each, 3.8-4.8 m long, 1.55 m high,
        // parked apart (the street generator leaves 0.8-4 m between them)
        let cars = instance_boxes(SceneKind::Street, seed, "car");
        assert!(cars.len() >= 2, "seed {seed}: {} cars", cars.len());
        for (i, car) in cars.iter().enumerate() {
            let size = car.1 - car.0;
            assert!((3.8..4.8).contains(&size.x), "seed {seed} car {i}: {size}");
            assert!(
                (car.0.y - 0.0).abs() < 1e-4 && (car.1.y - 1.55).abs() < 1e-4,
                "{car:?}"
            );
            for other in &cars[i + 1..] {
                assert!(!overlap(car, other), "seed {seed}: two cars share a box");
            }
        }
        // lamps: pole (4-6 m, at most 0.2 m wide) and its 0.4 m sphere in one instance each
        let lamps = instance_boxes(SceneKind::Street, seed, "pole");
        assert!(lamps.len() >= 2);
        for (min, max) in &lamps {
            let size = *max - *min;
            assert!((0.39..0.41).contains(&size.x) && size.y > 4.0, "{size}");
        }
        // furniture: 6-11 pieces placed without overlap (the generator's tries may drop some),
        // each standing on the floor (a table top with its legs, an ornament with its cabinet)
        let furniture = instance_boxes(SceneKind::Room, seed, "furniture");
        assert!((1..12).contains(&furniture.len()), "{}", furniture.len());
        for (i, a) in furniture.iter().enumerate() {
            assert!(
                a.0.y.abs() < 1e-4,
                "seed {seed}: a piece off the floor: {a:?}"
            );
            assert!(
                furniture[i + 1..].iter().all(|b| !overlap(a, b)),
                "seed {seed}"
            );
        }
        // clutter: every scattered primitive its own instance, not one per material (8)
        assert!(instance_boxes(SceneKind::Clutter, seed, "object").len() > 80);
    }
}
