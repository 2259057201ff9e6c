//! Differentiable bilinear sampling (the equivalent of PyTorch's `grid_sample` with
//! `align_corners=True` and zero padding), with gradients to both the image and the sampling
//! coordinates.
//!
//! Coordinates are in pixels with chi's convention: the centre of pixel (column i, row j) is at
//! (i, j). Taps outside the image contribute zero; [`bilinear`] also returns where the sample
//! point lies inside `[0, W-1] x [0, H-1]`, so losses can ignore the border
//! ([`bilinear_samples`] gives the samples alone).
//!
//! On the CPU [`bilinear`] is one fused kernel (a candle `CustomOp3`: one pass forward and one
//! backward, sixteen points at a time, their taps found once for all channels in SIMD lanes
//! and their pixels read by gathers from the image with its channels interleaved; each sum in
//! the order of a point-by-point pass); elsewhere it is
//! [`bilinear_composed`], the same from candle's basic ops (gather, floor, masks: about forty
//! ops and their gradients), which the tests compare it against. A non-finite coordinate gives
//! NaN in both, so a diverging depth is caught by the training loop's NaN check.

use crate::dispatch::{packed_shape, ternary, unpack_wanted};
use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor, WithDType, D};
use rayon::prelude::*;

/// Samples `image` `(B, C, H, W)` at pixel coordinates `x`, `y` `(B, 1, Ho, Wo)`.
/// Returns the sampled `(B, C, Ho, Wo)` and the inside-the-image mask `(B, 1, Ho, Wo)` in {0, 1}.
pub fn bilinear(image: &Tensor, x: &Tensor, y: &Tensor) -> Result<(Tensor, Tensor)> {
    let (_, _, h, w) = image.dims4()?;
    Ok((bilinear_samples(image, x, y)?, inside_mask(x, y, h, w)?))
}

/// The samples of [`bilinear`] without its mask (for callers that mask otherwise).
pub fn bilinear_samples(image: &Tensor, x: &Tensor, y: &Tensor) -> Result<Tensor> {
    if !image.device().is_cpu() {
        return Ok(bilinear_composed(image, x, y)?.0);
    }
    image
        .contiguous()?
        .apply_op3(&x.contiguous()?, &y.contiguous()?, FusedBilinear)
}

/// Where `(x, y)` lies inside `[0, W-1] x [0, H-1]` of an `h x w` image (all four taps of its
/// sample inside the image), in {0, 1} of `x`'s type and shape, detached.
pub fn inside_mask(x: &Tensor, y: &Tensor, h: usize, w: usize) -> Result<Tensor> {
    let inside = x
        .ge(0.0)?
        .mul(&x.le((w - 1) as f64)?)?
        .mul(&y.ge(0.0)?)?
        .mul(&y.le((h - 1) as f64)?)?
        .to_dtype(x.dtype())?;
    Ok(inside.detach())
}

/// [`bilinear`] from candle's basic ops (any device; f32).
pub fn bilinear_composed(image: &Tensor, x: &Tensor, y: &Tensor) -> Result<(Tensor, Tensor)> {
    let (b, c, h, w) = image.dims4()?;
    let (_, _, ho, wo) = x.dims4()?;
    let n = ho * wo;
    let flat = image.reshape((b, c, h * w))?;
    let x0 = x.floor()?.detach();
    let y0 = y.floor()?.detach();
    let fx = (x - &x0)?;
    let fy = (y - &y0)?;
    let mut out: Option<Tensor> = None;
    for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
        let xi = (&x0 + dx)?;
        let yi = (&y0 + dy)?;
        let inside = xi
            .ge(0.0)?
            .mul(&xi.le((w - 1) as f64)?)?
            .mul(&yi.ge(0.0)?)?
            .mul(&yi.le((h - 1) as f64)?)?
            .to_dtype(DType::F32)?;
        let index =
            (yi.clamp(0.0, (h - 1) as f64)? * w as f64)?.add(&xi.clamp(0.0, (w - 1) as f64)?)?;
        let index = index
            .to_dtype(DType::U32)?
            .reshape((b, 1, n))?
            .broadcast_as((b, c, n))?
            .contiguous()?;
        let taps = flat.gather(&index, 2)?.reshape((b, c, ho, wo))?;
        let wx = if dx == 0.0 { (1.0 - &fx)? } else { fx.clone() };
        let wy = if dy == 0.0 { (1.0 - &fy)? } else { fy.clone() };
        let weight = (wx * wy)?.mul(&inside)?;
        let term = taps.broadcast_mul(&weight)?;
        out = Some(match out {
            Some(acc) => (acc + term)?,
            None => term,
        });
    }
    Ok((out.expect("four taps"), inside_mask(x, y, h, w)?))
}

/// Mean over the last three dimensions `(C, H, W)` of each batch item, as `(B,)`.
pub fn mean_chw(x: &Tensor) -> Result<Tensor> {
    x.flatten_from(1)?.mean(D::Minus1)
}

/// Sizes of one sampling call: batch, channels, image rows and columns, sample points.
#[derive(Debug, Clone, Copy)]
struct Dims {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    n: usize,
}

impl Dims {
    /// Checks `image` `(B, C, H, W)` against `x`, `y` `(B, 1, Ho, Wo)`.
    fn of(image: &[usize], x: &[usize], y: &[usize]) -> Result<Self> {
        match (image, x) {
            (&[_, _, h, w], _) if h.checked_mul(w).is_none_or(|n| n > i32::MAX as usize) => {
                candle_core::bail!("fused-bilinear: image {image:?} has more than 2^31 - 1 pixels")
            }
            (&[b, c, h, w], &[bx, 1, ho, wo]) if bx == b && x == y && h > 0 && w > 0 => Ok(Self {
                b,
                c,
                h,
                w,
                n: ho * wo,
            }),
            _ => candle_core::bail!(
                "fused-bilinear: image {image:?}, x {x:?}, y {y:?} need (B, C, H, W), (B, 1, Ho, Wo), (B, 1, Ho, Wo)"
            ),
        }
    }
}

/// Sample points per block of the kernels: a block's taps are found together, lane by lane,
/// so that the compiler keeps the lanes in SIMD registers (two AVX-512 vectors of f64) and
/// reads the taps' pixels with gathers.
const BLOCK: usize = 16;

/// The taps of a block of up to [`BLOCK`] sample points, lane by lane. A point's four taps
/// are, in order, (x0, y0), (x0 + 1, y0), (x0, y0 + 1), (x0 + 1, y0 + 1): their flat pixel
/// indices (0 for a tap outside the image, so that every index can be read), which of them
/// lie inside the image (none for a non-finite point or a lane past the block's points) and
/// the points' fractional offsets from (x0, y0).
#[derive(Debug, Clone, Copy, PartialEq)]
struct TapBlock {
    index: [[u32; BLOCK]; 4],
    inside: [[bool; BLOCK]; 4],
    finite: [bool; BLOCK],
    fx: [f64; BLOCK],
    fy: [f64; BLOCK],
}

/// One value per lane of a [`TapBlock`], for each of its four taps.
type PerTap = [[f64; BLOCK]; 4];

impl TapBlock {
    /// The taps of the points `(xs[l], ys[l])` (at most [`BLOCK`]) in an `h x w` image.
    #[inline(always)]
    fn of<T: WithDType>(xs: &[T], ys: &[T], h: usize, w: usize) -> Self {
        let (mut x, mut y) = ([f64::NAN; BLOCK], [f64::NAN; BLOCK]);
        for (l, (xv, yv)) in xs.iter().zip(ys).enumerate().take(BLOCK) {
            (x[l], y[l]) = (xv.to_f64(), yv.to_f64());
        }
        let mut block = Self {
            index: [[0; BLOCK]; 4],
            inside: [[false; BLOCK]; 4],
            finite: [false; BLOCK],
            fx: [0.0; BLOCK],
            fy: [0.0; BLOCK],
        };
        // The corner: the floor of the point clamped a pixel beyond the image (where every tap
        // is outside anyway, so that the conversion to integers is exact), and the point's
        // offsets from it (used only where a tap is inside, so within the clamp). `floor` is
        // one instruction in the dispatched builds (SSE4.1 and wider).
        let floor = |v: f64, n: usize| v.clamp(-2.0, n as f64 + 1.0).floor();
        let (cols, rows) = (w as i32, h as i32);
        for l in 0..BLOCK {
            let finite = x[l].is_finite() & y[l].is_finite();
            let (x0, y0) = (floor(x[l], w), floor(y[l], h));
            let (xi, yi) = (x0 as i32, y0 as i32);
            // which of the two columns and two rows lie inside, tested once each, without
            // branches
            let col_in = [
                finite & (0..cols).contains(&xi),
                finite & (-1..cols - 1).contains(&xi),
            ];
            let row_in = [(0..rows).contains(&yi), (-1..rows - 1).contains(&yi)];
            for k in 0..4 {
                let (dc, dr) = (k & 1, k >> 1);
                let is_in = col_in[dc] & row_in[dr];
                // exact for a tap inside, whose index is below h * w (checked to fit an i32)
                let i = (yi + dr as i32)
                    .wrapping_mul(cols)
                    .wrapping_add(xi + dc as i32);
                block.index[k][l] = if is_in { i as u32 } else { 0 };
                block.inside[k][l] = is_in;
            }
            block.finite[l] = finite;
            (block.fx[l], block.fy[l]) = (x[l] - x0, y[l] - y0);
        }
        block
    }

    /// The taps' weights.
    #[inline(always)]
    fn weights(&self) -> PerTap {
        let mut weights = [[0.0; BLOCK]; 4];
        for l in 0..BLOCK {
            let (ax, bx, ay, by) = (1.0 - self.fx[l], self.fx[l], 1.0 - self.fy[l], self.fy[l]);
            [ax * ay, bx * ay, ax * by, bx * by]
                .into_iter()
                .zip(&mut weights)
                .for_each(|(v, w)| w[l] = v);
        }
        weights
    }

    /// The derivatives of the taps' weights by x and by y (the weights' factors with the
    /// sign of the tap's side).
    #[inline(always)]
    fn weight_slopes(&self) -> (PerTap, PerTap) {
        let (mut by_x, mut by_y) = ([[0.0; BLOCK]; 4], [[0.0; BLOCK]; 4]);
        for l in 0..BLOCK {
            let (ax, bx, ay, by) = (1.0 - self.fx[l], self.fx[l], 1.0 - self.fy[l], self.fy[l]);
            for (k, (sx, sy)) in [(-ay, -ax), (ay, -bx), (-by, ax), (by, bx)]
                .into_iter()
                .enumerate()
            {
                (by_x[k][l], by_y[k][l]) = (sx, sy);
            }
        }
        (by_x, by_y)
    }

    /// Channel `c` of tap `k` of every lane, from the image's interleaved pixels `(H, W, C)`
    /// (a tap outside reads pixel 0, and its value is never used).
    #[inline(always)]
    fn values<T: WithDType>(
        &self,
        pixels: &[T],
        k: usize,
        c: usize,
        channels: usize,
    ) -> [f64; BLOCK] {
        // every index is in bounds; the clamp tells the compiler so, and the loop vectorises
        let last = pixels.len() - 1;
        let mut values = [0.0; BLOCK];
        for (v, &i) in values.iter_mut().zip(&self.index[k]) {
            *v = pixels[(i as usize * channels + c).min(last)].to_f64();
        }
        values
    }
}

crate::simd_kernel! {
    /// One batch item's samples `out` `(C, n)` of its image `img` `(C, H, W)` at its points
    /// `(xs[p], ys[p])`: a block of points at a time, their taps found once for all channels.
    fn sample_item<T: WithDType>(img: &[T], xs: &[T], ys: &[T], d: Dims, out: &mut [T]) =
        sample_item_body;
}

/// An image `(C, H, W)` with its channels interleaved, `(H, W, C)`: a pixel's channels share
/// a cache line, so the taps of a point cost two lines instead of two per channel.
#[inline(always)]
fn interleaved<T: Copy>(img: &[T], channels: usize) -> Vec<T> {
    let size = img.len() / channels;
    let mut out = img.to_vec();
    for (c, plane) in img.chunks_exact(size).enumerate() {
        for (k, &v) in plane.iter().enumerate() {
            out[k * channels + c] = v;
        }
    }
    out
}

/// The blocks of a batch item's points: each block's first point and its `x` and `y`.
fn blocks<'a, T>(xs: &'a [T], ys: &'a [T]) -> impl Iterator<Item = (usize, &'a [T], &'a [T])> {
    xs.chunks(BLOCK)
        .zip(ys.chunks(BLOCK))
        .enumerate()
        .map(|(b, (xs, ys))| (b * BLOCK, xs, ys))
}

#[inline(always)]
fn sample_item_body<T: WithDType>(img: &[T], xs: &[T], ys: &[T], d: Dims, out: &mut [T]) {
    let pixels = interleaved(img, d.c);
    for (start, xs, ys) in blocks(xs, ys) {
        let taps = TapBlock::of(xs, ys, d.h, d.w);
        let weights = taps.weights();
        for c in 0..d.c {
            // the taps inside the image, in order (a sum's start is -0, and adding -0 for a
            // tap outside leaves it as it is)
            let mut sums = [-0.0; BLOCK];
            for (k, weights) in weights.iter().enumerate() {
                let values = taps.values(&pixels, k, c, d.c);
                for l in 0..BLOCK {
                    let term = values[l] * weights[l];
                    sums[l] += if taps.inside[k][l] { term } else { -0.0 };
                }
            }
            let out = &mut out[c * d.n + start..][..xs.len()];
            for (l, out) in out.iter_mut().enumerate() {
                *out = T::from_f64(if taps.finite[l] { sums[l] } else { f64::NAN });
            }
        }
    }
}

/// Forward: `(B, C, Ho*Wo)` samples; the batch's images in parallel.
fn sample<T: WithDType>(img: &[T], xs: &[T], ys: &[T], d: Dims) -> Vec<T> {
    let mut out = vec![T::zero(); d.b * d.c * d.n];
    if out.is_empty() {
        return out;
    }
    let size = d.c * d.h * d.w;
    out.par_chunks_mut(d.c * d.n)
        .enumerate()
        .for_each(|(b, out)| {
            let points = b * d.n..(b + 1) * d.n;
            let (xs, ys) = (&xs[points.clone()], &ys[points]);
            sample_item(&img[b * size..][..size], xs, ys, d, out);
        });
    out
}

/// One batch item's share of the backward: its image, points and output gradient, and the
/// gradients it adds to (`g_img` `(C, H, W)` when wanted, else empty; `g_xy` the points'
/// `x` and `y` gradients when wanted, else empty).
struct ItemBwd<'a, T> {
    img: &'a [T],
    xs: &'a [T],
    ys: &'a [T],
    grad: &'a [T],
    g_img: &'a mut [f64],
    g_xy: [&'a mut [T]; 2],
}

crate::simd_kernel! {
    /// One batch item's gradients, a block of points at a time (the points' taps found once
    /// for all channels; each sum in the order of a plane-by-plane pass).
    fn sample_bwd_item<T: WithDType>(item: ItemBwd<T>, d: Dims, wanted: Wanted) =
        sample_bwd_item_body;
}

#[inline(always)]
fn sample_bwd_item_body<T: WithDType>(item: ItemBwd<T>, d: Dims, wanted: Wanted) {
    let ItemBwd {
        img,
        xs,
        ys,
        grad,
        g_img,
        g_xy: [g_x, g_y],
    } = item;
    let size = d.h * d.w;
    let pixels = if wanted.coords {
        interleaved(img, d.c)
    } else {
        Vec::new()
    };
    for (start, xs, ys) in blocks(xs, ys) {
        let taps = TapBlock::of(xs, ys, d.h, d.w);
        if wanted.image {
            // scattered point by point, each point's channels and taps in order
            let weights = taps.weights();
            for l in 0..xs.len() {
                for c in 0..d.c {
                    let g = grad[c * d.n + start + l].to_f64();
                    for (k, weights) in weights.iter().enumerate() {
                        if taps.inside[k][l] {
                            g_img[c * size + taps.index[k][l] as usize] += g * weights[l];
                        }
                    }
                }
            }
        }
        if wanted.coords {
            // every lane's sums at once, the channels and taps in the same order (a tap
            // outside adds -0, which leaves a sum as it is)
            let (by_x, by_y) = taps.weight_slopes();
            let (mut sx, mut sy) = ([0.0; BLOCK], [0.0; BLOCK]);
            for c in 0..d.c {
                let mut g = [0.0; BLOCK];
                for (g, v) in g.iter_mut().zip(&grad[c * d.n + start..][..xs.len()]) {
                    *g = v.to_f64();
                }
                for k in 0..4 {
                    let values = taps.values(&pixels, k, c, d.c);
                    for l in 0..BLOCK {
                        let gv = g[l] * values[l];
                        let (tx, ty) = (gv * by_x[k][l], gv * by_y[k][l]);
                        sx[l] += if taps.inside[k][l] { tx } else { -0.0 };
                        sy[l] += if taps.inside[k][l] { ty } else { -0.0 };
                    }
                }
            }
            let points = start..start + xs.len();
            let outs = g_x[points.clone()].iter_mut().zip(&mut g_y[points]);
            for (l, (gx, gy)) in outs.enumerate() {
                let finite = taps.finite[l];
                *gx = T::from_f64(if finite { sx[l] } else { f64::NAN });
                *gy = T::from_f64(if finite { sy[l] } else { f64::NAN });
            }
        }
    }
}

/// Backward: the image gradient `(B, C, H, W)` (when `wanted.image`), then the coordinates'
/// gradients by x and by y, `(B, Ho*Wo)` each (when `wanted.coords`), packed one after another
/// in one vector; the batch's images in parallel.
fn sample_bwd<T: WithDType>(
    img: &[T],
    xs: &[T],
    ys: &[T],
    grad: &[T],
    d: Dims,
    wanted: Wanted,
) -> Vec<T> {
    let size = |wanted: bool, n: usize| if wanted { n } else { 0 };
    let image = d.c * d.h * d.w;
    // the packed output: the image's gradient, then x's and y's; the coordinates' written in
    // place, the image's summed in f64 first
    let (n_img, n) = (size(wanted.image, d.b * image), size(wanted.coords, d.n));
    let mut out = vec![T::zero(); n_img + 2 * d.b * n];
    let (img_part, coords) = out.split_at_mut(n_img);
    let (gx, gy) = coords.split_at_mut(d.b * n);
    let items: Vec<_> = item_chunks(gx, n, d.b)
        .into_iter()
        .zip(item_chunks(gy, n, d.b))
        .collect();
    let images: Vec<Vec<f64>> = items
        .into_par_iter()
        .enumerate()
        .map(|(b, (g_x, g_y))| {
            let mut g_img = vec![0f64; size(wanted.image, image)];
            let points = b * d.n..(b + 1) * d.n;
            let item = ItemBwd {
                img: &img[b * image..][..image],
                xs: &xs[points.clone()],
                ys: &ys[points],
                grad: &grad[b * d.c * d.n..][..d.c * d.n],
                g_img: &mut g_img,
                g_xy: [g_x, g_y],
            };
            sample_bwd_item(item, d, wanted);
            g_img
        })
        .collect();
    for (dst, src) in img_part.iter_mut().zip(images.concat()) {
        *dst = T::from_f64(src);
    }
    out
}

/// `v` cut into `items` chunks of `len` (empty chunks when `len` is 0: a gradient not wanted).
fn item_chunks<T>(v: &mut [T], len: usize, items: usize) -> Vec<&mut [T]> {
    if len == 0 {
        (0..items).map(|_| <&mut [T]>::default()).collect()
    } else {
        v.chunks_mut(len).collect()
    }
}

/// Which gradients a backward computes: those of the inputs that track one. The warp's
/// image and the correlation sweep's coordinates are data, and skipping the image's scatter
/// or the coordinates' sums saves most of the work.
#[derive(Debug, Clone, Copy)]
struct Wanted {
    image: bool,
    coords: bool,
}

/// The fused bilinear sampler: `(image, x, y)` to the samples.
struct FusedBilinear;

/// The wanted gradients of [`FusedBilinear`] by image and by x and y, packed one after
/// another, from `(image, [x; y] stacked along a new first axis, output gradient)`.
struct FusedBilinearBwd(Wanted);

impl CustomOp3 for FusedBilinearBwd {
    fn name(&self) -> &'static str {
        "fused-bilinear-bwd"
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
        let coords = &l2.dims()[1..];
        let d = Dims::of(l1.dims(), coords, coords)?;
        let half = d.b * d.n;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |img, xy, g| {
            sample_bwd(img, &xy[..half], &xy[half..], g, d, self.0)
        });
        let (image, coords) = (self.0.image, self.0.coords);
        let parts = [
            (image, l1.shape().elem_count()),
            (coords, half),
            (coords, half),
        ];
        Ok((out, packed_shape(&parts)))
    }
}

impl CustomOp3 for FusedBilinear {
    fn name(&self) -> &'static str {
        "fused-bilinear"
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
        let d = Dims::of(l1.dims(), l2.dims(), l3.dims())?;
        let op = self.name();
        let out = ternary!(op, (s1, l1), (s2, l2), (s3, l3), |i, x, y| sample(
            i, x, y, d
        ));
        let (ho, wo) = (l2.dims()[2], l2.dims()[3]);
        Ok((out, Shape::from((d.b, d.c, ho, wo))))
    }

    fn bwd(
        &self,
        image: &Tensor,
        x: &Tensor,
        y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let xy = Tensor::stack(&[x, y], 0)?;
        let wanted = Wanted {
            image: image.track_op(),
            coords: x.track_op() || y.track_op(),
        };
        let packed = image.contiguous()?.apply_op3_no_bwd(
            &xy,
            &grad.contiguous()?,
            &FusedBilinearBwd(wanted),
        )?;
        let which = [wanted.image, wanted.coords, wanted.coords];
        let mut grads = unpack_wanted(&packed, &[image, x, y], &which)?.into_iter();
        Ok((
            grads.next().flatten(),
            grads.next().flatten(),
            grads.next().flatten(),
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{check_finite_differences, check_same};
    use candle_core::{Device, Var};

    fn image() -> Tensor {
        // 1 x 1 x 3 x 4 image with value 10 * row + column.
        let v: Vec<f32> = (0..12).map(|k| (10 * (k / 4) + k % 4) as f32).collect();
        Tensor::from_vec(v, (1, 1, 3, 4), &Device::Cpu).unwrap()
    }

    fn at(xs: &[f32], ys: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = xs.len();
        let x = Tensor::from_vec(xs.to_vec(), (1, 1, 1, n), &Device::Cpu).unwrap();
        let y = Tensor::from_vec(ys.to_vec(), (1, 1, 1, n), &Device::Cpu).unwrap();
        let (s, inside) = bilinear(&image(), &x, &y).unwrap();
        (
            s.flatten_all().unwrap().to_vec1().unwrap(),
            inside.flatten_all().unwrap().to_vec1().unwrap(),
        )
    }

    #[test]
    fn integer_and_half_integer_coordinates_give_known_values() {
        let (v, inside) = at(
            &[0.0, 3.0, 1.0, 1.5, 2.5, 0.5],
            &[0.0, 2.0, 1.0, 0.5, 1.5, 2.0],
        );
        // Pixel centres exactly; half-integers average their 2 or 4 neighbours.
        assert_eq!(v, vec![0.0, 23.0, 11.0, 6.5, 17.5, 20.5]);
        assert_eq!(inside, vec![1.0; 6]);
    }

    /// The taps from integer corners equal those of the float formulation (each tap's
    /// coordinates tested against the image bounds as floats), at edges, beyond them and far
    /// away; a non-finite point has none.
    #[test]
    fn taps_match_the_float_formulation() {
        // per tap: the flat index if inside, the weight and its derivatives by x and y
        type Tap = (Option<usize>, f64, f64, f64);
        let reference = |x: f64, y: f64, h: usize, w: usize| -> [Tap; 4] {
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].map(|(dx, dy)| {
                let (xi, yi) = (x0 + dx, y0 + dy);
                let inside = xi >= 0.0 && xi <= (w - 1) as f64 && yi >= 0.0 && yi <= (h - 1) as f64;
                let (wx, dwx) = if dx == 0.0 {
                    (1.0 - fx, -1.0)
                } else {
                    (fx, 1.0)
                };
                let (wy, dwy) = if dy == 0.0 {
                    (1.0 - fy, -1.0)
                } else {
                    (fy, 1.0)
                };
                let index = inside.then(|| yi as usize * w + xi as usize);
                (index, wx * wy, dwx * wy, wx * dwy)
            })
        };
        let fused = |t: &TapBlock, l: usize| -> [Tap; 4] {
            let (weights, (dwx, dwy)) = (t.weights(), t.weight_slopes());
            std::array::from_fn(|k| {
                let index = t.inside[k][l].then_some(t.index[k][l] as usize);
                (index, weights[k][l], dwx[k][l], dwy[k][l])
            })
        };
        let (h, w) = (5, 7);
        let coords = [
            -1e30, -3.0, -1.5, -1.0, -0.999, -0.5, 0.0, 0.25, 1.0, 3.5, 5.999, 6.0, 6.5, 7.0, 8.5,
            1e30, 2.75,
        ];
        // the weights of the taps inside the image (the others are never read)
        let bits = |t: [Tap; 4]| {
            t.map(|(i, a, b, c)| i.map(|i| (i, a.to_bits(), b.to_bits(), c.to_bits())))
        };
        let (mut all_x, mut all_y) = (Vec::new(), Vec::new());
        for &x in &coords {
            // a full block and a partial one, whose lanes past its points have no taps
            for ys in coords.chunks(BLOCK) {
                let t = TapBlock::of(&vec![x; ys.len()], ys, h, w);
                for (l, &y) in ys.iter().enumerate() {
                    assert!(t.finite[l], "({x}, {y})");
                    assert_eq!(
                        bits(fused(&t, l)),
                        bits(reference(x, y, h, w)),
                        "({x}, {y})"
                    );
                }
                for l in ys.len()..BLOCK {
                    assert!(!t.finite[l] && (0..4).all(|k| !t.inside[k][l]));
                }
            }
            all_x.extend(coords.map(|_| x));
            all_y.extend(coords);
        }
        let (xs, ys) = (
            [f64::NAN, 1.0, f64::NEG_INFINITY],
            [1.0, f64::INFINITY, 0.0],
        );
        let t = TapBlock::of(&xs, &ys, h, w);
        for l in 0..BLOCK {
            assert!(!t.finite[l] && (0..4).all(|k| !t.inside[k][l]), "lane {l}");
        }
        all_x.extend(xs);
        all_y.extend(ys);
        assert_dispatched_kernels_match_the_portable_build(&all_x, &all_y, h, w);
    }

    /// The kernels the CPU's widest SIMD runs give the portable build's bits at the points
    /// `(xs[p], ys[p])` of an `h x w` two-channel image: samples, and the gradients by image
    /// and point.
    fn assert_dispatched_kernels_match_the_portable_build(
        xs: &[f64],
        ys: &[f64],
        h: usize,
        w: usize,
    ) {
        let n = xs.len();
        let d = Dims {
            b: 1,
            c: 2,
            h,
            w,
            n,
        };
        let img: Vec<f64> = (0..2 * h * w).map(|k| (k as f64 * 0.37).sin()).collect();
        let (mut fast, mut portable) = (vec![0.0; 2 * n], vec![0.0; 2 * n]);
        sample_item(&img, xs, ys, d, &mut fast);
        sample_item_body(&img, xs, ys, d, &mut portable);
        let bits = |v: &[f64]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast), bits(&portable), "samples");
        let wanted = Wanted {
            image: true,
            coords: true,
        };
        let grad: Vec<f64> = (0..2 * n).map(|k| (k as f64 * 0.61).cos()).collect();
        let gradients = |dispatched: bool| {
            let (mut g_img, mut g_x, mut g_y) = (vec![0.0; 2 * h * w], vec![0.0; n], vec![0.0; n]);
            let item = ItemBwd {
                img: &img,
                xs,
                ys,
                grad: &grad,
                g_img: &mut g_img,
                g_xy: [&mut g_x, &mut g_y],
            };
            if dispatched {
                sample_bwd_item(item, d, wanted);
            } else {
                sample_bwd_item_body(item, d, wanted);
            }
            [bits(&g_img), bits(&g_x), bits(&g_y)]
        };
        assert_eq!(gradients(true), gradients(false), "gradients");
    }

    /// The gradient of the image alone and of the coordinates alone (the other input data),
    /// at points inside and across the edge, equal those of both at once.
    #[test]
    fn either_gradient_alone_equals_its_share_of_both() {
        let dev = Device::Cpu;
        let img = Tensor::rand(0f32, 1.0, (2, 3, 6, 7), &dev).unwrap();
        let x = Tensor::rand(-1.5f32, 7.5, (2, 1, 4, 5), &dev).unwrap();
        let y = Tensor::rand(-1.5f32, 6.5, (2, 1, 4, 5), &dev).unwrap();
        let g = Tensor::randn(0f32, 1.0, (2, 3, 4, 5), &dev).unwrap();
        let grads = |track_image: bool, track_coords: bool| {
            let var = |t: &Tensor, tracked: bool| -> (Option<Var>, Tensor) {
                if tracked {
                    let v = Var::from_tensor(t).unwrap();
                    let t = v.as_tensor().clone();
                    (Some(v), t)
                } else {
                    (None, t.clone())
                }
            };
            let (vi, ti) = var(&img, track_image);
            let (vx, tx) = var(&x, track_coords);
            let (vy, ty) = var(&y, track_coords);
            let loss = (bilinear_samples(&ti, &tx, &ty).unwrap() * &g).unwrap();
            let store = loss.sum_all().unwrap().backward().unwrap();
            let get = |v: &Option<Var>| -> Option<Vec<f32>> {
                let v = v.as_ref()?;
                Some(
                    store
                        .get(v.as_tensor())?
                        .flatten_all()
                        .unwrap()
                        .to_vec1()
                        .unwrap(),
                )
            };
            (get(&vi), get(&vx), get(&vy))
        };
        let both = grads(true, true);
        let (image, _, _) = grads(true, false);
        let (_, gx, gy) = grads(false, true);
        assert!(both.0.is_some() && both.1.is_some());
        assert_eq!(image, both.0);
        assert_eq!((gx, gy), (both.1, both.2));
    }

    #[test]
    fn outside_taps_are_zero_and_flagged() {
        let (v, inside) = at(&[-0.5, 3.5, 1.0, -3.0], &[0.0, 0.0, 2.5, 1.0]);
        // Half of each edge sample comes from the zero padding.
        assert_eq!(v, vec![0.0, 1.5, 10.5, 0.0]);
        assert_eq!(inside, vec![0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let img_v: Vec<f32> = (0..20).map(|k| ((k * 7) % 11) as f32 * 0.3).collect();
        let img = Var::from_tensor(&Tensor::from_vec(img_v, (1, 1, 4, 5), &dev).unwrap()).unwrap();
        let xs = Var::from_tensor(&Tensor::new(&[[[[0.3f32, 2.7, 1.2]]]], &dev).unwrap()).unwrap();
        let ys = Var::from_tensor(&Tensor::new(&[[[[1.4f32, 0.6, 2.2]]]], &dev).unwrap()).unwrap();
        let wts = Tensor::new(&[[[[1.0f32, -2.0, 0.5]]]], &dev).unwrap();
        let loss = |i: &Tensor, x: &Tensor, y: &Tensor| -> f32 {
            bilinear(i, x, y)
                .unwrap()
                .0
                .mul(&wts)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar()
                .unwrap()
        };
        let l = bilinear(img.as_tensor(), xs.as_tensor(), ys.as_tensor())
            .unwrap()
            .0
            .mul(&wts)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = l.backward().unwrap();
        let gx: Vec<f32> = grads
            .get(xs.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gi: Vec<f32> = grads
            .get(img.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let eps = 1e-2f32;
        for k in 0..3 {
            let mut plus = xs
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mut minus = plus.clone();
            plus[k] += eps;
            minus[k] -= eps;
            let t = |v: Vec<f32>| Tensor::from_vec(v, (1, 1, 1, 3), &dev).unwrap();
            let fd = (loss(img.as_tensor(), &t(plus), ys.as_tensor())
                - loss(img.as_tensor(), &t(minus), ys.as_tensor()))
                / (2.0 * eps);
            assert!((fd - gx[k]).abs() < 1e-3, "d/dx[{k}]: {} vs fd {fd}", gx[k]);
        }
        for k in [5usize, 8, 13] {
            let mut plus = img
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mut minus = plus.clone();
            plus[k] += eps;
            minus[k] -= eps;
            let t = |v: Vec<f32>| Tensor::from_vec(v, (1, 1, 4, 5), &dev).unwrap();
            let fd = (loss(&t(plus), xs.as_tensor(), ys.as_tensor())
                - loss(&t(minus), xs.as_tensor(), ys.as_tensor()))
                / (2.0 * eps);
            assert!(
                (fd - gi[k]).abs() < 1e-3,
                "d/dimage[{k}]: {} vs fd {fd}",
                gi[k]
            );
        }
    }

    type Sampler = fn(&Tensor, &Tensor, &Tensor) -> Result<(Tensor, Tensor)>;

    /// The sampled tensor of `f` as a function of `[image, x, y]`.
    fn of(f: Sampler) -> impl Fn(&[Tensor]) -> Result<Tensor> {
        move |t: &[Tensor]| Ok(f(&t[0], &t[1], &t[2])?.0)
    }

    /// A `(2, 3, 5, 6)` image, 33 sample points per item (two blocks and a part; some outside
    /// the image, none on an integer coordinate, where the gradient by x or y jumps) and
    /// output weights.
    fn random_inputs(dtype: DType) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let image = Tensor::randn(0f64, 1.0, (2, 3, 5, 6), &dev).unwrap();
        let x = Tensor::rand(-1.6f64, 6.6, (2, 1, 3, 11), &dev).unwrap();
        let y = Tensor::rand(-1.6f64, 5.6, (2, 1, 3, 11), &dev).unwrap();
        let w = Tensor::randn(0f64, 1.0, (2, 3, 3, 11), &dev).unwrap();
        let cast = |t: Tensor| t.to_dtype(dtype).unwrap();
        (vec![cast(image), cast(x), cast(y)], cast(w))
    }

    #[test]
    fn fused_gradients_match_finite_differences_in_f64() {
        let (inputs, w) = random_inputs(DType::F64);
        check_finite_differences(&of(bilinear), &inputs, &w, 1e-6);
    }

    #[test]
    fn fused_sampler_matches_the_composed_ops_in_value_and_gradient() {
        let (inputs, w) = random_inputs(DType::F32);
        check_same(&of(bilinear), &of(bilinear_composed), &inputs, &w, 1e-5);
    }

    #[test]
    fn a_non_finite_coordinate_gives_nan_in_both_forms() {
        let dev = Device::Cpu;
        let x = Tensor::new(&[[[[f32::NAN, 1.0, f32::INFINITY]]]], &dev).unwrap();
        let y = Tensor::new(&[[[[1.0f32, 1.0, 1.0]]]], &dev).unwrap();
        for f in [bilinear as Sampler, bilinear_composed] {
            let v: Vec<f32> = f(&image(), &x, &y)
                .unwrap()
                .0
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap();
            assert!(v[0].is_nan() && v[1] == 11.0 && v[2].is_nan(), "{v:?}");
        }
    }
}
