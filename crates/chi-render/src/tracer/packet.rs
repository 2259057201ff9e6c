//! Packet traversal of the 4-wide BVH: up to [`PACKET`] rays go through the tree together.
//!
//! Coherent rays (the primary rays of a pixel tile, shadow rays of nearby points towards one
//! light) visit nearly the same nodes, so the packet tests each node's four child boxes and
//! each leaf triangle against all its rays at once, with the rays in the SIMD lanes
//! (structure-of-arrays `[f32; PACKET]` lanes, vectorised by the compiler). The kernels are
//! compiled for AVX-512, AVX2 and SSE4.1 and the widest one the CPU has is picked at run time
//! ([`multiversion`]); elsewhere the portable build runs. No fused multiply-add is used: every
//! lane computes the box slabs and obvhs's Möller-Trumbore test with the same operations in the
//! same order as the single-ray traversal, so the two agree bit for bit on every CPU.
//!
//! A packet visits a node when any of its rays can still find a closer hit there; each ray keeps
//! its own closest distance. Of equal distances, the lowest BVH primitive wins, in both
//! traversals, so the hit does not depend on the order in which nodes are visited.

use std::mem::MaybeUninit;

use glam::DVec3;
use multiversion::multiversion;
use obvhs::ray::Ray;

use super::{leaf_parts, reach, Tracer, INLINE_STACK, LEAF, ROBUST_FAR};

/// Rays traced together: 16 f32 lanes, one AVX-512 register (two AVX2, four SSE registers).
pub const PACKET: usize = 16;

/// One f32 per ray of a packet.
type Lanes = [f32; PACKET];

/// The lane whose entry distances order a node's children (the second ray of a tile's second row).
const KEY_LANE: usize = 5;

/// No primitive hit yet.
const NONE: u32 = u32::MAX;

/// Up to [`PACKET`] rays in structure-of-arrays layout and each ray's closest hit so far.
/// Unused lanes repeat the first ray with `tmin = +inf` and `t = -inf`, so that no box or
/// triangle test passes there.
pub(super) struct Packet {
    origin: [Lanes; 3],
    direction: [Lanes; 3],
    inv_direction: [Lanes; 3],
    tmin: Lanes,
    /// Per axis, whether the directions are non-negative along it (obvhs's inverse direction is
    /// never zero): for every ray when `uniform`, else for the first.
    positive: [bool; 3],
    /// Whether all directions have the same signs, so that every ray enters a box through the
    /// same three slabs.
    uniform: bool,
    /// The closest hit's distance so far, `tmax` before any hit.
    pub(super) t: Lanes,
    /// BVH primitive of the closest hit so far, [`NONE`] before any hit.
    pub(super) prim: [u32; PACKET],
}

impl Packet {
    /// The packet of `rays` (origin, unit direction; 1 to [`PACKET`]) from `t_min` to `t_max`,
    /// lane `k` holding ray `k` as the f32 ray obvhs would make of it ([`super::f32_ray`]).
    pub(super) fn new(rays: &[(DVec3, DVec3)], t_min: f64, t_max: f64) -> Self {
        assert!(
            (1..=PACKET).contains(&rays.len()),
            "{} rays in one packet",
            rays.len()
        );
        let mut p = Self {
            origin: [[0.0; PACKET]; 3],
            direction: [[0.0; PACKET]; 3],
            inv_direction: [[0.0; PACKET]; 3],
            tmin: [f32::INFINITY; PACKET],
            positive: [false; 3],
            uniform: true,
            t: [f32::NEG_INFINITY; PACKET],
            prim: [NONE; PACKET],
        };
        for lane in 0..PACKET {
            let &(o, d) = rays.get(lane).unwrap_or(&rays[0]);
            let ray = super::f32_ray(o, d, t_min, t_max);
            for axis in 0..3 {
                p.origin[axis][lane] = ray.origin[axis];
                p.direction[axis][lane] = ray.direction[axis];
                p.inv_direction[axis][lane] = ray.inv_direction[axis];
            }
            if lane < rays.len() {
                p.tmin[lane] = ray.tmin;
                p.t[lane] = ray.tmax;
            }
        }
        p.positive = p.inv_direction.map(|r| r[0] >= 0.0);
        p.uniform = (0..3).all(|axis| {
            p.inv_direction[axis]
                .iter()
                .all(|&r| (r >= 0.0) == p.positive[axis])
        });
        p
    }

    /// The BVH primitive and f32 distance of lane `lane`'s closest hit.
    pub(super) fn hit(&self, lane: usize) -> Option<(usize, f32)> {
        (self.prim[lane] != NONE).then(|| (self.prim[lane] as usize, self.t[lane]))
    }

    /// Lane `lane` as a single ray, with its closest distance so far as `tmax`.
    fn ray(&self, lane: usize) -> Ray {
        let v = |a: &[Lanes; 3]| glam::Vec3A::new(a[0][lane], a[1][lane], a[2][lane]);
        Ray {
            origin: v(&self.origin),
            direction: v(&self.direction),
            inv_direction: v(&self.inv_direction),
            tmin: self.tmin[lane],
            tmax: self.t[lane],
        }
    }
}

/// `a.max(b)` as SSE's `maxps` (and glam's `Vec4::max`) computes it; operands are never NaN.
#[inline(always)]
fn max(a: f32, b: f32) -> f32 {
    if a > b {
        a
    } else {
        b
    }
}

/// `a.min(b)` as SSE's `minps` computes it; operands are never NaN.
#[inline(always)]
fn min(a: f32, b: f32) -> f32 {
    if a < b {
        a
    } else {
        b
    }
}

/// Whether any lane of `tnear` is within [`reach`] of the packet's closest distance there.
#[inline(always)]
fn any_live(tnear: &Lanes, t: &Lanes) -> bool {
    let mut live = 0u32;
    for l in 0..PACKET {
        live |= (tnear[l] <= reach(t[l])) as u32;
    }
    live != 0
}

/// Finds every lane's closest hit (or, with `any_hit`, whether anything lies in its range,
/// marked by a primitive in `prim`), using `stack` of at least the tracer's stack size. With
/// `UNIFORM` (all directions of one sign per axis) every ray's near and far slabs are the same
/// rows of a node; otherwise each lane picks its own.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
    "x86_64+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
    "x86_64+sse4.1+ssse3+sse3"
))]
fn traverse<const UNIFORM: bool>(
    tracer: &Tracer,
    p: &mut Packet,
    any_hit: bool,
    stack: &mut [MaybeUninit<(u32, Lanes)>],
) {
    let mut len = 0usize;
    let mut cur = 0u32;
    loop {
        if cur & LEAF == 0 {
            let node = &tracer.nodes[cur as usize];
            let b = node.bounds.map(|row| row.to_array());
            // The rows of the near slab of each axis (for every ray when `UNIFORM`).
            let near_row = p.positive.map(|positive| if positive { 0 } else { 3 });
            let mut near = [[f32::INFINITY; PACKET]; 4];
            let mut hit = [false; 4];
            for c in 0..4 {
                if b[0][c] > b[3][c] {
                    continue; // an unused child's empty box
                }
                let (o, r) = (&p.origin, &p.inv_direction);
                let mut enters_any = false;
                for l in 0..PACKET {
                    let plane = |axis: usize, far: bool| {
                        let near = if UNIFORM {
                            near_row[axis]
                        } else if r[axis][l] >= 0.0 {
                            0
                        } else {
                            3
                        };
                        b[(near + 3 * far as usize) % 6 + axis][c]
                    };
                    let (nx, ny, nz) = (plane(0, false), plane(1, false), plane(2, false));
                    let (fx, fy, fz) = (plane(0, true), plane(1, true), plane(2, true));
                    let tnear = max(
                        max((nx - o[0][l]) * r[0][l], (ny - o[1][l]) * r[1][l]),
                        max((nz - o[2][l]) * r[2][l], p.tmin[l]),
                    );
                    let reach = reach(p.t[l]);
                    let tfar = min(
                        min(
                            min((fx - o[0][l]) * r[0][l], (fy - o[1][l]) * r[1][l]),
                            (fz - o[2][l]) * r[2][l],
                        ) * ROBUST_FAR,
                        reach,
                    );
                    let enters = tnear <= tfar;
                    near[c][l] = if enters { tnear } else { f32::INFINITY };
                    enters_any |= enters;
                }
                hit[c] = enters_any;
            }
            // Visit the children the packet enters nearest first, by the entry distance of the
            // packet's [`KEY_LANE`] ray (cheaper than the nearest ray's; +inf where it misses).
            let mut order = [0usize; 4];
            let mut n = 0;
            for (c, _) in hit.iter().enumerate().filter(|(_, h)| **h) {
                order[n] = c;
                n += 1;
            }
            if n > 0 {
                for i in 1..n {
                    let mut j = i;
                    while j > 0 && near[order[j - 1]][KEY_LANE] < near[order[j]][KEY_LANE] {
                        order.swap(j - 1, j);
                        j -= 1;
                    }
                }
                for &c in &order[..n - 1] {
                    stack[len] = MaybeUninit::new((node.children[c], near[c]));
                    len += 1;
                }
                cur = node.children[order[n - 1]];
                continue;
            }
        } else {
            let (first, count) = leaf_parts(cur);
            for packet in &tracer.packets[first..first + count.div_ceil(4)] {
                for k in 0..4 {
                    if packet.lanes & (1 << k) == 0 {
                        continue;
                    }
                    let at = |v: &[glam::Vec4; 3]| {
                        [v[0].to_array()[k], v[1].to_array()[k], v[2].to_array()[k]]
                    };
                    let (v0, e1, e2, nrm) = (
                        at(&packet.v0),
                        at(&packet.e1),
                        at(&packet.e2),
                        at(&packet.n),
                    );
                    let prim = packet.prims[k];
                    let mut accepted = [0u32; PACKET];
                    let mut distance = [0f32; PACKET];
                    for l in 0..PACKET {
                        // obvhs's Möller-Trumbore in Tri4::intersect's operation order.
                        let d = [p.direction[0][l], p.direction[1][l], p.direction[2][l]];
                        let c = [
                            v0[0] - p.origin[0][l],
                            v0[1] - p.origin[1][l],
                            v0[2] - p.origin[2][l],
                        ];
                        let r = [
                            d[1] * c[2] - c[1] * d[2],
                            d[2] * c[0] - c[2] * d[0],
                            d[0] * c[1] - c[0] * d[1],
                        ];
                        let inv_det = 1.0 / (nrm[0] * d[0] + nrm[1] * d[1] + nrm[2] * d[2]);
                        let u = (r[0] * e2[0] + r[1] * e2[1] + r[2] * e2[2]) * inv_det;
                        let v = (r[0] * e1[0] + r[1] * e1[1] + r[2] * e1[2]) * inv_det;
                        let w = 1.0 - u - v;
                        let t = (nrm[0] * c[0] + nrm[1] * c[1] + nrm[2] * c[2]) * inv_det;
                        // Sign bits clear (as obvhs, -0.0 counts as outside).
                        let inside = (u.to_bits() | v.to_bits() | w.to_bits()) >> 31 == 0;
                        let closer =
                            t < p.t[l] || (t == p.t[l] && p.prim[l] != NONE && prim < p.prim[l]);
                        let hit =
                            inside && inv_det != 0.0 && t >= p.tmin[l] && t <= p.t[l] && closer;
                        accepted[l] = hit as u32;
                        distance[l] = t;
                    }
                    let mut accepted = (0..PACKET).fold(0u32, |m, l| m | accepted[l] << l);
                    while accepted != 0 {
                        let l = accepted.trailing_zeros() as usize;
                        accepted &= accepted - 1;
                        if tracer.cut_out(prim as usize, &p.ray(l)) {
                            continue;
                        }
                        p.prim[l] = prim;
                        // With `any_hit` the ray is done: no box or triangle test passes again.
                        p.t[l] = if any_hit {
                            f32::NEG_INFINITY
                        } else {
                            distance[l]
                        };
                    }
                }
            }
        }
        // Next stacked child that some ray can still find a closer hit in.
        loop {
            if len == 0 {
                return;
            }
            len -= 1;
            // SAFETY: entries below `len` were all written by the pushes above.
            let (child, near) = unsafe { stack[len].assume_init() };
            if any_live(&near, &p.t) {
                cur = child;
                break;
            }
        }
    }
}

/// Per lane, [`super::intersect_f64`] of its ray (origin, unit direction) with triangle `tri`:
/// (t, u, v), or `None` where the ray is parallel to the triangle's plane. The same operations
/// in the same order, lane-wise, so the results are those of `intersect_f64` bit for bit.
#[multiversion(targets(
    "x86_64+avx512f+avx512bw+avx512dq+avx512vl+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
    "x86_64+avx2+avx+fma+bmi1+bmi2+lzcnt+popcnt+sse4.2+sse4.1+ssse3+sse3",
    "x86_64+sse4.1+ssse3+sse3"
))]
pub(super) fn intersect_f64_lanes(
    tri: &[[DVec3; 3]; PACKET],
    rays: &[(DVec3, DVec3); PACKET],
) -> [Option<(f64, (f64, f64))>; PACKET] {
    let (mut p, mut o, mut d) = (
        [[[0.0; PACKET]; 3]; 3],
        [[0.0; PACKET]; 3],
        [[0.0; PACKET]; 3],
    );
    for l in 0..PACKET {
        for a in 0..3 {
            for k in 0..3 {
                p[k][a][l] = tri[l][k][a];
            }
            o[a][l] = rays[l].0[a];
            d[a][l] = rays[l].1[a];
        }
    }
    let (mut t, mut u, mut v, mut det) =
        ([0.0; PACKET], [0.0; PACKET], [0.0; PACKET], [0.0; PACKET]);
    for l in 0..PACKET {
        let e1 = [0, 1, 2].map(|a| p[1][a][l] - p[0][a][l]);
        let e2 = [0, 1, 2].map(|a| p[2][a][l] - p[0][a][l]);
        let dl = [d[0][l], d[1][l], d[2][l]];
        // glam's DVec3 cross and dot, component by component
        let cross = |a: [f64; 3], b: [f64; 3]| {
            [
                a[1] * b[2] - b[1] * a[2],
                a[2] * b[0] - b[2] * a[0],
                a[0] * b[1] - b[0] * a[1],
            ]
        };
        let dot = |a: [f64; 3], b: [f64; 3]| (a[0] * b[0]) + (a[1] * b[1]) + (a[2] * b[2]);
        let pvec = cross(dl, e2);
        det[l] = dot(e1, pvec);
        let inv = 1.0 / det[l];
        let sv = [0, 1, 2].map(|a| o[a][l] - p[0][a][l]);
        u[l] = dot(sv, pvec) * inv;
        let q = cross(sv, e1);
        v[l] = dot(dl, q) * inv;
        t[l] = dot(e2, q) * inv;
    }
    std::array::from_fn(|l| (det[l] != 0.0).then_some((t[l], (u[l], v[l]))))
}

impl Tracer {
    /// Traces the packet: its closest hits, or with `any_hit` whether each ray is blocked.
    pub(super) fn trace_packet(&self, p: &mut Packet, any_hit: bool) {
        if self.nodes.is_empty() {
            return;
        }
        let mut run = |stack: &mut [MaybeUninit<(u32, Lanes)>]| {
            if p.uniform {
                traverse::<true>(self, p, any_hit, stack)
            } else {
                traverse::<false>(self, p, any_hit, stack)
            }
        };
        if self.stack_size <= INLINE_STACK {
            run(&mut [MaybeUninit::uninit(); INLINE_STACK]);
        } else {
            run(&mut vec![MaybeUninit::uninit(); self.stack_size]);
        }
    }
}
