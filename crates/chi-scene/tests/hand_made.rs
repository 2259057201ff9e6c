//! The loader against small glTF files written in the test, with hand-computed expectations.

use chi_scene::load;
use glam::Vec3;
use serde_json::json;

/// Writes `name.gltf` + `name.bin` with one triangle-list mesh of the given positions (and
/// indices, if any) under a two-level node hierarchy with the given node JSON.
fn write(
    dir: &std::path::Path,
    positions: &[[f32; 3]],
    indices: Option<&[u16]>,
    nodes: serde_json::Value,
) -> std::path::PathBuf {
    let mut bin: Vec<u8> = positions
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect();
    let pos_len = bin.len();
    let fold = |f: fn(f32, f32) -> f32, init: f32| -> Vec<f32> {
        (0..3)
            .map(|k| positions.iter().map(|p| p[k]).fold(init, f))
            .collect()
    };
    let (min, max) = (
        fold(f32::min, f32::INFINITY),
        fold(f32::max, f32::NEG_INFINITY),
    );
    let mut accessors = vec![
        json!({"bufferView": 0, "componentType": 5126, "count": positions.len(), "type": "VEC3", "min": min, "max": max}),
    ];
    let mut views = vec![json!({"buffer": 0, "byteOffset": 0, "byteLength": pos_len})];
    let mut primitive = json!({"attributes": {"POSITION": 0}});
    if let Some(ix) = indices {
        bin.extend(ix.iter().flat_map(|i| i.to_le_bytes()));
        views.push(json!({"buffer": 0, "byteOffset": pos_len, "byteLength": ix.len() * 2}));
        accessors.push(
            json!({"bufferView": 1, "componentType": 5123, "count": ix.len(), "type": "SCALAR"}),
        );
        primitive["indices"] = json!(1);
    }
    let doc = json!({
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0]}],
        "nodes": nodes,
        "meshes": [{"primitives": [primitive]}],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"uri": "mesh.bin", "byteLength": bin.len()}],
    });
    std::fs::write(dir.join("mesh.bin"), &bin).unwrap();
    let path = dir.join("mesh.gltf");
    std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
    path
}

const TRIANGLE: [[f32; 3]; 3] = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]];

/// Rewrites the glTF JSON at `path` through `edit`.
fn edit_json(path: &std::path::Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let mut doc: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    edit(&mut doc);
    std::fs::write(path, serde_json::to_vec(&doc).unwrap()).unwrap();
}

#[test]
fn nested_node_transforms_compose_parent_times_child() {
    let dir = tempfile::tempdir().unwrap();
    // Parent: translate (10, 0, 0), uniform scale 2. Child: rotate 90 degrees about z.
    let s = std::f32::consts::FRAC_1_SQRT_2;
    let nodes = json!([
        {"translation": [10.0, 0.0, 0.0], "scale": [2.0, 2.0, 2.0], "children": [1]},
        {"rotation": [0.0, 0.0, s, s], "mesh": 0}
    ]);
    let scene = load(write(dir.path(), &TRIANGLE, None, nodes)).unwrap();
    let p = scene.triangle_positions(0);
    // x-axis vertex (1,0,0): rotate -> (0,1,0), scale -> (0,2,0), translate -> (10,2,0).
    assert!((p[0] - Vec3::new(10.0, 0.0, 0.0)).length() < 1e-5);
    assert!((p[1] - Vec3::new(10.0, 2.0, 0.0)).length() < 1e-5);
    assert!((p[2] - Vec3::new(8.0, 0.0, 0.0)).length() < 1e-5);
    // Flat normal computed from the winding: +z.
    assert!((scene.vertices[0].normal - Vec3::Z).length() < 1e-6);
}

#[test]
fn degenerate_triangles_are_dropped_and_counted() {
    let dir = tempfile::tempdir().unwrap();
    let positions = [
        [0.0, 0.0, 0.0],
        [1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [2.0, 0.0, 0.0],
    ];
    // One good triangle, one with a repeated index, one collinear.
    let indices = [0, 1, 2, 0, 0, 1, 0, 1, 3];
    let scene = load(write(
        dir.path(),
        &positions,
        Some(&indices),
        json!([{"mesh": 0}]),
    ))
    .unwrap();
    assert_eq!(scene.triangles.len(), 1);
    assert_eq!(scene.stats.degenerate_triangles, 2);
}

#[test]
fn non_finite_positions_are_an_error_naming_the_vertex() {
    let dir = tempfile::tempdir().unwrap();
    let positions = [[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0], [0.0, 1.0, 0.0]];
    let err = load(write(dir.path(), &positions, None, json!([{"mesh": 0}])))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("mesh.gltf") && err.contains("position 1 is not finite"),
        "{err}"
    );
}

#[test]
fn a_node_cycle_is_an_error_not_a_stack_overflow() {
    let dir = tempfile::tempdir().unwrap();
    let nodes = json!([{"children": [1]}, {"children": [0], "mesh": 0}]);
    let result = load(write(dir.path(), &TRIANGLE, None, nodes));
    let err = result.unwrap_err().to_string();
    assert!(
        err.contains("mesh.gltf") && (err.contains("cycle") || err.contains("parse")),
        "{err}"
    );
}

#[test]
fn foreground_marks_are_inherited_and_can_be_overridden() {
    let dir = tempfile::tempdir().unwrap();
    // Node 0 (marked) holds the mesh and children 1 (unmarked: inherits) and 2 (says false);
    // node 2's child 3 inherits false.
    let nodes = json!([
        {"mesh": 0, "children": [1, 2], "extras": {"chi": {"foreground": true}}},
        {"mesh": 0, "translation": [5.0, 0.0, 0.0]},
        {"mesh": 0, "translation": [10.0, 0.0, 0.0], "children": [3], "extras": {"chi": {"foreground": false}}},
        {"mesh": 0, "translation": [0.0, 5.0, 0.0]}
    ]);
    let scene = load(write(dir.path(), &TRIANGLE, None, nodes)).unwrap();
    let flags: Vec<(f32, f32, bool)> = (0..scene.triangles.len())
        .map(|i| {
            let p = scene.triangle_positions(i)[0];
            (p.x, p.y, scene.triangles[i].foreground)
        })
        .collect();
    assert_eq!(
        flags,
        [
            (0.0, 0.0, true),
            (5.0, 0.0, true),
            (10.0, 0.0, false),
            (10.0, 5.0, false)
        ]
    );
    assert!(scene.has_foreground());
    // A file without marks has no foreground.
    let plain = load(write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]))).unwrap();
    assert!(!plain.has_foreground());
}

#[test]
fn every_mesh_node_is_an_instance_and_classes_are_inherited() {
    let dir = tempfile::tempdir().unwrap();
    // Node 0 (class car, named) holds the mesh and children 1 (inherits car) and 2 (class
    // road); node 2's child 3 inherits road; node 4 has no mesh (no instance) and labels its
    // child 5, which is not otherwise labelled; node 6 is unlabelled.
    let nodes = json!([
        {"mesh": 0, "name": "body", "children": [1, 2], "extras": {"chi": {"class": "car"}}},
        {"mesh": 0, "translation": [5.0, 0.0, 0.0]},
        {"mesh": 0, "translation": [10.0, 0.0, 0.0], "children": [3], "extras": {"chi": {"class": "road"}}},
        {"mesh": 0, "translation": [0.0, 5.0, 0.0]},
        {"children": [5], "extras": {"chi": {"class": "car"}}},
        {"mesh": 0, "translation": [0.0, 0.0, 5.0]},
        {"mesh": 0, "translation": [0.0, 0.0, 9.0]}
    ]);
    let path = write(dir.path(), &TRIANGLE, None, nodes);
    edit_json(&path, |doc| doc["scenes"][0]["nodes"] = json!([0, 4, 6]));
    let scene = load(&path).unwrap();
    assert_eq!(scene.classes, ["car", "road"]);
    let summary: Vec<(usize, &str, u16)> = scene
        .instances
        .iter()
        .map(|i| (i.node, i.name.as_str(), i.class))
        .collect();
    assert_eq!(
        summary,
        [
            (0, "body", 1),
            (1, "node 1", 1),
            (2, "node 2", 2),
            (3, "node 3", 2),
            (5, "node 5", 1),
            (6, "node 6", 0)
        ]
    );
    // each triangle points at its node's instance; the boxes are the translated triangles
    let ids: Vec<u32> = scene.triangles.iter().map(|t| t.instance).collect();
    assert_eq!(ids, [1, 2, 3, 4, 5, 6]);
    let bounds = scene.instance_bounds();
    let b = bounds[3].unwrap();
    assert_eq!(
        (b.min, b.max),
        (Vec3::new(10.0, 5.0, 0.0), Vec3::new(11.0, 6.0, 0.0))
    );
    assert!(scene.has_classes());
    let plain = load(write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]))).unwrap();
    assert!(!plain.has_classes());
    assert_eq!(plain.instances.len(), 1);
}

#[test]
fn a_malformed_image_source_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (mutants 302 and 1604 of the generated room): the gltf crate's
    // validation passes these images, then `Image::source` panics
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    let mut doc: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    for (image, says) in [
        (
            json!({"mimeType": "image/png"}),
            "neither a uri nor a bufferView",
        ),
        (json!({"bufferView": 0}), "no mimeType"),
    ] {
        doc["images"] = json!([image]);
        std::fs::write(&path, serde_json::to_vec(&doc).unwrap()).unwrap();
        let err = load(&path).unwrap_err().to_string();
        assert!(
            err.contains("mesh.gltf") && err.contains("image 0") && err.contains(says),
            "{err}"
        );
    }
}

#[test]
fn a_primitive_naming_a_missing_accessor_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (bad/IndexOutOfRange.gltf mutant 552): the gltf crate's own
    // validation indexes the accessors with the POSITION index and panics
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    edit_json(&path, |doc| {
        doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"] = json!(2)
    });
    let err = load(&path).unwrap_err().to_string();
    assert!(
        err.contains("mesh.gltf") && err.contains("accessor 2 does not exist"),
        "{err}"
    );
}

#[test]
fn an_attribute_in_a_format_the_readers_do_not_handle_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (cameras/Cameras.gltf mutant 9690, CHI_FUZZ_SEED=1000): the gltf
    // crate's readers assume POSITION is VEC3 of floats and assert (or read garbage) otherwise
    let cases = [
        (
            "POSITION as VEC3 of unsigned shorts",
            json!(5123),
            json!("VEC3"),
            "POSITION",
        ),
        (
            "POSITION as VEC2 of floats",
            json!(5126),
            json!("VEC2"),
            "POSITION",
        ),
        (
            "indices as floats",
            json!(5126),
            json!("SCALAR"),
            "the indices",
        ),
    ];
    for (case, component, kind, named) in cases {
        let dir = tempfile::tempdir().unwrap();
        let path = write(
            dir.path(),
            &TRIANGLE,
            Some(&[0, 1, 2]),
            json!([{"mesh": 0}]),
        );
        let accessor = usize::from(named == "the indices");
        edit_json(&path, |doc| {
            doc["accessors"][accessor]["componentType"] = component;
            doc["accessors"][accessor]["type"] = kind;
        });
        let err = load(&path).unwrap_err().to_string();
        assert!(
            err.contains("mesh.gltf") && err.contains(named) && err.contains("glTF allows"),
            "{case}: {err}"
        );
    }
}

#[test]
fn a_glb_header_shorter_than_itself_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (box-textured-binary/BoxTextured.glb mutant 2961, CHI_FUZZ_SEED=1000):
    // the gltf crate subtracts the header size from the declared length unchecked
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("short.glb");
    for length in [0u32, 1, 11] {
        let mut bytes = b"glTF".to_vec();
        bytes.extend(2u32.to_le_bytes());
        bytes.extend(length.to_le_bytes());
        bytes.extend([0u8; 20]);
        std::fs::write(&path, &bytes).unwrap();
        let err = load(&path).unwrap_err().to_string();
        assert!(
            err.contains("short.glb") && err.contains(&format!("total length of {length} bytes")),
            "{err}"
        );
    }
}

#[test]
fn a_buffer_view_past_the_end_of_its_buffer_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (box-textured-binary/BoxTextured.glb mutant 7843, CHI_FUZZ_SEED=2000):
    // an image's view reached past the loaded buffer and the gltf crate sliced it unchecked
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    // the buffer declares (and the .bin holds) 36 bytes; a second view claims 100 of them,
    // which the gltf crate's validation lets pass
    edit_json(&path, |doc| {
        let views = doc["bufferViews"].as_array_mut().unwrap();
        views.push(json!({"buffer": 0, "byteOffset": 0, "byteLength": 100}));
        doc["images"] = json!([{"bufferView": 1, "mimeType": "image/png"}]);
    });
    let err = load(&path).unwrap_err().to_string();
    assert!(
        err.contains("mesh.gltf")
            && err.contains("bufferView 1 ends at byte 100, past the 36 bytes of buffer 0"),
        "{err}"
    );
}

#[test]
fn a_sparse_accessor_with_no_entries_is_an_error_not_a_panic() {
    // the gltf crate's sparse reader computes `count - 1` unchecked
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    edit_json(&path, |doc| {
        doc["accessors"][0]["sparse"] = json!({
            "count": 0,
            "indices": {"bufferView": 0, "componentType": 5125},
            "values": {"bufferView": 0}
        });
    });
    let err = load(&path).unwrap_err().to_string();
    assert!(
        err.contains("mesh.gltf") && err.contains("has 0 sparse entries for 3 elements"),
        "{err}"
    );
}

#[test]
fn an_accessor_with_no_elements_or_a_short_stride_is_an_error_not_a_panic() {
    // found by tests/fuzz.rs (cameras/Cameras.gltf mutant 3892, CHI_FUZZ_SEED=3000): the gltf
    // crate's readers compute `count - 1` unchecked and assert a stride of one element
    let cases: [(&str, fn(&mut serde_json::Value)); 2] = [
        ("has no elements", |doc| {
            doc["accessors"][0]["count"] = json!(0)
        }),
        (
            "byteStride of 4 bytes, less than its 12-byte elements",
            |doc| doc["bufferViews"][0]["byteStride"] = json!(4),
        ),
    ];
    for (says, edit) in cases {
        let dir = tempfile::tempdir().unwrap();
        let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
        edit_json(&path, edit);
        let err = load(&path).unwrap_err().to_string();
        assert!(
            err.contains("mesh.gltf") && err.contains(says),
            "{says}: {err}"
        );
    }
}

#[test]
fn metallic_roughness_normal_and_emissive_slots_load_with_data_textures_kept_linear() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    // one 1x1 image (128, 64, 200) used as colour (sRGB) and as data (linear)
    image::RgbImage::from_pixel(1, 1, image::Rgb([128, 64, 200]))
        .save(dir.path().join("texel.png"))
        .unwrap();
    edit_json(&path, |doc| {
        doc["images"] = json!([{"uri": "texel.png"}]);
        doc["textures"] = json!([{"source": 0}]);
        doc["extensionsUsed"] = json!(["KHR_materials_emissive_strength"]);
        doc["materials"] = json!([{
            "pbrMetallicRoughness": {
                "baseColorTexture": {"index": 0},
                "metallicRoughnessTexture": {"index": 0},
                "metallicFactor": 0.5,
                "roughnessFactor": 0.8
            },
            "normalTexture": {"index": 0, "scale": 0.5},
            "emissiveFactor": [1.0, 0.5, 0.25],
            "extensions": {"KHR_materials_emissive_strength": {"emissiveStrength": 4.0}}
        }]);
        doc["meshes"][0]["primitives"][0]["material"] = json!(0);
    });
    let scene = load(&path).unwrap();
    // the sRGB-decoded copy first, then the linear one
    assert_eq!(scene.textures.len(), 2);
    let m = &scene.materials[0];
    let uv = [glam::Vec2::ZERO; 2];
    let base = m.base_color(uv, glam::Vec4::ONE, &scene.textures);
    let srgb = |c: f32| ((c + 0.055) / 1.055).powf(2.4);
    assert!((base.x - srgb(128.0 / 255.0)).abs() < 1e-6, "{base}");
    // metalness in blue (200 / 255 x 0.5), roughness in green (64 / 255 x 0.8), not decoded
    let (metallic, roughness) = m.metallic_roughness(uv, &scene.textures);
    assert!((metallic - 0.5 * 200.0 / 255.0).abs() < 1e-6, "{metallic}");
    assert!((roughness - 0.8 * 64.0 / 255.0).abs() < 1e-6, "{roughness}");
    let normal = m.normal_texture.unwrap();
    assert_eq!(normal.scale, 0.5);
    let texel = normal.texture.sample(uv, &scene.textures);
    assert!((texel.x - 128.0 / 255.0).abs() < 1e-6, "{texel}");
    // emissive factor times its strength
    assert_eq!(m.emission(uv, &scene.textures), Vec3::new(4.0, 2.0, 1.0));
    // glTF's default material: metallic 1, roughness 1, no emission
    let default = scene.materials.last().unwrap();
    assert_eq!(default.metallic_roughness(uv, &scene.textures), (1.0, 1.0));
    assert_eq!(default.emission(uv, &scene.textures), Vec3::ZERO);
}

#[test]
fn alpha_mask_materials_keep_their_cutoff_and_blend_reads_as_opaque() {
    let dir = tempfile::tempdir().unwrap();
    let path = write(dir.path(), &TRIANGLE, None, json!([{"mesh": 0}]));
    edit_json(&path, |doc| {
        doc["materials"] = json!([
            {"alphaMode": "MASK", "alphaCutoff": 0.3},
            {"alphaMode": "MASK"},
            {"alphaMode": "BLEND"},
            {}
        ]);
    });
    let scene = load(&path).unwrap();
    let cutoffs: Vec<Option<f32>> = scene.materials.iter().map(|m| m.alpha_cutoff).collect();
    // the four of the file, then the default material
    assert_eq!(cutoffs, [Some(0.3), Some(0.5), None, None, None]);
}
