//! BVH ray tracer that renders stereo pairs with exact ground-truth depth.
//!
//! [`Tracer`] traverses a 4-wide BVH (collapsed from obvhs's binary PLOC build) over all scene
//! triangles; [`render_view`] traces one view in
//! parallel (rayon); [`poses`] makes rig trajectories; [`view_flow`] moves a view's points to the next frame;
//! [`job`] renders a whole dataset folder.

mod flow;
pub mod job;
pub mod poses;
mod shading;
mod tracer;
mod view;

pub use flow::view_flow;
pub use shading::{Lighting, Shader};
pub use tracer::{Hit, Tracer};
pub use view::{linear_to_srgb8, render_view, Sampling, ViewImage};
