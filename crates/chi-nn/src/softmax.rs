//! Softmax over the last dimension: a fused CPU kernel (candle custom op with a backward;
//! one pass forward and one backward, where the composed form makes several passes and
//! allocations each way) and [`softmax_composed`], the same from candle's basic ops, which
//! other devices (CUDA) run and the tests compare against. The backward kernel is itself a
//! forward-only custom op, so second derivatives are not available.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, D};

use crate::dispatch::{binary, check_same_shape, row_len, unary, Real};

/// Sum of a row in 8 independent lanes (so the loop vectorises), then across the lanes.
#[inline(always)]
fn row_sum<T: Real>(row: &[T]) -> T {
    let mut lanes = [T::ZERO; 8];
    let chunks = row.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        lanes.iter_mut().zip(c).for_each(|(l, &v)| *l += v);
    }
    let mut sum = T::ZERO;
    lanes.iter().chain(rest).for_each(|&v| sum += v);
    sum
}

/// Maximum of a non-empty row, in 8 lanes like [`row_sum`].
#[inline(always)]
fn row_max<T: Real>(row: &[T]) -> T {
    let pick = |m: T, v: T| if v > m { v } else { m };
    let mut lanes = [row[0]; 8];
    let chunks = row.chunks_exact(8);
    let rest = chunks.remainder();
    for c in chunks {
        lanes.iter_mut().zip(c).for_each(|(l, &v)| *l = pick(*l, v));
    }
    lanes.iter().chain(rest).fold(row[0], |m, &v| pick(m, v))
}

crate::simd_kernel! {
    /// Softmax of one row, in place.
    pub(crate) fn softmax_in_place<T: Real>(row: &mut [T]) = softmax_row;
}

#[inline(always)]
fn softmax_row<T: Real>(row: &mut [T]) {
    let max = row_max(row);
    row.iter_mut().for_each(|v| *v = (*v - max).exp());
    let inv = T::from_f64(1.0) / row_sum(row);
    row.iter_mut().for_each(|e| *e = *e * inv);
}

crate::simd_kernel! {
    /// The gradient of a softmax row's input, `y (g - y . g)`, written over `g`.
    pub(crate) fn softmax_bwd_in_place<T: Real>(y: &[T], g: &mut [T]) = softmax_bwd_row;
}

#[inline(always)]
fn softmax_bwd_row<T: Real>(y: &[T], g: &mut [T]) {
    let mut dot = T::ZERO;
    for (&a, &b) in y.iter().zip(g.iter()) {
        dot += a * b;
    }
    g.iter_mut().zip(y).for_each(|(b, &a)| *b = a * (*b - dot));
}

fn softmax_rows<T: Real>(x: &[T], d: usize) -> Vec<T> {
    let mut out = x.to_vec();
    out.chunks_exact_mut(d).for_each(softmax_in_place);
    out
}

fn softmax_bwd_rows<T: Real>(y: &[T], g: &[T], d: usize) -> Vec<T> {
    let mut out = g.to_vec();
    for (yr, gr) in y.chunks_exact(d).zip(out.chunks_exact_mut(d)) {
        softmax_bwd_in_place(yr, gr);
    }
    out
}

struct Softmax;
struct SoftmaxBwd;

impl CustomOp1 for Softmax {
    fn name(&self) -> &'static str {
        "fused-softmax"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let d = row_len(l, self.name())?;
        Ok((
            unary!(self.name(), s, l, |x| softmax_rows(x, d)),
            l.shape().clone(),
        ))
    }
    fn bwd(&self, _arg: &Tensor, res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            res.apply_op2_no_bwd(&grad.contiguous()?, &SoftmaxBwd)?,
        ))
    }
}

impl CustomOp2 for SoftmaxBwd {
    fn name(&self) -> &'static str {
        "fused-softmax-bwd"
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
        let out = binary!(self.name(), (s1, l1), (s2, l2), |y, g| softmax_bwd_rows(
            y, g, d
        ));
        Ok((out, l1.shape().clone()))
    }
}

/// Softmax over the last dimension (numerically stable), one pass forward and backward.
pub fn softmax(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return softmax_composed(x);
    }
    x.contiguous()?.apply_op1(Softmax)
}

/// Numerically stable softmax over the last dimension.
pub fn softmax_composed(x: &Tensor) -> Result<Tensor> {
    let max = x.max_keepdim(D::Minus1)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// Additive bias that removes a key from a softmax (`exp(-1e4)` underflows to 0 in f32).
pub const MASK_BIAS: f64 = -1e4;

/// Converts a `{0, 1}` validity tensor into an additive softmax bias (`0` or [`MASK_BIAS`]).
pub fn mask_to_bias(valid: &Tensor) -> Result<Tensor> {
    (valid.to_dtype(candle_core::DType::F32)? - 1.0)? * -MASK_BIAS
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dispatch::{bits, test_values};

    /// The kernel the CPU's widest SIMD runs gives the portable build's bits (odd row lengths
    /// exercise the lane remainders).
    #[test]
    fn dispatched_rows_match_the_portable_build_bit_for_bit() {
        for d in [1, 7, 64, 197] {
            let x = test_values(3 * d, d as u64);
            let (mut fast, mut portable) = (x.clone(), x.clone());
            fast.chunks_exact_mut(d).for_each(softmax_in_place);
            portable.chunks_exact_mut(d).for_each(softmax_row);
            assert_eq!(bits(&fast), bits(&portable), "forward, d = {d}");
            let g = test_values(3 * d, 99);
            let (mut gf, mut gp) = (g.clone(), g);
            for ((y, a), b) in fast
                .chunks_exact(d)
                .zip(gf.chunks_exact_mut(d))
                .zip(gp.chunks_exact_mut(d))
            {
                softmax_bwd_in_place(y, a);
                softmax_bwd_row(y, b);
            }
            assert_eq!(bits(&gf), bits(&gp), "backward, d = {d}");
        }
    }
}
