//! The pre-norm ViT layer ([`SaBlock`]: `x + attn(ln1(x))`, then `x + mlp(ln2(x))`) and its
//! parts, multi-head self-attention and the GELU MLP.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use chi_nn::channel_ops::{linear, Linear};
use chi_nn::layer_norm::LayerNorm;

/// Two-layer perceptron with exact GELU: `fc2(gelu(fc1(x)))` ([`chi_nn::gelu::gelu`]).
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
            .forward(&chi_nn::gelu::gelu(&self.fc1.forward(x)?)?)
    }
}

/// Multi-head scaled dot-product self-attention with a fused `qkv` projection and the
/// memory-efficient packed attention core ([`chi_nn::attention`]).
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
            .forward(&chi_nn::attention::self_attention(&qkv, self.heads)?)
    }
}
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
