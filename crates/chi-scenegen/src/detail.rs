//! Choosing the tessellation level that brings a scene closest to a triangle target.

use crate::mesh::Tessellation;
use crate::shapes::Placed;

/// Bounds of the fineness search.
const FINENESS_RANGE: (f32, f32) = (0.05, 2000.0);
/// Bisection steps over the logarithm of the fineness.
const SEARCH_STEPS: u32 = 48;

/// Triangles of all `shapes` at level `tess`.
pub(crate) fn triangle_total(shapes: &[Placed], tess: Tessellation) -> u64 {
    shapes.iter().map(|p| tess.triangles(&p.shape)).sum()
}

/// The level whose triangle total is closest to `target` (the count grows with fineness).
pub(crate) fn tessellation_for(shapes: &[Placed], target: u64) -> Tessellation {
    let at = |log_f: f32| Tessellation {
        fineness: log_f.exp(),
    };
    let (mut lo, mut hi) = (FINENESS_RANGE.0.ln(), FINENESS_RANGE.1.ln());
    for _ in 0..SEARCH_STEPS {
        let mid = 0.5 * (lo + hi);
        if triangle_total(shapes, at(mid)) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    let miss = |log_f: f32| triangle_total(shapes, at(log_f)).abs_diff(target);
    if miss(lo) <= miss(hi) {
        at(lo)
    } else {
        at(hi)
    }
}
