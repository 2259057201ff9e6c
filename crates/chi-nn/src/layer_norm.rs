//! Layer norm over the last dimension: a fused CPU kernel (candle custom op; one pass
//! forward, two backward: input gradient; weight and bias gradients), [`layer_norm_composed`]
//! from candle's basic ops (other devices, and the tests' reference) and the learnable
//! [`LayerNorm`] layer.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Module, Result, Shape, Tensor, D};
use candle_nn::{Init, VarBuilder};

use crate::dispatch::{binary, check_same_shape, check_vector, row_len, ternary, Real};

/// Mean and `1 / sqrt(var + eps)` of one row.
#[inline(always)]
fn moments<T: Real>(row: &[T], eps: f64) -> (T, T) {
    let n = T::from_f64(row.len() as f64);
    let mut sum = T::ZERO;
    row.iter().for_each(|&v| sum += v);
    let mean = sum / n;
    let mut var = T::ZERO;
    row.iter().for_each(|&v| var += (v - mean) * (v - mean));
    let rstd = T::from_f64(1.0) / (var / n + T::from_f64(eps)).sqrt();
    (mean, rstd)
}

crate::simd_kernel! {
    /// Layer norm of every row of `x` (rows of `w.len()`).
    fn layer_norm_rows<T: Real>(x: &[T], w: &[T], b: &[T], eps: f64) -> Vec<T> = layer_norm_body;
}

#[inline(always)]
fn layer_norm_body<T: Real>(x: &[T], w: &[T], b: &[T], eps: f64) -> Vec<T> {
    let d = w.len();
    let mut out = Vec::with_capacity(x.len());
    for row in x.chunks_exact(d) {
        let (mean, rstd) = moments(row, eps);
        out.extend(
            row.iter()
                .zip(w.iter().zip(b))
                .map(|(&v, (&wi, &bi))| (v - mean) * rstd * wi + bi),
        );
    }
    out
}

crate::simd_kernel! {
    /// `dx = rstd * (gw - mean(gw) - xhat * mean(gw * xhat))` with `gw = g * w`.
    fn layer_norm_bwd_x<T: Real>(x: &[T], w: &[T], g: &[T], eps: f64) -> Vec<T> = bwd_x_body;
}

#[inline(always)]
fn bwd_x_body<T: Real>(x: &[T], w: &[T], g: &[T], eps: f64) -> Vec<T> {
    let d = w.len();
    let n = T::from_f64(d as f64);
    let mut out = Vec::with_capacity(x.len());
    for (row, gr) in x.chunks_exact(d).zip(g.chunks_exact(d)) {
        let (mean, rstd) = moments(row, eps);
        let (mut s1, mut s2) = (T::ZERO, T::ZERO);
        for i in 0..d {
            let gw = gr[i] * w[i];
            s1 += gw;
            s2 += gw * (row[i] - mean) * rstd;
        }
        let (m1, m2) = (s1 / n, s2 / n);
        out.extend((0..d).map(|i| rstd * (gr[i] * w[i] - m1 - (row[i] - mean) * rstd * m2)));
    }
    out
}

crate::simd_kernel! {
    /// `[dw; db]` `(2, D)`: `dw = sum_rows g * xhat`, `db = sum_rows g`.
    fn layer_norm_bwd_params<T: Real>(x: &[T], g: &[T], d: usize, eps: f64) -> Vec<T> =
        bwd_params_body;
}

#[inline(always)]
fn bwd_params_body<T: Real>(x: &[T], g: &[T], d: usize, eps: f64) -> Vec<T> {
    let mut out = vec![T::ZERO; 2 * d];
    let (dw, db) = out.split_at_mut(d);
    for (row, gr) in x.chunks_exact(d).zip(g.chunks_exact(d)) {
        let (mean, rstd) = moments(row, eps);
        for i in 0..d {
            dw[i] += gr[i] * (row[i] - mean) * rstd;
            db[i] += gr[i];
        }
    }
    out
}

struct LayerNormOp {
    eps: f64,
}
struct LayerNormBwdX {
    eps: f64,
}
struct LayerNormBwdParams {
    eps: f64,
}

fn check_params(op: &str, x: &Layout, w: &Layout, b: &Layout) -> Result<usize> {
    let d = row_len(x, op)?;
    check_vector(op, "weight", w, d, x)?;
    check_vector(op, "bias", b, d, x)?;
    Ok(d)
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "fused-layer-norm"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_params(self.name(), l1, l2, l3)?;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, w, b| {
            layer_norm_rows(x, w, b, self.eps)
        });
        Ok((out, l1.shape().clone()))
    }
    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let eps = self.eps;
        let dx = x.apply_op3_no_bwd(w, &grad, &LayerNormBwdX { eps })?;
        let params = x.apply_op2_no_bwd(&grad, &LayerNormBwdParams { eps })?;
        Ok((Some(dx), Some(params.get(0)?), Some(params.get(1)?)))
    }
}

impl CustomOp3 for LayerNormBwdX {
    fn name(&self) -> &'static str {
        "fused-layer-norm-bwd-x"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_same_shape(self.name(), l1, l3)?;
        check_params(self.name(), l1, l2, l2)?;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, w, g| {
            layer_norm_bwd_x(x, w, g, self.eps)
        });
        Ok((out, l1.shape().clone()))
    }
}

impl CustomOp2 for LayerNormBwdParams {
    fn name(&self) -> &'static str {
        "fused-layer-norm-bwd-params"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_same_shape(self.name(), l1, l2)?;
        let d = row_len(l1, self.name())?;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |x, g| {
            layer_norm_bwd_params(x, g, d, self.eps)
        });
        Ok((out, Shape::from((2, d))))
    }
}

/// Layer norm over the last dimension with `weight` and `bias` `(D,)`: one pass forward,
/// two backward (input gradient; weight and bias gradients).
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return layer_norm_composed(x, weight, bias, eps);
    }
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps },
    )
}

/// Layer norm over the last dimension with `weight` and `bias` `(D,)` (biased variance).
pub fn layer_norm_composed(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
    centred
        .broadcast_div(&(var + eps)?.sqrt()?)?
        .broadcast_mul(weight)?
        .broadcast_add(bias)
}

/// A learnable layer norm (`weight`, `bias`) using [`layer_norm`].
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// Creates `weight` (ones) and `bias` (zeros) of size `dim`.
    pub fn new(dim: usize, eps: f64, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            weight: vb.get_with_hints(dim, "weight", Init::Const(1.0))?,
            bias: vb.get_with_hints(dim, "bias", Init::Const(0.0))?,
            eps,
        })
    }
}

impl Module for LayerNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        layer_norm(x, &self.weight, &self.bias, self.eps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dispatch::{bits, test_values};

    /// The kernels the CPU's widest SIMD runs give the portable build's bits.
    #[test]
    fn dispatched_kernels_match_the_portable_build_bit_for_bit() {
        for d in [3, 64, 197] {
            let (x, g) = (test_values(5 * d, 1), test_values(5 * d, 2));
            let (w, b) = (test_values(d, 3), test_values(d, 4));
            assert_eq!(
                bits(&layer_norm_rows(&x, &w, &b, 1e-5)),
                bits(&layer_norm_body(&x, &w, &b, 1e-5))
            );
            assert_eq!(
                bits(&layer_norm_bwd_x(&x, &w, &g, 1e-5)),
                bits(&bwd_x_body(&x, &w, &g, 1e-5))
            );
            assert_eq!(
                bits(&layer_norm_bwd_params(&x, &g, d, 1e-5)),
                bits(&bwd_params_body(&x, &g, d, 1e-5))
            );
        }
    }
}
