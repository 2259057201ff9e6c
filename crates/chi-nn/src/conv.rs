//! 2-D convolution as im2col + GEMM. Candle's CPU `conv2d` backward is about 10x its
//! forward; here, on the CPU, a convolution is one fused op (`ConvOp`): it unfolds each
//! image in blocks of output rows into a small reused column buffer (cache-sized,
//! [`BLOCK_ELEMS`]) and multiplies each block into the output, with the bias as the GEMM's
//! starting value; the backward recomputes the blocks for the kernel gradient and folds
//! `W^T g` back block by block for the input gradient. The `(N, C k k, Ho Wo)` columns never
//! exist whole, nor as a graph tensor (whose gradient candle would zero-fill and accumulate).
//! Other devices use `narrow`/`index_select`/`stack` ([`im2col_composed`]) and a matmul, and
//! fall back to candle's conv for very large unfolds.

use std::ops::Range;

use candle_core::{CpuStorage, CustomOp2, Layout, Module, Result, Shape, Tensor, WithDType};
use candle_nn::{Init, VarBuilder};

use crate::biased_layer::{self, BiasedLayer};
use crate::dispatch::{binary, if_tracked};
use crate::gemm_into::{matmul_into, matmul_into_view, MatMut, MatRef};

/// Elements of one block of unfolded columns (256 KiB of f32): the unfold and the GEMM work
/// through an image in blocks of output rows of about this size.
pub const BLOCK_ELEMS: usize = 1 << 16;

/// Largest unfold tensor (elements) of the composed path (other devices) before it falls back
/// to `Tensor::conv2d` (256 MiB of f32).
const MAX_UNFOLD: usize = 64 << 20;

/// Rows `start, start + stride, ...` (`len` of them) of dimension `dim`.
fn strided(x: &Tensor, dim: usize, start: usize, len: usize, stride: usize) -> Result<Tensor> {
    if stride == 1 {
        return x.narrow(dim, start, len);
    }
    let idx: Vec<u32> = (0..len).map(|i| (start + stride * i) as u32).collect();
    x.index_select(&Tensor::new(idx, x.device())?, dim)
}

/// Convolution of NCHW `x` with kernel `(O, C, kh, kw)` and optional `bias` `(O,)`, zero
/// padding `padding`, no groups or dilation. Same result as `x.conv2d(w, padding, stride, 1,
/// 1)` plus the bias.
pub fn conv2d(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    stride: usize,
    padding: usize,
) -> Result<Tensor> {
    let (_, c, h, wd) = x.dims4()?;
    let (_, ci, kh, kw) = w.dims4()?;
    if ci != c {
        candle_core::bail!("conv2d: input has {c} channels, kernel expects {ci}");
    }
    if stride == 0 || h + 2 * padding < kh || wd + 2 * padding < kw {
        candle_core::bail!(
            "conv2d: {h}x{wd} input too small for a {kh}x{kw} kernel (stride {stride})"
        );
    }
    let unfold = Im2Col {
        kh,
        kw,
        stride,
        padding,
    };
    if !x.device().is_cpu() {
        let (ho, wo) = unfold.out_size(h, wd);
        if x.dim(0)? * c * kh * kw * ho * wo > MAX_UNFOLD {
            let y = x.conv2d(w, padding, stride, 1, 1)?;
            return match bias {
                Some(b) => crate::channel_ops::add_bias(&y, b, 1),
                None => Ok(y),
            };
        }
        return conv2d_composed(x, w, bias, unfold);
    }
    biased_layer::apply(ConvOp { unfold }, x, w, bias)
}

/// [`conv2d`] from candle's basic ops (any device): [`im2col_composed`], a matmul, a bias add.
pub fn conv2d_composed(
    x: &Tensor,
    w: &Tensor,
    bias: Option<&Tensor>,
    unfold: Im2Col,
) -> Result<Tensor> {
    let (n, _, h, wd) = x.dims4()?;
    let (o, c, kh, kw) = w.dims4()?;
    let (ho, wo) = unfold.out_size(h, wd);
    let y = w
        .reshape((o, c * kh * kw))?
        .broadcast_matmul(&im2col_composed(x, unfold)?)?
        .reshape((n, o, ho, wo))?;
    match bias {
        Some(b) => y.broadcast_add(&b.reshape((1, o, 1, 1))?),
        None => Ok(y),
    }
}

/// The unfold of a `kh x kw` convolution with `stride` and zero `padding`: NCHW `x` to
/// `(N, C kh kw, Ho Wo)`, row `(c kh + dy) kw + dx`, column `oy Wo + ox` holding
/// `x[c, oy stride + dy - padding, ox stride + dx - padding]` (0 outside the image).
#[derive(Debug, Clone, Copy)]
pub struct Im2Col {
    /// Kernel rows.
    pub kh: usize,
    /// Kernel columns.
    pub kw: usize,
    /// Stride in both directions.
    pub stride: usize,
    /// Zero padding on every side.
    pub padding: usize,
}

impl Im2Col {
    /// Output size `(Ho, Wo)` of an `h x w` input.
    fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.padding - self.kh) / self.stride + 1,
            (w + 2 * self.padding - self.kw) / self.stride + 1,
        )
    }

    /// Calls `f(row, column, input, len)` for every run of in-image taps of one `(h, w)`
    /// plane whose output row lies in `rows`: unfold row `row = dy kw + dx`, columns
    /// `column..column + len` (relative to the block of output rows `rows`) reading inputs
    /// `input, input + stride, ...`. Runs come row by row, in order.
    fn for_each_run(
        &self,
        (h, w): (usize, usize),
        rows: Range<usize>,
        mut f: impl FnMut(usize, usize, usize, usize),
    ) {
        let (_, wo) = self.out_size(h, w);
        let (s, p) = (self.stride, self.padding);
        for dy in 0..self.kh {
            for dx in 0..self.kw {
                // ix = ox s + dx - p must lie in 0..w
                let ox_lo = p.saturating_sub(dx).div_ceil(s);
                let ox_hi = ((w + p).saturating_sub(dx + 1) / s + 1).min(wo);
                if ox_lo >= ox_hi || w + p < dx + 1 {
                    continue;
                }
                for oy in rows.clone() {
                    let iy = oy * s + dy;
                    if iy < p || iy - p >= h {
                        continue;
                    }
                    let input = (iy - p) * w + ox_lo * s + dx - p;
                    let column = (oy - rows.start) * wo + ox_lo;
                    f(dy * self.kw + dx, column, input, ox_hi - ox_lo);
                }
            }
        }
    }

    /// Blocks of output rows whose unfold of `taps` rows (all channels) holds about
    /// [`BLOCK_ELEMS`] elements, so that a block's columns stay in cache between the unfold
    /// and the GEMM.
    fn row_blocks(
        &self,
        taps: usize,
        (h, w): (usize, usize),
    ) -> impl Iterator<Item = Range<usize>> {
        let (ho, per_block) = (self.out_size(h, w).0, self.rows_per_block(taps, (h, w)));
        (0..ho)
            .step_by(per_block)
            .map(move |r| r..(r + per_block).min(ho))
    }

    /// Output rows per block of [`Im2Col::row_blocks`] (at least 1, at most all).
    fn rows_per_block(&self, taps: usize, (h, w): (usize, usize)) -> usize {
        let (ho, wo) = self.out_size(h, w);
        (BLOCK_ELEMS / (taps * wo).max(1)).clamp(1, ho.max(1))
    }

    /// A zeroed buffer for the largest block of [`Im2Col::row_blocks`].
    fn block_buffer<T: WithDType>(&self, taps: usize, plane: (usize, usize)) -> Vec<T> {
        vec![T::zero(); taps * self.rows_per_block(taps, plane) * self.out_size(plane.0, plane.1).1]
    }
    /// Writes the columns `(C kh kw, rows Wo)` of output rows `rows` of one `(C, h, w)`
    /// image into zeroed `out`.
    fn unfold_into<T: WithDType>(
        &self,
        x: &[T],
        (h, w): (usize, usize),
        rows: Range<usize>,
        out: &mut [T],
    ) {
        let (_, wo) = self.out_size(h, w);
        let (taps, cols, s) = (self.kh * self.kw, rows.len() * wo, self.stride);
        for (src, dst) in x.chunks_exact(h * w).zip(out.chunks_exact_mut(taps * cols)) {
            self.for_each_run((h, w), rows.clone(), |row, col, i, len| {
                let d = &mut dst[row * cols + col..][..len];
                if s == 1 {
                    d.copy_from_slice(&src[i..i + len]);
                } else {
                    d.iter_mut()
                        .zip(src[i..].iter().step_by(s))
                        .for_each(|(d, &v)| *d = v);
                }
            });
        }
    }

    /// Adds columns `g` `(C kh kw, rows Wo)` of output rows `rows` back into one `(C, h, w)`
    /// image `out`.
    fn fold_into<T: WithDType>(
        &self,
        g: &[T],
        (h, w): (usize, usize),
        rows: Range<usize>,
        out: &mut [T],
    ) {
        let (_, wo) = self.out_size(h, w);
        let (taps, cols, s) = (self.kh * self.kw, rows.len() * wo, self.stride);
        for (dst, src) in out.chunks_exact_mut(h * w).zip(g.chunks_exact(taps * cols)) {
            self.for_each_run((h, w), rows.clone(), |row, col, i, len| {
                let g = &src[row * cols + col..][..len];
                if s == 1 {
                    dst[i..i + len]
                        .iter_mut()
                        .zip(g)
                        .for_each(|(d, &v)| *d += v);
                } else {
                    dst[i..]
                        .iter_mut()
                        .step_by(s)
                        .zip(g)
                        .for_each(|(d, &v)| *d += v);
                }
            });
        }
    }
}

/// Sizes of one convolution: input `(N, C, H, W)`, output channels `O`, output `Ho x Wo`.
#[derive(Clone, Copy)]
struct ConvDims {
    n: usize,
    c: usize,
    h: usize,
    w: usize,
    o: usize,
    ho: usize,
    wo: usize,
}

impl ConvDims {
    /// Rows of the unfold (`C kh kw`).
    fn taps(&self, u: &Im2Col) -> usize {
        self.c * u.kh * u.kw
    }
}

/// The fused CPU convolution (`(x, w)` or `(x, w, bias)`), see the module docs.
#[derive(Clone, Copy)]
struct ConvOp {
    unfold: Im2Col,
}

/// The input gradient of [`ConvOp`] from `(w, grad)`: `fold(W^T g)` per image.
struct ConvBwdInput {
    dims: ConvDims,
    unfold: Im2Col,
}

/// The kernel and bias gradients of [`ConvOp`] from `(x, grad)`, as `(O, C kh kw + 1)`: the
/// kernel `sum_n g_n cols_n^T` and, in the last column, the bias `sum g`.
struct ConvBwdParams {
    dims: ConvDims,
    unfold: Im2Col,
}

impl ConvOp {
    fn dims(&self, x: &Layout, w: &Layout) -> Result<ConvDims> {
        let u = &self.unfold;
        match (x.dims(), w.dims()) {
            (&[n, c, h, wd], &[o, ci, kh, kw])
                if ci == c
                    && kh == u.kh
                    && kw == u.kw
                    && h + 2 * u.padding >= kh
                    && wd + 2 * u.padding >= kw =>
            {
                let (ho, wo) = u.out_size(h, wd);
                Ok(ConvDims {
                    n,
                    c,
                    h,
                    w: wd,
                    o,
                    ho,
                    wo,
                })
            }
            (xd, wd) => candle_core::bail!("conv: input {xd:?} and kernel {wd:?} do not fit"),
        }
    }

    fn convolve<T: WithDType>(
        &self,
        d: ConvDims,
        x: &[T],
        w: &[T],
        bias: Option<&[T]>,
    ) -> Result<Vec<T>> {
        let (taps, cols, plane) = (d.taps(&self.unfold), d.ho * d.wo, (d.h, d.w));
        let mut out = vec![T::zero(); d.n * d.o * cols];
        let mut buf = self.unfold.block_buffer(taps, plane);
        let wm = MatRef::new(w, d.o, taps)?;
        for (img, dst) in x
            .chunks_exact(d.c * d.h * d.w)
            .zip(out.chunks_exact_mut(d.o * cols))
        {
            if let Some(b) = bias {
                for (row, &bo) in dst.chunks_exact_mut(cols).zip(b) {
                    row.fill(bo);
                }
            }
            for rows in self.unfold.row_blocks(taps, plane) {
                let (start, bc) = (rows.start * d.wo, rows.len() * d.wo);
                let block = &mut buf[..taps * bc];
                block.fill(T::zero());
                self.unfold.unfold_into(img, plane, rows, block);
                let o = MatMut::strided(&mut dst[start..], d.o, bc, cols)?;
                matmul_into_view(
                    o,
                    wm,
                    MatRef::new(block, taps, bc)?,
                    T::one(),
                    bias.is_some(),
                )?;
            }
        }
        Ok(out)
    }
}

impl BiasedLayer for ConvOp {
    const NAME: &'static str = "conv";

    fn output_shape(&self, x: &Layout, w: &Layout) -> Result<Shape> {
        let d = self.dims(x, w)?;
        Ok(Shape::from((d.n, d.o, d.ho, d.wo)))
    }

    fn forward<T: WithDType>(
        &self,
        (x, xl): (&[T], &Layout),
        (w, wl): (&[T], &Layout),
        b: Option<&[T]>,
    ) -> Result<Vec<T>> {
        self.convolve(self.dims(xl, wl)?, x, w, b)
    }

    fn gradients(&self, x: &Tensor, w: &Tensor, grad: &Tensor) -> Result<(Option<Tensor>, Tensor)> {
        let (xd, wd) = (x.dims4()?, w.dims4()?);
        let (ho, wo) = self.unfold.out_size(xd.2, xd.3);
        let dims = ConvDims {
            n: xd.0,
            c: xd.1,
            h: xd.2,
            w: xd.3,
            o: wd.0,
            ho,
            wo,
        };
        let grad = grad.contiguous()?;
        let unfold = self.unfold;
        let dx = if_tracked(x, || {
            w.apply_op2_no_bwd(&grad, &ConvBwdInput { dims, unfold })
        })?;
        Ok((
            dx,
            x.apply_op2_no_bwd(&grad, &ConvBwdParams { dims, unfold })?,
        ))
    }
}

impl ConvBwdInput {
    fn run<T: WithDType>(&self, w: &[T], g: &[T]) -> Result<Vec<T>> {
        let d = self.dims;
        let (taps, cols, plane) = (d.taps(&self.unfold), d.ho * d.wo, (d.h, d.w));
        let mut dx = vec![T::zero(); d.n * d.c * d.h * d.w];
        let mut buf = self.unfold.block_buffer(taps, plane);
        let wt = MatRef::new(w, d.o, taps)?.t();
        for (gi, dxi) in g
            .chunks_exact(d.o * cols)
            .zip(dx.chunks_exact_mut(d.c * d.h * d.w))
        {
            for rows in self.unfold.row_blocks(taps, plane) {
                let (start, bc) = (rows.start * d.wo, rows.len() * d.wo);
                let block = &mut buf[..taps * bc];
                let gb = MatRef::strided(&gi[start..], d.o, bc, cols)?;
                matmul_into(block, wt, gb, false)?;
                self.unfold.fold_into(block, plane, rows, dxi);
            }
        }
        Ok(dx)
    }
}

impl CustomOp2 for ConvBwdInput {
    fn name(&self) -> &'static str {
        "conv-bwd-input"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = self.dims;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |w, g| self.run(w, g)?);
        Ok((out, Shape::from((d.n, d.c, d.h, d.w))))
    }
}

impl ConvBwdParams {
    fn run<T: WithDType>(&self, x: &[T], g: &[T]) -> Result<Vec<T>> {
        let d = self.dims;
        let (taps, cols, plane) = (d.taps(&self.unfold), d.ho * d.wo, (d.h, d.w));
        // (O, taps + 1): the kernel gradient, then the bias gradient in the last column
        let mut out = vec![T::zero(); d.o * (taps + 1)];
        let mut buf = self.unfold.block_buffer(taps, plane);
        let mut first = true;
        for (img, gi) in x
            .chunks_exact(d.c * d.h * d.w)
            .zip(g.chunks_exact(d.o * cols))
        {
            for rows in self.unfold.row_blocks(taps, plane) {
                let (start, bc) = (rows.start * d.wo, rows.len() * d.wo);
                let block = &mut buf[..taps * bc];
                block.fill(T::zero());
                self.unfold.unfold_into(img, plane, rows, block);
                let gb = MatRef::strided(&gi[start..], d.o, bc, cols)?;
                let dw = MatMut::strided(&mut out, d.o, taps, taps + 1)?;
                matmul_into_view(dw, gb, MatRef::new(block, taps, bc)?.t(), T::one(), !first)?;
                first = false;
            }
            for (o, row) in gi.chunks_exact(cols).enumerate() {
                let mut sum = T::zero();
                row.iter().for_each(|&v| sum += v);
                out[o * (taps + 1) + taps] += sum;
            }
        }
        Ok(out)
    }
}

impl CustomOp2 for ConvBwdParams {
    fn name(&self) -> &'static str {
        "conv-bwd-params"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let d = self.dims;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |x, g| self.run(x, g)?);
        Ok((out, Shape::from((d.o, d.taps(&self.unfold) + 1))))
    }
}

/// [`Im2Col`] from candle's basic ops (any device): zero padding, strided `narrow` /
/// `index_select` per tap, `stack`.
pub fn im2col_composed(x: &Tensor, u: Im2Col) -> Result<Tensor> {
    let (n, c, h, wd) = x.dims4()?;
    let (ho, wo) = u.out_size(h, wd);
    let xp = if u.padding > 0 {
        x.pad_with_zeros(2, u.padding, u.padding)?
            .pad_with_zeros(3, u.padding, u.padding)?
    } else {
        x.clone()
    };
    let mut taps = Vec::with_capacity(u.kh * u.kw);
    for dy in 0..u.kh {
        let rows = strided(&xp, 2, dy, ho, u.stride)?;
        for dx in 0..u.kw {
            taps.push(strided(&rows, 3, dx, wo, u.stride)?);
        }
    }
    let cols = if taps.len() == 1 {
        taps.remove(0)
    } else {
        Tensor::stack(&taps, 2)?
    };
    cols.reshape((n, c * u.kh * u.kw, ho * wo))
}

/// PyTorch's default for a conv with `c_in` inputs and `k x k` kernels: uniform in `±1 / sqrt(c_in k k)`.
fn fan_in_uniform(c_in: usize, k: usize) -> Init {
    let bound = 1.0 / ((c_in * k * k) as f64).sqrt();
    Init::Uniform {
        lo: -bound,
        up: bound,
    }
}

/// A convolution layer (`weight` `(O, C, k, k)`, optional `bias`) with padding `k / 2`,
/// initialised like PyTorch's `nn.Conv2d` (the official code's): weight and bias uniform in
/// `±1 / sqrt(C k k)`. (`candle_nn::conv2d`'s Kaiming normal, `sqrt(2 / (C k k))`, is 2.4x
/// wider: through the decoder's residual units it drove the depth head's sigmoid into
/// saturation at initialisation, logits ~100, and training could not start.)
#[derive(Debug, Clone)]
pub struct Conv {
    weight: Tensor,
    bias: Option<Tensor>,
    stride: usize,
}

impl Conv {
    /// Creates the parameters under `vb` (`weight`, and `bias` when `bias` is true).
    pub fn new(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bias: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let init = fan_in_uniform(c_in, k);
        Self::with_bias_init(c_in, c_out, k, stride, bias.then_some(init), vb)
    }

    /// Like [`Conv::new`], with the bias (if any) initialised by `bias`.
    pub fn with_bias_init(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        bias: Option<Init>,
        vb: VarBuilder,
    ) -> Result<Self> {
        Self::with_inits(c_in, c_out, k, stride, fan_in_uniform(c_in, k), bias, vb)
    }

    /// Like [`Conv::with_bias_init`], with the kernel initialised by `weight` (e.g.
    /// `Init::Const(0.0)` for a residual branch that starts as the identity).
    pub fn with_inits(
        c_in: usize,
        c_out: usize,
        k: usize,
        stride: usize,
        weight: Init,
        bias: Option<Init>,
        vb: VarBuilder,
    ) -> Result<Self> {
        let weight = vb.get_with_hints((c_out, c_in, k, k), "weight", weight)?;
        let bias = bias
            .map(|init| vb.get_with_hints(c_out, "bias", init))
            .transpose()?;
        Ok(Self {
            weight,
            bias,
            stride,
        })
    }

    /// The kernel.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// Convolves with an explicit kernel of this layer's shape (e.g. a standardised one).
    pub fn forward_with(&self, x: &Tensor, weight: &Tensor) -> Result<Tensor> {
        conv2d(
            x,
            weight,
            self.bias.as_ref(),
            self.stride,
            weight.dim(2)? / 2,
        )
    }
}

impl Module for Conv {
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_with(x, &self.weight)
    }
}

/// Weight standardisation of a conv kernel `(out, in, kh, kw)`: zero mean, unit variance
/// per output channel (BiT / ResNetV2).
pub fn standardize_weight(w: &Tensor, eps: f64) -> Result<Tensor> {
    let (o, i, kh, kw) = w.dims4()?;
    let flat = w.reshape((o, i * kh * kw))?;
    let mean = flat.mean_keepdim(1)?;
    let centred = flat.broadcast_sub(&mean)?;
    let var = centred.sqr()?.mean_keepdim(1)?;
    centred
        .broadcast_div(&(var + eps)?.sqrt()?)?
        .reshape((o, i, kh, kw))
}
