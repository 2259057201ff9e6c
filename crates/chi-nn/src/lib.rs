//! Differentiable CPU kernels for candle, the way candle-nn holds ops and layers: each fused
//! op is a candle custom op with a backward (f32 and f64 on the CPU), in the same module as
//! its composed reference built from candle's basic ops. The reference is what other
//! devices (CUDA) run and what the tests compare the fused op against
//! ([`testing`]: finite differences, fused vs composed).
//!
//! # Modules
//!
//! - Elementwise and rows: [`softmax`] (and the attention key mask bias), [`layer_norm`]
//!   (and the `LayerNorm` layer), [`gelu`], [`atan2`].
//! - Layers: [`channel_ops`] (bias add along an axis, `Linear`, `GroupNorm`), [`conv`]
//!   (im2col + GEMM convolution, weight standardisation), [`resize`] (bilinear resizing, x2
//!   upsampling), [`reduce`] (3x3/stride-2 max pooling, argmin one-hot).
//! - Attention: [`attention`] (multi-head self-attention from the packed `qkv`, and the
//!   composed attention core), [`gpca`] (GPCA curve scores and gate).
//! - Losses: [`grid_sample`] (differentiable bilinear sampling, PyTorch's `grid_sample`),
//!   [`ssim`] (3x3 SSIM), [`photometric`] (the SSIM + L1 photometric error map),
//!   [`smoothness`] (edge-aware smoothness of a depth map).
//! - Plumbing: [`dispatch`] (the f32/f64 dispatch macros `unary!`, `binary!`, `ternary!` and
//!   the storage helpers, for writing further custom ops), [`gemm_into`] (GEMM into a
//!   kernel's own buffer), [`fast_math`] (vectorisable f32 `exp`, `erf`), [`runtime`]
//!   (allocator and thread settings for CPU training).

#![warn(missing_docs)]

pub mod atan2;
pub mod attention;
mod biased_layer;
pub mod channel_ops;
pub mod conv;
pub mod dispatch;
pub mod fast_math;
pub mod gelu;
pub mod gemm_into;
pub mod gpca;
pub mod grid_sample;
pub mod layer_norm;
pub mod photometric;
pub mod reduce;
pub mod resize;
pub mod runtime;
pub mod smoothness;
pub mod softmax;
pub mod ssim;
pub mod testing;
