//! Multi-head self-attention `softmax(q k^T / sqrt(d_h)) v` read straight from the packed
//! `qkv` projection `(B, N, 3 D)` and written with the heads merged, `(B, N, D)`: one candle
//! custom op with a backward (CPU, f32 and f64).
//!
//! Per image and head the kernel multiplies strided views of the packed tensor with GEMM into
//! an `N x N` scratch buffer (cache-resident at ViT token counts), so no `(B heads, N, N)`
//! attention tensor is ever allocated, forward or backward, and no head split, transpose or
//! merge copy is a graph node. The backward recomputes each head's probabilities (the
//! memory-efficient form; introspection uses the composed attention, which keeps them). On
//! other devices [`self_attention`] runs [`self_attention_composed`].

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor, WithDType};

use crate::dispatch::{binary, unary, Real};
use crate::gemm_into::{matmul_into_view, MatMut, MatRef};
use crate::softmax::{softmax_bwd_in_place, softmax_composed, softmax_in_place};

/// Self-attention of packed `qkv` `(B, N, 3 D)` (`q`, `k`, `v` each `heads` heads of
/// `D / heads` channels, in that order) to `(B, N, D)`.
pub fn self_attention(qkv: &Tensor, heads: usize) -> Result<Tensor> {
    if !qkv.device().is_cpu() {
        return self_attention_composed(qkv, heads);
    }
    qkv.contiguous()?.apply_op1(PackedAttention { heads })
}

/// [`self_attention`] from candle's ops (any device): split the heads, the composed attention
/// core ([`attention_composed`]), merge the heads.
pub fn self_attention_composed(qkv: &Tensor, heads: usize) -> Result<Tensor> {
    let (b, n, d3) = qkv.dims3()?;
    let (d, hd) = head_dims(d3, heads)?;
    let qkv = qkv
        .reshape((b, n, 3, heads, hd))?
        .permute((2, 0, 3, 1, 4))?;
    let part = |i: usize| qkv.get(i)?.reshape((b * heads, n, hd));
    let out = attention_composed(&part(0)?, &part(1)?, &part(2)?, scale(hd))?;
    out.reshape((b, heads, n, hd))?
        .transpose(1, 2)?
        .reshape((b, n, d))
}

/// Model width `D` and head width of a packed width `3 D`, or an error.
fn head_dims(d3: usize, heads: usize) -> Result<(usize, usize)> {
    if heads == 0 || !d3.is_multiple_of(3 * heads) {
        candle_core::bail!("self-attention: packed width {d3} is not 3 x {heads} heads");
    }
    Ok((d3 / 3, d3 / (3 * heads)))
}

/// The score scale `1 / sqrt(head width)`.
fn scale(hd: usize) -> f64 {
    1.0 / (hd as f64).sqrt()
}

/// The forward op.
#[derive(Clone, Copy)]
struct PackedAttention {
    heads: usize,
}

/// The backward op: `(qkv, grad)` to the gradient of `qkv`.
struct PackedAttentionBwd {
    heads: usize,
}

/// Sizes of one packed attention: batch, tokens, width, head width.
#[derive(Clone, Copy)]
struct Sizes {
    b: usize,
    n: usize,
    d: usize,
    hd: usize,
}

impl Sizes {
    fn of(l: &Layout, heads: usize) -> Result<Self> {
        match l.dims() {
            &[b, n, d3] if n > 0 => {
                let (d, hd) = head_dims(d3, heads)?;
                Ok(Self { b, n, d, hd })
            }
            other => candle_core::bail!("self-attention: qkv {other:?} is not (B, N, 3 D)"),
        }
    }

    /// Head `h` of part `part` (0 q, 1 k, 2 v) of one image's packed rows, as an `N x hd` view.
    fn view<'a, T>(&self, image: &'a [T], part: usize, h: usize) -> Result<MatRef<'a, T>> {
        MatRef::strided(
            &image[part * self.d + h * self.hd..],
            self.n,
            self.hd,
            3 * self.d,
        )
    }
}

/// The probabilities `softmax(scale q k^T)` of one head into `p` (`N x N`).
fn head_probabilities<T: WithDType + Real>(
    s: &Sizes,
    image: &[T],
    h: usize,
    p: &mut [T],
) -> Result<()> {
    let (q, k) = (s.view(image, 0, h)?, s.view(image, 1, h)?);
    let scale = <T as WithDType>::from_f64(scale(s.hd));
    matmul_into_view(MatMut::strided(p, s.n, s.n, s.n)?, q, k.t(), scale, false)?;
    p.chunks_exact_mut(s.n).for_each(softmax_in_place);
    Ok(())
}

fn forward<T: WithDType + Real>(s: &Sizes, qkv: &[T]) -> Result<Vec<T>> {
    let (n, d, hd) = (s.n, s.d, s.hd);
    let mut out = vec![T::zero(); s.b * n * d];
    let mut p = vec![T::zero(); n * n];
    for (image, dst) in qkv.chunks_exact(n * 3 * d).zip(out.chunks_exact_mut(n * d)) {
        for h in 0..d / hd {
            head_probabilities(s, image, h, &mut p)?;
            let v = s.view(image, 2, h)?;
            let o = MatMut::strided(&mut dst[h * hd..], n, hd, d)?;
            matmul_into_view(o, MatRef::new(&p, n, n)?, v, T::one(), false)?;
        }
    }
    Ok(out)
}

/// `dv = P^T g`, `dS = softmax'(P) (g v^T)`, `dq = scale dS k`, `dk = scale dS^T q` per head.
fn backward<T: WithDType + Real>(s: &Sizes, qkv: &[T], grad: &[T]) -> Result<Vec<T>> {
    let (n, d, hd) = (s.n, s.d, s.hd);
    let scale = <T as WithDType>::from_f64(scale(hd));
    let mut dqkv = vec![T::zero(); qkv.len()];
    let (mut p, mut dp) = (vec![T::zero(); n * n], vec![T::zero(); n * n]);
    let images = qkv
        .chunks_exact(n * 3 * d)
        .zip(grad.chunks_exact(n * d))
        .zip(dqkv.chunks_exact_mut(n * 3 * d));
    for ((image, g), dimage) in images {
        for h in 0..d / hd {
            head_probabilities(s, image, h, &mut p)?;
            let (q, k, v) = (
                s.view(image, 0, h)?,
                s.view(image, 1, h)?,
                s.view(image, 2, h)?,
            );
            let gh = MatRef::strided(&g[h * hd..], n, hd, d)?;
            let pm = MatRef::new(&p, n, n)?;
            let dv = MatMut::strided(&mut dimage[2 * d + h * hd..], n, hd, 3 * d)?;
            matmul_into_view(dv, pm.t(), gh, T::one(), false)?;
            matmul_into_view(
                MatMut::strided(&mut dp, n, n, n)?,
                gh,
                v.t(),
                T::one(),
                false,
            )?;
            for (pr, dr) in p.chunks_exact(n).zip(dp.chunks_exact_mut(n)) {
                softmax_bwd_in_place(pr, dr);
            }
            let ds = MatRef::new(&dp, n, n)?;
            let dq = MatMut::strided(&mut dimage[h * hd..], n, hd, 3 * d)?;
            matmul_into_view(dq, ds, k, scale, false)?;
            let dk = MatMut::strided(&mut dimage[d + h * hd..], n, hd, 3 * d)?;
            matmul_into_view(dk, ds.t(), q, scale, false)?;
        }
    }
    Ok(dqkv)
}

impl CustomOp1 for PackedAttention {
    fn name(&self) -> &'static str {
        "packed-self-attention"
    }

    fn cpu_fwd(&self, st: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let s = Sizes::of(l, self.heads)?;
        let out = unary!(op, st, l, |x| forward(&s, x)?);
        Ok((out, Shape::from((s.b, s.n, s.d))))
    }

    fn bwd(&self, qkv: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        let bwd = PackedAttentionBwd { heads: self.heads };
        Ok(Some(qkv.apply_op2_no_bwd(&grad.contiguous()?, &bwd)?))
    }
}

impl CustomOp2 for PackedAttentionBwd {
    fn name(&self) -> &'static str {
        "packed-self-attention-bwd"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let op = self.name();
        let s = Sizes::of(l1, self.heads)?;
        if l2.dims() != [s.b, s.n, s.d] {
            candle_core::bail!(
                "{op}: gradient {:?} does not fit qkv {:?}",
                l2.dims(),
                l1.dims()
            );
        }
        let out = binary!(op, (s1, l1), (s2, l2), |x, g| backward(&s, x, g)?);
        Ok((out, l1.shape().clone()))
    }
}

/// `softmax(scale q k^T) v` of `q` `(G, Nq, d)`, `k` `(G, Nk, d)`, `v` `(G, Nk, dv)` from
/// candle's ops (any device); keeps the `(G, Nq, Nk)` probabilities for the backward, which
/// introspection reads.
pub fn attention_composed(q: &Tensor, k: &Tensor, v: &Tensor, scale: f64) -> Result<Tensor> {
    softmax_composed(&(q.matmul(&k.t()?)? * scale)?)?.matmul(v)
}
