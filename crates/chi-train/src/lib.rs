//! Self-supervised stereo training, evaluation and inference of ChiTransformer on chi datasets.
//!
//! - [`camera_tensor`]: the chi-geometry camera models applied to tensors (projection and rays).
//! - [`reprojection`]: depth -> 3D -> other view -> sampled image, for every camera model.
//! - [`losses`]: the paper's photometric (SSIM + L1), smoothness and regularisation terms
//!   (the bilinear sampler and SSIM kernels are chi-nn's `grid_sample` and `ssim`);
//!   [`correspondence`]: the optional loss on the cross-attention at the renderer's matches;
//!   [`stereo_hints`]: left-right-checked proxy depths from the plane sweep (no ground truth).
//! - [`data`]: dataset splits by scene, crops, jitter, stereo flips, batches.
//! - [`optim`]: Adam with two parameter groups and step decay, with saveable state.
//! - [`key_mask`]: the fisheye attention key mask (tokens inside the image circle).
//! - [`train`]: the resumable training loop, its batches read ahead by [`prefetch`]; [`eval`] and [`metrics`]: depth metrics; [`infer`].
//! - [`inspect`]: one frame through a model with the attention traces of chosen queries.
//! - [`curve_metrics`]: epipolar recall and curve error against the analytic curves.
//! - [`curve_init`]: `gpca.init = "calibrated"` / `"calibrated_segment"`, the learned curves
//!   fitted to the rig.
//! - [`focus`]: attention entropy against texture (focused vs dispersed attention).
//! - [`random_dot`]: random-dot stereo pairs, where depth comes from the second view alone.

pub mod camera_tensor;
pub mod config;
pub mod correspondence;
pub mod curve_init;
pub mod curve_metrics;
pub mod data;
pub mod eval;
pub mod focus;
pub mod infer;
pub mod input_size;
pub mod inspect;
pub mod key_mask;
pub mod losses;
pub mod metrics;
pub mod optim;
pub mod pair_grid;
pub mod prefetch;
pub mod random_dot;
pub mod reprojection;
pub mod rig_inputs;
pub mod step_times;
pub mod stereo_hints;
pub mod stereo_scale_init;
pub mod sweep;
pub mod train;
