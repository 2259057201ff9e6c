//! Pre-norm transformer block: `x + attn(ln1(x))`, then `x + mlp(ln2(x))`.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::attention::{Mlp, SelfAttention};
use crate::ops::LayerNorm;

/// One ViT self-attention layer.
#[derive(Debug, Clone)]
pub struct SaBlock {
    norm1: LayerNorm,
    attn: SelfAttention,
    norm2: LayerNorm,
    mlp: Mlp,
}

impl SaBlock {
    /// Builds `norm1`, `attn`, `norm2`, `mlp` (hidden width `mlp_ratio * dim`).
    pub fn new(
        dim: usize,
        heads: usize,
        mlp_ratio: usize,
        eps: f64,
        vb: VarBuilder,
    ) -> Result<Self> {
        Ok(Self {
            norm1: LayerNorm::new(dim, eps, vb.pp("norm1"))?,
            attn: SelfAttention::new(dim, heads, vb.pp("attn"))?,
            norm2: LayerNorm::new(dim, eps, vb.pp("norm2"))?,
            mlp: Mlp::new(dim, mlp_ratio * dim, dim, vb.pp("mlp"))?,
        })
    }
}

impl Module for SaBlock {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = (x + self.attn.forward(&self.norm1.forward(x)?)?)?;
        &x + self.mlp.forward(&self.norm2.forward(&x)?)?
    }
}
