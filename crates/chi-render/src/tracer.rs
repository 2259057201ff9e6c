//! Closest-hit and occlusion queries over all scene triangles with a 4-wide BVH.
//!
//! obvhs builds a binary BVH (PLOC, obvhs's medium preset); [`Tracer::new`] collapses it into a
//! 4-wide BVH whose nodes store their four child boxes in structure-of-arrays layout, so one ray
//! tests all four children with 4-wide SIMD (glam's `Vec4`: SSE2 on x86-64, NEON on aarch64,
//! scalar elsewhere), visits them nearest first and skips stacked ones beyond the closest hit so
//! far. This is the node shape of Embree's single-ray BVH4 kernel; on the default x86-64 target
//! it traced 1.4-1.8x as many rays per second as obvhs's CWBVH traversal (docs/performance.md).
//! Leaves hold their triangles in packets of four ([`Tri4`], also SoA), so a ray tests four
//! triangles with one 4-wide Möller-Trumbore, again as Embree does.
//!
//! Coherent rays (a pixel tile's, shadow rays towards one light) go through the tree in packets
//! of [`PACKET`] ([`Tracer::closest_hits`], [`Tracer::occluded_all`]; the `packet` module), with
//! the same answers bit for bit.
//!
//! The BVH is traversed in f32, with box slabs widened by a few ulps so that rounding cannot cull
//! a box a ray touches; the hit triangle is then re-intersected in f64 so that ground-truth range
//! is exact to double precision for the given triangles. Everything is deterministic: the same
//! scene gives the same BVH and the same hits on every run, thread count and CPU; of equal f32
//! distances the lowest BVH primitive wins, so the hit does not depend on the order of the
//! visits either.

use std::mem::MaybeUninit;
use std::time::{Duration, Instant};

use chi_scene::Scene;
use glam::{DVec3, Vec3A, Vec4};
use obvhs::bvh2::{builder::build_bvh2_from_tris, Bvh2};
use obvhs::ray::Ray;
use obvhs::triangle::Triangle;
use obvhs::BvhBuildParams;

use crate::alpha_mask::AlphaMasks;
use packet::Packet;
pub use packet::PACKET;

mod packet;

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

/// Child reference flag of a leaf: the low [`LEAF_COUNT_BITS`] bits hold the primitive count
/// minus one, the bits above them the first primitive (BVH order) while the tree is collapsed,
/// then the leaf's first [`Tri4`] packet. Without it, a child reference is a [`Node4`] index.
const LEAF: u32 = 1 << 31;
/// Bits of a leaf reference holding its primitive count minus one.
const LEAF_COUNT_BITS: u32 = 4;
/// Most primitives of one leaf.
const MAX_LEAF_PRIMS: u32 = 1 << LEAF_COUNT_BITS;
/// Factor on the far slab distance (1 + 2 gamma(3), rounded up; Ize, "Robust BVH Ray
/// Traversal", 2013) that makes the f32 box test conservative.
const ROBUST_FAR: f32 = 1.0 + 4.0 * f32::EPSILON;
/// How far along a ray a box can hold a hit at most `t_max` away: `t_max` widened like the far
/// slab (the entry distance of a box is rounded too, so a hit on the box's face at exactly the
/// closest distance so far could otherwise be culled, and which of two hits at equal distances
/// wins would depend on the order of the visits).
#[inline(always)]
fn reach(t_max: f32) -> f32 {
    t_max * ROBUST_FAR
}

/// Traversal stack entries kept on the call stack; deeper trees use a heap stack.
const INLINE_STACK: usize = 192;

/// A 4-wide BVH node: the boxes of up to four children in SoA layout (lanes of unused children
/// hold an empty box, min = +inf and max = -inf, which no ray enters) and their references.
#[derive(Debug, Clone, Copy)]
struct Node4 {
    /// min x, min y, min z, max x, max y, max z of the four children.
    bounds: [Vec4; 6],
    /// A [`Node4`] index or a [`LEAF`] reference per child.
    children: [u32; 4],
}

const EMPTY_NODE: Node4 = Node4 {
    bounds: [
        Vec4::INFINITY,
        Vec4::INFINITY,
        Vec4::INFINITY,
        Vec4::NEG_INFINITY,
        Vec4::NEG_INFINITY,
        Vec4::NEG_INFINITY,
    ],
    children: [0; 4],
};

/// A BVH over a scene's triangles, shared by all render threads.
pub struct Tracer {
    /// The 4-wide BVH; `nodes[0]` is the root (empty for a scene without triangles).
    nodes: Vec<Node4>,
    /// Traversal stack entries a ray can need (3 per level below the root, plus one).
    stack_size: usize,
    /// Leaf triangles in packets of four; a leaf reference points at its first packet.
    packets: Vec<Tri4>,
    /// Scene triangle index of each BVH primitive.
    scene_index: Vec<u32>,
    /// Scene triangle vertex positions in f64, in BVH primitive order.
    exact: Vec<[DVec3; 3]>,
    /// The alpha-tested triangles, when the scene has alpha-mask materials.
    masks: Option<AlphaMasks>,
    build_time: Duration,
}

impl Tracer {
    /// Builds the BVH (obvhs PLOC BVH2, medium preset, collapsed to 4-wide nodes) over every
    /// triangle of the scene.
    pub fn new(scene: &Scene) -> Self {
        let start = Instant::now();
        let tris: Vec<Triangle> = (0..scene.triangles.len())
            .map(|i| {
                let [v0, v1, v2] = scene.triangle_positions(i).map(Vec3A::from);
                Triangle { v0, v1, v2 }
            })
            .collect();
        let mut params = BvhBuildParams::medium_build();
        params.max_prims_per_leaf = params.max_prims_per_leaf.min(MAX_LEAF_PRIMS);
        let mut core = Duration::ZERO;
        let bvh = build_bvh2_from_tris(&tris, params, &mut core);
        let (mut nodes, depth) = collapse(&bvh);
        // Leaves reference runs of `primitive_indices`; pack each run into triangle packets.
        let scene_index: Vec<u32> = bvh.primitive_indices;
        let packets = pack_leaves(&mut nodes, |prim| &tris[scene_index[prim] as usize]);
        let exact = scene_index
            .iter()
            .map(|&i| scene.triangle_positions(i as usize).map(|p| p.as_dvec3()))
            .collect();
        let masks = AlphaMasks::new(scene, &scene_index);
        Self {
            nodes,
            stack_size: 3 * depth + 1,
            packets,
            scene_index,
            exact,
            masks,
            build_time: start.elapsed(),
        }
    }

    /// Wall-clock time the BVH build took (including the triangle copy and reordering).
    pub fn build_time(&self) -> Duration {
        self.build_time
    }

    /// Closest hit of the ray `origin + t dir` with `t` in (`t_min`, `t_max`); `dir` must be unit.
    pub fn closest_hit(&self, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> Option<Hit> {
        let ray = f32_ray(origin, dir, t_min, t_max);
        let (id, t32) = self.traverse::<false>(ray)?;
        Some(self.refine(id, t32, origin, dir))
    }

    /// [`Self::closest_hit`] of every ray (origin, unit direction) into `hits`, traced in
    /// packets of [`PACKET`] consecutive rays: the same hits bit for bit, faster when
    /// consecutive rays are coherent (the rays of a pixel tile). Lengths must match.
    pub fn closest_hits(
        &self,
        rays: &[(DVec3, DVec3)],
        t_min: f64,
        t_max: f64,
        hits: &mut [Option<Hit>],
    ) {
        assert_eq!(rays.len(), hits.len(), "one hit per ray");
        for (rays, hits) in rays.chunks(PACKET).zip(hits.chunks_mut(PACKET)) {
            let mut packet = Packet::new(rays, t_min, t_max);
            self.trace_packet(&mut packet, false);
            // The f64 re-intersection of every lane's hit triangle at once.
            let found: [Option<(usize, f32)>; PACKET] = std::array::from_fn(|l| packet.hit(l));
            let tris = found
                .map(|h| h.map_or([DVec3::ZERO, DVec3::X, DVec3::Y], |(id, _)| self.exact[id]));
            let lane_rays = std::array::from_fn(|l| rays.get(l).copied().unwrap_or(rays[0]));
            let exact = packet::intersect_f64_lanes(&tris, &lane_rays);
            for (lane, hit) in hits.iter_mut().enumerate() {
                *hit = found[lane].map(|(id, t32)| self.hit_of(id, t32, exact[lane]));
            }
        }
    }

    /// [`Self::occluded`] of every ray (origin, unit direction) from `t_min` to `t_max` into
    /// `blocked`, traced in packets of [`PACKET`] consecutive rays: the same answers, faster when
    /// consecutive rays are coherent (shadow rays of nearby points towards one light).
    pub fn occluded_all(
        &self,
        rays: &[(DVec3, DVec3)],
        t_min: f64,
        t_max: f64,
        blocked: &mut [bool],
    ) {
        assert_eq!(rays.len(), blocked.len(), "one answer per ray");
        for (rays, blocked) in rays.chunks(PACKET).zip(blocked.chunks_mut(PACKET)) {
            let mut packet = Packet::new(rays, t_min, t_max);
            self.trace_packet(&mut packet, true);
            for (lane, b) in blocked.iter_mut().enumerate() {
                *b = packet.hit(lane).is_some();
            }
        }
    }

    /// The hit of f32 traversal result (`id`, `t32`) with its distance and barycentrics
    /// recomputed in f64 from the exact triangle.
    fn refine(&self, id: usize, t32: f32, origin: DVec3, dir: DVec3) -> Hit {
        self.hit_of(id, t32, intersect_f64(&self.exact[id], origin, dir))
    }

    /// The hit of BVH primitive `id` from its f64 re-intersection `exact` (`None` for a ray
    /// parallel to the triangle's plane: the f32 distance `t32` then).
    fn hit_of(&self, id: usize, t32: f32, exact: Option<(f64, (f64, f64))>) -> Hit {
        let (t, uv) = exact.unwrap_or((t32 as f64, (0.0, 0.0)));
        Hit {
            triangle: self.scene_index[id],
            t,
            uv,
        }
    }

    /// Whether anything blocks the segment from `origin` along unit `dir` up to `t_max`.
    pub fn occluded(&self, origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> bool {
        let ray = f32_ray(origin, dir, t_min, t_max);
        self.traverse::<true>(ray).is_some()
    }

    /// The closest (or, with `ANY_HIT`, the first found) f32 hit: BVH primitive and distance.
    #[inline(always)]
    fn traverse<const ANY_HIT: bool>(&self, ray: Ray) -> Option<(usize, f32)> {
        if self.nodes.is_empty() {
            return None;
        }
        if self.stack_size <= INLINE_STACK {
            self.traverse_with::<ANY_HIT>(ray, &mut [MaybeUninit::uninit(); INLINE_STACK])
        } else {
            self.traverse_with::<ANY_HIT>(ray, &mut vec![MaybeUninit::uninit(); self.stack_size])
        }
    }

    /// [`Self::traverse`] with a stack of at least `self.stack_size` entries (child, near t).
    #[inline(always)]
    fn traverse_with<const ANY_HIT: bool>(
        &self,
        mut ray: Ray,
        stack: &mut [MaybeUninit<(u32, f32)>],
    ) -> Option<(usize, f32)> {
        let (o, r) = (ray.origin, ray.inv_direction);
        let (ox, oy, oz) = (Vec4::splat(o.x), Vec4::splat(o.y), Vec4::splat(o.z));
        let (rx, ry, rz) = (Vec4::splat(r.x), Vec4::splat(r.y), Vec4::splat(r.z));
        // Bounds rows of each axis's near and far slab (min for a positive direction).
        let near = |d: f32, axis: usize| if d >= 0.0 { axis } else { axis + 3 };
        let (nx, ny, nz) = (near(r.x, 0), near(r.y, 1), near(r.z, 2));
        let (fx, fy, fz) = ((nx + 3) % 6, (ny + 3) % 6, (nz + 3) % 6);
        let tmin = Vec4::splat(ray.tmin);
        let mut hit = None;
        let mut len = 0usize;
        let mut cur = 0u32;
        loop {
            if cur & LEAF == 0 {
                let node = &self.nodes[cur as usize];
                let b = &node.bounds;
                let tnear = ((b[nx] - ox) * rx)
                    .max((b[ny] - oy) * ry)
                    .max(((b[nz] - oz) * rz).max(tmin));
                let tfar = (((b[fx] - ox) * rx)
                    .min((b[fy] - oy) * ry)
                    .min((b[fz] - oz) * rz)
                    * ROBUST_FAR)
                    .min(Vec4::splat(reach(ray.tmax)));
                let mut mask = tnear.cmple(tfar).bitmask();
                if mask != 0 {
                    let t = tnear.to_array();
                    let a = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    if mask == 0 {
                        cur = node.children[a];
                        continue;
                    }
                    let b = mask.trailing_zeros() as usize;
                    mask &= mask - 1;
                    if mask == 0 {
                        let (first, second) = if t[b] < t[a] { (b, a) } else { (a, b) };
                        stack[len] = MaybeUninit::new((node.children[second], t[second]));
                        len += 1;
                        cur = node.children[first];
                        continue;
                    }
                    // Three or four children: sort them far to near (insertion sort, stable),
                    // stack all but the nearest and visit that.
                    let mut hits = [(0u32, 0f32); 4];
                    hits[0] = (node.children[a], t[a]);
                    hits[1] = (node.children[b], t[b]);
                    let mut n = 2;
                    while mask != 0 {
                        let c = mask.trailing_zeros() as usize;
                        mask &= mask - 1;
                        hits[n] = (node.children[c], t[c]);
                        n += 1;
                    }
                    for i in 1..n {
                        let mut j = i;
                        while j > 0 && hits[j - 1].1 < hits[j].1 {
                            hits.swap(j - 1, j);
                            j -= 1;
                        }
                    }
                    for &entry in &hits[..n - 1] {
                        stack[len] = MaybeUninit::new(entry);
                        len += 1;
                    }
                    cur = hits[n - 1].0;
                    continue;
                }
            } else {
                let (first, count) = leaf_parts(cur);
                for packet in &self.packets[first..first + count.div_ceil(4)] {
                    let t = packet.intersect(&ray).to_array();
                    for (lane, &t) in t.iter().enumerate() {
                        let prim = packet.prims[lane] as usize;
                        // Of equal distances the lowest primitive wins, whatever the order of
                        // the visits (so the packet traversal finds the same hit).
                        if t < ray.tmax || (t == ray.tmax && hit.is_some_and(|h| prim < h)) {
                            if self.cut_out(prim, &ray) {
                                continue;
                            }
                            if ANY_HIT {
                                return Some((prim, t));
                            }
                            ray.tmax = t;
                            hit = Some(prim);
                        }
                    }
                }
            }
            // Next stacked child that can still hold a closer hit.
            loop {
                if len == 0 {
                    return hit.map(|id| (id, ray.tmax));
                }
                len -= 1;
                // SAFETY: entries below `len` were all written by the pushes above.
                let (child, t) = unsafe { stack[len].assume_init() };
                if t <= reach(ray.tmax) {
                    cur = child;
                    break;
                }
            }
        }
    }

    /// Whether the ray passes through primitive `prim` where it meets it: an alpha-mask
    /// material's cut-out part (barycentrics from the f64 intersection of the f32 ray).
    #[inline(always)]
    fn cut_out(&self, prim: usize, ray: &Ray) -> bool {
        let Some(masks) = &self.masks else {
            return false;
        };
        if !masks.is_masked(prim) {
            return false;
        }
        let (o, d) = (ray.origin.as_dvec3(), ray.direction.as_dvec3());
        intersect_f64(&self.exact[prim], o, d).is_some_and(|(_, uv)| !masks.solid(prim, uv))
    }
}

/// The f32 ray obvhs traverses for an f64 ray.
fn f32_ray(origin: DVec3, dir: DVec3, t_min: f64, t_max: f64) -> Ray {
    Ray::new(
        origin.as_vec3a(),
        dir.as_vec3a(),
        t_min as f32,
        t_max as f32,
    )
}

/// Four triangles prepared for obvhs's Möller-Trumbore test ([`Triangle::intersect`]) in
/// structure-of-arrays layout: per axis, the first vertex, the edges `v0 - v1` and `v2 - v0`
/// and the unnormalised normal `e1 x e2` of the four lanes. [`Self::intersect`] performs the
/// operations of `Triangle::intersect` lane-wise in the same order (no fused multiply-add), so
/// every lane returns the distance obvhs's test gives, bit for bit.
#[derive(Debug, Clone, Copy)]
struct Tri4 {
    v0: [Vec4; 3],
    e1: [Vec4; 3],
    e2: [Vec4; 3],
    n: [Vec4; 3],
    /// Bits of the lanes that hold a triangle.
    lanes: u32,
    /// BVH primitive index of each lane (0 in unused lanes).
    prims: [u32; 4],
}

/// Lane-wise `a x b` in glam's `Vec3A::cross` order.
fn cross4(a: &[Vec4; 3], b: &[Vec4; 3]) -> [Vec4; 3] {
    [
        a[1] * b[2] - b[1] * a[2],
        a[2] * b[0] - b[2] * a[0],
        a[0] * b[1] - b[0] * a[1],
    ]
}

/// Lane-wise `a . b` in glam's `Vec3A::dot` order, `(x + y) + z`.
fn dot4(a: &[Vec4; 3], b: &[Vec4; 3]) -> Vec4 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

impl Tri4 {
    /// Packs up to four triangles with their BVH primitive indices.
    fn new(tris: &[(&Triangle, u32)]) -> Self {
        debug_assert!((1..=4).contains(&tris.len()));
        let mut soa = [[[0f32; 4]; 3]; 4];
        let mut prims = [0u32; 4];
        for (lane, &(t, prim)) in tris.iter().enumerate() {
            let (e1, e2) = (t.v0 - t.v1, t.v2 - t.v0);
            for (k, v) in [t.v0, e1, e2, e1.cross(e2)].into_iter().enumerate() {
                for axis in 0..3 {
                    soa[k][axis][lane] = v[axis];
                }
            }
            prims[lane] = prim;
        }
        let [v0, e1, e2, n] = soa.map(|rows| rows.map(Vec4::from_array));
        Self {
            v0,
            e1,
            e2,
            n,
            lanes: (1 << tris.len()) - 1,
            prims,
        }
    }

    /// Per lane, the distance of the hit in [`Ray::tmin`, `Ray::tmax`], or +inf.
    #[inline(always)]
    fn intersect(&self, ray: &Ray) -> Vec4 {
        let o = ray.origin;
        let d = ray.direction;
        let c = [
            self.v0[0] - Vec4::splat(o.x),
            self.v0[1] - Vec4::splat(o.y),
            self.v0[2] - Vec4::splat(o.z),
        ];
        let dir = [Vec4::splat(d.x), Vec4::splat(d.y), Vec4::splat(d.z)];
        let r = cross4(&dir, &c);
        let inv_det = Vec4::ONE / dot4(&self.n, &dir);
        let u = dot4(&r, &self.e2) * inv_det;
        let v = dot4(&r, &self.e1) * inv_det;
        let w = Vec4::ONE - u - v;
        // Sign bits of u, v and w: inside when all are clear (as obvhs, -0.0 counts as outside).
        let outside = u.is_negative_bitmask() | v.is_negative_bitmask() | w.is_negative_bitmask();
        let t = dot4(&self.n, &c) * inv_det;
        let hit = self.lanes
            & !outside
            & inv_det.cmpne(Vec4::ZERO).bitmask()
            & t.cmpge(Vec4::splat(ray.tmin)).bitmask()
            & t.cmple(Vec4::splat(ray.tmax)).bitmask();
        let keep = glam::BVec4A::new(hit & 1 != 0, hit & 2 != 0, hit & 4 != 0, hit & 8 != 0);
        Vec4::select(keep, t, Vec4::INFINITY)
    }
}

/// First packet (or primitive) and primitive count of a leaf reference.
fn leaf_parts(leaf: u32) -> (usize, usize) {
    (
        ((leaf & !LEAF) >> LEAF_COUNT_BITS) as usize,
        (leaf & (MAX_LEAF_PRIMS - 1)) as usize + 1,
    )
}

/// Packs every leaf's primitives (`triangle(prim)` of BVH primitive `prim`) into [`Tri4`]
/// packets, in node order, and points the leaf references at their first packet.
fn pack_leaves<'a>(nodes: &mut [Node4], triangle: impl Fn(usize) -> &'a Triangle) -> Vec<Tri4> {
    let mut packets = Vec::new();
    for node in nodes.iter_mut() {
        for child in node.children.iter_mut().filter(|c| **c & LEAF != 0) {
            let (first, count) = leaf_parts(*child);
            let start = packets.len() as u32;
            let prims: Vec<(&Triangle, u32)> = (first..first + count)
                .map(|p| (triangle(p), p as u32))
                .collect();
            packets.extend(prims.chunks(4).map(Tri4::new));
            *child = leaf_ref(start, count as u32);
        }
    }
    packets
}

/// The leaf reference of `count` primitives from `first`.
fn leaf_ref(first: u32, count: u32) -> u32 {
    assert!(
        first < LEAF >> LEAF_COUNT_BITS,
        "more than {} BVH primitives",
        LEAF >> LEAF_COUNT_BITS
    );
    assert!(
        (1..=MAX_LEAF_PRIMS).contains(&count),
        "BVH leaf of {count} primitives"
    );
    LEAF | first << LEAF_COUNT_BITS | (count - 1)
}

/// Collapses a binary BVH into 4-wide nodes, each taking the children of a binary node and then
/// repeatedly replacing its largest-area inner child by that child's two children. Returns the
/// nodes (root first; none for an empty BVH) and the tree depth in nodes.
fn collapse(bvh: &Bvh2) -> (Vec<Node4>, usize) {
    let mut nodes = Vec::new();
    if bvh.nodes.is_empty() {
        return (nodes, 0);
    }
    nodes.push(EMPTY_NODE);
    let mut depth = 1;
    // (binary node whose subtree a 4-wide node covers, that node's index, its depth)
    let mut todo = vec![(0usize, 0usize, 1usize)];
    while let Some((src, dst, level)) = todo.pop() {
        depth = depth.max(level);
        let root = &bvh.nodes[src];
        let mut kids = [src; 4];
        let mut n = 1;
        if !root.is_leaf() {
            kids[..2].copy_from_slice(&[root.first_index as usize, root.first_index as usize + 1]);
            n = 2;
            while n < 4 {
                let widest = (0..n)
                    .filter(|&k| !bvh.nodes[kids[k]].is_leaf())
                    .max_by(|&i, &j| {
                        bvh.nodes[kids[i]]
                            .aabb()
                            .half_area()
                            .total_cmp(&bvh.nodes[kids[j]].aabb().half_area())
                    });
                let Some(k) = widest else { break };
                let first = bvh.nodes[kids[k]].first_index as usize;
                kids[k] = first;
                kids[n] = first + 1;
                n += 1;
            }
        }
        let mut bounds = [
            [f32::INFINITY; 4],
            [f32::INFINITY; 4],
            [f32::INFINITY; 4],
            [f32::NEG_INFINITY; 4],
            [f32::NEG_INFINITY; 4],
            [f32::NEG_INFINITY; 4],
        ];
        let mut children = [0u32; 4];
        for (k, &kid) in kids[..n].iter().enumerate() {
            let child = &bvh.nodes[kid];
            let aabb = child.aabb();
            for axis in 0..3 {
                bounds[axis][k] = aabb.min[axis];
                bounds[axis + 3][k] = aabb.max[axis];
            }
            children[k] = if child.is_leaf() {
                leaf_ref(child.first_index, child.prim_count)
            } else {
                let index = nodes.len();
                assert!(index < LEAF as usize, "too many BVH nodes");
                nodes.push(EMPTY_NODE);
                todo.push((kid, index, level + 1));
                index as u32
            };
        }
        nodes[dst] = Node4 {
            bounds: bounds.map(Vec4::from_array),
            children,
        };
    }
    (nodes, depth)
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
    use rand::{Rng, SeedableRng};
    use std::io::Write;

    #[test]
    fn double_precision_intersection_matches_hand_computed_plane_hit() {
        let tri = [
            DVec3::new(-1.0, -1.0, 5.0),
            DVec3::new(3.0, -1.0, 5.0),
            DVec3::new(-1.0, 3.0, 5.0),
        ];
        let dir = DVec3::new(0.3, 0.2, 1.0).normalize();
        let (t, (u, v)) = intersect_f64(&tri, DVec3::ZERO, dir).unwrap();
        assert!((t - 5.0 / dir.z).abs() < 1e-14);
        let p = dir * t;
        let back = tri[0] * (1.0 - u - v) + tri[1] * u + tri[2] * v;
        assert!((back - p).length() < 1e-14);
    }

    fn generated(kind: chi_scenegen::SceneKind) -> Scene {
        let bytes = chi_scenegen::generate(&chi_scenegen::SceneParams::new(kind, 2)).unwrap();
        let mut file = tempfile::Builder::new().suffix(".glb").tempfile().unwrap();
        file.write_all(&bytes).unwrap();
        file.flush().unwrap();
        chi_scene::load(file.path()).unwrap()
    }

    /// The 4-wide traversal finds exactly the f32 hit distance of a brute-force loop over every
    /// triangle (and the same occlusion), for rays from inside and outside the scene.
    #[test]
    fn bvh4_traversal_matches_brute_force() {
        for kind in [
            chi_scenegen::SceneKind::Room,
            chi_scenegen::SceneKind::Clutter,
        ] {
            let scene = generated(kind);
            let tracer = Tracer::new(&scene);
            assert!(tracer.nodes.len() > 1 && tracer.stack_size > 3);
            let tris: Vec<Triangle> = (0..scene.triangles.len())
                .map(|i| {
                    let [v0, v1, v2] = scene.triangle_positions(i).map(Vec3A::from);
                    Triangle { v0, v1, v2 }
                })
                .collect();
            let (lo, hi) =
                tris.iter()
                    .fold((Vec3A::INFINITY, Vec3A::NEG_INFINITY), |(lo, hi), t| {
                        (
                            lo.min(t.v0.min(t.v1.min(t.v2))),
                            hi.max(t.v0.max(t.v1.max(t.v2))),
                        )
                    });
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let mut hits = 0;
            for k in 0..3000 {
                let f = Vec3A::new(rng.gen(), rng.gen(), rng.gen());
                // Origins inside the bounds and, for a third of the rays, far outside them.
                let spread = if k % 3 == 0 { 3.0 } else { 1.0 };
                let origin = (lo + hi) * 0.5 + (f - 0.5) * (hi - lo) * spread;
                let dir = Vec3A::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                )
                .normalize();
                let t_max = if k % 2 == 0 {
                    f32::INFINITY
                } else {
                    rng.gen_range(0.1..5.0)
                };
                let ray = Ray::new(origin, dir, 0.0, t_max);
                // obvhs's own triangle test on the scene's triangles.
                let brute = tris
                    .iter()
                    .map(|t| t.intersect(&ray))
                    .fold(f32::INFINITY, f32::min);
                let found = tracer
                    .traverse::<false>(ray)
                    .map_or(f32::INFINITY, |(id, t)| {
                        let tri = &tris[tracer.scene_index[id] as usize];
                        assert_eq!(tri.intersect(&ray).to_bits(), t.to_bits());
                        t
                    });
                assert_eq!(found, brute, "ray {k}: {origin} {dir}");
                assert_eq!(
                    tracer.traverse::<true>(ray).is_some(),
                    brute.is_finite(),
                    "ray {k}"
                );
                hits += brute.is_finite() as usize;
            }
            assert!(hits > 500, "{kind}: only {hits} of 3000 rays hit");
        }
    }

    /// Packets give [`Tracer::closest_hit`]'s hit bit for bit (and [`Tracer::occluded`]'s
    /// answer), and of equal f32 distances both
    /// take the lowest BVH primitive (brute force over every triangle): coherent and random
    /// rays, rays at mesh vertices (where triangles tie), partial and mixed-octant packets, and
    /// finite ranges.
    #[test]
    fn packet_traversal_matches_single_rays_and_breaks_ties_by_primitive() {
        for kind in [
            chi_scenegen::SceneKind::Street,
            chi_scenegen::SceneKind::Clutter,
        ] {
            let scene = generated(kind);
            let tracer = Tracer::new(&scene);
            let mut bvh_prim = vec![0u32; scene.triangles.len()];
            for (prim, &i) in tracer.scene_index.iter().enumerate() {
                bvh_prim[i as usize] = prim as u32;
            }
            let (lo, hi) = (0..scene.triangles.len())
                .flat_map(|i| scene.triangle_positions(i))
                .fold((DVec3::INFINITY, DVec3::NEG_INFINITY), |(lo, hi), p| {
                    (lo.min(p.as_dvec3()), hi.max(p.as_dvec3()))
                });
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
            let (mut ties, mut hits) = (0, 0);
            for round in 0..300 {
                let f = DVec3::new(rng.gen(), rng.gen(), rng.gen());
                let origin = lo + f * (hi - lo);
                let axis = DVec3::new(
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                    rng.gen_range(-1.0..1.0),
                )
                .normalize();
                // 1 to 37 rays: a coherent cone, random directions, or towards mesh vertices.
                let n = rng.gen_range(1..38);
                let mut rays: Vec<(DVec3, DVec3)> = (0..n)
                    .map(|_| {
                        let dir = match round % 3 {
                            0 => axis + 0.05 * DVec3::new(rng.gen(), rng.gen(), rng.gen()),
                            1 => DVec3::new(
                                rng.gen_range(-1.0..1.0),
                                rng.gen_range(-1.0..1.0),
                                rng.gen_range(-1.0..1.0),
                            ),
                            _ => {
                                let t = rng.gen_range(0..scene.triangles.len());
                                scene.triangle_positions(t)[rng.gen_range(0..3)].as_dvec3() - origin
                            }
                        };
                        (origin, dir.normalize())
                    })
                    .collect();
                // Grouped by octant in every other round, so that packets of one octant (one
                // slab choice for all lanes) and of several are both traced.
                if round % 6 < 3 {
                    rays.sort_by_key(|(_, d)| [d.x, d.y, d.z].map(|c| c < 0.0));
                }
                let t_max = if round % 2 == 0 { f64::INFINITY } else { 2.0 };
                let mut packed = vec![None; rays.len()];
                tracer.closest_hits(&rays, 0.0, t_max, &mut packed);
                let mut blocked = vec![false; rays.len()];
                tracer.occluded_all(&rays, 0.0, t_max, &mut blocked);
                for (&(o, d), &blocked) in rays.iter().zip(&blocked) {
                    assert_eq!(blocked, tracer.occluded(o, d, 0.0, t_max), "{kind} {o} {d}");
                }
                for (&(o, d), packed) in rays.iter().zip(&packed) {
                    let single = tracer.closest_hit(o, d, 0.0, t_max);
                    let ray = f32_ray(o, d, 0.0, t_max);
                    assert_eq!(*packed, single, "{kind} round {round}: {o} {d}");
                    let candidates: Vec<(f32, u32)> = (0..scene.triangles.len())
                        .filter_map(|i| {
                            let [v0, v1, v2] = scene.triangle_positions(i).map(Vec3A::from);
                            let t = Triangle { v0, v1, v2 }.intersect(&ray);
                            (t < ray.tmax).then_some((t, bvh_prim[i]))
                        })
                        .collect();
                    let best = candidates
                        .iter()
                        .copied()
                        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                    if let Some((t, prim)) = best {
                        ties += (candidates.iter().filter(|c| c.0 == t).count() > 1) as usize;
                        hits += 1;
                        let found = single.expect("a hit the brute force finds");
                        assert_eq!(tracer.scene_index[prim as usize], found.triangle);
                    } else {
                        assert!(single.is_none());
                    }
                }
            }
            assert!(hits > 1000 && ties > 20, "{kind}: {hits} hits, {ties} ties");
        }
    }

    #[test]
    fn empty_scene_misses() {
        let tracer = Tracer {
            nodes: Vec::new(),
            stack_size: 0,
            packets: Vec::new(),
            scene_index: Vec::new(),
            exact: Vec::new(),
            masks: None,
            build_time: Duration::ZERO,
        };
        assert!(tracer
            .closest_hit(DVec3::ZERO, DVec3::Z, 0.0, f64::INFINITY)
            .is_none());
        assert!(!tracer.occluded(DVec3::ZERO, DVec3::Z, 0.0, 10.0));
    }
}
