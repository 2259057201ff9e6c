//! Closest-hit and occlusion queries over all scene triangles with an obvhs CWBVH.
//!
//! The BVH is traversed in f32 (obvhs); the hit triangle is then re-intersected in f64 so that
//! ground-truth range is exact to double precision for the given triangles.

use std::time::{Duration, Instant};

use chi_scene::Scene;
use glam::{DVec3, Vec3A};
use obvhs::cwbvh::{builder::build_cwbvh_from_tris, CwBvh};
use obvhs::ray::{Ray, RayHit};
use obvhs::BvhBuildParams;

/// A ray's closest intersection.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Index into `Scene::triangles`.
    pub triangle: u32,
    /// Distance along the unit ray direction, metres.
    pub t: f64,
    /// Barycentric weights of vertices 1 and 2 (vertex 0 gets 1 - u - v).
    pub uv: (f64, f64),
}

/// A BVH over a scene's triangles, shared by all render threads.
pub struct Tracer {
    bvh: CwBvh,
    /// Triangles in BVH primitive order.
    triangles: Vec<obvhs::triangle::Triangle>,
    /// Scene triangle index of each BVH primitive.
    scene_index: Vec<u32>,
    /// Scene triangle vertex positions in f64, in BVH primitive order.
    exact: Vec<[DVec3; 3]>,
    build_time: Duration,
}

impl Tracer {
    /// Builds the CWBVH (PLOC, obvhs's medium preset) over every triangle of the scene.
    pub fn new(scene: &Scene) -> Self {
        let start = Instant::now();
        let tris: Vec<obvhs::triangle::Triangle> = (0..scene.triangles.len())
            .map(|i| {
                let [v0, v1, v2] = scene.triangle_positions(i).map(Vec3A::from);
                obvhs::triangle::Triangle { v0, v1, v2 }
            })
            .collect();
        let mut core = Duration::ZERO;
        let bvh = build_cwbvh_from_tris(&tris, BvhBuildParams::medium_build(), &mut core);
        let scene_index: Vec<u32> = bvh.primitive_indices.clone();
        let triangles: Vec<_> = scene_index.iter().map(|&i| tris[i as usize]).collect();
        let exact = scene_index.iter().map(|&i| scene.triangle_positions(i as usize).map(|p| p.as_dvec3())).collect();
        Self { bvh, triangles, scene_index, exact, build_time: start.elapsed() }
    }

    /// Wall-clock time the BVH build took (including the triangle copy and reordering).
    pub fn build_time(&self) -> Duration {
        self.build_time
    }

    /// Closest hit of the ray `origin + t dir` with `t` in (`t_min`, `t_max`); `dir` must be unit.
    pub fn closest_hit(&self, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> Option<Hit> {
        let ray = Ray::new(origin.as_vec3a(), dir.as_vec3a(), t_min as f32, t_max as f32);
        let mut hit = RayHit::none();
        // Leaves hold primitives in `primitive_indices` order, which `triangles` already follows.
        if !self.bvh.ray_traverse(ray, &mut hit, |r, id| self.triangles[id].intersect(r)) {
            return None;
        }
        let id = hit.primitive_id as usize;
        let (t, uv) = intersect_f64(&self.exact[id], origin, dir).unwrap_or((hit.t as f64, (0.0, 0.0)));
        Some(Hit { triangle: self.scene_index[id], t, uv })
    }

    /// Whether anything blocks the segment from `origin` along unit `dir` up to `t_max`.
    pub fn occluded(&self, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> bool {
        let ray = Ray::new(origin.as_vec3a(), dir.as_vec3a(), t_min as f32, t_max as f32);
        !self.bvh.ray_traverse_miss(ray, |r, id| self.triangles[id].intersect(r))
    }
}

/// Möller-Trumbore in double precision, without range limits: (t, (u, v)) or `None` when the ray
/// is parallel to the triangle's plane.
fn intersect_f64(p: &[DVec3; 3], origin: DVec3, dir: DVec3) -> Option<(f64, (f64, f64))> {
    let e1 = p[1] - p[0];
    let e2 = p[2] - p[0];
    let pvec = dir.cross(e2);
    let det = e1.dot(pvec);
    if det == 0.0 {
        return None;
    }
    let inv = 1.0 / det;
    let s = origin - p[0];
    let u = s.dot(pvec) * inv;
    let q = s.cross(e1);
    let v = dir.dot(q) * inv;
    let t = e2.dot(q) * inv;
    Some((t, (u, v)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn double_precision_intersection_matches_hand_computed_plane_hit() {
        let tri = [DVec3::new(-1.0, -1.0, 5.0), DVec3::new(3.0, -1.0, 5.0), DVec3::new(-1.0, 3.0, 5.0)];
        let dir = DVec3::new(0.3, 0.2, 1.0).normalize();
        let (t, (u, v)) = intersect_f64(&tri, DVec3::ZERO, dir).unwrap();
        assert!((t - 5.0 / dir.z).abs() < 1e-14);
        let p = dir * t;
        let back = tri[0] * (1.0 - u - v) + tri[1] * u + tri[2] * v;
        assert!((back - p).length() < 1e-14);
    }
}
