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
/// memory-efficient fused attention core ([`crate::fused::attention`]).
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
        let (b, n, d) = x.dims3()?;
        let hd = d / self.heads;
        let qkv = self
            .qkv
            .forward(x)?
            .reshape((b, n, 3, self.heads, hd))?
            .permute((2, 0, 3, 1, 4))?;
        let part = |i: usize| qkv.get(i)?.reshape((b * self.heads, n, hd));
        let (q, k, v) = (part(0)?, part(1)?, part(2)?);
        let out = crate::fused::attention(&q, &k, &v, 1.0 / (hd as f64).sqrt())?
            .reshape((b, self.heads, n, hd))?;
        self.proj.forward(&out.transpose(1, 2)?.reshape((b, n, d))?)
    }
}
