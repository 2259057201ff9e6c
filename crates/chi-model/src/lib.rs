//! ChiTransformer (Su & Ji, CVPR 2022) in Candle.
//!
//! The paper's stereo depth network — a Siamese hybrid-ViT encoder whose master view
//! retrieves reference tokens through polarized, gated positional cross-attention and
//! blends them by attention-entropy "Heat", and a DPT decoder shared by both views — with
//! every ablation switch of the paper and the official code's choices as options
//! ([`ChiConfig`]).
//!
//! # Modules
//!
//! [`config`] (`ChiConfig`, every switch) and [`presets`] (`chit8`, `chit12`, `small`,
//! `micro`); [`embed`] (hybrid ResNet-50 in [`embed::resnet`], light stem in
//! [`embed::stem`]); [`tokens`] (cls + resizable positional embedding); [`attention`] and
//! [`sa_block`] (pre-norm ViT layer); [`polarized`], [`gpca`], [`heat`], [`dcr_block`] (the
//! depth-cue rectification); [`decoder`] (DPT reassemble, RefineNet fusion, depth head);
//! [`model`] (`ChiTransformer`, `ChiOutput`, parameter groups); [`introspect`];
//! [`regularizers`]; [`init`] (seeded initialisation); [`checkpoint`]; [`info`] (parameter
//! counts and FLOPs).
//!
//! Kernels: [`ops`] (differentiable layer norm, softmax, bilinear resizing) and [`conv`] (a
//! fused im2col + GEMM convolution); [`channel_ops`] (fused bias add, `Linear`, `GroupNorm`);
//! [`fused`] (softmax, layer norm, GELU with a backward); [`packed_attention`] (the
//! multi-head attention core from the packed `qkv`); [`gpca_kernels`] (GPCA curve scores and
//! gate); [`fast_math`] (vectorisable f32 `exp`, `erf`); [`gemm_into`] (GEMM into a kernel's
//! own buffer); [`composed`] (the same ops from candle's basic ops, for other devices);
//! [`device`] (`--device auto|cpu|cuda:N`); [`runtime`] (allocator settings for CPU
//! training).
//!
//! # Paper versus official code
//!
//! The defaults follow the paper; the official code's choices are options:
//! [`config::Towers::Shared`], [`config::ModeCombine::HardRouting`],
//! [`config::UInit::XavierUniform`], [`config::HeatForm::Official`],
//! `ChiConfig::readd_pos_embed`, [`RegularizerForm::Official`]. Ablations:
//! [`config::PolarVariant::Direct`] ("G"), [`config::GpcaMode`] (`learned` = LEG,
//! `rectilinear`, `linear`, `none` = "P") and [`config::ScoreForm::Conic`].
//!
//! # Use
//!
//! ```no_run
//! use candle_core::{Device, Tensor};
//! use candle_nn::{AdamW, Optimizer, ParamsAdamW};
//! use chi_model::{presets, regularization, ChiTransformer, ParamGroups, RegularizerForm};
//!
//! let dev = Device::Cpu;
//! let cfg = presets::small();
//! let (model, varmap) = ChiTransformer::fresh(&cfg, &dev)?; // orthogonal U applied
//! let groups = ParamGroups::split(&varmap); // `embed.*` (lr 1e-5) and the rest (1e-4)
//! let mut opt_embed = AdamW::new(groups.embed, ParamsAdamW { lr: 1e-5, weight_decay: 0.0, ..Default::default() })?;
//! let mut opt_rest = AdamW::new(groups.rest, ParamsAdamW { lr: 1e-4, weight_decay: 0.0, ..Default::default() })?;
//! // NCHW f32 in [0, 1], sizes divisible by cfg.input_multiple()
//! let (master, reference) = (Tensor::rand(0f32, 1.0, (4, 3, 256, 256), &dev)?, Tensor::rand(0f32, 1.0, (4, 3, 256, 256), &dev)?);
//! let out = model.forward(&master, &reference)?; // master_depth, reference_depth, last_heat
//! let reg = regularization(&model, RegularizerForm::Paper)?;
//! let photometric = out.master_depth.mean_all()?; // stand-in for the training crate's loss
//! let loss = (photometric + (reg.orthogonality * 1e-7)? + (reg.lambda * 1e-3)?)?;
//! let grads = loss.backward()?;
//! opt_embed.step(&grads)?;
//! opt_rest.step(&grads)?;
//! chi_model::checkpoint::save(std::path::Path::new("runs/ckpt"), &cfg, &varmap)?;
//! // inference: weights without gradient tracking
//! let frozen = ChiTransformer::frozen(&cfg, &varmap, &dev)?;
//! let depth = frozen.forward_master_only(&master, &reference)?.master_depth;
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

#![warn(missing_docs)]

pub mod checkpoint;
pub mod config;
pub mod correlation;
pub mod dcr_block;
pub mod decoder;
pub mod embed;
pub mod error;
pub mod gpca;
pub mod heat;
pub mod info;
pub mod init;
pub mod introspect;
pub mod model;
pub mod polarized;
pub mod presets;
pub mod regularizers;
pub mod tokens;
pub mod vit_layer;

pub use config::ChiConfig;
pub use error::{ModelError, Result};
pub use info::ModelInfo;
pub use introspect::{DcrIntrospection, Introspection, Queries};
pub use model::{ChiOutput, ChiTransformer, ForwardOptions, ParamGroups, EMBED_PREFIX};
pub use regularizers::{regularization, Regularization, RegularizerForm};
