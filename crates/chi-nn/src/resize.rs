//! Bilinear resizing with a backward pass (candle's `upsample_bilinear2d` has none) and x2
//! half-pixel upsampling: one fused CPU op each way ([`HalfPixelUpsample2x`]) and
//! [`upsample2x_composed`] from candle's ops, which other devices run and the tests compare
//! against.

use candle_core::{CpuStorage, CustomOp1, Layout, Result, Shape, Tensor, WithDType};

use crate::dispatch::unary;

/// Source indices and weights of 1-D linear interpolation from `n_in` to `n_out` samples
/// (PyTorch's convention for both `align_corners` settings).
fn interp_table(n_in: usize, n_out: usize, align_corners: bool) -> (Vec<u32>, Vec<u32>, Vec<f32>) {
    let mut lo = Vec::with_capacity(n_out);
    let mut hi = Vec::with_capacity(n_out);
    let mut w = Vec::with_capacity(n_out);
    for o in 0..n_out {
        let src = if align_corners {
            if n_out > 1 {
                o as f64 * (n_in - 1) as f64 / (n_out - 1) as f64
            } else {
                0.0
            }
        } else {
            ((o as f64 + 0.5) * n_in as f64 / n_out as f64 - 0.5).max(0.0)
        };
        let i0 = (src.floor() as usize).min(n_in - 1);
        let i1 = (i0 + 1).min(n_in - 1);
        lo.push(i0 as u32);
        hi.push(i1 as u32);
        w.push((src - i0 as f64) as f32);
    }
    (lo, hi, w)
}

/// Linear interpolation along one dimension of a 4-D tensor via `index_select`.
fn resize_dim(x: &Tensor, dim: usize, n_out: usize, align_corners: bool) -> Result<Tensor> {
    let n_in = x.dim(dim)?;
    if n_in == n_out {
        return Ok(x.clone());
    }
    if n_in == 0 || n_out == 0 {
        candle_core::bail!("resize_bilinear: cannot resize between {n_in} and {n_out} samples");
    }
    let (lo, hi, w) = interp_table(n_in, n_out, align_corners);
    let dev = x.device();
    let mut shape = vec![1usize; x.rank()];
    shape[dim] = n_out;
    let w = Tensor::from_vec(w, shape, dev)?.to_dtype(x.dtype())?;
    let lo = x.index_select(&Tensor::new(lo, dev)?, dim)?;
    let hi = x.index_select(&Tensor::new(hi, dev)?, dim)?;
    let one_minus = w.affine(-1.0, 1.0)?;
    lo.broadcast_mul(&one_minus)? + hi.broadcast_mul(&w)?
}

/// Bilinear resizing of an NCHW tensor to `(h, w)` with a backward pass (candle's
/// `upsample_bilinear2d` has none). Matches PyTorch's `interpolate(mode="bilinear")`.
pub fn resize_bilinear(x: &Tensor, h: usize, w: usize, align_corners: bool) -> Result<Tensor> {
    let x = resize_dim(x, 2, h, align_corners)?;
    resize_dim(&x, 3, w, align_corners)
}

/// x2 linear upsampling along `dim` with half-pixel centres (`align_corners = false`): a
/// fixed stencil (1/4, 3/4) built from `narrow`/`cat`/`stack`, cheap in both directions.
fn upsample2x_half_pixel(x: &Tensor, dim: usize) -> Result<Tensor> {
    let n = x.dim(dim)?;
    if n == 0 {
        candle_core::bail!("upsample2x: empty dimension {dim}");
    }
    let first = x.narrow(dim, 0, 1)?;
    let last = x.narrow(dim, n - 1, 1)?;
    let (prev, next) = if n == 1 {
        (x.clone(), x.clone())
    } else {
        (
            Tensor::cat(&[&first, &x.narrow(dim, 0, n - 1)?], dim)?,
            Tensor::cat(&[&x.narrow(dim, 1, n - 1)?, &last], dim)?,
        )
    };
    let even = ((prev * 0.25)? + (x * 0.75)?)?;
    let odd = ((x * 0.75)? + (next * 0.25)?)?;
    let mut shape = x.dims().to_vec();
    shape[dim] = 2 * n;
    Tensor::stack(&[even, odd], dim + 1)?.reshape(shape)
}

/// Bilinear x2 upsampling of NCHW `x`. `align_corners = true` is DPT's (official) choice,
/// computed by [`resize_bilinear`]; `false` uses a fixed stencil whose backward is several
/// times cheaper on the CPU: there one fused op ([`HalfPixelUpsample2x`]), elsewhere
/// [`upsample2x_composed`].
pub fn upsample2x(x: &Tensor, align_corners: bool) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    if align_corners {
        resize_bilinear(x, 2 * h, 2 * w, true)
    } else if x.device().is_cpu() {
        x.contiguous()?.apply_op1(HalfPixelUpsample2x)
    } else {
        upsample2x_composed(x)
    }
}

/// The half-pixel x2 upsampling of [`upsample2x`] from candle's ops (`narrow`, `cat`,
/// `stack`): any device, and the fused op's reference.
pub fn upsample2x_composed(x: &Tensor) -> Result<Tensor> {
    upsample2x_half_pixel(&upsample2x_half_pixel(x, 2)?, 3)
}

/// The (1/4, 3/4) half-pixel stencil of x2 upsampling: output `2 i` reads samples `i - 1` and
/// `i`, output `2 i + 1` samples `i` and `i + 1`, clamped at the edges. Calls
/// `f(output, input, weight)` for every tap of an `n`-sample line.
fn half_pixel_taps(n: usize, mut f: impl FnMut(usize, usize, f64)) {
    for i in 0..n {
        f(2 * i, i.saturating_sub(1), 0.25);
        f(2 * i, i, 0.75);
        f(2 * i + 1, i, 0.75);
        f(2 * i + 1, (i + 1).min(n - 1), 0.25);
    }
}

/// x2 half-pixel bilinear upsampling of NCHW input as one CPU op (f32, f64) with a backward:
/// each plane is upsampled along its rows, then along its columns, through a small buffer.
#[derive(Clone, Copy)]
pub struct HalfPixelUpsample2x;

/// The backward of [`HalfPixelUpsample2x`] (forward-only): the stencil's transpose.
struct HalfPixelUpsample2xBwd;

/// Upsamples one `(h, w)` plane to `(2h, 2w)`, or (with `transpose`) sums a `(2h, 2w)`
/// gradient back to `(h, w)`.
fn upsample_plane<T: WithDType>(src: &[T], (h, w): (usize, usize), transpose: bool) -> Vec<T> {
    let weight = |v: f64| T::from_f64(v);
    // along the rows (width), then along the columns (height) of whole rows
    let mut mid = vec![T::zero(); 2 * h * w];
    let mut out = vec![T::zero(); if transpose { h * w } else { 4 * h * w }];
    if !transpose {
        for (row, dst) in src.chunks_exact(w).zip(mid.chunks_exact_mut(2 * w)) {
            half_pixel_taps(w, |o, i, c| dst[o] += weight(c) * row[i]);
        }
        half_pixel_taps(h, |o, i, c| {
            let (from, to) = (&mid[i * 2 * w..][..2 * w], &mut out[o * 2 * w..][..2 * w]);
            to.iter_mut()
                .zip(from)
                .for_each(|(t, &f)| *t += weight(c) * f);
        });
    } else {
        half_pixel_taps(h, |o, i, c| {
            let (from, to) = (&src[o * 2 * w..][..2 * w], &mut mid[i * 2 * w..][..2 * w]);
            to.iter_mut()
                .zip(from)
                .for_each(|(t, &f)| *t += weight(c) * f);
        });
        for (row, dst) in mid.chunks_exact(2 * w).zip(out.chunks_exact_mut(w)) {
            half_pixel_taps(w, |o, i, c| dst[i] += weight(c) * row[o]);
        }
    }
    out
}

/// Runs [`upsample_plane`] over every plane of a contiguous f32 or f64 storage.
fn upsample_storage(
    op: &str,
    s: &CpuStorage,
    l: &Layout,
    (h, w): (usize, usize),
    transpose: bool,
) -> Result<CpuStorage> {
    let n = if transpose { 4 * h * w } else { h * w };
    Ok(unary!(op, s, l, |v| v
        .chunks_exact(n)
        .flat_map(|p| upsample_plane(p, (h, w), transpose))
        .collect()))
}

impl CustomOp1 for HalfPixelUpsample2x {
    fn name(&self) -> &'static str {
        "upsample2x"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h, w) = match l.dims() {
            &[n, c, h, w] if h > 0 && w > 0 => (n, c, h, w),
            other => candle_core::bail!("upsample2x: input {other:?} is not a non-empty NCHW"),
        };
        let out = upsample_storage(self.name(), s, l, (h, w), false)?;
        Ok((out, Shape::from((n, c, 2 * h, 2 * w))))
    }
    fn bwd(&self, _x: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(
            grad.contiguous()?
                .apply_op1_no_bwd(&HalfPixelUpsample2xBwd)?,
        ))
    }
}

impl CustomOp1 for HalfPixelUpsample2xBwd {
    fn name(&self) -> &'static str {
        "upsample2x-bwd"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let (n, c, h2, w2) = match l.dims() {
            &[n, c, h2, w2] if h2 % 2 == 0 && w2 % 2 == 0 && h2 > 0 && w2 > 0 => (n, c, h2, w2),
            other => candle_core::bail!("upsample2x-bwd: gradient {other:?} is not 2x an NCHW"),
        };
        let (h, w) = (h2 / 2, w2 / 2);
        let out = upsample_storage(self.name(), s, l, (h, w), true)?;
        Ok((out, Shape::from((n, c, h, w))))
    }
}
