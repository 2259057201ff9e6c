//! Forward optical flow and scene flow of a view between consecutive frames, exact from the
//! geometry: every valid pixel's surface point (pixel-centre ray times range) is moved into the
//! same view's camera at the next frame's pose and projected through the lens; a ray traced
//! from the next camera says whether the point is still visible there.

use chi_dataset::ViewFlow;
use chi_geometry::Camera;
use glam::{DMat4, DVec2, DVec3};
use rayon::prelude::*;

use crate::{tiles, Tracer};

/// One pixel's optical flow, scene flow and visibility (255 where visible at the next frame).
type PixelFlow = ([f32; 2], [f32; 3], u8);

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
    let none: PixelFlow = ([0.0; 2], [0.0; 3], 0);
    // Bands of rows, and tiles whose visibility rays go in one packet ([`crate::tiles`]).
    let bands: Vec<Vec<PixelFlow>> = (0..tiles::bands(h))
        .into_par_iter()
        .map(|band| {
            let rows = tiles::band_rows(band, h);
            let mut out = vec![none; rows.len() * w];
            let Some((to_next, eye)) = next else {
                return out;
            };
            let (mut rays, mut slots, mut dists) = (Vec::new(), Vec::new(), Vec::new());
            let mut hits = Vec::new();
            for tile in tiles::band_tiles(rows.clone(), w) {
                rays.clear();
                slots.clear();
                dists.clear();
                for (i, j) in tile {
                    let (k, slot) = (j * w + i, (j - rows.start) * w + i);
                    if mask[k] == 0 {
                        continue;
                    }
                    let px = DVec2::new(i as f64, j as f64);
                    let Some(ray) = camera.unproject(px) else {
                        continue;
                    };
                    let here = ray * range[k] as f64;
                    let there = to_next.transform_point3(here);
                    let motion = there - here;
                    let scene_flow = [motion.x as f32, motion.y as f32, motion.z as f32];
                    let Some(q) = camera.project(there) else {
                        out[slot] = ([0.0; 2], scene_flow, 0);
                        continue;
                    };
                    let flow = q - px;
                    out[slot] = ([flow.x as f32, flow.y as f32], scene_flow, 0);
                    let inside = q.x >= -0.5
                        && q.y >= -0.5
                        && q.x <= camera.width as f64 - 0.5
                        && q.y <= camera.height as f64 - 0.5;
                    if inside {
                        let to = now.transform_point3(here) - eye;
                        let dist = to.length();
                        rays.push((eye, to / dist));
                        slots.push(slot);
                        dists.push(dist);
                    }
                }
                hits.clear();
                hits.resize(rays.len(), None);
                tracer.closest_hits(&rays, 0.0, f64::INFINITY, &mut hits);
                for ((&slot, &dist), hit) in slots.iter().zip(&dists).zip(&hits) {
                    let visible = hit.is_none_or(|hit| hit.t >= dist * (1.0 - VISIBLE_SLACK));
                    out[slot].2 = if visible { 255 } else { 0 };
                }
            }
            out
        })
        .collect();
    let pixels: Vec<_> = bands.into_iter().flatten().collect();
    ViewFlow {
        flow: pixels.iter().flat_map(|p| p.0).collect(),
        scene_flow: pixels.iter().flat_map(|p| p.1).collect(),
        visible: pixels.iter().map(|p| p.2).collect(),
    }
}
