//! Polarized cross-attention: content scores `beta t^T U^T Lambda_i U xi` for `s` modes,
//! values = raw reference tokens, modes combined by `W` (paper) or hard routing (official).

use candle_core::{DType, Device, Module, Result, Tensor, D};
use candle_nn::{linear_no_bias, Init, Linear, VarBuilder};

use crate::config::{ModeCombine, PolarVariant, PolarizedConfig, UInit};
use chi_nn::reduce::argmin_onehot;

use crate::init::random_orthogonal;

/// The learned bilinear form.
#[derive(Debug, Clone)]
enum Form {
    /// `U` `(d, d)` and the diagonals `lambda` `(s, d)`, used through `abs()`.
    Spectral { u: Tensor, lambda: Tensor },
    /// `G` `(s, d, d)`.
    Direct { g: Tensor },
}

/// The polarized attention of one DCR block (parameters `u`, `lambda` or `g`, and `w`).
#[derive(Debug, Clone)]
pub struct PolarizedAttention {
    form: Form,
    /// `Some` for [`ModeCombine::Project`].
    w: Option<Linear>,
    modes: usize,
    dim: usize,
    /// Variable name and initial value to apply in [`crate::ChiTransformer::fresh`].
    custom_init: Option<String>,
}

impl PolarizedAttention {
    /// Builds the parameters; `U` starts Xavier-uniform and `G` likewise until
    /// [`PolarizedAttention::custom_init`] replaces them (orthogonal `U`, identity `G`).
    pub fn new(cfg: &PolarizedConfig, dim: usize, vb: VarBuilder) -> Result<Self> {
        let s = cfg.modes;
        let bound = (6.0 / (2 * dim) as f64).sqrt();
        let xavier = Init::Uniform {
            lo: -bound,
            up: bound,
        };
        let (form, custom_init) = match cfg.variant {
            PolarVariant::Spectral => {
                let u = vb.get_with_hints((dim, dim), "u", xavier)?;
                // near 1 (G close to the identity) but not equal across modes, so that the
                // modes are distinguishable from the first step
                let near_one = Init::Uniform { lo: 0.9, up: 1.1 };
                let lambda = vb.get_with_hints((s, dim), "lambda", near_one)?;
                let name = (cfg.u_init == UInit::Orthogonal).then(|| vb.pp("u").prefix());
                (Form::Spectral { u, lambda }, name)
            }
            PolarVariant::Direct => {
                let g = vb.get_with_hints((s, dim, dim), "g", xavier)?;
                (Form::Direct { g }, Some(vb.pp("g").prefix()))
            }
        };
        let w = match cfg.combine {
            ModeCombine::Project => Some(linear_no_bias(s * dim, dim, vb.pp("w"))?),
            ModeCombine::HardRouting => None,
        };
        Ok(Self {
            form,
            w,
            modes: s,
            dim,
            custom_init,
        })
    }

    /// The initial value that a `VarBuilder` hint cannot express, with its variable name:
    /// a random orthogonal `U`, or identity `G_i`.
    pub fn custom_init(&self, dev: &Device) -> Result<Option<(String, Tensor)>> {
        let Some(name) = &self.custom_init else {
            return Ok(None);
        };
        let value = match &self.form {
            Form::Spectral { .. } => random_orthogonal(self.dim, dev)?,
            Form::Direct { .. } => Tensor::eye(self.dim, DType::F32, dev)?
                .unsqueeze(0)?
                .repeat((self.modes, 1, 1))?,
        };
        Ok(Some((name.clone(), value)))
    }

    /// Number of modes `s`.
    pub fn modes(&self) -> usize {
        self.modes
    }

    /// `U`, for the spectral form.
    pub fn u(&self) -> Option<&Tensor> {
        match &self.form {
            Form::Spectral { u, .. } => Some(u),
            Form::Direct { .. } => None,
        }
    }

    /// `|lambda_i|` `(s, d)`, for the spectral form.
    pub fn lambdas(&self) -> Result<Option<Tensor>> {
        match &self.form {
            Form::Spectral { lambda, .. } => Ok(Some(lambda.abs()?)),
            Form::Direct { .. } => Ok(None),
        }
    }

    /// Content scores `(B, s, Nq, Nk)` = `beta (U q)^T |Lambda_i| (U k)` (or `beta q^T G_i k`)
    /// for queries `(B, Nq, d)` and keys `(B, Nk, d)`, `beta = 1/sqrt(d)`.
    pub fn content_scores(&self, q: &Tensor, k: &Tensor) -> Result<Tensor> {
        let beta = 1.0 / (self.dim as f64).sqrt();
        let (q_modes, k) = match &self.form {
            Form::Spectral { u, lambda } => {
                let ut = u.t()?;
                let qu = q.broadcast_matmul(&ut)?;
                let ku = k.broadcast_matmul(&ut)?;
                let lam = lambda.abs()?.reshape((1, self.modes, 1, self.dim))?;
                (qu.unsqueeze(1)?.broadcast_mul(&lam)?, ku)
            }
            Form::Direct { g } => (q.unsqueeze(1)?.broadcast_matmul(g)?, k.clone()),
        };
        let kt = k.unsqueeze(1)?.transpose(2, 3)?;
        q_modes.broadcast_matmul(&kt)? * beta
    }

    /// Retrieved tokens `(B, Nq, d)` from mode attentions `(B, s, Nq, Nk)` over raw reference
    /// `values` `(B, Nk, d)`; `entropy` `(B, s, Nq)` picks the mode for hard routing.
    pub fn retrieve(&self, attn: &Tensor, values: &Tensor, entropy: &Tensor) -> Result<Tensor> {
        let (b, s, nq, _) = attn.dims4()?;
        let outs = attn.broadcast_matmul(&values.unsqueeze(1)?)?;
        match &self.w {
            Some(w) => {
                let cat = outs.permute((0, 2, 1, 3))?.reshape((b, nq, s * self.dim))?;
                w.forward(&cat)
            }
            None => {
                let onehot = argmin_onehot(entropy)?.unsqueeze(D::Minus1)?;
                outs.broadcast_mul(&onehot)?.sum(1)
            }
        }
    }
}
