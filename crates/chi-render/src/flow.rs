//! Forward optical flow and scene flow of a view between consecutive frames, exact from the
//! geometry: every valid pixel's surface point (pixel-centre ray times range) is moved into the
//! same view's camera at the next frame's pose and projected through the lens; a ray traced
//! from the next camera says whether the point is still visible there.

use chi_dataset::ViewFlow;
use chi_geometry::Camera;
use glam::{DMat4, DVec2, DVec3};
use rayon::prelude::*;

use crate::Tracer;

/// Relative slack of the visibility test: the point counts as visible when nothing is hit
/// nearer than this fraction short of it (the range is stored in f32).
const VISIBLE_SLACK: f64 = 1e-4;

/// The flow of a view from `now` to `next` (its camera-to-world at the two frames) given the
/// view's `range` and `mask` at `now`; `None` for `next` (the last frame) gives zero flow and
/// nothing visible.
pub fn view_flow(
    tracer: &Tracer,
    camera: &Camera,
    now: DMat4,
    next: Option<DMat4>,
    range: &[f32],
    mask: &[u8],
) -> ViewFlow {
    let (w, h) = (camera.width as usize, camera.height as usize);
    // per pose pair, not per pixel: this camera's frame into the next one's, and its eye
    let next = next.map(|next| (next.inverse() * now, next.transform_point3(DVec3::ZERO)));
    let pixels: Vec<([f32; 2], [f32; 3], u8)> = (0..w * h)
        .into_par_iter()
        .map(|k| {
            let none = ([0.0; 2], [0.0; 3], 0);
            let Some((to_next, eye)) = next else {
                return none;
            };
            if mask[k] == 0 {
                return none;
            }
            let px = DVec2::new((k % w) as f64, (k / w) as f64);
            let Some(ray) = camera.unproject(px) else {
                return none;
            };
            let here = ray * range[k] as f64;
            let there = to_next.transform_point3(here);
            let motion = there - here;
            let scene_flow = [motion.x as f32, motion.y as f32, motion.z as f32];
            let Some(q) = camera.project(there) else {
                return ([0.0; 2], scene_flow, 0);
            };
            let flow = q - px;
            let inside = q.x >= -0.5
                && q.y >= -0.5
                && q.x <= camera.width as f64 - 0.5
                && q.y <= camera.height as f64 - 0.5;
            let to = now.transform_point3(here) - eye;
            let dist = to.length();
            let visible = inside
                && tracer
                    .closest_hit(eye, to / dist, 0.0, f64::INFINITY)
                    .is_none_or(|hit| hit.t >= dist * (1.0 - VISIBLE_SLACK));
            (
                [flow.x as f32, flow.y as f32],
                scene_flow,
                if visible { 255 } else { 0 },
            )
        })
        .collect();
    ViewFlow {
        flow: pixels.iter().flat_map(|p| p.0).collect(),
        scene_flow: pixels.iter().flat_map(|p| p.1).collect(),
        visible: pixels.iter().map(|p| p.2).collect(),
    }
}
