//! Attention entropy and the Heat confidence `1 - g(H)` of the depth-cue rectification.

use candle_core::{Result, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::config::{HeatConfig, HeatForm};

/// Learned parameters of the clamp.
#[derive(Debug, Clone)]
enum Clamp {
    Sigmoid { offset: Tensor, temperature: Tensor },
    Official { h: Tensor },
}

/// Heat of one DCR block (parameters `offset`/`temperature` or `h`).
#[derive(Debug, Clone)]
pub struct Heat {
    clamp: Clamp,
    eps: f64,
}

impl Heat {
    /// Builds the clamp parameters with their initial values.
    pub fn new(cfg: &HeatConfig, vb: VarBuilder) -> Result<Self> {
        let clamp = match cfg.form {
            HeatForm::Sigmoid {
                offset_init,
                temperature_init,
            } => Clamp::Sigmoid {
                offset: vb.get_with_hints(1, "offset", Init::Const(offset_init))?,
                temperature: vb.get_with_hints(1, "temperature", Init::Const(temperature_init))?,
            },
            HeatForm::Official { h_init } => Clamp::Official {
                h: vb.get_with_hints(1, "h", Init::Const(h_init))?,
            },
        };
        Ok(Self {
            clamp,
            eps: cfg.eps,
        })
    }

    /// Entropy `H = -sum_k p_k log(p_k + eps)` over the last dimension.
    pub fn entropy(&self, attn: &Tensor) -> Result<Tensor> {
        (attn * (attn + self.eps)?.log()?)?.sum(D::Minus1)?.neg()
    }

    /// Heat from the entropy `h` of attention rows over `n_keys` keys: in `(0, 1)` for the
    /// sigmoid form and in `(0, 1]` for the official form while `h >= 0`.
    pub fn heat(&self, h: &Tensor, n_keys: usize) -> Result<Tensor> {
        match &self.clamp {
            Clamp::Sigmoid {
                offset,
                temperature,
            } => {
                let max_entropy = (n_keys.max(2) as f64).ln();
                let t = (temperature.abs()? + 1e-4)?;
                let z = (h / max_entropy)?
                    .broadcast_sub(offset)?
                    .broadcast_div(&t)?;
                candle_nn::ops::sigmoid(&z)?.affine(-1.0, 1.0)
            }
            Clamp::Official { h: scale } => {
                candle_nn::ops::sigmoid(&h.broadcast_mul(scale)?)?.affine(-2.0, 2.0)
            }
        }
    }
}
