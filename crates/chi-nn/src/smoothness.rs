//! Edge-aware smoothness of a depth map (Monodepth2; the paper's smoothness term): with `d`
//! the depth or its inverse normalised by its mean over each image, and `I` the image,
//! `mean(|dx d| exp(-mean_c |dx I|)) + mean(|dy d| exp(-mean_c |dy I|))`, the forward
//! differences zero at the far edge and the means over every pixel of the batch. A scalar.
//!
//! On the CPU [`edge_aware_smoothness`] is one fused op (a candle `CustomOp2`, each image of
//! the batch in parallel, sums in f64, the edge weights' `exp` in the input's precision, and
//! one more pass for the gradients) instead of some
//! twenty full-size tensors and their backward ops; elsewhere it is
//! [`edge_aware_smoothness_composed`], the same from candle's ops, which the tests compare
//! it against.

use crate::dispatch::{binary, packed_backward2, packed_shape, ternary, Real};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

/// The smoothness of `depth` `(B, 1, H, W)` along the edges of `image` `(B, C, H, W)`: of the
/// inverse depth normalised by its mean (the paper) when `inverse`, else of the normalised
/// depth (the official code).
pub fn edge_aware_smoothness(depth: &Tensor, image: &Tensor, inverse: bool) -> Result<Tensor> {
    if !depth.device().is_cpu() {
        return edge_aware_smoothness_composed(depth, image, inverse);
    }
    let op = FusedSmoothness { inverse };
    depth.contiguous()?.apply_op2(&image.contiguous()?, op)
}

/// [`edge_aware_smoothness`] from candle's ops (any device).
pub fn edge_aware_smoothness_composed(
    depth: &Tensor,
    image: &Tensor,
    inverse: bool,
) -> Result<Tensor> {
    let d = if inverse {
        depth.recip()?
    } else {
        depth.clone()
    };
    let mean = d.mean_keepdim(3)?.mean_keepdim(2)?;
    let (ddx, ddy) = forward_differences(&d.broadcast_div(&mean)?)?;
    let (idx, idy) = forward_differences(image)?;
    let wx = idx.abs()?.mean_keepdim(1)?.neg()?.exp()?;
    let wy = idy.abs()?.mean_keepdim(1)?.neg()?.exp()?;
    ddx.abs()?.mul(&wx)?.mean_all()? + ddy.abs()?.mul(&wy)?.mean_all()?
}

/// Forward differences of `(B, C, H, W)` along x and along y, zero at the far edge so that
/// they keep the size.
pub fn forward_differences(x: &Tensor) -> Result<(Tensor, Tensor)> {
    let (_, _, h, w) = x.dims4()?;
    let dx = (x.narrow(3, 1, w - 1)? - x.narrow(3, 0, w - 1)?)?.pad_with_zeros(3, 0, 1)?;
    let dy = (x.narrow(2, 1, h - 1)? - x.narrow(2, 0, h - 1)?)?.pad_with_zeros(2, 0, 1)?;
    Ok((dx, dy))
}

/// The smoothness of a depth map and its image.
#[derive(Clone, Copy)]
struct FusedSmoothness {
    inverse: bool,
}

/// The wanted gradients of [`FusedSmoothness`] (`[depth, image]`), packed one after another,
/// from `(depth, image, output gradient)`.
struct FusedSmoothnessBwd {
    op: FusedSmoothness,
    wanted: [bool; 2],
}

/// `(B, C, H, W)` of a depth map and an image that fit each other, or an error naming `op`.
fn sizes(op: &str, depth: &[usize], image: &[usize]) -> Result<[usize; 4]> {
    match (depth, image) {
        (&[b, 1, h, w], &[bi, c, hi, wi])
            if (b, h, w) == (bi, hi, wi) && b * c * h * w > 0 && h > 1 && w > 1 =>
        {
            Ok([b, c, h, w])
        }
        _ => candle_core::bail!(
            "{op}: depth {depth:?} must be (B, 1, H, W) and image {image:?} (B, C, H, W) of the \
             same B, H, W (H, W at least 2)"
        ),
    }
}

/// One image's planes in f64: the smoothed quantity `d` (H, W) and the image (C, H, W).
struct Planes {
    d: Vec<f64>,
    /// Mean of `d`.
    mean: f64,
    /// Edge weights `exp(-mean_c |dx I|)` and `exp(-mean_c |dy I|)` (zero-padded ends: 1).
    wx: Vec<f64>,
    wy: Vec<f64>,
}

/// `+1` for `v >= 0`, else `-1`: the derivative of `|v|` that candle's backward uses.
#[inline(always)]
fn sign(v: f64) -> f64 {
    if v >= 0.0 {
        1.0
    } else {
        -1.0
    }
}

/// The rows and columns of an `h x w` plane whose forward difference along x or y stays
/// inside it, and the step to the next element: `(rows, cols, step)`.
#[inline(always)]
fn difference_span(h: usize, w: usize, along_y: bool) -> (usize, usize, usize) {
    if along_y {
        (h - 1, w, w)
    } else {
        (h, w - 1, 1)
    }
}

/// The forward differences `v[k + step] - v[k]` of an `h x w` plane that stay inside it, as
/// `(k, difference)`: along x (`step` 1) or along y (`step` w).
#[inline(always)]
fn differences<'a, T: WithDType>(
    v: &'a [T],
    h: usize,
    w: usize,
    along_y: bool,
) -> impl Iterator<Item = (usize, f64)> + 'a {
    let (rows, cols, step) = difference_span(h, w, along_y);
    (0..rows).flat_map(move |j| {
        (j * w..j * w + cols).map(move |k| (k, v[k + step].to_f64() - v[k].to_f64()))
    })
}

/// The element types of the kernels: candle's float types.
trait Float: WithDType + Real {}

impl<T: WithDType + Real> Float for T {}

crate::simd_kernel! {
    /// One image's planes: its depth `(H, W)` (inverted when `inverse`) and the edge weights
    /// of its image `(C, H, W)`.
    fn planes<T: Float>(depth: &[T], image: &[T], c: usize, h: usize, w: usize, inverse: bool)
        -> Planes = planes_body;
}

#[inline(always)]
fn planes_body<T: Float>(
    depth: &[T],
    image: &[T],
    c: usize,
    h: usize,
    w: usize,
    inverse: bool,
) -> Planes {
    // loops into buffers, not `collect` (whose out-of-line code would not be compiled for
    // the kernel's SIMD target)
    let mut d = vec![0.0; depth.len()];
    for (d, v) in d.iter_mut().zip(depth) {
        *d = if inverse {
            1.0 / v.to_f64()
        } else {
            v.to_f64()
        };
    }
    let mean = d.iter().sum::<f64>() / (h * w) as f64;
    Planes {
        d,
        mean,
        wx: edge_weights(image, c, h, w, false),
        wy: edge_weights(image, c, h, w, true),
    }
}

/// `exp(-mean_c |difference|)` of an image `(C, H, W)` along x or y (1 where the difference
/// leaves the plane), the channel sums in f64 in channel order and the `exp` in the input's
/// precision (the f32 one vectorises). Row by row, so that the loops vectorise.
#[inline(always)]
fn edge_weights<T: Float>(image: &[T], c: usize, h: usize, w: usize, along_y: bool) -> Vec<f64> {
    let mut s = vec![0.0; h * w];
    let (rows, cols, step) = difference_span(h, w, along_y);
    for plane in image.chunks_exact(h * w) {
        for j in 0..rows {
            let start = j * w;
            let (here, next) = (&plane[start..][..cols], &plane[start + step..][..cols]);
            for ((s, a), b) in s[start..][..cols].iter_mut().zip(here).zip(next) {
                *s += (b.to_f64() - a.to_f64()).abs();
            }
        }
    }
    let scale = c as f64;
    for s in s.iter_mut() {
        *s = Real::exp(<T as Real>::from_f64(-*s / scale)).to_f64();
    }
    s
}

crate::simd_kernel! {
    /// `sum_k |(d[k + step] - d[k]) / mean| weights[k]` over the forward differences of an
    /// `h x w` plane along x or y that stay inside it, in row order: the terms a row at a time,
    /// so that their loop vectorises, then summed in order.
    fn weighted_sum(d: &[f64], weights: &[f64], mean: f64, h: usize, w: usize, along_y: bool)
        -> f64 = weighted_sum_body;
}

#[inline(always)]
fn weighted_sum_body(
    d: &[f64],
    weights: &[f64],
    mean: f64,
    h: usize,
    w: usize,
    along_y: bool,
) -> f64 {
    let (rows, cols, step) = difference_span(h, w, along_y);
    let (mut terms, mut sum) = (vec![0.0; cols], 0.0);
    for j in 0..rows {
        let start = j * w;
        let (here, next) = (&d[start..][..cols], &d[start + step..][..cols]);
        let weights = &weights[start..][..cols];
        for (t, ((a, b), wt)) in terms.iter_mut().zip(here.iter().zip(next).zip(weights)) {
            *t = ((b - a) / mean).abs() * wt;
        }
        for t in &terms {
            sum += t;
        }
    }
    sum
}

crate::simd_kernel! {
    /// The gradient of one image's share of the smoothness (scaled by `g`) by the normalised
    /// plane `n = d / mean` of `p`, and by its two edge weights.
    fn normalised_gradient(p: &Planes, g: f64, h: usize, w: usize) -> (Vec<f64>, [Vec<f64>; 2]) =
        normalised_gradient_body;
}

/// [`normalised_gradient`]: per difference `s = g sign(dn) weight` (added to the difference's
/// far end and taken from its near end) and `g |dn|` (by the weight). Each gradient element
/// takes its terms in the order of a pass along x and then along y over the differences (the
/// term of the difference ending at it, then of the one starting at it), written row by row
/// so that the loops vectorise.
#[inline(always)]
fn normalised_gradient_body(p: &Planes, g: f64, h: usize, w: usize) -> (Vec<f64>, [Vec<f64>; 2]) {
    let mut s = [vec![0.0; h * w], vec![0.0; h * w]];
    let mut by_weight = [vec![0.0; h * w], vec![0.0; h * w]];
    for (along_y, (s, by_weight)) in s.iter_mut().zip(by_weight.iter_mut()).enumerate() {
        let along_y = along_y == 1;
        let weights = if along_y { &p.wy } else { &p.wx };
        let (rows, cols, step) = difference_span(h, w, along_y);
        for j in 0..rows {
            let start = j * w;
            let (here, next) = (&p.d[start..][..cols], &p.d[start + step..][..cols]);
            let (weights, s) = (&weights[start..][..cols], &mut s[start..][..cols]);
            let by_weight = &mut by_weight[start..][..cols];
            for k in 0..cols {
                let dn = (next[k] - here[k]) / p.mean;
                s[k] = g * sign(dn) * weights[k];
                by_weight[k] = g * dn.abs();
            }
        }
    }
    let [sx, sy] = &s;
    let mut gn = vec![0.0; h * w];
    for j in 0..h {
        let row = j * w;
        let (gn, sx) = (&mut gn[row..][..w], &sx[row..][..w]);
        // along x: + the difference ending here (from column 1), - the one starting here (up
        // to column w - 2)
        gn[0] = 0.0 - sx[0];
        for i in 1..w - 1 {
            gn[i] = (0.0 + sx[i - 1]) - sx[i];
        }
        gn[w - 1] = 0.0 + sx[w - 2];
        // along y: + the difference ending here (from row 1), - the one starting here (up to
        // row h - 2)
        if j >= 1 {
            for (gn, above) in gn.iter_mut().zip(&sy[row - w..][..w]) {
                *gn += above;
            }
        }
        if j + 1 < h {
            for (gn, here) in gn.iter_mut().zip(&sy[row..][..w]) {
                *gn -= here;
            }
        }
    }
    (gn, by_weight)
}

impl FusedSmoothness {
    fn planes<T: Float>(&self, depth: &[T], image: &[T], c: usize, h: usize, w: usize) -> Planes {
        planes(depth, image, c, h, w, self.inverse)
    }

    /// One image's sum of `|dx n| wx + |dy n| wy` (not yet divided by the pixel count).
    fn image_sum<T: Float>(&self, depth: &[T], image: &[T], c: usize, h: usize, w: usize) -> f64 {
        let p = self.planes(depth, image, c, h, w);
        let sx = weighted_sum(&p.d, &p.wx, p.mean, h, w, false);
        let sy = weighted_sum(&p.d, &p.wy, p.mean, h, w, true);
        sx + sy
    }

    /// One image's gradients by its depth and (when `want_image`) by its image, of the image's
    /// share of the output scaled by `g` (the output gradient over the batch's pixel count).
    fn image_gradients<T: Float>(
        &self,
        depth: &[T],
        image: &[T],
        (c, h, w): (usize, usize, usize),
        g: f64,
        want_image: bool,
    ) -> (Vec<T>, Vec<T>) {
        let p = self.planes(depth, image, c, h, w);
        // by n = d / mean, and by the edge weights
        let (gn, by_weight) = normalised_gradient(&p, g, h, w);
        // n_k = d_k / m, m = mean(d): dL/dd_r = gn_r / m - sum_k gn_k d_k / (m^2 H W)
        let through_mean = gn.iter().zip(&p.d).map(|(g, d)| g * d).sum::<f64>()
            / (p.mean * p.mean * (h * w) as f64);
        let gd = gn.iter().zip(&p.d).map(|(&gn, &d)| {
            let gd = gn / p.mean - through_mean;
            // d = 1 / depth: d(d)/d(depth) = -d^2
            <T as Real>::from_f64(if self.inverse { -gd * d * d } else { gd })
        });
        let gd: Vec<T> = gd.collect();
        if !want_image {
            return (gd, Vec::new());
        }
        // w = exp(-s / C), s = sum_c |I_c[next] - I_c[k]|: dw/dI_c[next] = -w sign / C
        let mut gi = vec![0.0; c * h * w];
        for (plane, out) in image.chunks(h * w).zip(gi.chunks_mut(h * w)) {
            for ((along_y, weights), by_weight) in
                [(false, &p.wx), (true, &p.wy)].into_iter().zip(&by_weight)
            {
                let step = if along_y { w } else { 1 };
                for (k, dv) in differences(plane, h, w, along_y) {
                    let s = by_weight[k] * weights[k] * sign(dv) / c as f64;
                    out[k + step] -= s;
                    out[k] += s;
                }
            }
        }
        (gd, gi.into_iter().map(<T as Real>::from_f64).collect())
    }
}

impl CustomOp2 for FusedSmoothness {
    fn name(&self) -> &'static str {
        "fused-smoothness"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let [b, c, h, w] = sizes(self.name(), l1.dims(), l2.dims())?;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |depth, image| {
            let sums: Vec<f64> = depth
                .par_chunks(h * w)
                .zip(image.par_chunks(c * h * w))
                .map(|(d, i)| self.image_sum(d, i, c, h, w))
                .collect();
            // summed in image order, whatever the threads
            vec![WithDType::from_f64(
                sums.iter().sum::<f64>() / (b * h * w) as f64,
            )]
        });
        Ok((out, Shape::from(())))
    }

    fn bwd(
        &self,
        depth: &Tensor,
        image: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        packed_backward2(depth, image, grad, |wanted| FusedSmoothnessBwd {
            op: *self,
            wanted,
        })
    }
}

impl CustomOp3 for FusedSmoothnessBwd {
    fn name(&self) -> &'static str {
        "fused-smoothness-bwd"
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
        let [b, c, h, w] = sizes(self.name(), l1.dims(), l2.dims())?;
        if l3.shape().elem_count() != 1 {
            candle_core::bail!("{}: gradient {:?} must be a scalar", self.name(), l3.dims());
        }
        let out = ternary!(
            self.name(),
            (s1, l1),
            (s2, l2),
            (s3, l3),
            |depth, image, g| {
                let g = g[0].to_f64() / (b * h * w) as f64;
                let images: Vec<_> = depth
                    .par_chunks(h * w)
                    .zip(image.par_chunks(c * h * w))
                    .map(|(d, i)| self.op.image_gradients(d, i, (c, h, w), g, self.wanted[1]))
                    .collect();
                let (gd, gi): (Vec<_>, Vec<_>) = images.into_iter().unzip();
                let mut out = if self.wanted[0] {
                    gd.concat()
                } else {
                    Vec::new()
                };
                out.extend(gi.concat());
                out
            }
        );
        let parts = [(self.wanted[0], b * h * w), (self.wanted[1], b * c * h * w)];
        Ok((out, packed_shape(&parts)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{check_constant_inputs, check_finite_differences, check_same};
    use candle_core::{DType, Device};

    /// A positive depth map and an image, `(2, 1, 5, 6)` and `(2, C, 5, 6)`, and the scalar
    /// weight of the tests' sums.
    fn inputs(dtype: DType, channels: usize) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let depth = Tensor::rand(0.5f64, 4.0, (2, 1, 5, 6), &dev).unwrap();
        let image = Tensor::rand(0f64, 1.0, (2, channels, 5, 6), &dev).unwrap();
        let cast = |t: Tensor| t.to_dtype(dtype).unwrap();
        let w = Tensor::new(1.7f64, &dev).unwrap();
        (vec![cast(depth), cast(image)], cast(w))
    }

    /// The planes the CPU's widest SIMD computes are the portable build's bits, in f32 (whose
    /// `exp` is the vectorised one) and f64.
    #[test]
    fn dispatched_planes_match_the_portable_build_bit_for_bit() {
        let (c, h, w) = (3, 7, 11);
        let bits = |p: Planes| {
            let all = [p.d, p.wx, p.wy, vec![p.mean]].concat();
            all.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        };
        let depth: Vec<f32> = crate::dispatch::test_values(h * w, 3)
            .iter()
            .map(|v| v.abs() + 0.5)
            .collect();
        let image = crate::dispatch::test_values(c * h * w, 4);
        for inverse in [true, false] {
            assert_eq!(
                bits(planes(&depth, &image, c, h, w, inverse)),
                bits(planes_body(&depth, &image, c, h, w, inverse))
            );
            let (depth, image): (Vec<f64>, Vec<f64>) = (
                depth.iter().map(|&v| v as f64).collect(),
                image.iter().map(|&v| v as f64).collect(),
            );
            assert_eq!(
                bits(planes(&depth, &image, c, h, w, inverse)),
                bits(planes_body(&depth, &image, c, h, w, inverse))
            );
        }
    }

    /// The row kernels of the depth's sum and gradient give the bits of a pass over the
    /// differences one at a time (the formulation they replaced), dispatched or portable.
    #[test]
    fn row_kernels_give_the_bits_of_a_pass_over_the_differences() {
        let (c, h, w, g) = (3, 6, 9, 0.37);
        let depth: Vec<f64> = crate::dispatch::test_values(h * w, 5)
            .iter()
            .map(|v| (v.abs() + 0.5) as f64)
            .collect();
        let image: Vec<f64> = crate::dispatch::test_values(c * h * w, 6)
            .iter()
            .map(|&v| v as f64)
            .collect();
        let p = planes_body(&depth, &image, c, h, w, true);
        let bits = |v: &[f64]| v.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        let (mut sums, mut gn) = ([0.0; 2], vec![0.0; h * w]);
        let mut by_weight = [vec![0.0; h * w], vec![0.0; h * w]];
        for (along_y, weights) in [(false, &p.wx), (true, &p.wy)] {
            let step = if along_y { w } else { 1 };
            for (k, dd) in differences(&p.d, h, w, along_y) {
                let dn = dd / p.mean;
                sums[along_y as usize] += dn.abs() * weights[k];
                let s = g * sign(dn) * weights[k];
                gn[k + step] += s;
                gn[k] -= s;
                by_weight[along_y as usize][k] = g * dn.abs();
            }
        }
        for (along_y, weights) in [(false, &p.wx), (true, &p.wy)] {
            let want = sums[along_y as usize].to_bits();
            let sum = weighted_sum(&p.d, weights, p.mean, h, w, along_y);
            assert_eq!(sum.to_bits(), want);
            let sum = weighted_sum_body(&p.d, weights, p.mean, h, w, along_y);
            assert_eq!(sum.to_bits(), want);
        }
        for (gn_new, by_weight_new) in [
            normalised_gradient(&p, g, h, w),
            normalised_gradient_body(&p, g, h, w),
        ] {
            assert_eq!(bits(&gn_new), bits(&gn));
            for (new, old) in by_weight_new.iter().zip(&by_weight) {
                assert_eq!(bits(new), bits(old));
            }
        }
    }

    #[test]
    fn fused_gradients_match_finite_differences_in_f64() {
        for (channels, inverse) in [(1, true), (3, true), (3, false)] {
            let (inputs, w) = inputs(DType::F64, channels);
            let f = |t: &[Tensor]| edge_aware_smoothness(&t[0], &t[1], inverse);
            check_finite_differences(&f, &inputs, &w, 1e-5);
        }
    }

    #[test]
    fn fused_matches_the_composed_ops_in_value_and_gradient() {
        for (channels, inverse) in [(3, true), (3, false), (1, true)] {
            let (inputs, w) = inputs(DType::F32, channels);
            check_same(
                &|t| edge_aware_smoothness(&t[0], &t[1], inverse),
                &|t| edge_aware_smoothness_composed(&t[0], &t[1], inverse),
                &inputs,
                &w,
                1e-4,
            );
        }
    }

    #[test]
    fn a_data_image_gets_no_gradient_and_the_depth_the_same() {
        let (inputs, w) = inputs(DType::F64, 3);
        check_constant_inputs(
            &|t| edge_aware_smoothness(&t[0], &t[1], true),
            &inputs,
            &w,
            &[1],
        );
    }

    #[test]
    fn a_ramp_on_a_flat_image_has_its_hand_computed_smoothness() {
        // depth d = 1 + i along x on an image without edges (weights 1): the normalised depth
        // n = d / mean(d) steps by 1 / mean(d) along x and not along y, so the term is
        // (w - 1) h / mean(d) / (h w)
        let dev = Device::Cpu;
        let (h, w) = (3usize, 4usize);
        let ramp: Vec<f64> = (0..h * w).map(|k| 1.0 + (k % w) as f64).collect();
        let depth = Tensor::from_vec(ramp, (1, 1, h, w), &dev).unwrap();
        let image = Tensor::full(0.3f64, (1, 3, h, w), &dev).unwrap();
        let mean = 2.5;
        let expected = (w - 1) as f64 * h as f64 / mean / (h * w) as f64;
        let got: f64 = edge_aware_smoothness(&depth, &image, false)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((got - expected).abs() < 1e-12, "{got} vs {expected}");
    }

    #[test]
    fn mismatched_inputs_are_refused_with_the_ops_name() {
        let dev = Device::Cpu;
        let depth = Tensor::ones((2, 1, 5, 6), DType::F32, &dev).unwrap();
        let image = Tensor::ones((2, 3, 5, 7), DType::F32, &dev).unwrap();
        let err = edge_aware_smoothness(&depth, &image, true)
            .unwrap_err()
            .to_string();
        assert!(err.contains("fused-smoothness"), "{err}");
    }
}
