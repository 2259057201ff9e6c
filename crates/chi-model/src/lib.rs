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
//! [`regularizers`]; [`checkpoint`]; [`info`] (parameter counts and FLOPs); [`ops`] and
//! [`conv`] (differentiable layer norm, softmax, bilinear resizing, im2col convolution).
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
//! ```no_run
//! use candle_core::{Device, Tensor};
//! let cfg = chi_model::presets::micro();
//! let (model, _varmap) = chi_model::ChiTransformer::fresh(&cfg, &Device::Cpu)?;
//! let img = Tensor::rand(0f32, 1.0, (1, 3, 32, 32), &Device::Cpu)?;
//! let out = model.forward(&img, &img)?;
//! assert_eq!(out.master_depth.dims(), &[1, 1, 32, 32]);
//! # Ok::<(), chi_model::ModelError>(())
//! ```

#![warn(missing_docs)]

pub mod attention;
pub mod checkpoint;
pub mod config;
pub mod conv;
pub mod dcr_block;
pub mod decoder;
pub mod embed;
pub mod error;
pub mod gpca;
pub mod heat;
pub mod info;
pub mod introspect;
pub mod model;
pub mod ops;
pub mod polarized;
pub mod presets;
pub mod regularizers;
pub mod sa_block;
pub mod tokens;

pub use config::ChiConfig;
pub use error::{ModelError, Result};
pub use info::ModelInfo;
pub use introspect::{DcrIntrospection, Introspection, Queries};
pub use model::{ChiOutput, ChiTransformer, ForwardOptions, ParamGroups, EMBED_PREFIX};
pub use regularizers::{regularization, Regularization, RegularizerForm};
