//! The glTF 2.0 JSON document and its binary buffer, built from a tessellated scene.

use std::collections::BTreeMap;

use glam::{Mat3, Quat, Vec3};
use serde::Serialize;

use crate::draft::{SceneDraft, Viewpoint};
use crate::mesh::{Tessellation, TriangleMesh};
use crate::shapes::Aabb;

const ARRAY_BUFFER: u32 = 34962;
const ELEMENT_ARRAY_BUFFER: u32 = 34963;
const FLOAT: u32 = 5126;
const UNSIGNED_SHORT: u32 = 5123;
const UNSIGNED_INT: u32 = 5125;
const TRIANGLES: u32 = 4;
const LINEAR: u32 = 9729;
const LINEAR_MIPMAP_LINEAR: u32 = 9987;
const REPEAT: u32 = 10497;
const LIGHTS_PUNCTUAL: &str = "KHR_lights_punctual";
/// Vertical field of view of the scene's camera node, radians.
const CAMERA_YFOV: f32 = 1.2;
/// Near clipping distance of the scene's camera node, metres.
const CAMERA_ZNEAR: f32 = 0.05;

/// What the `chi` entry of the scene's extras says about the scene.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct ChiInfo {
    /// The scene kind's name.
    pub kind: String,
    /// The generator seed.
    pub seed: u64,
    /// Total triangle count.
    pub triangles: u64,
    /// The camera-safe box of air.
    pub free_space: Bounds,
}

/// An axis-aligned box as JSON corners.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub(crate) struct Bounds {
    /// Smallest corner.
    pub min: [f32; 3],
    /// Largest corner.
    pub max: [f32; 3],
}

impl From<Aabb> for Bounds {
    fn from(b: Aabb) -> Self {
        Self {
            min: b.min.to_array(),
            max: b.max.to_array(),
        }
    }
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Root {
    asset: Asset,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    extensions_used: Vec<&'static str>,
    #[serde(skip_serializing_if = "Option::is_none")]
    extensions: Option<RootExtensions>,
    scene: usize,
    scenes: Vec<Scene>,
    nodes: Vec<Node>,
    meshes: Vec<Mesh>,
    materials: Vec<Material>,
    textures: Vec<Texture>,
    images: Vec<Image>,
    samplers: Vec<Sampler>,
    cameras: Vec<Camera>,
    accessors: Vec<Accessor>,
    buffer_views: Vec<BufferView>,
    buffers: Vec<Buffer>,
}

#[derive(Serialize)]
struct Asset {
    version: &'static str,
    generator: String,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct RootExtensions {
    #[serde(rename = "KHR_lights_punctual")]
    lights_punctual: Lights,
}

#[derive(Serialize)]
struct Lights {
    lights: Vec<Light>,
}

#[derive(Serialize)]
struct Light {
    name: &'static str,
    #[serde(rename = "type")]
    kind: &'static str,
    color: [f32; 3],
    intensity: f32,
}

#[derive(Serialize)]
struct Scene {
    name: String,
    nodes: Vec<usize>,
    extras: SceneExtras,
}

#[derive(Serialize)]
struct SceneExtras {
    chi: ChiInfo,
}

#[derive(Default, Serialize)]
struct Node {
    name: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    mesh: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    camera: Option<usize>,
    #[serde(skip_serializing_if = "Option::is_none")]
    translation: Option<[f32; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    rotation: Option<[f32; 4]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    extensions: Option<NodeExtensions>,
    #[serde(skip_serializing_if = "Option::is_none")]
    extras: Option<NodeExtras>,
}

/// `{"chi": {"class": "car", "foreground": true}}`: the node's semantic class and whether it is
/// a foreground object (chi_scene reads both).
#[derive(Serialize)]
struct NodeExtras {
    chi: NodeLabels,
}

#[derive(Serialize)]
struct NodeLabels {
    class: &'static str,
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    foreground: bool,
}

#[derive(Serialize)]
struct NodeExtensions {
    #[serde(rename = "KHR_lights_punctual")]
    lights_punctual: LightRef,
}

#[derive(Serialize)]
struct LightRef {
    light: usize,
}

#[derive(Serialize)]
struct Mesh {
    name: String,
    primitives: Vec<Primitive>,
}

#[derive(Serialize)]
struct Primitive {
    attributes: Attributes,
    indices: usize,
    material: usize,
    mode: u32,
}

#[derive(Serialize)]
struct Attributes {
    #[serde(rename = "POSITION")]
    position: usize,
    #[serde(rename = "NORMAL")]
    normal: usize,
    #[serde(rename = "TEXCOORD_0")]
    texcoord: usize,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Material {
    name: String,
    pbr_metallic_roughness: Pbr,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Pbr {
    base_color_factor: [f32; 4],
    base_color_texture: TextureRef,
    metallic_factor: f32,
    roughness_factor: f32,
}

#[derive(Serialize)]
struct TextureRef {
    index: usize,
}

#[derive(Serialize)]
struct Texture {
    sampler: usize,
    source: usize,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Image {
    name: String,
    buffer_view: usize,
    mime_type: &'static str,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Sampler {
    mag_filter: u32,
    min_filter: u32,
    wrap_s: u32,
    wrap_t: u32,
}

#[derive(Serialize)]
struct Camera {
    name: &'static str,
    #[serde(rename = "type")]
    kind: &'static str,
    perspective: Perspective,
}

#[derive(Serialize)]
struct Perspective {
    yfov: f32,
    znear: f32,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Accessor {
    buffer_view: usize,
    component_type: u32,
    count: usize,
    #[serde(rename = "type")]
    kind: &'static str,
    #[serde(skip_serializing_if = "Option::is_none")]
    min: Option<[f32; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    max: Option<[f32; 3]>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct BufferView {
    buffer: usize,
    byte_offset: usize,
    byte_length: usize,
    #[serde(skip_serializing_if = "Option::is_none")]
    target: Option<u32>,
}

#[derive(Serialize)]
#[serde(rename_all = "camelCase")]
struct Buffer {
    byte_length: usize,
}

/// The binary chunk under construction and the views into it.
#[derive(Default)]
struct BinaryChunk {
    bytes: Vec<u8>,
    views: Vec<BufferView>,
}

impl BinaryChunk {
    /// Appends `data` as a new 4-byte aligned buffer view and returns its index.
    fn view(&mut self, data: &[u8], target: Option<u32>) -> usize {
        self.bytes.resize(self.bytes.len().next_multiple_of(4), 0);
        self.views.push(BufferView {
            buffer: 0,
            byte_offset: self.bytes.len(),
            byte_length: data.len(),
            target,
        });
        self.bytes.extend_from_slice(data);
        self.views.len() - 1
    }
}

/// Little-endian bytes of float vectors.
fn float_bytes<const N: usize>(values: &[[f32; N]]) -> Vec<u8> {
    values
        .iter()
        .flatten()
        .flat_map(|v| v.to_le_bytes())
        .collect()
}

/// Indices as 16-bit values when every vertex fits, else 32-bit; returns bytes and component type.
fn index_bytes(indices: &[u32], vertex_count: usize) -> (Vec<u8>, u32) {
    if vertex_count <= usize::from(u16::MAX) {
        let bytes = indices
            .iter()
            .flat_map(|&i| (i as u16).to_le_bytes())
            .collect();
        (bytes, UNSIGNED_SHORT)
    } else {
        (
            indices.iter().flat_map(|i| i.to_le_bytes()).collect(),
            UNSIGNED_INT,
        )
    }
}

/// Component-wise bounds of positions (the spec requires them on POSITION accessors).
fn position_bounds(positions: &[[f32; 3]]) -> ([f32; 3], [f32; 3]) {
    let (min, max) = positions.iter().fold(
        (Vec3::splat(f32::INFINITY), Vec3::splat(f32::NEG_INFINITY)),
        |(lo, hi), &p| (lo.min(p.into()), hi.max(p.into())),
    );
    (min.to_array(), max.to_array())
}

/// Rotation of a glTF camera (looking down -z with +y up) at `view.eye` towards `view.target`.
fn camera_rotation(view: &Viewpoint) -> Quat {
    let forward = (view.target - view.eye).normalize();
    let right = forward.cross(Vec3::Y).normalize();
    let up = right.cross(forward);
    Quat::from_mat3(&Mat3::from_cols(right, up, -forward)).normalize()
}

/// The triangles of one glTF mesh node: one layout material's (named after it, "facade-4"), or
/// one object's, a primitive per material (named after its class and its index among all the
/// scene's objects, "car#3").
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct NodeMesh {
    /// The node's and the mesh's name.
    pub name: String,
    /// (material index, its triangles), at least one, none empty.
    pub primitives: Vec<(usize, TriangleMesh)>,
}

/// The mesh nodes of `draft` tessellated at `tess`: the layout's materials first (in material
/// order, empty ones left out), then every object in the order it was added.
pub(crate) fn node_meshes(draft: &SceneDraft, tess: Tessellation) -> Vec<NodeMesh> {
    let mut layout = vec![TriangleMesh::default(); draft.materials.len()];
    let mut objects: Vec<BTreeMap<usize, TriangleMesh>> = vec![BTreeMap::new(); draft.objects];
    for placed in &draft.shapes {
        let mesh = match placed.object {
            None => &mut layout[placed.material],
            Some(o) => objects[o].entry(placed.material).or_default(),
        };
        mesh.append(placed, tess);
    }
    let layout = layout.into_iter().enumerate().map(|(m, mesh)| NodeMesh {
        name: draft.materials[m].name.clone(),
        primitives: vec![(m, mesh)],
    });
    let objects = objects.into_iter().enumerate().map(|(o, parts)| {
        let primitives: Vec<_> = parts.into_iter().collect();
        let class = primitives
            .first()
            .map_or("object", |&(m, _)| draft.materials[m].class);
        NodeMesh {
            name: format!("{class}#{o}"),
            primitives,
        }
    });
    layout
        .chain(objects)
        .map(|mut node| {
            node.primitives.retain(|(_, mesh)| !mesh.indices.is_empty());
            node
        })
        .filter(|node| !node.primitives.is_empty())
        .collect()
}

/// The glTF JSON text and binary chunk of `draft` with the mesh nodes `meshes`
/// ([`node_meshes`]) and PNG texture `pngs[i]` of material `i`. A node's class and foreground
/// flag are those of its first primitive's material (an object's materials share its class).
pub(crate) fn build(
    draft: &SceneDraft,
    meshes: &[NodeMesh],
    pngs: &[Vec<u8>],
    info: ChiInfo,
) -> Result<(Vec<u8>, Vec<u8>), serde_json::Error> {
    let mut bin = BinaryChunk::default();
    let mut accessors = Vec::new();
    let mut gltf_meshes = Vec::new();
    let mut nodes = Vec::new();
    for node in meshes {
        let mut primitives = Vec::with_capacity(node.primitives.len());
        for (material, mesh) in &node.primitives {
            let mut accessor =
                |view, component_type, count, kind, bounds: Option<([f32; 3], [f32; 3])>| {
                    accessors.push(Accessor {
                        buffer_view: view,
                        component_type,
                        count,
                        kind,
                        min: bounds.map(|b| b.0),
                        max: bounds.map(|b| b.1),
                    });
                    accessors.len() - 1
                };
            let n = mesh.positions.len();
            let view = bin.view(&float_bytes(&mesh.positions), Some(ARRAY_BUFFER));
            let position = accessor(
                view,
                FLOAT,
                n,
                "VEC3",
                Some(position_bounds(&mesh.positions)),
            );
            let view = bin.view(&float_bytes(&mesh.normals), Some(ARRAY_BUFFER));
            let normal = accessor(view, FLOAT, n, "VEC3", None);
            let view = bin.view(&float_bytes(&mesh.uvs), Some(ARRAY_BUFFER));
            let texcoord = accessor(view, FLOAT, n, "VEC2", None);
            let (bytes, component_type) = index_bytes(&mesh.indices, n);
            let view = bin.view(&bytes, Some(ELEMENT_ARRAY_BUFFER));
            let indices = accessor(view, component_type, mesh.indices.len(), "SCALAR", None);
            primitives.push(Primitive {
                attributes: Attributes {
                    position,
                    normal,
                    texcoord,
                },
                indices,
                material: *material,
                mode: TRIANGLES,
            });
        }
        let first = &draft.materials[node.primitives[0].0];
        nodes.push(Node {
            name: node.name.clone(),
            mesh: Some(gltf_meshes.len()),
            extras: Some(NodeExtras {
                chi: NodeLabels {
                    class: first.class,
                    foreground: first.foreground,
                },
            }),
            ..Node::default()
        });
        gltf_meshes.push(Mesh {
            name: node.name.clone(),
            primitives,
        });
    }
    let images = pngs
        .iter()
        .zip(&draft.materials)
        .map(|(png, m)| Image {
            name: m.name.clone(),
            buffer_view: bin.view(png, None),
            mime_type: "image/png",
        })
        .collect();
    let materials = draft
        .materials
        .iter()
        .enumerate()
        .map(|(i, m)| Material {
            name: m.name.clone(),
            pbr_metallic_roughness: Pbr {
                base_color_factor: m.tint.extend(1.0).to_array(),
                base_color_texture: TextureRef { index: i },
                metallic_factor: 0.0,
                roughness_factor: 0.9,
            },
        })
        .collect();
    nodes.push(Node {
        name: "camera".into(),
        camera: Some(0),
        translation: Some(draft.camera.eye.to_array()),
        rotation: Some(camera_rotation(&draft.camera).to_array()),
        ..Node::default()
    });
    let mut extensions_used = Vec::new();
    let mut extensions = None;
    if let Some(light) = draft.light {
        extensions_used.push(LIGHTS_PUNCTUAL);
        extensions = Some(RootExtensions {
            lights_punctual: Lights {
                lights: vec![Light {
                    name: "lamp",
                    kind: "point",
                    color: [1.0, 0.95, 0.85],
                    intensity: light.intensity,
                }],
            },
        });
        nodes.push(Node {
            name: "lamp".into(),
            translation: Some(light.position.to_array()),
            extensions: Some(NodeExtensions {
                lights_punctual: LightRef { light: 0 },
            }),
            ..Node::default()
        });
    }
    let BinaryChunk { bytes, views } = bin;
    let root = Root {
        asset: Asset {
            version: "2.0",
            generator: format!("chi-scenegen {}", env!("CARGO_PKG_VERSION")),
        },
        extensions_used,
        extensions,
        scene: 0,
        scenes: vec![Scene {
            name: format!("{}-{}", info.kind, info.seed),
            nodes: (0..nodes.len()).collect(),
            extras: SceneExtras { chi: info },
        }],
        nodes,
        meshes: gltf_meshes,
        materials,
        textures: (0..pngs.len())
            .map(|source| Texture { sampler: 0, source })
            .collect(),
        images,
        samplers: vec![Sampler {
            mag_filter: LINEAR,
            min_filter: LINEAR_MIPMAP_LINEAR,
            wrap_s: REPEAT,
            wrap_t: REPEAT,
        }],
        cameras: vec![Camera {
            name: "viewpoint",
            kind: "perspective",
            perspective: Perspective {
                yfov: CAMERA_YFOV,
                znear: CAMERA_ZNEAR,
            },
        }],
        accessors,
        buffer_views: views,
        buffers: vec![Buffer {
            byte_length: bytes.len(),
        }],
    };
    Ok((serde_json::to_vec(&root)?, bytes))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn camera_looks_down_negative_z_towards_the_target() {
        let view = Viewpoint {
            eye: Vec3::new(1.0, 1.5, 2.0),
            target: Vec3::new(-3.0, 1.0, -1.0),
        };
        let q = camera_rotation(&view);
        let forward = q * Vec3::NEG_Z;
        assert!(forward.dot((view.target - view.eye).normalize()) > 0.9999);
        assert!((q * Vec3::X).y.abs() < 1e-6, "camera is rolled");
        assert!((q * Vec3::Y).y > 0.0, "camera is upside down");
    }
}
