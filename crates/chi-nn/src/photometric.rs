//! The photometric error of an image and its reconstruction (Monodepth2, the paper's eq. 9):
//! per pixel, over the `C` channels,
//! `dssim_weight * mean_c clamp((1 - SSIM_c) / 2, 0, 1) + l1_weight * mean_c |x_c - y_c|`,
//! an `(B, 1, H, W)` map.
//!
//! On the CPU [`photometric_error`] is one fused op (a candle `CustomOp2`: the SSIM planes of
//! [`crate::ssim`], the clamp, the L1 term and the channel mean in one pass, and one more for
//! the gradients of both images) instead of a dozen full-size tensors and their backward
//! ops; elsewhere it is [`photometric_error_composed`], the same from candle's ops, which the
//! tests compare it against.

use crate::dispatch::{binary, packed_backward2, packed_shape, ternary};
use crate::ssim::{
    for_each_window, packed_plane_gradients, per_plane, plane_size, ssim, ssim_and_partials,
    ssim_backward,
};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};

/// The photometric error map `(B, 1, H, W)` of two `(B, C, H, W)` images in [0, 1].
pub fn photometric_error(
    x: &Tensor,
    y: &Tensor,
    dssim_weight: f64,
    l1_weight: f64,
) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return photometric_error_composed(x, y, dssim_weight, l1_weight);
    }
    let op = FusedPhotometric {
        dssim_weight,
        l1_weight,
    };
    x.contiguous()?.apply_op2(&y.contiguous()?, op)
}

/// [`photometric_error`] from candle's ops (any device).
pub fn photometric_error_composed(
    x: &Tensor,
    y: &Tensor,
    dssim_weight: f64,
    l1_weight: f64,
) -> Result<Tensor> {
    let dssim = ssim(x, y)?
        .affine(-0.5, 0.5)?
        .clamp(0.0, 1.0)?
        .mean_keepdim(1)?;
    let l1 = (x - y)?.abs()?.mean_keepdim(1)?;
    dssim.affine(dssim_weight, 0.0)? + l1.affine(l1_weight, 0.0)?
}

/// The error map of two images.
#[derive(Clone, Copy)]
struct FusedPhotometric {
    dssim_weight: f64,
    l1_weight: f64,
}

/// The wanted gradients of [`FusedPhotometric`] by the two images (`[x, y]`), packed one
/// after another, from `(x, y, output gradient)`.
struct FusedPhotometricBwd(FusedPhotometric, [bool; 2]);

/// Channels of a `(B, C, H, W)` layout.
fn channels(l: &Layout) -> usize {
    l.dims()[1]
}

/// `clamp((1 - s) / 2, 0, 1)` and its derivative by `s`, which candle's `clamp` (a maximum and a
/// minimum) halves where the value sits on a bound.
#[inline(always)]
fn dssim(s: f64) -> (f64, f64) {
    let d = (1.0 - s) * 0.5;
    let slope = if d > 0.0 && d < 1.0 {
        -0.5
    } else if d == 0.0 || d == 1.0 {
        -0.25
    } else {
        0.0
    };
    (d.clamp(0.0, 1.0), slope)
}

crate::simd_kernel! {
    /// One plane's share of the error map: `dssim_weight * dssim + l1_weight * |x - y|`, the
    /// weights already divided by the channel count ([`FusedPhotometric::per_channel`]).
    fn error_plane(x: &[f64], y: &[f64], h: usize, w: usize, dssim_weight: f64, l1_weight: f64)
        -> Vec<f64> = error_plane_body;
}

#[inline(always)]
fn error_plane_body(
    x: &[f64],
    y: &[f64],
    h: usize,
    w: usize,
    dssim_weight: f64,
    l1_weight: f64,
) -> Vec<f64> {
    let mut out = vec![0.0; h * w];
    for_each_window(x, y, h, w, |k, m| {
        let (s, _) = ssim_and_partials(m);
        out[k] = dssim_weight * dssim(s).0 + l1_weight * (x[k] - y[k]).abs();
    });
    out
}

crate::simd_kernel! {
    /// Gradients by x and by y of one plane's share ([`error_plane`]'s, with the same
    /// weights), `g` being the map's gradient; each only if `wanted`, else empty.
    fn error_plane_bwd(x: &[f64], y: &[f64], g: &[f64], h: usize, w: usize,
        weights: (f64, f64), wanted: [bool; 2]) -> (Vec<f64>, Vec<f64>) = error_plane_bwd_body;
}

#[inline(always)]
fn error_plane_bwd_body(
    x: &[f64],
    y: &[f64],
    g: &[f64],
    h: usize,
    w: usize,
    (dssim_weight, l1_weight): (f64, f64),
    wanted: [bool; 2],
) -> (Vec<f64>, Vec<f64>) {
    let (mut gx, mut gy) =
        ssim_backward(x, y, g, h, w, wanted, |g, s| g * dssim_weight * dssim(s).1);
    let l1 = |k: usize| {
        // candle's |v| passes +1 at v = 0
        let sign = if x[k] - y[k] >= 0.0 { 1.0 } else { -1.0 };
        g[k] * l1_weight * sign
    };
    // each an empty vector where not wanted
    for (k, gx) in gx.iter_mut().enumerate() {
        *gx += l1(k);
    }
    for (k, gy) in gy.iter_mut().enumerate() {
        *gy -= l1(k);
    }
    (gx, gy)
}

impl CustomOp2 for FusedPhotometric {
    fn name(&self) -> &'static str {
        "fused-photometric"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (h, w) = plane_size(self.name(), l1.dims(), l2.dims())?;
        let c = channels(l1);
        let out = binary!(self.name(), (s1, l1), (s2, l2), |x, y| self
            .map(x, y, h, w, c));
        let dims = l1.dims();
        Ok((out, Shape::from((dims[0], 1, h, w))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        packed_backward2(x, y, grad, |wanted| FusedPhotometricBwd(*self, wanted))
    }
}

impl FusedPhotometric {
    /// The weights of one channel's share of `c`: `(dssim_weight, l1_weight) / c`.
    fn per_channel(&self, c: usize) -> (f64, f64) {
        (self.dssim_weight / c as f64, self.l1_weight / c as f64)
    }

    /// The error map of `(B, C, h, w)` images, channel shares summed in channel order.
    fn map<T: WithDType>(&self, x: &[T], y: &[T], h: usize, w: usize, c: usize) -> Vec<T> {
        let (a, b) = self.per_channel(c);
        let planes = per_plane(x, y, h * w, |xp, yp, _| error_plane(xp, yp, h, w, a, b));
        let mut out = Vec::with_capacity(planes.len() / c * h * w);
        for image in planes.chunks(c) {
            // plane by plane, so that the loop vectorises (a sum's -0 start adds nothing)
            let mut sum = image[0].clone();
            for plane in &image[1..] {
                for (s, v) in sum.iter_mut().zip(plane) {
                    *s += v;
                }
            }
            out.extend(sum.into_iter().map(T::from_f64));
        }
        out
    }
}

impl CustomOp3 for FusedPhotometricBwd {
    fn name(&self) -> &'static str {
        "fused-photometric-bwd"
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
        let (h, w) = plane_size(self.name(), l1.dims(), l2.dims())?;
        let c = channels(l1);
        if l3.dims() != [l1.dims()[0], 1, h, w] {
            candle_core::bail!(
                "{}: gradient {:?} does not fit images {:?}",
                self.name(),
                l3.dims(),
                l1.dims()
            );
        }
        let (a, b) = self.0.per_channel(c);
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, y, g| {
            packed_plane_gradients(x, y, g, h * w, |xp, yp, gp| {
                error_plane_bwd(xp, yp, gp, h, w, (a, b), self.1)
            })
        });
        let n = l1.shape().elem_count();
        Ok((out, packed_shape(&[(self.1[0], n), (self.1[1], n)])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ssim::tests::assert_same_plane_bits;
    use crate::testing::{check_finite_differences, check_same};
    use candle_core::{DType, Device};

    /// The kernels the CPU's widest SIMD runs give the portable build's bits.
    #[test]
    fn dispatched_planes_match_the_portable_build_bit_for_bit() {
        let (h, w, a, b) = (7, 11, 0.85, 0.15);
        assert_same_plane_bits(
            h,
            w,
            (&|x, y| error_plane(x, y, h, w, a, b), &|x, y, g| {
                error_plane_bwd(x, y, g, h, w, (a, b), [true, true])
            }),
            (&|x, y| error_plane_body(x, y, h, w, a, b), &|x, y, g| {
                error_plane_bwd_body(x, y, g, h, w, (a, b), [true, true])
            }),
        );
    }

    fn pair(dtype: DType, channels: usize) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f64, 1.0, (2, channels, 5, 6), &dev).unwrap();
        let y = Tensor::rand(0f64, 1.0, (2, channels, 5, 6), &dev).unwrap();
        let w = Tensor::randn(0f64, 1.0, (2, 1, 5, 6), &dev).unwrap();
        let cast = |t: Tensor| t.to_dtype(dtype).unwrap();
        (vec![cast(x), cast(y)], cast(w))
    }

    #[test]
    fn fused_gradients_match_finite_differences_in_f64() {
        for channels in [1, 3] {
            let (inputs, w) = pair(DType::F64, channels);
            let f = |t: &[Tensor]| photometric_error(&t[0], &t[1], 0.85, 0.15);
            check_finite_differences(&f, &inputs, &w, 1e-5);
        }
    }

    #[test]
    fn fused_matches_the_composed_ops_in_value_and_gradient() {
        for (channels, weights) in [(3, (0.85, 0.15)), (3, (0.4, 0.1)), (1, (0.5, 0.0))] {
            let (inputs, w) = pair(DType::F32, channels);
            check_same(
                &|t| photometric_error(&t[0], &t[1], weights.0, weights.1),
                &|t| photometric_error_composed(&t[0], &t[1], weights.0, weights.1),
                &inputs,
                &w,
                1e-4,
            );
        }
    }

    #[test]
    fn the_error_of_a_pixel_matches_its_hand_computed_value() {
        // constant images c and d: SSIM (2cd + C1) / (c^2 + d^2 + C1), L1 |c - d|
        let dev = Device::Cpu;
        let (c, d) = (0.2f64, 0.6f64);
        let a = Tensor::full(c, (1, 3, 4, 4), &dev).unwrap();
        let b = Tensor::full(d, (1, 3, 4, 4), &dev).unwrap();
        let s = (2.0 * c * d + 1e-4) / (c * c + d * d + 1e-4);
        let expected = 0.85 * (1.0 - s) / 2.0 + 0.15 * (c - d).abs();
        let got: Vec<f64> = photometric_error(&a, &b, 0.85, 0.15)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert_eq!(got.len(), 16);
        assert!(
            got.iter().all(|v| (v - expected).abs() < 1e-12),
            "{got:?} vs {expected}"
        );
    }
}
