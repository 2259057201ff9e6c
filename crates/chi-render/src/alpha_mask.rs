//! Alpha-mask materials (glTF `alphaMode: MASK`): a triangle is solid only where its base
//! colour's alpha (factor x texture x vertex colour) reaches the material's cutoff. The tracer
//! asks here for every candidate hit on such a triangle, so camera rays, shadow rays and the
//! flow's visibility rays all pass through the cut-out parts, and the ground truth with them.

use chi_scene::{Material, Scene, Texture};
use glam::Vec2;

/// Marks a BVH primitive whose material is opaque.
const OPAQUE: u32 = u32::MAX;

/// The alpha-tested triangles of a scene, in the tracer's primitive order.
pub(crate) struct AlphaMasks {
    /// Per BVH primitive: its index in `triangles`, or [`OPAQUE`].
    per_prim: Vec<u32>,
    triangles: Vec<MaskedTriangle>,
    materials: Vec<Material>,
    textures: Vec<Texture>,
}

/// What the alpha of one triangle depends on.
struct MaskedTriangle {
    /// Texture coordinate sets 0 and 1 of its three vertices.
    uv: [[Vec2; 2]; 3],
    /// Vertex colour alpha of its three vertices.
    alpha: [f32; 3],
    material: u32,
}

impl AlphaMasks {
    /// The masks of `scene` for BVH primitives `scene_index` (scene triangle of each), or
    /// `None` when no triangle has an alpha-mask material.
    pub(crate) fn new(scene: &Scene, scene_index: &[u32]) -> Option<Self> {
        let masked = |t: usize| {
            scene.materials[scene.triangles[t].material as usize]
                .alpha_cutoff
                .is_some()
        };
        if !(0..scene.triangles.len()).any(masked) {
            return None;
        }
        let mut triangles = Vec::new();
        let per_prim = scene_index
            .iter()
            .map(|&t| {
                let t = t as usize;
                if !masked(t) {
                    return OPAQUE;
                }
                let tri = &scene.triangles[t];
                let v = tri.indices.map(|i| &scene.vertices[i as usize]);
                triangles.push(MaskedTriangle {
                    uv: v.map(|x| x.uv),
                    alpha: v.map(|x| x.color.w),
                    material: tri.material,
                });
                (triangles.len() - 1) as u32
            })
            .collect();
        // keep only what the masks read: the masked materials and their base colour textures
        let mut materials = scene.materials.clone();
        let mut textures = Vec::new();
        for m in &mut materials {
            match (m.alpha_cutoff, m.base_color_texture.as_mut()) {
                (Some(_), Some(t)) => {
                    textures.push(scene.textures[t.texture].clone());
                    t.texture = textures.len() - 1;
                }
                (Some(_), None) => {}
                (None, _) => *m = Material::default(),
            }
        }
        Some(Self {
            per_prim,
            triangles,
            materials,
            textures,
        })
    }

    /// Whether BVH primitive `prim` is an alpha-tested triangle.
    pub(crate) fn is_masked(&self, prim: usize) -> bool {
        self.per_prim[prim] != OPAQUE
    }

    /// Whether the masked primitive `prim` is solid at barycentric coordinates `(u, v)`.
    pub(crate) fn solid(&self, prim: usize, (u, v): (f64, f64)) -> bool {
        let tri = &self.triangles[self.per_prim[prim] as usize];
        let (u, v) = (u as f32, v as f32);
        let w = [1.0 - u - v, u, v];
        let uv = [0, 1].map(|s| tri.uv[0][s] * w[0] + tri.uv[1][s] * w[1] + tri.uv[2][s] * w[2]);
        let vertex_alpha = tri.alpha[0] * w[0] + tri.alpha[1] * w[1] + tri.alpha[2] * w[2];
        let material = &self.materials[tri.material as usize];
        let color = glam::Vec4::new(1.0, 1.0, 1.0, vertex_alpha);
        let alpha = material.base_color(uv, color, &self.textures).w;
        alpha >= material.alpha_cutoff.unwrap_or(0.0)
    }
}
