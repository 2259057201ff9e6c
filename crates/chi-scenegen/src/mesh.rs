//! Tessellation of placed primitives into indexed triangle lists with normals and UVs.

use std::f32::consts::PI;

use glam::{Vec2, Vec3};

use crate::shapes::{Placed, Shape};

/// Length of a grid cell on flat faces at fineness 1, metres.
const GRID_CELL_METRES: f32 = 4.0;
/// Segments around a cylinder or sphere at fineness 1.
const ROUND_SEGMENTS: f32 = 16.0;
/// Fewest segments around a cylinder or sphere.
const MIN_ROUND_SEGMENTS: u32 = 6;

/// How finely primitives are cut into triangles; 1 is the standard level.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Tessellation {
    /// Scales the number of cuts along each surface direction.
    pub fineness: f32,
}

impl Tessellation {
    /// The level used when no triangle target is given.
    pub const STANDARD: Self = Self { fineness: 1.0 };

    /// Cells along a flat edge of `length` metres.
    fn cells(self, length: f32) -> u32 {
        (length * self.fineness / GRID_CELL_METRES).ceil().max(1.0) as u32
    }

    /// Segments around a cylinder or a sphere.
    fn segments(self) -> u32 {
        ((ROUND_SEGMENTS * self.fineness).round() as u32).max(MIN_ROUND_SEGMENTS)
    }

    /// Latitude bands of a sphere.
    fn rings(self) -> u32 {
        (self.segments() / 2).max(3)
    }

    /// Triangles that `shape` is cut into at this level.
    pub fn triangles(self, shape: &Shape) -> u64 {
        let grid = |u: f32, v: f32| 2 * u64::from(self.cells(u)) * u64::from(self.cells(v));
        match *shape {
            Shape::Quad { size } => grid(size.x, size.y),
            Shape::Cuboid { size } => {
                2 * (grid(size.x, size.y) + grid(size.y, size.z) + grid(size.x, size.z))
            }
            Shape::Cylinder { height, .. } => {
                let s = u64::from(self.segments());
                2 * s * u64::from(self.cells(height)) + 2 * s
            }
            Shape::Sphere { .. } => u64::from(self.segments()) * (2 * u64::from(self.rings()) - 2),
        }
    }
}

/// One surface vertex in world space.
#[derive(Clone, Copy)]
struct Vertex {
    position: Vec3,
    normal: Vec3,
    uv: Vec2,
}

/// Indexed triangles with per-vertex positions, unit normals and UVs.
#[derive(Clone, Debug, Default, PartialEq)]
pub(crate) struct TriangleMesh {
    /// Vertex positions, metres.
    pub positions: Vec<[f32; 3]>,
    /// Unit vertex normals.
    pub normals: Vec<[f32; 3]>,
    /// Texture coordinates in texture repeats.
    pub uvs: Vec<[f32; 2]>,
    /// Three vertex indices per counter-clockwise (front-facing) triangle.
    pub indices: Vec<u32>,
}

impl TriangleMesh {
    /// Appends the triangles of `placed` cut at level `tess`.
    pub fn append(&mut self, placed: &Placed, tess: Tessellation) {
        // Every builder below emits vertices through `add`, then indices relative to `base`.
        let base = self.positions.len() as u32;
        let mut add = |local: Vertex| {
            let n = placed.direction(local.normal).normalize();
            self.positions.push(placed.point(local.position).to_array());
            self.normals.push(n.to_array());
            self.uvs
                .push((local.uv / placed.metres_per_repeat).to_array());
        };
        let mut local_indices = Vec::new();
        match placed.shape {
            Shape::Quad { size } => {
                let (a, b) = (Vec3::new(size.x, 0.0, 0.0), Vec3::new(0.0, 0.0, -size.y));
                grid(-0.5 * (a + b), a, b, tess, &mut add, &mut local_indices, 0);
            }
            Shape::Cuboid { size } => cuboid(size, tess, &mut add, &mut local_indices),
            Shape::Cylinder { radius, height } => {
                cylinder(radius, height, tess, &mut add, &mut local_indices)
            }
            Shape::Sphere { radius } => sphere(radius, tess, &mut add, &mut local_indices),
        }
        self.indices
            .extend(local_indices.into_iter().map(|i| base + i));
    }

    /// Number of triangles.
    pub fn triangle_count(&self) -> usize {
        self.indices.len() / 3
    }
}

/// A grid of cells on the parallelogram `origin + s*a + t*b`, facing `a x b`.
/// `first` is the local index of the first vertex it emits.
fn grid(
    origin: Vec3,
    a: Vec3,
    b: Vec3,
    tess: Tessellation,
    add: &mut impl FnMut(Vertex),
    indices: &mut Vec<u32>,
    first: u32,
) -> u32 {
    let (nu, nv) = (tess.cells(a.length()), tess.cells(b.length()));
    let normal = a.cross(b).normalize();
    for j in 0..=nv {
        for i in 0..=nu {
            let (s, t) = (i as f32 / nu as f32, j as f32 / nv as f32);
            add(Vertex {
                position: origin + s * a + t * b,
                normal,
                uv: Vec2::new(s * a.length(), t * b.length()),
            });
        }
    }
    let at = |i: u32, j: u32| first + j * (nu + 1) + i;
    for j in 0..nv {
        for i in 0..nu {
            let (o, oa, oab, ob) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            indices.extend_from_slice(&[o, oa, oab, o, oab, ob]);
        }
    }
    (nu + 1) * (nv + 1)
}

/// Six outward-facing grids; side faces run their second texture axis upwards.
fn cuboid(size: Vec3, tess: Tessellation, add: &mut impl FnMut(Vertex), indices: &mut Vec<u32>) {
    let (x, y, z) = (Vec3::X * size.x, Vec3::Y * size.y, Vec3::Z * size.z);
    // (face centre offset, first edge, second edge) with first x second pointing outwards.
    let faces = [
        (x, -z, y),
        (-x, z, y),
        (z, x, y),
        (-z, -x, y),
        (y, x, -z),
        (-y, x, z),
    ];
    let mut first = 0;
    for (offset, a, b) in faces {
        let origin = 0.5 * (offset - a - b);
        first += grid(origin, a, b, tess, add, indices, first);
    }
}

/// Point on the unit circle at `angle`, turning from +x towards -z (counter-clockwise seen from +y).
fn around(angle: f32) -> Vec3 {
    Vec3::new(angle.cos(), 0.0, -angle.sin())
}

/// A smooth side wall and two flat fan caps.
fn cylinder(
    radius: f32,
    height: f32,
    tess: Tessellation,
    add: &mut impl FnMut(Vertex),
    indices: &mut Vec<u32>,
) {
    let (segments, stacks) = (tess.segments(), tess.cells(height));
    let circumference = 2.0 * PI * radius;
    for j in 0..=stacks {
        let y = height * (j as f32 / stacks as f32 - 0.5);
        for i in 0..=segments {
            let s = i as f32 / segments as f32;
            let dir = around(2.0 * PI * s);
            add(Vertex {
                position: dir * radius + Vec3::Y * y,
                normal: dir,
                uv: Vec2::new(s * circumference, y),
            });
        }
    }
    let at = |i: u32, j: u32| j * (segments + 1) + i;
    for j in 0..stacks {
        for i in 0..segments {
            let (o, oa, oab, ob) = (at(i, j), at(i + 1, j), at(i + 1, j + 1), at(i, j + 1));
            indices.extend_from_slice(&[o, oa, oab, o, oab, ob]);
        }
    }
    let mut next = (stacks + 1) * (segments + 1);
    for up in [1.0f32, -1.0] {
        let centre = next;
        let normal = Vec3::Y * up;
        let cap = |p: Vec3| Vertex {
            position: p,
            normal,
            uv: Vec2::new(p.x, p.z),
        };
        add(cap(normal * height * 0.5));
        for i in 0..segments {
            add(cap(
                around(2.0 * PI * i as f32 / segments as f32) * radius + normal * height * 0.5
            ));
        }
        for i in 0..segments {
            let (p, q) = (centre + 1 + i, centre + 1 + (i + 1) % segments);
            if up > 0.0 {
                indices.extend_from_slice(&[centre, p, q]);
            } else {
                indices.extend_from_slice(&[centre, q, p]);
            }
        }
        next += segments + 1;
    }
}

/// A latitude-longitude sphere with single triangles at the poles.
fn sphere(radius: f32, tess: Tessellation, add: &mut impl FnMut(Vertex), indices: &mut Vec<u32>) {
    let (segments, rings) = (tess.segments(), tess.rings());
    for j in 0..=rings {
        let polar = PI * j as f32 / rings as f32;
        for i in 0..=segments {
            let s = i as f32 / segments as f32;
            let normal = around(2.0 * PI * s) * polar.sin() + Vec3::Y * polar.cos();
            add(Vertex {
                position: normal * radius,
                normal,
                uv: Vec2::new(s * 2.0 * PI * radius, polar * radius),
            });
        }
    }
    // Row j runs from the north pole (j = 0) down; a cell's first edge turns along the ring
    // and its second edge goes up, so the lower row is the cell's origin.
    let at = |i: u32, j: u32| j * (segments + 1) + i;
    for j in 0..rings {
        for i in 0..segments {
            let (o, oa, oab, ob) = (at(i, j + 1), at(i + 1, j + 1), at(i + 1, j), at(i, j));
            if j != 0 {
                indices.extend_from_slice(&[o, oab, ob]);
            }
            if j != rings - 1 {
                indices.extend_from_slice(&[o, oa, oab]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use glam::Quat;

    use super::*;

    fn shapes() -> Vec<Shape> {
        vec![
            Shape::Quad {
                size: Vec2::new(9.0, 2.0),
            },
            Shape::Cuboid {
                size: Vec3::new(5.0, 1.0, 0.3),
            },
            Shape::Cylinder {
                radius: 0.4,
                height: 6.0,
            },
            Shape::Sphere { radius: 1.5 },
        ]
    }

    #[test]
    fn counts_match_built_triangles_and_winding_faces_outwards() {
        for fineness in [0.3, 1.0, 2.7] {
            let tess = Tessellation { fineness };
            for shape in shapes() {
                let placed = Placed::at(shape, Vec3::ZERO, 0, 1.5)
                    .transformed(Quat::from_rotation_y(0.4), Vec3::new(1.0, 2.0, -3.0));
                let mut mesh = TriangleMesh::default();
                mesh.append(&placed, tess);
                assert_eq!(
                    mesh.triangle_count() as u64,
                    tess.triangles(&shape),
                    "{shape:?}"
                );
                for tri in mesh.indices.chunks(3) {
                    let p: Vec<Vec3> = tri
                        .iter()
                        .map(|&i| Vec3::from(mesh.positions[i as usize]))
                        .collect();
                    let geometric = (p[1] - p[0]).cross(p[2] - p[0]);
                    assert!(geometric.length() > 0.0, "degenerate triangle in {shape:?}");
                    let centroid = (p[0] + p[1] + p[2]) / 3.0 - placed.translation;
                    if !matches!(shape, Shape::Quad { .. }) {
                        assert!(
                            geometric.dot(centroid) > 0.0,
                            "inward triangle in {shape:?}"
                        );
                    }
                    for &i in tri {
                        let n = Vec3::from(mesh.normals[i as usize]);
                        assert!((n.length() - 1.0).abs() < 1e-5);
                        assert!(
                            n.dot(geometric) > 0.0,
                            "normal against winding in {shape:?}"
                        );
                    }
                }
            }
        }
    }
}
