//! Reading one mesh primitive into world-space vertices and triangles.

use glam::{DMat3, DMat4, DVec3, Vec2, Vec3, Vec4};
use gltf::accessor::{DataType, Dimensions};
use gltf::mesh::Mode;

use crate::{LoadStats, SceneError, Triangle, Vertex};

/// World-space mesh being assembled from primitives.
#[derive(Default)]
pub(crate) struct MeshBuilder {
    pub vertices: Vec<Vertex>,
    pub triangles: Vec<Triangle>,
    pub stats: LoadStats,
}

/// Where a primitive sits: its file, mesh, index, world transform and morph weights.
pub(crate) struct PrimitiveContext<'a> {
    pub path: &'a std::path::Path,
    pub mesh: &'a gltf::Mesh<'a>,
    pub world: DMat4,
    pub weights: Option<&'a [f32]>,
    pub material: u32,
    pub foreground: bool,
    /// 1-based instance id of the node.
    pub instance: u32,
}

impl PrimitiveContext<'_> {
    fn invalid(&self, primitive: usize, problem: String) -> SceneError {
        SceneError::InvalidMesh {
            path: self.path.to_path_buf(),
            mesh: self.mesh.name().map_or_else(
                || self.mesh.index().to_string(),
                |n| format!("{} ({n})", self.mesh.index()),
            ),
            primitive,
            problem,
        }
    }
}

/// Vertex index triples of a primitive's triangles, triangulating strips and fans as the glTF
/// spec defines them. `None` for points and lines.
fn triangulate(mode: Mode, indices: &[u32]) -> Option<Vec<[u32; 3]>> {
    let n = indices.len();
    let tris = match mode {
        Mode::Triangles => indices
            .chunks_exact(3)
            .map(|c| [c[0], c[1], c[2]])
            .collect(),
        // Triangle i of a strip: (p_i, p_{i+1+(i%2)}, p_{i+2-(i%2)}).
        Mode::TriangleStrip => (0..n.saturating_sub(2))
            .map(|i| [indices[i], indices[i + 1 + i % 2], indices[i + 2 - i % 2]])
            .collect(),
        // Triangle i of a fan: (p_{i+1}, p_{i+2}, p_0).
        Mode::TriangleFan => (0..n.saturating_sub(2))
            .map(|i| [indices[i + 1], indices[i + 2], indices[0]])
            .collect(),
        Mode::Points | Mode::Lines | Mode::LineLoop | Mode::LineStrip => return None,
    };
    Some(tris)
}

/// The accessor formats (element type, component types) that the gltf crate's readers assume
/// for what chi reads: they index or `unreachable!` on any other format, which the crate's
/// validation lets pass.
fn expected_format(
    semantic: &gltf::Semantic,
) -> Option<(&'static [Dimensions], &'static [DataType])> {
    use gltf::Semantic::*;
    const FLOAT: &[DataType] = &[DataType::F32];
    const UNORM: &[DataType] = &[DataType::F32, DataType::U8, DataType::U16];
    match semantic {
        Positions | Normals => Some((&[Dimensions::Vec3], FLOAT)),
        TexCoords(_) => Some((&[Dimensions::Vec2], UNORM)),
        Colors(_) => Some((&[Dimensions::Vec3, Dimensions::Vec4], UNORM)),
        _ => None,
    }
}

/// Fails when an accessor that chi reads has a format the gltf crate's readers do not handle,
/// no elements, a stride shorter than an element, or a sparse part with no entries or more than
/// the accessor (`what` names it in the error).
fn check_format(
    ctx: &PrimitiveContext,
    primitive: usize,
    what: &str,
    accessor: &gltf::Accessor,
    (dimensions, types): (&[Dimensions], &[DataType]),
) -> Result<(), SceneError> {
    // the readers compute `count - 1` unchecked and assert a stride of at least one element
    // (gltf 1.4.1, accessor/util.rs)
    let problem = if accessor.count() == 0 {
        Some("has no elements (glTF needs count >= 1)".to_string())
    } else {
        let stride = accessor.view().and_then(|v| v.stride());
        stride.filter(|&s| s < accessor.size()).map(|s| {
            format!(
                "has a byteStride of {s} bytes, less than its {}-byte elements",
                accessor.size()
            )
        })
    };
    if let Some(problem) = problem {
        return Err(ctx.invalid(
            primitive,
            format!("{what} (accessor {}) {problem}", accessor.index()),
        ));
    }
    if let Some(sparse) = accessor.sparse() {
        if !(1..=accessor.count()).contains(&sparse.count()) {
            return Err(ctx.invalid(
                primitive,
                format!(
                    "{what} (accessor {}) has {} sparse entries for {} elements; glTF needs 1 to {}",
                    accessor.index(),
                    sparse.count(),
                    accessor.count(),
                    accessor.count()
                ),
            ));
        }
    }
    let (d, t) = (accessor.dimensions(), accessor.data_type());
    if dimensions.contains(&d) && types.contains(&t) {
        return Ok(());
    }
    Err(ctx.invalid(
        primitive,
        format!(
            "{what} (accessor {}) is {d:?} of {t:?}; glTF allows {dimensions:?} of {types:?}",
            accessor.index()
        ),
    ))
}

/// [`check_format`] of the indices, every attribute chi reads and the morph targets' offsets.
fn check_formats(ctx: &PrimitiveContext, primitive: &gltf::Primitive) -> Result<(), SceneError> {
    let index = primitive.index();
    if let Some(indices) = primitive.indices() {
        let unsigned: &[DataType] = &[DataType::U8, DataType::U16, DataType::U32];
        check_format(
            ctx,
            index,
            "the indices",
            &indices,
            (&[Dimensions::Scalar], unsigned),
        )?;
    }
    for (semantic, accessor) in primitive.attributes() {
        if let Some(format) = expected_format(&semantic) {
            check_format(ctx, index, &semantic.to_string(), &accessor, format)?;
        }
    }
    for (k, target) in primitive.morph_targets().enumerate() {
        let offsets = [
            ("POSITION", target.positions()),
            ("NORMAL", target.normals()),
            ("TANGENT", target.tangents()),
        ];
        for (name, accessor) in offsets {
            if let Some(accessor) = accessor {
                let what = format!("morph target {k}'s {name}");
                let format = (&[Dimensions::Vec3][..], &[DataType::F32][..]);
                check_format(ctx, index, &what, &accessor, format)?;
            }
        }
    }
    Ok(())
}

/// Whether a triangle has (numerically) zero area.
fn is_degenerate(p: [Vec3; 3]) -> bool {
    let (e1, e2) = (p[1] - p[0], p[2] - p[0]);
    let cross = e1.cross(e2).length_squared();
    !(cross > f32::EPSILON * f32::EPSILON * e1.length_squared().max(e2.length_squared()).powi(2))
}

impl MeshBuilder {
    /// Appends primitive `primitive` of the context's mesh.
    pub fn add(
        &mut self,
        ctx: &PrimitiveContext,
        primitive: &gltf::Primitive,
        buffers: &[gltf::buffer::Data],
    ) -> Result<(), SceneError> {
        let index = primitive.index();
        check_formats(ctx, primitive)?;
        let reader = primitive.reader(|b| buffers.get(b.index()).map(|d| &d.0[..]));
        let mut positions: Vec<Vec3> = reader
            .read_positions()
            .ok_or_else(|| ctx.invalid(index, "has no readable POSITION attribute".into()))?
            .map(Vec3::from)
            .collect();
        let count = positions.len();
        let weights = ctx.weights.unwrap_or(&[]);
        for (target, &w) in reader.read_morph_targets().zip(weights) {
            if let (Some(offsets), true) = (target.0, w != 0.0) {
                for (p, d) in positions.iter_mut().zip(offsets) {
                    *p += w * Vec3::from(d);
                }
            }
        }
        if let Some(i) = positions.iter().position(|p| !p.is_finite()) {
            return Err(ctx.invalid(
                index,
                format!("position {i} is not finite: {:?}", positions[i]),
            ));
        }
        let indices: Vec<u32> = match reader.read_indices() {
            Some(ix) => ix.into_u32().collect(),
            None => (0..count as u32).collect(),
        };
        if let Some(&bad) = indices.iter().find(|&&i| i as usize >= count) {
            return Err(ctx.invalid(
                index,
                format!("index {bad} is out of range for {count} vertices"),
            ));
        }
        let Some(triangles) = triangulate(primitive.mode(), &indices) else {
            log::warn!(
                "{}: mesh {} primitive {index}: {:?} primitive skipped (not triangles)",
                ctx.path.display(),
                ctx.mesh.index(),
                primitive.mode()
            );
            self.stats.skipped_primitives += 1;
            return Ok(());
        };
        let attribute = |name: &str, len: usize| -> Result<(), SceneError> {
            if len != count {
                return Err(ctx.invalid(
                    index,
                    format!("{name} has {len} entries for {count} positions"),
                ));
            }
            Ok(())
        };
        let normals: Option<Vec<Vec3>> = reader.read_normals().map(|n| n.map(Vec3::from).collect());
        if let Some(n) = &normals {
            attribute("NORMAL", n.len())?;
        }
        let mut uv = [vec![Vec2::ZERO; count], vec![Vec2::ZERO; count]];
        for (set, dst) in uv.iter_mut().enumerate() {
            if let Some(t) = reader.read_tex_coords(set as u32) {
                *dst = t.into_f32().map(Vec2::from).collect();
                attribute(&format!("TEXCOORD_{set}"), dst.len())?;
            }
        }
        let colors: Vec<Vec4> = match reader.read_colors(0) {
            Some(c) => c.into_rgba_f32().map(Vec4::from).collect(),
            None => vec![Vec4::ONE; count],
        };
        attribute("COLOR_0", colors.len())?;

        let normal_matrix = DMat3::from_mat4(ctx.world).inverse().transpose();
        let world_pos: Vec<Vec3> = positions
            .iter()
            .map(|p| ctx.world.transform_point3(p.as_dvec3()).as_vec3())
            .collect();
        let vertex = |i: usize, normal: Vec3| Vertex {
            position: world_pos[i],
            normal,
            uv: [uv[0][i], uv[1][i]],
            color: colors[i],
        };
        let base = self.vertices.len() as u32;
        if let Some(normals) = &normals {
            self.vertices.extend((0..count).map(|i| {
                let n = (normal_matrix * normals[i].as_dvec3())
                    .normalize_or_zero()
                    .as_vec3();
                vertex(i, n)
            }));
        }
        for tri in triangles {
            let p = tri.map(|i| world_pos[i as usize]);
            if tri[0] == tri[1] || tri[1] == tri[2] || tri[0] == tri[2] || is_degenerate(p) {
                self.stats.degenerate_triangles += 1;
                continue;
            }
            let indices = match normals {
                Some(_) => tri.map(|i| base + i),
                None => {
                    // Flat normals (the glTF spec's rule when NORMAL is absent): own vertices per face.
                    let n = DVec3::from((p[1] - p[0]).cross(p[2] - p[0]))
                        .normalize()
                        .as_vec3();
                    let first = self.vertices.len() as u32;
                    self.vertices.extend(tri.map(|i| vertex(i as usize, n)));
                    [first, first + 1, first + 2]
                }
            };
            self.triangles.push(Triangle {
                indices,
                material: ctx.material,
                foreground: ctx.foreground,
                instance: ctx.instance,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strips_and_fans_follow_the_spec_order() {
        let strip = triangulate(Mode::TriangleStrip, &[0, 1, 2, 3, 4]).unwrap();
        assert_eq!(strip, vec![[0, 1, 2], [1, 3, 2], [2, 3, 4]]);
        let fan = triangulate(Mode::TriangleFan, &[0, 1, 2, 3]).unwrap();
        assert_eq!(fan, vec![[1, 2, 0], [2, 3, 0]]);
        assert!(triangulate(Mode::LineStrip, &[0, 1, 2]).is_none());
    }

    #[test]
    fn zero_area_triangles_are_degenerate() {
        let line = [Vec3::ZERO, Vec3::X, Vec3::X * 2.0];
        assert!(is_degenerate(line));
        assert!(!is_degenerate([Vec3::ZERO, Vec3::X, Vec3::Y * 1e-3]));
    }
}
