//! Fused CPU kernels (candle custom ops with a backward) for the hot elementwise paths of a
//! training step: softmax over the last dimension, layer norm and exact GELU (the attention
//! core is [`crate::packed_attention`]).
//!
//! Composed from candle's basic ops, each of these makes several full passes and
//! allocations forward and about twice as many backward (broadcasts, their reductions);
//! here each is one pass forward and one (two for layer norm) backward. The backward
//! kernels are themselves forward-only custom ops, so second derivatives are not available.
//! f32 and f64 on the CPU; other dtypes are an error naming the op. On other devices (CUDA)
//! each function runs its [`crate::composed`] counterpart instead.

use std::ops::{Add, AddAssign, Div, Mul, Sub};

use candle_core::{CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor};

/// Element types the kernels run on (f32 and f64).
pub(crate) trait Real:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + AddAssign
{
    const ZERO: Self;
    fn from_f64(v: f64) -> Self;
    fn exp(self) -> Self;
    fn sqrt(self) -> Self;
    fn erf(self) -> Self;
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v as f32
    }
    #[inline(always)]
    fn exp(self) -> Self {
        crate::fast_math::exp(self)
    }
    fn sqrt(self) -> Self {
        f32::sqrt(self)
    }
    #[inline(always)]
    fn erf(self) -> Self {
        crate::fast_math::erf(self)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    fn from_f64(v: f64) -> Self {
        v
    }
    fn exp(self) -> Self {
        f64::exp(self)
    }
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    fn erf(self) -> Self {
        candle_core::cpu::erf::erf_f64(self)
    }
}

/// The contiguous elements of a custom op's storage `v` under `layout`, or an error naming
/// the op (shared by every custom op of chi's crates).
pub fn contiguous_elements<'a, T>(v: &'a [T], layout: &Layout, op: &str) -> Result<&'a [T]> {
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&v[start..end]),
        None => candle_core::bail!("{op}: input must be contiguous"),
    }
}

/// The elements of `t` (detached, flattened) as a vector, for a custom op's backward.
pub fn detached_values<T: candle_core::WithDType>(t: &Tensor) -> Result<Vec<T>> {
    t.detach().flatten_all()?.to_vec1::<T>()
}

/// Length of the last dimension (the row length of the kernels).
fn row_len(layout: &Layout, op: &str) -> Result<usize> {
    match layout.dims().last() {
        Some(&d) if d > 0 => Ok(d),
        _ => candle_core::bail!("{op}: need a non-empty last dimension"),
    }
}

/// Applies a kernel to one f32 or f64 storage: `$body` (a `Vec` of the input's float type,
/// written once for both types) becomes the output storage. Shared by chi's custom ops.
macro_rules! unary {
    ($op:expr, $s:expr, $l:expr, |$x:ident| $body:expr) => {
        match $s {
            candle_core::CpuStorage::F32(v) => {
                let $x = $crate::fused::contiguous_elements(v, $l, $op)?;
                candle_core::CpuStorage::F32($body)
            }
            candle_core::CpuStorage::F64(v) => {
                let $x = $crate::fused::contiguous_elements(v, $l, $op)?;
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: f32 or f64 input needed", $op),
        }
    };
}

/// Applies a kernel to two storages of the same float dtype.
macro_rules! binary {
    ($op:expr, ($s1:expr, $l1:expr), ($s2:expr, $l2:expr), |$a:ident, $b:ident| $body:expr) => {
        match ($s1, $s2) {
            (candle_core::CpuStorage::F32(a), candle_core::CpuStorage::F32(b)) => {
                let ($a, $b) = (
                    $crate::fused::contiguous_elements(a, $l1, $op)?,
                    $crate::fused::contiguous_elements(b, $l2, $op)?,
                );
                candle_core::CpuStorage::F32($body)
            }
            (candle_core::CpuStorage::F64(a), candle_core::CpuStorage::F64(b)) => {
                let ($a, $b) = (
                    $crate::fused::contiguous_elements(a, $l1, $op)?,
                    $crate::fused::contiguous_elements(b, $l2, $op)?,
                );
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: inputs need one float dtype (f32 or f64)", $op),
        }
    };
}

/// Applies a kernel to three storages of the same float dtype.
macro_rules! ternary {
    ($op:expr, ($s1:expr, $l1:expr), ($s2:expr, $l2:expr), ($s3:expr, $l3:expr), |$a:ident, $b:ident, $c:ident| $body:expr) => {
        match ($s1, $s2, $s3) {
            (
                candle_core::CpuStorage::F32(a),
                candle_core::CpuStorage::F32(b),
                candle_core::CpuStorage::F32(c),
            ) => {
                let ($a, $b, $c) = (
                    $crate::fused::contiguous_elements(a, $l1, $op)?,
                    $crate::fused::contiguous_elements(b, $l2, $op)?,
                    $crate::fused::contiguous_elements(c, $l3, $op)?,
                );
                candle_core::CpuStorage::F32($body)
            }
            (
                candle_core::CpuStorage::F64(a),
                candle_core::CpuStorage::F64(b),
                candle_core::CpuStorage::F64(c),
            ) => {
                let ($a, $b, $c) = (
                    $crate::fused::contiguous_elements(a, $l1, $op)?,
                    $crate::fused::contiguous_elements(b, $l2, $op)?,
                    $crate::fused::contiguous_elements(c, $l3, $op)?,
                );
                candle_core::CpuStorage::F64($body)
            }
            _ => candle_core::bail!("{}: inputs need one float dtype (f32 or f64)", $op),
        }
    };
}

pub(crate) use {binary, ternary, unary};

/// Errors unless the parameter `what` of `op` (layout `p`) is a vector of `len` elements, the
/// length that the input of layout `x` asks for.
pub(crate) fn check_vector(op: &str, what: &str, p: &Layout, len: usize, x: &Layout) -> Result<()> {
    if p.dims() != [len] {
        candle_core::bail!(
            "{op}: {what} {:?} must be ({len},) for input {:?}",
            p.dims(),
            x.dims()
        );
    }
    Ok(())
}

fn check_same_shape(op: &str, a: &Layout, b: &Layout) -> Result<()> {
    if a.dims() != b.dims() {
        candle_core::bail!("{op}: shapes {:?} and {:?} differ", a.dims(), b.dims());
    }
    Ok(())
}

// ---------------------------------------------------------------- softmax

/// Sum of a row in 8 independent lanes (so the loop vectorises), then across the lanes.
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

/// Softmax of one row, in place.
pub(crate) fn softmax_in_place<T: Real>(row: &mut [T]) {
    let max = row_max(row);
    row.iter_mut().for_each(|v| *v = (*v - max).exp());
    let inv = T::from_f64(1.0) / row_sum(row);
    row.iter_mut().for_each(|e| *e = *e * inv);
}

/// The gradient of a softmax row's input, `y (g - y . g)`, written over `g`.
pub(crate) fn softmax_bwd_in_place<T: Real>(y: &[T], g: &mut [T]) {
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
pub fn softmax_last_dim(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return crate::composed::softmax(x);
    }
    x.contiguous()?.apply_op1(Softmax)
}

// ---------------------------------------------------------------- layer norm

/// Mean and `1 / sqrt(var + eps)` of one row.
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

fn layer_norm_rows<T: Real>(x: &[T], w: &[T], b: &[T], eps: f64) -> Vec<T> {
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

/// `dx = rstd * (gw - mean(gw) - xhat * mean(gw * xhat))` with `gw = g * w`.
fn layer_norm_bwd_x<T: Real>(x: &[T], w: &[T], g: &[T], eps: f64) -> Vec<T> {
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

/// `[dw; db]` `(2, D)`: `dw = sum_rows g * xhat`, `db = sum_rows g`.
fn layer_norm_bwd_params<T: Real>(x: &[T], g: &[T], d: usize, eps: f64) -> Vec<T> {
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
        return crate::composed::layer_norm(x, weight, bias, eps);
    }
    x.contiguous()?.apply_op3(
        &weight.contiguous()?,
        &bias.contiguous()?,
        LayerNormOp { eps },
    )
}

// ---------------------------------------------------------------- GELU

const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

fn gelu_elems<T: Real>(x: &[T]) -> Vec<T> {
    let (half, r2) = (
        T::from_f64(0.5),
        T::from_f64(std::f64::consts::FRAC_1_SQRT_2),
    );
    x.iter()
        .map(|&v| half * v * (T::from_f64(1.0) + (v * r2).erf()))
        .collect()
}

/// `g * (Phi(x) + x phi(x))`.
fn gelu_bwd_elems<T: Real>(x: &[T], g: &[T]) -> Vec<T> {
    let (half, r2) = (
        T::from_f64(0.5),
        T::from_f64(std::f64::consts::FRAC_1_SQRT_2),
    );
    let c = T::from_f64(FRAC_1_SQRT_2PI);
    x.iter()
        .zip(g)
        .map(|(&v, &gi)| {
            let cdf = half * (T::from_f64(1.0) + (v * r2).erf());
            let pdf = c * (T::ZERO - half * v * v).exp();
            gi * (cdf + v * pdf)
        })
        .collect()
}

struct Gelu;
struct GeluBwd;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "fused-gelu"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        Ok((
            unary!(self.name(), s, l, |x| gelu_elems(x)),
            l.shape().clone(),
        ))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &GeluBwd)?))
    }
}

impl CustomOp2 for GeluBwd {
    fn name(&self) -> &'static str {
        "fused-gelu-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_same_shape(self.name(), l1, l2)?;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |x, g| gelu_bwd_elems(x, g));
        Ok((out, l1.shape().clone()))
    }
}

/// Exact (erf) GELU `x Phi(x)`, one pass forward and backward.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return crate::composed::gelu(x);
    }
    x.contiguous()?.apply_op1(Gelu)
}
