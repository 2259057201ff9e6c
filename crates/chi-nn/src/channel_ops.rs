//! Per-channel layers with fused CPU kernels (candle custom ops with a backward): a bias added
//! along one axis ([`add_bias`]), the linear layer ([`Linear`]: GEMM with the bias fused) and
//! group normalisation ([`GroupNorm`]).
//!
//! Composed from candle's ops, a bias add is a broadcast whose backward sums the gradient over
//! every other axis with candle's generic strided reduction (a divide and a modulo per element
//! and reduced axis), and a group norm is about ten full passes forward and twice as many
//! backward. Here a bias add is one pass each way, a group norm one pass forward and two
//! backward (input; weight and bias). The backward kernels are forward-only custom ops, so
//! second derivatives are not available. f32 and f64 on the CPU; on other devices (CUDA) the
//! functions run candle's composed ops (`broadcast_add`, `candle_nn::GroupNorm`), which are also
//! the tests' reference.

use candle_core::{
    CpuStorage, CustomOp1, CustomOp2, CustomOp3, Layout, Module, Result, Shape, Tensor, WithDType,
};
use candle_nn::VarBuilder;

use crate::biased_layer::{self, BiasedLayer};
use crate::dispatch::{binary, check_vector, if_tracked, ternary, unary};
use crate::gemm_into::{matmul_into, matmul_into_view, MatMut, MatRef};

/// `dims` split at `axis` into (outer, channels, inner) element counts.
fn split_at_axis(dims: &[usize], axis: usize, op: &str) -> Result<(usize, usize, usize)> {
    if axis >= dims.len() {
        candle_core::bail!("{op}: axis {axis} out of range for shape {dims:?}");
    }
    Ok((
        dims[..axis].iter().product(),
        dims[axis],
        dims[axis + 1..].iter().product(),
    ))
}

// ---------------------------------------------------------------- bias

/// `x + bias` with `bias` `(C,)` along `axis` of `x`.
struct AddBias {
    axis: usize,
}

/// Sum of a tensor over every axis but `axis` (the gradient of a bias).
struct ChannelSum {
    axis: usize,
}

fn add_bias_elems<T: WithDType>(x: &[T], b: &[T], inner: usize) -> Vec<T> {
    let c = b.len();
    let mut out = Vec::with_capacity(x.len());
    if inner == 1 {
        for row in x.chunks_exact(c) {
            out.extend(row.iter().zip(b).map(|(&v, &bias)| v + bias));
        }
    } else {
        for (k, block) in x.chunks_exact(inner).enumerate() {
            let bias = b[k % c];
            out.extend(block.iter().map(|&v| v + bias));
        }
    }
    out
}

fn channel_sum_elems<T: WithDType>(g: &[T], c: usize, inner: usize) -> Vec<T> {
    let mut out = vec![T::zero(); c];
    if inner == 1 {
        for row in g.chunks_exact(c) {
            out.iter_mut().zip(row).for_each(|(o, &v)| *o += v);
        }
    } else {
        for (k, block) in g.chunks_exact(inner).enumerate() {
            let mut s = T::zero();
            block.iter().for_each(|&v| s += v);
            out[k % c] += s;
        }
    }
    out
}

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "fused-add-bias"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (_, c, inner) = split_at_axis(l1.dims(), self.axis, op)?;
        check_vector(op, "bias", l2, c, l1)?;
        let out = binary!(op, (s1, l1), (s2, l2), |x, b| add_bias_elems(x, b, inner));
        Ok((out, l1.shape().clone()))
    }
    fn bwd(
        &self,
        _x: &Tensor,
        _b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let db = grad
            .contiguous()?
            .apply_op1_no_bwd(&ChannelSum { axis: self.axis })?;
        Ok((Some(grad.clone()), Some(db)))
    }
}

impl CustomOp1 for ChannelSum {
    fn name(&self) -> &'static str {
        "fused-channel-sum"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (_, c, inner) = split_at_axis(l.dims(), self.axis, op)?;
        let out = unary!(op, s, l, |g| channel_sum_elems(g, c, inner));
        Ok((out, Shape::from(c)))
    }
}

/// `x + bias`, with `bias` `(C,)` broadcast along every axis of `x` but `axis` (of size `C`).
pub fn add_bias(x: &Tensor, bias: &Tensor, axis: usize) -> Result<Tensor> {
    if !x.device().is_cpu() {
        let mut dims = vec![1; x.rank()];
        if axis < dims.len() {
            dims[axis] = bias.elem_count();
        }
        return x.broadcast_add(&bias.reshape(dims)?);
    }
    x.contiguous()?
        .apply_op2(&bias.contiguous()?, AddBias { axis })
}

/// A linear layer `x W^T + b` over the last axis, the same variables (`weight` `(out, in)`,
/// `bias` `(out,)`) as `candle_nn::linear`. On the CPU it is one fused op: the
/// GEMM starts from the bias and writes its own output, and the backward gives the input,
/// weight and bias gradients from two GEMMs, instead of candle's reshape, transpose, matmul,
/// reshape and broadcast add, each a graph node with a full-size gradient in the backward.
#[derive(Debug, Clone)]
pub struct Linear {
    composed: candle_nn::Linear,
}

impl Linear {
    /// Wraps a candle linear layer (its variables).
    pub fn from_candle(layer: candle_nn::Linear) -> Self {
        Self { composed: layer }
    }

    /// candle's composed layer on the same variables (the reference, and the non-CPU path).
    pub fn composed(&self) -> &candle_nn::Linear {
        &self.composed
    }
}

/// A [`Linear`] layer with variables `vb.weight` `(out, in)` and `vb.bias` `(out,)`, initialised
/// as `candle_nn::linear`.
pub fn linear(c_in: usize, c_out: usize, vb: VarBuilder) -> Result<Linear> {
    Ok(Linear::from_candle(candle_nn::linear(c_in, c_out, vb)?))
}

impl Module for Linear {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if !x.device().is_cpu() {
            return self.composed.forward(x);
        }
        biased_layer::apply(LinearOp, x, self.composed.weight(), self.composed.bias())
    }
}

/// `x W^T (+ b)` of `x` `(..., in)`, `W` `(out, in)`, `b` `(out,)`.
#[derive(Clone, Copy)]
struct LinearOp;

/// The input gradient `g W` of [`LinearOp`], from `(W, g)`.
struct LinearBwdInput;

/// The weight and bias gradients of [`LinearOp`] from `(x, g)`, as `(out, in + 1)`: `g^T x`
/// and, in the last column, the column sums of `g`.
struct LinearBwdParams;

/// Rows, inputs and outputs of a linear layer on `x` with weight `w`, or an error.
fn linear_dims(x: &Layout, w: &Layout) -> Result<(usize, usize, usize)> {
    match (x.dims().last(), w.dims()) {
        (Some(&i), &[o, wi]) if i == wi && i > 0 => Ok((x.shape().elem_count() / i, i, o)),
        _ => candle_core::bail!(
            "linear: input {:?} and weight {:?} do not fit",
            x.dims(),
            w.dims()
        ),
    }
}

/// Output shape: `x`'s with the last axis `out`.
fn with_last(x: &Layout, last: usize) -> Shape {
    let mut dims = x.dims().to_vec();
    if let Some(d) = dims.last_mut() {
        *d = last;
    }
    Shape::from(dims)
}

fn linear_forward<T: WithDType>(
    x: &[T],
    w: &[T],
    b: Option<&[T]>,
    (rows, i, o): (usize, usize, usize),
) -> Result<Vec<T>> {
    let mut out = match b {
        Some(b) => {
            let mut out = Vec::with_capacity(rows * o);
            (0..rows).for_each(|_| out.extend_from_slice(b));
            out
        }
        None => vec![T::zero(); rows * o],
    };
    matmul_into(
        &mut out,
        MatRef::new(x, rows, i)?,
        MatRef::new(w, o, i)?.t(),
        b.is_some(),
    )?;
    Ok(out)
}

impl BiasedLayer for LinearOp {
    const NAME: &'static str = "linear";

    fn output_shape(&self, x: &Layout, w: &Layout) -> Result<Shape> {
        Ok(with_last(x, linear_dims(x, w)?.2))
    }

    fn forward<T: WithDType>(
        &self,
        (x, xl): (&[T], &Layout),
        (w, wl): (&[T], &Layout),
        b: Option<&[T]>,
    ) -> Result<Vec<T>> {
        linear_forward(x, w, b, linear_dims(xl, wl)?)
    }

    fn gradients(&self, x: &Tensor, w: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Tensor)> {
        let grad = grad.contiguous()?;
        let dx = if_tracked(x, || w.apply_op2_no_bwd(&grad, &LinearBwdInput))?;
        Ok((dx, x.apply_op2_no_bwd(&grad, &LinearBwdParams)?))
    }
}

fn linear_bwd_input<T: WithDType>(w: &[T], g: &[T], o: usize, i: usize) -> Result<Vec<T>> {
    let rows = g.len() / o;
    let mut dx = vec![T::zero(); rows * i];
    matmul_into(
        &mut dx,
        MatRef::new(g, rows, o)?,
        MatRef::new(w, o, i)?,
        false,
    )?;
    Ok(dx)
}

/// `(out, in + 1)`: `g^T x` written straight into the first `in` columns, the column sums of
/// `g` into the last (the layout [`BiasedLayer::gradients`] asks for).
fn linear_bwd_params<T: WithDType>(x: &[T], g: &[T], i: usize, o: usize) -> Result<Vec<T>> {
    let rows = x.len() / i;
    let mut out = vec![T::zero(); o * (i + 1)];
    let dw = MatMut::strided(&mut out, o, i, i + 1)?;
    matmul_into_view(
        dw,
        MatRef::new(g, rows, o)?.t(),
        MatRef::new(x, rows, i)?,
        T::one(),
        false,
    )?;
    for (row, db) in out.chunks_exact_mut(i + 1).zip(channel_sum_elems(g, o, 1)) {
        row[i] = db;
    }
    Ok(out)
}

impl CustomOp2 for LinearBwdInput {
    fn name(&self) -> &'static str {
        "linear-bwd-input"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (o, i) = l1.shape().dims2()?;
        if l2.dims().last() != Some(&o) {
            candle_core::bail!(
                "{op}: gradient {:?} does not fit weight {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let out = binary!(op, (s1, l1), (s2, l2), |w, g| linear_bwd_input(w, g, o, i)?);
        Ok((out, with_last(l2, i)))
    }
}

impl CustomOp2 for LinearBwdParams {
    fn name(&self) -> &'static str {
        "linear-bwd-params"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let (i, o) = match (l1.dims().last(), l2.dims().last()) {
            (Some(&i), Some(&o))
                if l1.dims()[..l1.dims().len() - 1] == l2.dims()[..l2.dims().len() - 1] =>
            {
                (i, o)
            }
            _ => candle_core::bail!(
                "{op}: input {:?} and gradient {:?} do not fit",
                l1.dims(),
                l2.dims()
            ),
        };
        let out = binary!(op, (s1, l1), (s2, l2), |x, g| linear_bwd_params(
            x, g, i, o
        )?);
        Ok((out, Shape::from((o, i + 1))))
    }
}

// ---------------------------------------------------------------- group norm

/// Mean and `1 / sqrt(var + eps)` (biased variance) of one group's elements.
/// Accumulates in f64: a group holds up to `C / groups * H * W` elements.
#[inline(always)]
fn group_moments<T: WithDType>(x: &[T], eps: f64) -> (T, T) {
    let n = x.len() as f64;
    let mean = x.iter().map(|v| v.to_f64()).sum::<f64>() / n;
    let var = x.iter().map(|v| (v.to_f64() - mean).powi(2)).sum::<f64>() / n;
    (T::from_f64(mean), T::from_f64(1.0 / (var + eps).sqrt()))
}

/// How a group norm input splits: channels per group, elements per channel.
#[derive(Clone, Copy)]
struct Groups {
    per_group: usize,
    inner: usize,
}

impl Groups {
    fn of(dims: &[usize], groups: usize, op: &str) -> Result<Self> {
        if dims.len() < 3 || groups == 0 || !dims[1].is_multiple_of(groups) {
            candle_core::bail!(
                "{op}: input {dims:?} needs rank >= 3 and channels divisible by {groups} groups"
            );
        }
        Ok(Self {
            per_group: dims[1] / groups,
            inner: dims[2..].iter().product(),
        })
    }

    fn group_len(&self) -> usize {
        self.per_group * self.inner
    }
}

crate::simd_kernel! {
    /// Group norm of `x` with per-channel weight and bias.
    fn group_norm_elems<T: WithDType>(x: &[T], w: &[T], b: &[T], g: Groups, eps: f64) -> Vec<T> =
        group_norm_body;
}

#[inline(always)]
fn group_norm_body<T: WithDType>(x: &[T], w: &[T], b: &[T], g: Groups, eps: f64) -> Vec<T> {
    let mut out = Vec::with_capacity(x.len());
    let c = w.len();
    for (k, group) in x.chunks_exact(g.group_len()).enumerate() {
        let (mean, rstd) = group_moments(group, eps);
        for (j, channel) in group.chunks_exact(g.inner).enumerate() {
            let ch = (k * g.per_group + j) % c;
            let (scale, shift) = (rstd * w[ch], b[ch] - mean * rstd * w[ch]);
            out.extend(channel.iter().map(|&v| v * scale + shift));
        }
    }
    out
}

crate::simd_kernel! {
    /// Input, weight and bias gradients in one buffer: `dx` (the input's shape) then `dw`,
    /// `db` (`C` each). Per group `dx = rstd (gw - mean(gw) - xhat mean(gw xhat))` with
    /// `gw = g w[c]`; `dw[c] = sum g xhat`, `db[c] = sum g` over the batch and the channel's
    /// elements.
    fn group_norm_bwd<T: WithDType>(x: &[T], w: &[T], gr: &[T], g: Groups, eps: f64) -> Vec<T> =
        group_norm_bwd_body;
}

#[inline(always)]
fn group_norm_bwd_body<T: WithDType>(x: &[T], w: &[T], gr: &[T], g: Groups, eps: f64) -> Vec<T> {
    let (c, len) = (w.len(), g.group_len());
    let mut out = vec![T::zero(); x.len() + 2 * c];
    let (dx, params) = out.split_at_mut(x.len());
    let n = T::from_f64(len as f64);
    let groups = x.chunks_exact(len).zip(gr.chunks_exact(len));
    for (k, ((group, grad), dxg)) in groups.zip(dx.chunks_exact_mut(len)).enumerate() {
        let (mean, rstd) = group_moments(group, eps);
        let (mut s1, mut s2) = (T::zero(), T::zero());
        let channels = group.chunks_exact(g.inner).zip(grad.chunks_exact(g.inner));
        for (j, (xc, gc)) in channels.clone().enumerate() {
            let ch = (k * g.per_group + j) % c;
            let (mut a, mut bsum) = (T::zero(), T::zero());
            for (&xv, &gv) in xc.iter().zip(gc) {
                a += gv;
                bsum += gv * (xv - mean);
            }
            params[ch] += bsum * rstd;
            params[c + ch] += a;
            s1 += a * w[ch];
            s2 += bsum * w[ch];
        }
        let (m1, m2) = (s1 / n, s2 * rstd / n);
        for (j, ((xc, gc), dc)) in channels.zip(dxg.chunks_exact_mut(g.inner)).enumerate() {
            let wc = w[(k * g.per_group + j) % c];
            for ((d, &xv), &gv) in dc.iter_mut().zip(xc).zip(gc) {
                *d = rstd * (gv * wc - m1 - (xv - mean) * rstd * m2);
            }
        }
    }
    out
}

/// Group norm of `(x, weight, bias)`.
struct GroupNormOp {
    groups: usize,
    eps: f64,
}
/// The gradients of the group norm, from `(x, weight, grad)`: see [`group_norm_bwd`].
struct GroupNormBwd {
    groups: usize,
    eps: f64,
}

fn check_channels(op: &str, x: &Layout, p: &Layout) -> Result<usize> {
    let c = x.dims()[1];
    check_vector(op, "parameter", p, c, x)?;
    Ok(c)
}

impl CustomOp3 for GroupNormOp {
    fn name(&self) -> &'static str {
        "fused-group-norm"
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
        let op = self.name();
        let g = Groups::of(l1.dims(), self.groups, op)?;
        check_channels(op, l1, l2)?;
        check_channels(op, l1, l3)?;
        let eps = self.eps;
        let out = ternary!(op, (s1, l1), (s2, l2), (s3, l3), |x, w, b| {
            group_norm_elems(x, w, b, g, eps)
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
        let (groups, eps) = (self.groups, self.eps);
        let all = x.apply_op3_no_bwd(w, &grad, &GroupNormBwd { groups, eps })?;
        let (n, c) = (x.elem_count(), w.elem_count());
        let dx = all.narrow(0, 0, n)?.reshape(x.dims())?;
        let params = all.narrow(0, n, 2 * c)?.reshape((2, c))?;
        Ok((Some(dx), Some(params.get(0)?), Some(params.get(1)?)))
    }
}

impl CustomOp3 for GroupNormBwd {
    fn name(&self) -> &'static str {
        "fused-group-norm-bwd"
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
        let op = self.name();
        let g = Groups::of(l1.dims(), self.groups, op)?;
        let c = check_channels(op, l1, l2)?;
        if l1.dims() != l3.dims() {
            candle_core::bail!(
                "{op}: input {:?} and gradient {:?} differ",
                l1.dims(),
                l3.dims()
            );
        }
        let eps = self.eps;
        let out = ternary!(op, (s1, l1), (s2, l2), (s3, l3), |x, w, gr| {
            group_norm_bwd(x, w, gr, g, eps)
        });
        Ok((out, Shape::from(l1.shape().elem_count() + 2 * c)))
    }
}

/// Group normalisation over `(B, C, ...)` input: `groups` groups of channels, then a
/// per-channel affine map; the same variables (`weight` ones, `bias` zeros) and the same
/// arithmetic (biased variance) as `candle_nn::group_norm`, which it runs on non-CPU devices.
#[derive(Debug, Clone)]
pub struct GroupNorm {
    composed: candle_nn::GroupNorm,
    weight: Tensor,
    bias: Tensor,
    groups: usize,
    eps: f64,
}

/// A [`GroupNorm`] with variables `vb.weight` and `vb.bias` `(channels,)`.
pub fn group_norm(groups: usize, channels: usize, eps: f64, vb: VarBuilder) -> Result<GroupNorm> {
    let weight = vb.get_with_hints(channels, "weight", candle_nn::Init::Const(1.))?;
    let bias = vb.get_with_hints(channels, "bias", candle_nn::Init::Const(0.))?;
    GroupNorm::new(weight, bias, groups, eps)
}

impl GroupNorm {
    /// A group norm with the given `(C,)` weight and bias; an error unless `groups` divides C.
    pub fn new(weight: Tensor, bias: Tensor, groups: usize, eps: f64) -> Result<Self> {
        let channels = weight.elem_count();
        let composed =
            candle_nn::GroupNorm::new(weight.clone(), bias.clone(), channels, groups, eps)?;
        Ok(Self {
            composed,
            weight,
            bias,
            groups,
            eps,
        })
    }

    /// candle's composed group norm on the same variables (the fused kernel's reference).
    pub fn composed(&self) -> &candle_nn::GroupNorm {
        &self.composed
    }
}

impl Module for GroupNorm {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        if !x.device().is_cpu() {
            return self.composed.forward(x);
        }
        let (groups, eps) = (self.groups, self.eps);
        x.contiguous()?.apply_op3(
            &self.weight.contiguous()?,
            &self.bias.contiguous()?,
            GroupNormOp { groups, eps },
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dispatch::{bits, test_values};

    /// The group norm kernels the CPU's widest SIMD runs give the portable build's bits.
    #[test]
    fn dispatched_group_norm_matches_the_portable_build_bit_for_bit() {
        // batch 2, 6 channels in 3 groups, 5x7 elements
        let g = Groups::of(&[2, 6, 5, 7], 3, "test").unwrap();
        let (x, gr) = (test_values(2 * 6 * 35, 7), test_values(2 * 6 * 35, 8));
        let (w, b) = (test_values(6, 9), test_values(6, 10));
        assert_eq!(
            bits(&group_norm_elems(&x, &w, &b, g, 1e-5)),
            bits(&group_norm_body(&x, &w, &b, g, 1e-5))
        );
        assert_eq!(
            bits(&group_norm_bwd(&x, &w, &gr, g, 1e-5)),
            bits(&group_norm_bwd_body(&x, &w, &gr, g, 1e-5))
        );
    }
}
