//! Fused CPU kernels of the GPCA positional term and gate (candle custom ops with a
//! backward), with composed candle versions for other devices and as the tests' reference.
//!
//! - [`curve_scores`]: `q[i, k] = v_i . (1, dx, dy, dx dy, dx^2, dy^2)` for every query `i`
//!   and key `k` of a token grid, computed on the fly. The composed form multiplies `v` into
//!   a `(6, N, N)` basis tensor and sums: six `N^2` temporaries forward and backward (67 MB
//!   per block at the paper's 1,672 tokens).
//! - [`gated_mix`]: `(1 - s) content + s positional` with the positional term broadcast over
//!   the heads/modes: one pass forward, one backward, instead of four broadcast ops and their
//!   reductions.

use crate::dispatch::{check_same_shape, ternary, unary, unpack_gradients};
use candle_core::{
    CpuStorage, CustomOp1, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType,
};

/// The six basis values `(1, dx, dy, dx dy, dx^2, dy^2)` of key offset `(dx, dy)` (patches):
/// a query's curve score is `v . curve_basis(dx, dy)`. The one definition of the learned
/// curve's polynomial (the kernels, the composed form and the curves drawn in Rerun).
pub fn curve_basis(dx: f64, dy: f64) -> [f64; 6] {
    [1.0, dx, dy, dx * dy, dx * dx, dy * dy]
}

/// `(dx, dy)` from query `i` to key `k` on a grid of `cols` columns, in patch units.
fn offset(i: usize, k: usize, cols: usize) -> (f64, f64) {
    (
        (k % cols) as f64 - (i % cols) as f64,
        (k / cols) as f64 - (i / cols) as f64,
    )
}

/// Relative basis `(6, N, N)`: `r[m][i][k]` for query `i` and key `k` on a `grid`.
pub fn relative_basis(grid: (usize, usize), dev: &candle_core::Device) -> Result<Tensor> {
    let n = grid.0 * grid.1;
    let mut r = vec![0f32; 6 * n * n];
    for i in 0..n {
        for k in 0..n {
            let (dx, dy) = offset(i, k, grid.1);
            for (m, v) in curve_basis(dx, dy).into_iter().enumerate() {
                r[(m * n + i) * n + k] = v as f32;
            }
        }
    }
    Tensor::from_vec(r, (6, n, n), dev)
}

/// Curve scores `(N, N)` of coefficients `v` `(N, 6)` on `grid` (rows, columns).
pub fn curve_scores(v: &Tensor, grid: (usize, usize)) -> Result<Tensor> {
    if !v.device().is_cpu() {
        return curve_scores_composed(v, grid);
    }
    v.contiguous()?.apply_op1(CurveScores { cols: grid.1 })
}

/// [`curve_scores`] from candle's basic ops (any device).
pub fn curve_scores_composed(v: &Tensor, grid: (usize, usize)) -> Result<Tensor> {
    let n = grid.0 * grid.1;
    let r = relative_basis(grid, v.device())?.to_dtype(v.dtype())?;
    v.t()?.reshape((6, n, 1))?.broadcast_mul(&r)?.sum(0)
}

/// `(1 - gate) content + gate positional` of content `(B, S, Nq, Nk)`, positional
/// `(P, Nq, Nk)` with `P` 1 or `B`, and `gate` `(1,)`.
pub fn gated_mix(content: &Tensor, positional: &Tensor, gate: &Tensor) -> Result<Tensor> {
    if !content.device().is_cpu() {
        return gated_mix_composed(content, positional, gate);
    }
    content
        .contiguous()?
        .apply_op3(&positional.contiguous()?, &gate.contiguous()?, GatedMix)
}

/// [`gated_mix`] from candle's basic ops (any device).
pub fn gated_mix_composed(content: &Tensor, positional: &Tensor, gate: &Tensor) -> Result<Tensor> {
    let keep = gate.affine(-1.0, 1.0)?;
    content
        .broadcast_mul(&keep)?
        .broadcast_add(&positional.unsqueeze(1)?.broadcast_mul(gate)?)
}

/// Curve scores of `v` `(N, 6)`, grid width `cols`.
struct CurveScores {
    cols: usize,
}

fn scores<T: WithDType>(v: &[T], cols: usize) -> Vec<T> {
    let n = v.len() / 6;
    let mut out = Vec::with_capacity(n * n);
    for (i, vi) in v.chunks_exact(6).enumerate() {
        let vi: Vec<f64> = vi.iter().map(|x| x.to_f64()).collect();
        for k in 0..n {
            let (dx, dy) = offset(i, k, cols);
            let b = curve_basis(dx, dy);
            out.push(T::from_f64((0..6).map(|m| vi[m] * b[m]).sum()));
        }
    }
    out
}

/// `dv[i, m] = sum_k g[i, k] basis_m(i, k)`.
fn scores_bwd<T: WithDType>(g: &[T], n: usize, cols: usize) -> Vec<T> {
    let mut dv = Vec::with_capacity(6 * n);
    for (i, row) in g.chunks_exact(n).enumerate() {
        let mut acc = [0f64; 6];
        for (k, gk) in row.iter().enumerate() {
            let (dx, dy) = offset(i, k, cols);
            let gk = gk.to_f64();
            for (a, b) in acc.iter_mut().zip(curve_basis(dx, dy)) {
                *a += gk * b;
            }
        }
        dv.extend(acc.map(T::from_f64));
    }
    dv
}

impl CustomOp1 for CurveScores {
    fn name(&self) -> &'static str {
        "fused-curve-scores"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let n = match l.dims() {
            &[n, 6] if n > 0 && n % self.cols == 0 => n,
            dims => candle_core::bail!("{op}: coefficients {dims:?} need (N, 6) on the grid"),
        };
        let cols = self.cols;
        Ok((unary!(op, s, l, |v| scores(v, cols)), Shape::from((n, n))))
    }

    fn bwd(&self, _v: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let op = CurveScoresBwd { cols: self.cols };
        Ok(Some(grad.contiguous()?.apply_op1_no_bwd(&op)?))
    }
}

/// The coefficient gradient `(N, 6)` of [`CurveScores`] from its output gradient `(N, N)`.
struct CurveScoresBwd {
    cols: usize,
}

impl CustomOp1 for CurveScoresBwd {
    fn name(&self) -> &'static str {
        "fused-curve-scores-bwd"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = l.dims()[0];
        let cols = self.cols;
        Ok((
            unary!(self.name(), s, l, |g| scores_bwd(g, n, cols)),
            Shape::from((n, 6)),
        ))
    }
}

/// Sizes of a gated mix: batch, heads/modes, elements per `(Nq, Nk)` map, positional maps.
#[derive(Debug, Clone, Copy)]
struct MixDims {
    b: usize,
    s: usize,
    map: usize,
    p: usize,
}

impl MixDims {
    fn of(content: &[usize], positional: &[usize], gate: &[usize]) -> Result<Self> {
        match (content, positional) {
            (&[b, s, nq, nk], &[p, pq, pk])
                if (p == 1 || p == b) && (pq, pk) == (nq, nk) && gate.iter().product::<usize>() == 1 =>
            {
                Ok(Self { b, s, map: nq * nk, p })
            }
            _ => candle_core::bail!(
                "fused-gated-mix: content {content:?}, positional {positional:?}, gate {gate:?} need (B, S, Nq, Nk), (1 or B, Nq, Nk), (1,)"
            ),
        }
    }

    /// Offset of the positional map that batch item `b` uses.
    fn pos(&self, b: usize) -> usize {
        if self.p == 1 {
            0
        } else {
            b * self.map
        }
    }
}

fn mix<T: WithDType>(content: &[T], pos: &[T], gate: T, d: MixDims) -> Vec<T> {
    let keep = T::one() - gate;
    let mut out = Vec::with_capacity(content.len());
    for b in 0..d.b {
        let p = &pos[d.pos(b)..][..d.map];
        for c in content[b * d.s * d.map..][..d.s * d.map].chunks_exact(d.map) {
            out.extend(c.iter().zip(p).map(|(&c, &p)| keep * c + gate * p));
        }
    }
    out
}

/// Gradients of content, positional and gate.
fn mix_bwd<T: WithDType>(
    content: &[T],
    pos: &[T],
    gate: T,
    grad: &[T],
    d: MixDims,
) -> (Vec<T>, Vec<T>, T) {
    let keep = T::one() - gate;
    let d_content = grad.iter().map(|&g| keep * g).collect();
    let mut d_pos = vec![T::zero(); d.p * d.map];
    let mut d_gate = 0f64;
    for b in 0..d.b {
        let off = d.pos(b);
        let (p, dp) = (&pos[off..][..d.map], &mut d_pos[off..][..d.map]);
        for s in 0..d.s {
            let base = (b * d.s + s) * d.map;
            let (g, c) = (&grad[base..][..d.map], &content[base..][..d.map]);
            let mut partial = T::zero();
            for e in 0..d.map {
                dp[e] += gate * g[e];
                partial += g[e] * (p[e] - c[e]);
            }
            d_gate += partial.to_f64();
        }
    }
    (d_content, d_pos, T::from_f64(d_gate))
}

/// The gated mixture of content and positional attention.
struct GatedMix;

/// The gradients of [`GatedMix`] by content, positional term and gate, packed one after
/// another, from `(content, positional, output gradient)` and the gate's value.
struct GatedMixBwd {
    gate: f64,
}

impl CustomOp3 for GatedMixBwd {
    fn name(&self) -> &'static str {
        "fused-gated-mix-bwd"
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
        let d = MixDims::of(l1.dims(), l2.dims(), &[1])?;
        check_same_shape(self.name(), l1, l3)?;
        let gate = self.gate;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |c, p, g| {
            let (mut packed, d_pos, d_gate) = mix_bwd(c, p, WithDType::from_f64(gate), g, d);
            packed.extend(d_pos);
            packed.push(d_gate);
            packed
        });
        Ok((
            out,
            Shape::from(l1.shape().elem_count() + l2.shape().elem_count() + 1),
        ))
    }
}

impl CustomOp3 for GatedMix {
    fn name(&self) -> &'static str {
        "fused-gated-mix"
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
        let d = MixDims::of(l1.dims(), l2.dims(), l3.dims())?;
        let out = ternary!(op, (s1, l1), (s2, l2), (s3, l3), |c, p, g| mix(
            c, p, g[0], d
        ));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        content: &Tensor,
        pos: &Tensor,
        gate: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let op = GatedMixBwd {
            gate: gate.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?[0],
        };
        let packed =
            content
                .contiguous()?
                .apply_op3_no_bwd(&pos.contiguous()?, &grad.contiguous()?, &op)?;
        let mut grads = unpack_gradients(&packed, &[content, pos, gate])?.into_iter();
        Ok((
            grads.next().flatten(),
            grads.next().flatten(),
            grads.next().flatten(),
        ))
    }
}
