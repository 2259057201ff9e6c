//! The loader against real glTF files written by other people (`../shared/assets/gltf/`).
//! Skipped, with a message, when that folder is absent; `CHI_GLTF_ASSETS` overrides its place.

use std::path::PathBuf;

use chi_scene::{load, SceneError};
use glam::Vec3;

fn assets() -> Option<PathBuf> {
    let dir = std::env::var_os("CHI_GLTF_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets/gltf")
        });
    if dir.is_dir() {
        Some(dir)
    } else {
        eprintln!(
            "SKIPPED: glTF test assets not found at {} (set CHI_GLTF_ASSETS)",
            dir.display()
        );
        None
    }
}

fn area(p: [Vec3; 3]) -> f32 {
    0.5 * (p[1] - p[0]).cross(p[2] - p[0]).length()
}

#[test]
fn the_three_box_encodings_load_identically_with_their_texture() {
    let Some(dir) = assets() else { return };
    let files = [
        "box-textured/BoxTextured.gltf",
        "box-textured-binary/BoxTextured.glb",
        "box-textured-embedded/BoxTextured.gltf",
    ];
    let scenes: Vec<_> = files.iter().map(|f| load(dir.join(f)).unwrap()).collect();
    for s in &scenes {
        assert_eq!(s.triangles.len(), 12, "a box has 12 triangles");
        assert_eq!(s.textures.len(), 1);
        assert_eq!((s.textures[0].width, s.textures[0].height), (211, 211));
        let m = &s.materials[s.triangles[0].material as usize];
        assert!(m.base_color_texture.is_some());
        // The node matrix rotates +y to -z: the unit box stays centred, extent 1 on every axis.
        let b = s.bounds().unwrap();
        assert!((b.max - b.min - Vec3::ONE).length() < 1e-5, "{b:?}");
        // Every face: its two triangles' shading normals agree with the geometric normal (±).
        for (i, t) in s.triangles.iter().enumerate() {
            let p = s.triangle_positions(i);
            let ng = (p[1] - p[0]).cross(p[2] - p[0]).normalize();
            let n = s.vertices[t.indices[0] as usize].normal;
            assert!(ng.dot(n).abs() > 0.999, "triangle {i}: {ng} vs {n}");
        }
    }
    assert_eq!(scenes[0].vertices, scenes[1].vertices);
    assert_eq!(scenes[0].vertices, scenes[2].vertices);
    assert_eq!(scenes[0].textures, scenes[2].textures);
}

#[test]
fn camera_nodes_become_rig_poses_and_orthographic_is_skipped() {
    let Some(dir) = assets() else { return };
    let s = load(dir.join("cameras/Cameras.gltf")).unwrap();
    assert_eq!(s.cameras.len(), 1);
    assert_eq!(s.stats.skipped_cameras, 1);
    let c = &s.cameras[0];
    assert!((c.yfov - 0.7).abs() < 1e-6);
    assert_eq!(c.aspect_ratio, Some(1.0));
    let eye = c.node_to_world.transform_point3(glam::DVec3::ZERO);
    assert!((eye - glam::DVec3::new(0.5, 0.5, 3.0)).length() < 1e-6);
    // The square (rotated by the quaternion on node 0) is there: two triangles.
    assert_eq!(s.triangles.len(), 2);
}

#[test]
fn texture_transforms_are_read_per_material() {
    let Some(dir) = assets() else { return };
    let s = load(dir.join("texture-transform/TextureTransformTest.gltf")).unwrap();
    let by_name = |n: &str| {
        s.materials
            .iter()
            .find(|m| m.name.as_deref() == Some(n))
            .unwrap()
    };
    let offset_u = by_name("Offset U").base_color_texture.unwrap().transform;
    assert_eq!(offset_u.apply(glam::Vec2::ZERO), glam::Vec2::new(0.5, 0.0));
    let scale = by_name("Scale").base_color_texture.unwrap().transform;
    assert!((scale.apply(glam::Vec2::ONE) - glam::Vec2::splat(1.5)).length() < 1e-6);
    let rotation = by_name("Rotation").base_color_texture.unwrap();
    assert_eq!(rotation.wrap_s, chi_scene::WrapMode::ClampToEdge);
    let r = rotation.transform.apply(glam::Vec2::X);
    assert!((r.y.atan2(r.x) + std::f32::consts::FRAC_PI_8).abs() < 1e-5);
}

#[test]
fn morph_target_file_loads_with_its_textures() {
    let Some(dir) = assets() else { return };
    let s = load(dir.join("morph-stress/MorphStressTest.gltf")).unwrap();
    assert!(s.triangles.len() > 100);
    assert!(s.textures.len() >= 2);
    assert!(s
        .vertices
        .iter()
        .all(|v| v.position.is_finite() && (v.normal.length() - 1.0).abs() < 1e-3));
}

#[test]
fn primitive_modes_triangulate_strips_fans_and_skip_points_and_lines() {
    let Some(dir) = assets() else { return };
    for i in 0..16 {
        let file = dir.join(format!("primitive-modes/Mesh_PrimitiveMode_{i:02}.gltf"));
        let s = load(&file).unwrap_or_else(|e| panic!("{e}"));
        let triangle_mode = matches!(i, 4 | 5 | 6 | 11..=15);
        if triangle_mode {
            assert_eq!(s.triangles.len(), 2, "{}", file.display());
            assert_eq!(s.stats.skipped_primitives, 0);
            // Two triangles tile the unit square exactly, both facing +z (counter-clockwise).
            let total: f32 = (0..2).map(|t| area(s.triangle_positions(t))).sum();
            assert!(
                (total - 1.0).abs() < 1e-6,
                "{}: area {total}",
                file.display()
            );
            for t in 0..2 {
                let p = s.triangle_positions(t);
                assert!(
                    (p[1] - p[0]).cross(p[2] - p[0]).z > 0.0,
                    "{} triangle {t} winding",
                    file.display()
                );
                // No NORMAL attribute in these files: flat normals were computed.
                assert_eq!(
                    s.vertices[s.triangles[t].indices[0] as usize].normal,
                    Vec3::Z
                );
            }
        } else {
            assert!(s.triangles.is_empty());
            assert_eq!(s.stats.skipped_primitives, 1, "{}", file.display());
        }
    }
}

#[test]
fn every_bad_file_fails_naming_the_file_and_the_problem() {
    let Some(dir) = assets() else { return };
    let cases = [
        ("IndexOutOfRange.gltf", "out of range"),
        ("AllIndicesOutOfRange.gltf", "out of range"),
        ("MissingBin.gltf", "missing file"),
    ];
    for (file, problem) in cases {
        let err = load(dir.join("bad").join(file)).expect_err(file);
        let msg = err.to_string();
        assert!(msg.contains(file), "{msg}");
        assert!(msg.contains(problem), "{msg}");
    }
    let missing = load(dir.join("bad/NoSuchFile.glb")).unwrap_err();
    assert!(matches!(missing, SceneError::Parse { .. }));
    assert!(missing.to_string().contains("NoSuchFile.glb"));
}
