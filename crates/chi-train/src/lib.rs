//! Self-supervised stereo training, evaluation and inference of ChiTransformer on chi datasets.
//!
//! - [`sampler`]: differentiable bilinear sampling (grid_sample), a fused CPU kernel.
//! - [`camera_tensor`]: the chi-geometry camera models applied to tensors (projection and rays).
//! - [`reprojection`]: depth -> 3D -> other view -> sampled image, for every camera model.
//! - [`ssim`] (fused CPU kernel), [`losses`]: the paper's photometric, smoothness and
//!   regularisation terms.
//! - [`data`]: dataset splits by scene, crops, jitter, stereo flips, batches.
//! - [`optim`]: Adam with two parameter groups and step decay, with saveable state.
//! - [`train`]: the resumable training loop; [`eval`] and [`metrics`]: depth metrics; [`infer`].
//! - [`focus`]: attention entropy against texture (focused vs dispersed attention).

pub mod camera_tensor;
pub mod config;
pub mod data;
pub mod eval;
pub mod focus;
#[cfg(test)]
mod grad_check;
pub mod infer;
pub mod losses;
pub mod metrics;
pub mod optim;
pub mod reprojection;
pub mod sampler;
pub mod ssim;
pub mod train;
