//! The ops of [`crate::fused`] composed from candle's basic differentiable ops. They run on
//! every device (the fused kernels are CPU-only, so [`crate::fused`] falls back to these
//! elsewhere, e.g. CUDA) and are the reference the fused kernels are tested against.

use candle_core::{Result, Tensor, D};

/// Numerically stable softmax over the last dimension.
pub fn softmax(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// Layer norm over the last dimension with `weight` and `bias` `(D,)` (biased variance).
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    centred
        .broadcast_div(&(var + eps)?.sqrt()?)?
        .broadcast_mul(weight)?
        .broadcast_add(bias)
}

/// Exact (erf) GELU.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.gelu_erf()
}

/// `softmax(scale q k^T) v` of `q` `(G, Nq, d)`, `k` `(G, Nk, d)`, `v` `(G, Nk, dv)`; keeps
/// the `(G, Nq, Nk)` probabilities for the backward.
pub fn attention(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Result<Tensor> {
    softmax(&(q.matmul(&k.t()?)? * scale)?)?.matmul(v)
}
