//! Reductions with a valid (sub)gradient where candle's lack one: 3x3/stride-2 max pooling
//! (candle's `max_pool2d` has a backward only when kernel == stride) and the one-hot of the
//! smallest entry (exactly one per column at ties, unlike `min`'s backward).

use candle_core::{Result, Tensor};

/// One-hot `(B, s, N)` (constant, no gradient) of the smallest entry along dim 1 of
/// `(B, s, N)`; exactly one entry per column even at ties, so that selecting with it gives a
/// valid (sub)gradient where `min`'s backward would send the gradient to every tied entry.
pub fn argmin_onehot(x: &Tensor) -> Result<Tensor> {
    let s = x.dim(1)?;
    let best = x.detach().argmin_keepdim(1)?;
    let modes = Tensor::arange(0u32, s as u32, x.device())?.reshape((1, s, 1))?;
    modes.broadcast_eq(&best)?.to_dtype(x.dtype())
}

/// Max along one spatial dim over windows of 3 with stride 2 and padding 1 (zero padding,
/// valid for non-negative inputs such as ReLU outputs).
fn max3_stride2(x: &Tensor, dim: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    if n == 0 {
        candle_core::bail!("max_pool3x3_s2: empty dimension {dim}");
    }
    let padded = x.pad_with_zeros(dim, 1, 1)?;
    let n_out = (n - 1) / 2 + 1;
    let dev = x.device();
    let mut out: Option<Tensor> = None;
    for offset in 0..3u32 {
        let idx: Vec<u32> = (0..n_out as u32).map(|o| 2 * o + offset).collect();
        let sel = padded.index_select(&Tensor::new(idx, dev)?, dim)?;
        out = Some(match out {
            None => sel,
            Some(prev) => prev.maximum(&sel)?,
        });
    }
    out.ok_or_else(|| candle_core::Error::Msg("empty pool window".into()))
}

/// 3x3 max pooling with stride 2 and padding 1 on non-negative NCHW input, with a backward
/// pass (candle's `max_pool2d` has one only when kernel == stride).
pub fn max_pool3x3_s2(x: &Tensor) -> Result<Tensor> {
    max3_stride2(&max3_stride2(x, 2)?, 3)
}
