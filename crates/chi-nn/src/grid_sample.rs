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
//! backward, point by point, each point's taps found once for all its channels, the
//! coordinates' gradients read from the image with its channels interleaved); elsewhere it is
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

/// A sample point's four taps, in the order (x0, y0), (x0 + 1, y0), (x0, y0 + 1),
/// (x0 + 1, y0 + 1): their flat pixel indices, which of them lie inside the image (bit k for
/// tap k; no bit for a non-finite point) and the point's fractional offsets from (x0, y0).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Taps {
    index: [u32; 4],
    inside: u8,
    finite: bool,
    fx: f64,
    fy: f64,
}

impl Taps {
    /// The taps of the point `(x, y)` in an `h x w` image.
    #[inline(always)]
    fn of(x: f64, y: f64, h: usize, w: usize) -> Self {
        if !(x.is_finite() && y.is_finite()) {
            return Self::default();
        }
        // The corner: the floor of the point clamped a pixel beyond the image (where every tap
        // is outside anyway, so that the conversion to integers is exact), and the point's
        // offsets from it (used only where a tap is inside, so within the clamp). `floor` is
        // one instruction in the dispatched builds (SSE4.1 and wider).
        let floor = |v: f64, n: usize| v.clamp(-2.0, n as f64 + 1.0).floor();
        let (x0, y0) = (floor(x, w), floor(y, h));
        let (xi, yi) = (x0 as i64, y0 as i64);
        let (mut index, mut inside) = ([0u32; 4], 0u8);
        let (cols, rows) = (w as i64, h as i64);
        // which of the two columns and two rows lie inside, tested once each, without branches
        let col_in = [(0..cols).contains(&xi), (-1..cols - 1).contains(&xi)];
        let row_in = [(0..rows).contains(&yi), (-1..rows - 1).contains(&yi)];
        for (k, index) in index.iter_mut().enumerate() {
            let (dc, dr) = (k & 1, k >> 1);
            let is_in = col_in[dc] & row_in[dr];
            let i = (yi + dr as i64) * cols + xi + dc as i64;
            *index = if is_in { i as u32 } else { 0 };
            inside |= (is_in as u8) << k;
        }
        Self {
            index,
            inside,
            finite: true,
            fx: x - x0,
            fy: y - y0,
        }
    }

    /// When all four taps lie inside the image: the interleaved pixels `(H, W, C)` from the
    /// first tap's on, through the last tap's channels (a tap's channels at `d.c` apart along
    /// a row and `d.w * d.c` apart down a column).
    #[inline(always)]
    fn all_inside<'a, T>(&self, pixels: &'a [T], d: Dims) -> Option<&'a [T]> {
        (self.inside == 0b1111).then(|| {
            let start = self.index[0] as usize * d.c;
            &pixels[start..start + (d.w + 2) * d.c]
        })
    }

    /// Whether tap `k` lies inside the image.
    #[inline(always)]
    fn has(&self, k: usize) -> bool {
        self.inside & (1 << k) != 0
    }

    /// The taps' weights.
    #[inline(always)]
    fn weights(&self) -> [f64; 4] {
        let (ax, bx, ay, by) = (1.0 - self.fx, self.fx, 1.0 - self.fy, self.fy);
        [ax * ay, bx * ay, ax * by, bx * by]
    }

    /// The derivatives of the taps' weights by x and by y (the weights' factors with the
    /// sign of the tap's side).
    #[inline(always)]
    fn weight_slopes(&self) -> ([f64; 4], [f64; 4]) {
        let (ax, bx, ay, by) = (1.0 - self.fx, self.fx, 1.0 - self.fy, self.fy);
        ([-ay, ay, -by, by], [-ax, -bx, ax, bx])
    }
}

crate::simd_kernel! {
    /// One batch item's samples `out` `(C, n)` of its image `img` `(C, H, W)` at its points
    /// `(xs[p], ys[p])`: point by point, the point's taps found once for all channels.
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

#[inline(always)]
fn sample_item_body<T: WithDType>(img: &[T], xs: &[T], ys: &[T], d: Dims, out: &mut [T]) {
    let pixels = interleaved(img, d.c);
    for (p, (x, y)) in xs.iter().zip(ys).enumerate() {
        let taps = Taps::of(x.to_f64(), y.to_f64(), d.h, d.w);
        let weights = taps.weights();
        for c in 0..d.c {
            let v = if taps.finite {
                // the taps inside the image, in order (a sum's start is -0)
                let mut v = -0.0;
                for k in 0..4 {
                    if taps.has(k) {
                        v += pixels[taps.index[k] as usize * d.c + c].to_f64() * weights[k];
                    }
                }
                v
            } else {
                f64::NAN
            };
            out[c * d.n + p] = T::from_f64(v);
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
    /// One batch item's gradients, point by point (the point's taps found once for all
    /// channels; each sum in the order of a plane-by-plane pass).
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
    // only the coordinates' gradients wanted (the pixels are interleaved for them): the fast
    // path for points with all four taps inside, the taps' offsets in the interleaved pixels
    let fast = wanted.coords && !wanted.image;
    let offsets = [0, d.c, d.w * d.c, (d.w + 1) * d.c];
    for (p, (x, y)) in xs.iter().zip(ys).enumerate() {
        let taps = Taps::of(x.to_f64(), y.to_f64(), d.h, d.w);
        let weights = taps.weights();
        let (dwx, dwy) = taps.weight_slopes();
        let (mut sx, mut sy) = (0.0, 0.0);
        if let Some(px) = fast.then(|| taps.all_inside(&pixels, d)).flatten() {
            // the usual case, without a test per tap: the same sums
            for c in 0..d.c {
                let g = grad[c * d.n + p].to_f64();
                for (k, offset) in offsets.into_iter().enumerate() {
                    let v = px[offset + c].to_f64();
                    sx += g * v * dwx[k];
                    sy += g * v * dwy[k];
                }
            }
            (g_x[p], g_y[p]) = (T::from_f64(sx), T::from_f64(sy));
            continue;
        }
        for c in 0..d.c {
            let g = grad[c * d.n + p].to_f64();
            for k in 0..4 {
                if !taps.has(k) {
                    continue;
                }
                let i = taps.index[k] as usize;
                if wanted.image {
                    g_img[c * size + i] += g * weights[k];
                }
                if wanted.coords {
                    let v = pixels[i * d.c + c].to_f64();
                    sx += g * v * dwx[k];
                    sy += g * v * dwy[k];
                }
            }
        }
        if wanted.coords {
            let (sx, sy) = if taps.finite {
                (sx, sy)
            } else {
                (f64::NAN, f64::NAN)
            };
            (g_x[p], g_y[p]) = (T::from_f64(sx), T::from_f64(sy));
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
        let fused = |t: Taps| -> [Tap; 4] {
            let (weights, (dwx, dwy)) = (t.weights(), t.weight_slopes());
            std::array::from_fn(|k| {
                let index = t.has(k).then_some(t.index[k] as usize);
                (index, weights[k], dwx[k], dwy[k])
            })
        };
        let (h, w) = (5, 7);
        let coords = [
            -1e30, -3.0, -1.5, -1.0, -0.999, -0.5, 0.0, 0.25, 1.0, 3.5, 5.999, 6.0, 6.5, 7.0, 8.5,
            1e30,
        ];
        // the weights of the taps inside the image (the others are never read)
        let bits = |t: [Tap; 4]| {
            t.map(|(i, a, b, c)| i.map(|i| (i, a.to_bits(), b.to_bits(), c.to_bits())))
        };
        for &x in &coords {
            for &y in &coords {
                let t = Taps::of(x, y, h, w);
                assert!(t.finite, "({x}, {y})");
                assert_eq!(bits(fused(t)), bits(reference(x, y, h, w)), "({x}, {y})");
                assert_dispatched_kernels_match_the_portable_build(x, y, h, w);
            }
        }
        for (x, y) in [
            (f64::NAN, 1.0),
            (1.0, f64::INFINITY),
            (f64::NEG_INFINITY, 0.0),
        ] {
            let t = Taps::of(x, y, h, w);
            assert!(!t.finite && t.inside == 0, "({x}, {y})");
        }
    }

    /// The kernels the CPU's widest SIMD runs give the portable build's bits at one point
    /// of an `h x w` two-channel image: samples, and the gradients by image and point.
    fn assert_dispatched_kernels_match_the_portable_build(x: f64, y: f64, h: usize, w: usize) {
        let d = Dims {
            b: 1,
            c: 2,
            h,
            w,
            n: 1,
        };
        let img: Vec<f64> = (0..2 * h * w).map(|k| (k as f64 * 0.37).sin()).collect();
        let (mut fast, mut portable) = (vec![0.0; 2], vec![0.0; 2]);
        sample_item(&img, &[x], &[y], d, &mut fast);
        sample_item_body(&img, &[x], &[y], d, &mut portable);
        let bits = |v: &[f64]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast), bits(&portable), "samples at ({x}, {y})");
        let wanted = Wanted {
            image: true,
            coords: true,
        };
        let gradients = |dispatched: bool| {
            let (mut g_img, mut g_x, mut g_y) = (vec![0.0; 2 * h * w], vec![0.0], vec![0.0]);
            let item = ItemBwd {
                img: &img,
                xs: &[x],
                ys: &[y],
                grad: &[0.75, -1.25],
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
        assert_eq!(gradients(true), gradients(false), "gradients at ({x}, {y})");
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

    /// A `(2, 3, 5, 6)` image, 11 sample points per item (some outside the image, none on an
    /// integer coordinate, where the gradient by x or y jumps) and output weights.
    fn random_inputs(dtype: DType) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let image = Tensor::randn(0f64, 1.0, (2, 3, 5, 6), &dev).unwrap();
        let x = Tensor::rand(-1.6f64, 6.6, (2, 1, 1, 11), &dev).unwrap();
        let y = Tensor::rand(-1.6f64, 5.6, (2, 1, 1, 11), &dev).unwrap();
        let w = Tensor::randn(0f64, 1.0, (2, 3, 1, 11), &dev).unwrap();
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
