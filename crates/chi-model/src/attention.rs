//! Multi-head self-attention and the GELU MLP.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use crate::channel_ops::{linear, Linear};

/// Two-layer perceptron with exact GELU: `fc2(gelu(fc1(x)))` ([`crate::fused::gelu`]).
#[derive(Debug, Clone)]
pub struct Mlp {
    fc1: Linear,
    fc2: Linear,
}

impl Mlp {
    /// `fc1: c_in -> hidden`, `fc2: hidden -> c_out`.
    pub fn new(c_in: usize, hidden: usize, c_out: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            fc1: linear(c_in, hidden, vb.pp("fc1"))?,
            fc2: linear(hidden, c_out, vb.pp("fc2"))?,
        })
    }
}

impl Module for Mlp {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.fc2
            .forward(&crate::fused::gelu(&self.fc1.forward(x)?)?)
    }
}

/// Multi-head scaled dot-product self-attention with a fused `qkv` projection and the
/// memory-efficient packed attention core ([`crate::packed_attention`]).
#[derive(Debug, Clone)]
pub struct SelfAttention {
    qkv: Linear,
    proj: Linear,
    heads: usize,
}

impl SelfAttention {
    /// `qkv: D -> 3D`, `proj: D -> D`.
    pub fn new(dim: usize, heads: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            qkv: linear(dim, 3 * dim, vb.pp("qkv"))?,
            proj: linear(dim, dim, vb.pp("proj"))?,
            heads,
        })
    }
}

impl Module for SelfAttention {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let qkv = self.qkv.forward(x)?;
        self.proj
            .forward(&crate::packed_attention::self_attention(&qkv, self.heads)?)
    }
}
