//! glTF 2.0 scene loading into one world-space triangle mesh with materials, textures, cameras
//! and lights, ready for ray tracing.
//!
//! [`load`] reads .gltf (external or base64 buffers) and .glb files, flattens the default scene's
//! node hierarchy, triangulates strips and fans, skips points and lines with a warning, applies
//! default morph weights, and checks the data: non-finite positions, out-of-range indices and
//! missing files are errors that name the file; degenerate triangles are dropped and counted.

mod error;
mod load;
mod material;
mod primitive;
mod texture;

pub use error::SceneError;
pub use load::load;
pub use material::{Material, NormalMap, TextureRef, UvTransform};
pub use texture::{Texture, WrapMode};

use glam::{DMat4, Vec2, Vec3, Vec4};
use std::path::PathBuf;

/// One vertex of the world-space mesh.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Vertex {
    /// Position in world coordinates, metres.
    pub position: Vec3,
    /// Unit shading normal in world coordinates (flat normal where the file has none).
    pub normal: Vec3,
    /// Texture coordinate sets 0 and 1 (zero where absent).
    pub uv: [Vec2; 2],
    /// Linear RGBA vertex colour COLOR_0 (white where absent).
    pub color: Vec4,
}

/// A triangle of the mesh: three vertex indices, a material index, its foreground flag and
/// the object instance it belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Triangle {
    /// Indices into [`Scene::vertices`].
    pub indices: [u32; 3],
    /// Index into [`Scene::materials`].
    pub material: u32,
    /// Whether its node, or an ancestor, is marked foreground (node extras
    /// `{"chi": {"foreground": true}}`; a descendant can say `false`). Foreground pixels are
    /// the KITTI-style "fg" of the D1 metric.
    pub foreground: bool,
    /// 1-based index into [`Scene::instances`] (the mesh node it came from); 0 for none
    /// (meshes built in code without instances).
    pub instance: u32,
}

/// One object instance: a glTF node with a mesh, and its semantic class.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Instance {
    /// Index of the glTF node.
    pub node: usize,
    /// The node's name, or "node <index>".
    pub name: String,
    /// 1-based index into [`Scene::classes`] (node extras `{"chi": {"class": "car"}}`,
    /// inherited from the nearest labelled ancestor); 0 for unlabelled.
    pub class: u16,
}

/// A perspective camera node, usable as a rig pose.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneCamera {
    /// The node's name, or "node <index>".
    pub name: String,
    /// World matrix of the camera node in glTF's camera frame (-z forward, +y up).
    /// Multiply by `chi_geometry::GLTF_TO_OPENCV` for an OpenCV camera-to-world pose.
    pub node_to_world: DMat4,
    /// Vertical field of view, radians.
    pub yfov: f64,
    /// Aspect ratio (width / height) if the file gives one.
    pub aspect_ratio: Option<f64>,
}

/// What kind of punctual light (KHR_lights_punctual) and where it points.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LightKind {
    /// Infinitely far light shining along `direction` (world, unit).
    Directional {
        /// Direction the light travels.
        direction: Vec3,
    },
    /// Omnidirectional light at `position`.
    Point {
        /// World position.
        position: Vec3,
    },
    /// Cone light at `position` shining along `direction`.
    Spot {
        /// World position.
        position: Vec3,
        /// Direction the light travels (unit).
        direction: Vec3,
        /// Inner cone angle, radians (full intensity inside).
        inner_cone: f32,
        /// Outer cone angle, radians (zero outside).
        outer_cone: f32,
    },
}

/// A KHR_lights_punctual light placed in the world.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Light {
    /// Type and placement.
    pub kind: LightKind,
    /// Linear RGB colour.
    pub color: Vec3,
    /// Intensity: lux for directional, candela for point and spot lights.
    pub intensity: f32,
    /// Range beyond which the light has no effect, metres, if given.
    pub range: Option<f32>,
}

/// Counts of what the loader changed or skipped.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LoadStats {
    /// Triangles with zero area or repeated vertices, dropped.
    pub degenerate_triangles: usize,
    /// Point and line primitives, skipped.
    pub skipped_primitives: usize,
    /// Orthographic cameras, skipped (they cannot be a pinhole or fisheye rig pose).
    pub skipped_cameras: usize,
}

/// An axis-aligned box in world coordinates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Bounds {
    /// Smallest corner.
    pub min: Vec3,
    /// Largest corner.
    pub max: Vec3,
}

impl Bounds {
    /// The box around `points`, or `None` when there are none.
    pub fn around(points: impl IntoIterator<Item = Vec3>) -> Option<Self> {
        points.into_iter().fold(None, |b: Option<Bounds>, p| {
            Some(b.map_or(Bounds { min: p, max: p }, |b| Bounds {
                min: b.min.min(p),
                max: b.max.max(p),
            }))
        })
    }
}

/// A loaded scene: one world-space triangle mesh plus materials, textures, cameras and lights.
#[derive(Debug, Clone)]
pub struct Scene {
    /// The file it was loaded from.
    pub source: PathBuf,
    /// World-space vertices.
    pub vertices: Vec<Vertex>,
    /// Non-degenerate triangles.
    pub triangles: Vec<Triangle>,
    /// Materials; the last one is the default white material for primitives without one.
    pub materials: Vec<Material>,
    /// Decoded textures in linear RGBA.
    pub textures: Vec<Texture>,
    /// Perspective camera nodes.
    pub cameras: Vec<SceneCamera>,
    /// Punctual lights.
    pub lights: Vec<Light>,
    /// Object instances, one per mesh node in the order of the walk; triangles refer to them.
    pub instances: Vec<Instance>,
    /// Semantic class names in the order first met; instances refer to them.
    pub classes: Vec<String>,
    /// The air box where cameras may go, from chi's generator (`extras.chi.free_space`), if any.
    pub free_space: Option<Bounds>,
    /// What was dropped or skipped.
    pub stats: LoadStats,
}

impl Scene {
    /// A scene built in code (tests, analytic scenes): no cameras, lights or free space. The
    /// default white material is appended, as [`load`] does.
    pub fn from_mesh(
        name: &str,
        vertices: Vec<Vertex>,
        triangles: Vec<Triangle>,
        mut materials: Vec<Material>,
        textures: Vec<Texture>,
    ) -> Self {
        materials.push(Material::default());
        Self {
            source: PathBuf::from(name),
            vertices,
            triangles,
            materials,
            textures,
            cameras: Vec::new(),
            lights: Vec::new(),
            instances: Vec::new(),
            classes: Vec::new(),
            free_space: None,
            stats: LoadStats::default(),
        }
    }

    /// Whether any triangle is marked foreground (then renders write a foreground mask).
    pub fn has_foreground(&self) -> bool {
        self.triangles.iter().any(|t| t.foreground)
    }

    /// Whether any instance has a semantic class (then renders write a class image).
    pub fn has_classes(&self) -> bool {
        self.instances.iter().any(|i| i.class > 0)
    }

    /// The instance of triangle `index` (`None` for triangles without one).
    pub fn instance_of(&self, index: usize) -> Option<&Instance> {
        let id = self.triangles[index].instance as usize;
        id.checked_sub(1).and_then(|i| self.instances.get(i))
    }

    /// World-space bounds of each instance's triangles, in [`Scene::instances`] order
    /// (`None` for an instance without triangles).
    pub fn instance_bounds(&self) -> Vec<Option<Bounds>> {
        let mut bounds: Vec<Option<Bounds>> = vec![None; self.instances.len()];
        for (t, tri) in self.triangles.iter().enumerate() {
            let Some(slot) = (tri.instance as usize).checked_sub(1) else {
                continue;
            };
            let points = self.triangle_positions(t);
            let own = Bounds::around(points).expect("three points");
            bounds[slot] = Some(match bounds[slot] {
                Some(b) => Bounds {
                    min: b.min.min(own.min),
                    max: b.max.max(own.max),
                },
                None => own,
            });
        }
        bounds
    }

    /// Bounds of all vertices used by triangles (`None` for an empty scene).
    pub fn bounds(&self) -> Option<Bounds> {
        Bounds::around(
            self.triangles
                .iter()
                .flat_map(|t| t.indices)
                .map(|i| self.vertices[i as usize].position),
        )
    }

    /// The three world positions of triangle `index`.
    pub fn triangle_positions(&self, index: usize) -> [Vec3; 3] {
        self.triangles[index]
            .indices
            .map(|i| self.vertices[i as usize].position)
    }
}
