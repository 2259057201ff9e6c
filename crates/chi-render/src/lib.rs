//! BVH ray tracer that renders stereo pairs with exact ground-truth depth.
//!
//! [`Tracer`] traverses a 4-wide BVH (collapsed from obvhs's binary PLOC build) over all scene
//! triangles, one ray at a time or in packets of [`PACKET`] coherent rays; [`render_view`]
//! traces one view in parallel (rayon), 4x4 pixel tiles as packets; [`poses`] makes rig trajectories; [`view_flow`] moves a view's points to the next frame;
//! [`job`] renders a whole dataset folder.

mod alpha_mask;
pub mod brdf;
mod environment;
mod flow;
pub mod job;
pub mod poses;
mod random;
mod sensor;
mod shading;
mod tiles;
mod tracer;
mod view;

pub use environment::{Environment, EnvironmentError};
pub use flow::view_flow;
pub use sensor::Sensor;
pub use shading::{
    EnvironmentSource, KnownVisibility, Lighting, MaterialModel, Shader, SunShadowRay,
};
pub use tiles::{tile_order, TILE};
pub use tracer::{Hit, Tracer, PACKET};
pub use view::{linear_to_srgb8, render_view, Sampling, ViewImage};
