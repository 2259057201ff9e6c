//! 3x3 SSIM (Wang et al. 2004) as used by Monodepth2 and the paper: local means, variances and
//! covariance over 3x3 windows (replicate padding), C1 = 0.01^2, C2 = 0.03^2.
//!
//! On the CPU [`ssim`] is one fused kernel (a candle `CustomOp2`: the five window means and
//! the map in one pass per plane, the gradients of both images in one more); elsewhere it is
//! [`ssim_composed`], the same from candle's basic ops (five box filters and about twenty
//! elementwise ops), which the tests compare it against.

use crate::dispatch::{binary, check_same_shape, packed_backward2, packed_shape, ternary};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};
use rayon::prelude::*;

const C1: f64 = 0.01 * 0.01;
const C2: f64 = 0.03 * 0.03;

/// Mean over each 3x3 window of every channel, same size as the input (edges replicated).
/// Separable sums of shifted views: unlike a grouped `conv2d`, whose backward is candle's
/// direct `conv_transpose2d`, every op here (narrow, add) has a cheap gradient.
fn box3(x: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    let padded = x.pad_with_same(2, 1, 1)?.pad_with_same(3, 1, 1)?;
    let rows = ((padded.narrow(2, 0, h)? + padded.narrow(2, 1, h)?)? + padded.narrow(2, 2, h)?)?;
    let sums = ((rows.narrow(3, 0, w)? + rows.narrow(3, 1, w)?)? + rows.narrow(3, 2, w)?)?;
    sums.affine(1.0 / 9.0, 0.0)
}

/// Per-pixel SSIM map `(B, C, H, W)` of two images in [0, 1].
pub fn ssim(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return ssim_composed(x, y);
    }
    x.contiguous()?.apply_op2(&y.contiguous()?, FusedSsim)
}

/// [`ssim`] from candle's basic ops (any device).
pub fn ssim_composed(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    let (mx, my) = (box3(x)?, box3(y)?);
    let sx = (box3(&x.sqr()?)? - mx.sqr()?)?;
    let sy = (box3(&y.sqr()?)? - my.sqr()?)?;
    let sxy = (box3(&(x * y)?)? - (&mx * &my)?)?;
    let num = ((&mx * &my)?.affine(2.0, C1)? * sxy.affine(2.0, C2)?)?;
    let den = ((mx.sqr()? + my.sqr()?)?.affine(1.0, C1)? * (sx + sy)?.affine(1.0, C2)?)?;
    num / den
}

/// 3-tap sums of a line, edges replicated: `out[k] = v[k-1] + v[k] + v[k+1]` with clamped
/// indices. As a matrix this is symmetric (the edge rows are `[2, 1, 0, ...]`), so it is its
/// own adjoint.
#[inline(always)]
fn sum3(v: &[f64], out: &mut [f64]) {
    let n = v.len();
    if n == 1 {
        out[0] = 3.0 * v[0];
        return;
    }
    out[0] = 2.0 * v[0] + v[1];
    out[n - 1] = v[n - 2] + 2.0 * v[n - 1];
    for (k, o) in out[1..n - 1].iter_mut().enumerate() {
        *o = v[k] + v[k + 1] + v[k + 2];
    }
}

/// The rows of row `i`'s 3-row window in an `h`-row plane, edges replicated: `[above, i,
/// below]`. Kept three at a time, row `r` at slot `r % 3`.
#[inline(always)]
fn window_rows(i: usize, h: usize) -> [usize; 3] {
    [i.saturating_sub(1), i, (i + 1).min(h - 1)]
}

/// `out[k] = a[k] + b[k] + c[k]` (separate slices, so the loop vectorises).
#[inline(always)]
fn add3(a: &[f64], b: &[f64], c: &[f64], out: &mut [f64]) {
    let n = out.len();
    let (a, b, c) = (&a[..n], &b[..n], &c[..n]);
    for (k, o) in out.iter_mut().enumerate() {
        *o = a[k] + b[k] + c[k];
    }
}

/// The 3x3 window means (replicate padding) of the five products `[x, y, x^2, y^2, xy]` of
/// one `h x w` plane, streamed row by row so that only three rows of sums are alive (they
/// stay in cache; whole-plane buffers did not). Separable: 3-tap row sums ([`sum3`]), then
/// the sums of the row above, the row and the row below, over 9.
pub(crate) struct WindowMeans<'a> {
    x: &'a [f64],
    y: &'a [f64],
    h: usize,
    w: usize,
    /// The row sums of the five products of rows `r` at slot `r % 3`.
    sums: [[Vec<f64>; 5]; 3],
    /// One product row, before its row sums.
    product: Vec<f64>,
    /// The next row whose sums are not computed yet.
    next: usize,
    /// The means of the last row asked for.
    means: [Vec<f64>; 5],
}

impl<'a> WindowMeans<'a> {
    #[inline(always)]
    pub(crate) fn new(x: &'a [f64], y: &'a [f64], h: usize, w: usize) -> Self {
        let rows = || std::array::from_fn(|_| vec![0.0; w]);
        Self {
            x,
            y,
            h,
            w,
            sums: std::array::from_fn(|_| rows()),
            product: vec![0.0; w],
            next: 0,
            means: rows(),
        }
    }

    /// The five window means of row `i`; rows must be asked for in order, each once.
    #[inline(always)]
    pub(crate) fn row(&mut self, i: usize) -> [&[f64]; 5] {
        let rows = window_rows(i, self.h);
        while self.next <= rows[2] {
            let r = self.next;
            let (x, y) = (
                &self.x[r * self.w..][..self.w],
                &self.y[r * self.w..][..self.w],
            );
            let [sx, sy, sxx, syy, sxy] = &mut self.sums[r % 3];
            sum3(x, sx);
            sum3(y, sy);
            let product = &mut self.product;
            for (p, a) in product.iter_mut().zip(x) {
                *p = a * a;
            }
            sum3(product, sxx);
            for (p, b) in product.iter_mut().zip(y) {
                *p = b * b;
            }
            sum3(product, syy);
            for (p, (a, b)) in product.iter_mut().zip(x.iter().zip(y)) {
                *p = a * b;
            }
            sum3(product, sxy);
            self.next += 1;
        }
        let [above, row, below] = rows.map(|r| &self.sums[r % 3]);
        for (j, means) in self.means.iter_mut().enumerate() {
            add3(&above[j], &row[j], &below[j], means);
            means.iter_mut().for_each(|m| *m /= 9.0);
        }
        let [a, b, c, d, e] = &self.means;
        [a, b, c, d, e]
    }
}

/// `f(k, means)` for every pixel `k` of a plane, in order, with its five window means
/// `[mx, my, mxx, myy, mxy]`.
#[inline(always)]
pub(crate) fn for_each_window(
    x: &[f64],
    y: &[f64],
    h: usize,
    w: usize,
    mut f: impl FnMut(usize, [f64; 5]),
) {
    let mut means = WindowMeans::new(x, y, h, w);
    for i in 0..h {
        let [m0, m1, m2, m3, m4] = means.row(i);
        for (k, &mx) in m0.iter().enumerate() {
            f(i * w + k, [mx, m1[k], m2[k], m3[k], m4[k]]);
        }
    }
}

/// SSIM of one pixel from its window means `[mx, my, mxx, myy, mxy]`, and its partial
/// derivatives by each of them.
#[inline(always)]
pub(crate) fn ssim_and_partials(m: [f64; 5]) -> (f64, [f64; 5]) {
    let [a, b, cxx, cyy, cxy] = m;
    let n1 = 2.0 * a * b + C1;
    let n2 = 2.0 * (cxy - a * b) + C2;
    let d1 = a * a + b * b + C1;
    let d2 = cxx + cyy - a * a - b * b + C2;
    let den = d1 * d2;
    let s = n1 * n2 / den;
    let (dn, dd) = ((n2 - n1) / den, s * (d2 - d1) / den);
    (
        s,
        [
            2.0 * b * dn - 2.0 * a * dd,
            2.0 * a * dn - 2.0 * b * dd,
            -s / d2,
            -s / d2,
            2.0 * n1 / den,
        ],
    )
}

crate::simd_kernel! {
    /// The map of one plane.
    fn ssim_plane(x: &[f64], y: &[f64], h: usize, w: usize) -> Vec<f64> = ssim_plane_body;
}

#[inline(always)]
fn ssim_plane_body(x: &[f64], y: &[f64], h: usize, w: usize) -> Vec<f64> {
    let mut out = vec![0.0; h * w];
    for_each_window(x, y, h, w, |k, m| out[k] = ssim_and_partials(m).0);
    out
}

crate::simd_kernel! {
    /// Gradients of `sum(g * ssim)` by x and by y of one plane (each only if `wanted`, else
    /// empty).
    fn ssim_plane_bwd(x: &[f64], y: &[f64], g: &[f64], h: usize, w: usize, wanted: [bool; 2])
        -> (Vec<f64>, Vec<f64>) = ssim_plane_bwd_body;
}

#[inline(always)]
fn ssim_plane_bwd_body(
    x: &[f64],
    y: &[f64],
    g: &[f64],
    h: usize,
    w: usize,
    wanted: [bool; 2],
) -> (Vec<f64>, Vec<f64>) {
    ssim_backward(x, y, g, h, w, wanted, |g, _| g)
}

/// Gradients of `sum(f(g_k, ssim_k))` by x and by y of one plane, where `grad(g_k, s)` is the
/// derivative of `f` by the SSIM `s` of pixel `k` whose output gradient is `g_k` (`g[k]`); each
/// only if `wanted` (else empty, and the window means only the other one needs are not
/// propagated).
#[inline(always)]
pub(crate) fn ssim_backward(
    x: &[f64],
    y: &[f64],
    g: &[f64],
    h: usize,
    w: usize,
    wanted: [bool; 2],
    grad: impl Fn(f64, f64) -> f64,
) -> (Vec<f64>, Vec<f64>) {
    // Gradients by the five window means (all of them: this loop vectorises), then back
    // through the (linear) window mean those of the wanted images need: [mx, mxx, mxy] for x,
    // [my, myy, mxy] for y. Streamed with the window means: the mean gradients of row r are
    // summed along the row; row r - 1's gradients by the images need rows r - 2 to r of them.
    let needed = [wanted[0], wanted[1], wanted[0], wanted[1], true];
    let rows = || -> [Vec<f64>; 5] { std::array::from_fn(|_| vec![0.0; w]) };
    let (mut gm, mut sums) = (rows(), [rows(), rows(), rows()]);
    let mut gx = if wanted[0] {
        vec![0.0; h * w]
    } else {
        Vec::new()
    };
    let mut gy = if wanted[1] {
        vec![0.0; h * w]
    } else {
        Vec::new()
    };
    let mut back = rows();
    let mut emit = |i: usize, sums: &[[Vec<f64>; 5]; 3]| {
        let [above, row, below] = window_rows(i, h).map(|r| &sums[r % 3]);
        for (j, back) in back.iter_mut().enumerate() {
            if needed[j] {
                add3(&above[j], &row[j], &below[j], back);
            }
        }
        let (xr, yr) = (&x[i * w..][..w], &y[i * w..][..w]);
        let [b0, b1, b2, b3, b4] = &back;
        if wanted[0] {
            let (b0, b2, b4) = (&b0[..w], &b2[..w], &b4[..w]);
            for (k, g) in gx[i * w..][..w].iter_mut().enumerate() {
                *g = b0[k] + 2.0 * xr[k] * b2[k] + yr[k] * b4[k];
            }
        }
        if wanted[1] {
            let (b1, b3, b4) = (&b1[..w], &b3[..w], &b4[..w]);
            for (k, g) in gy[i * w..][..w].iter_mut().enumerate() {
                *g = b1[k] + 2.0 * yr[k] * b3[k] + xr[k] * b4[k];
            }
        }
    };
    let mut means = WindowMeans::new(x, y, h, w);
    for r in 0..h {
        let m = means.row(r);
        let [g0, g1, g2, g3, g4] = &mut gm;
        mean_gradients(m, &g[r * w..][..w], &grad, g0, g1, g2, g3, g4);
        for (j, sum) in sums[r % 3].iter_mut().enumerate() {
            if needed[j] {
                sum3(&gm[j], sum);
            }
        }
        if r >= 1 {
            emit(r - 1, &sums);
        }
    }
    emit(h - 1, &sums);
    (gx, gy)
}

/// One row's gradients by its five window means, `o_j[k] = grad(g[k], s_k) * ds_k/dm_j / 9`
/// (the 9 of the mean). The outputs come as separate slices so that the compiler knows they
/// do not overlap and vectorises the loop.
#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn mean_gradients(
    [m0, m1, m2, m3, m4]: [&[f64]; 5],
    g: &[f64],
    grad: &impl Fn(f64, f64) -> f64,
    o0: &mut [f64],
    o1: &mut [f64],
    o2: &mut [f64],
    o3: &mut [f64],
    o4: &mut [f64],
) {
    let w = g.len();
    let (m0, m1, m2, m3, m4) = (&m0[..w], &m1[..w], &m2[..w], &m3[..w], &m4[..w]);
    let (o0, o1, o2, o3, o4) = (
        &mut o0[..w],
        &mut o1[..w],
        &mut o2[..w],
        &mut o3[..w],
        &mut o4[..w],
    );
    for k in 0..w {
        let (s, p) = ssim_and_partials([m0[k], m1[k], m2[k], m3[k], m4[k]]);
        let g = grad(g[k], s);
        [o0[k], o1[k], o2[k], o3[k], o4[k]] = p.map(|p| g * p / 9.0);
    }
}

/// Plane size `(h, w)` of a `(B, C, H, W)` layout pair of equal shapes, or an error naming
/// the op.
pub(crate) fn plane_size(op: &str, l1: &[usize], l2: &[usize]) -> Result<(usize, usize)> {
    match l1 {
        &[_, _, h, w] if l1 == l2 && h > 0 && w > 0 => Ok((h, w)),
        _ => candle_core::bail!("{op}: images {l1:?} and {l2:?} need one (B, C, H, W) shape"),
    }
}

/// `f` on every plane (of `size` elements) of two images, in parallel, in plane order.
pub(crate) fn per_plane<T: WithDType, R: Send>(
    x: &[T],
    y: &[T],
    size: usize,
    f: impl Fn(&[f64], &[f64], usize) -> R + Sync,
) -> Vec<R> {
    let to_f64 = |v: &[T]| v.iter().map(|v| v.to_f64()).collect::<Vec<_>>();
    x.par_chunks(size)
        .zip(y.par_chunks(size))
        .enumerate()
        .map(|(plane, (xp, yp))| f(&to_f64(xp), &to_f64(yp), plane))
        .collect()
}

/// The gradients by x and by y of two images' planes, packed one after another: `f` gives
/// them for one plane of `size` elements from its x, y and output-gradient plane `g` (the
/// output gradient has one plane per image plane, or one per image, shared by its channels);
/// a gradient `f` leaves empty (not wanted) takes no room.
pub(crate) fn packed_plane_gradients<T: WithDType>(
    x: &[T],
    y: &[T],
    g: &[T],
    size: usize,
    f: impl Fn(&[f64], &[f64], &[f64]) -> (Vec<f64>, Vec<f64>) + Sync,
) -> Vec<T> {
    let g: Vec<f64> = g.iter().map(|v| v.to_f64()).collect();
    let planes_per_gradient = x.len() / g.len();
    let planes = per_plane(x, y, size, |xp, yp, plane| {
        f(xp, yp, &g[(plane / planes_per_gradient) * size..][..size])
    });
    let (gx, gy): (Vec<_>, Vec<_>) = planes.into_iter().unzip();
    gx.concat()
        .into_iter()
        .chain(gy.concat())
        .map(T::from_f64)
        .collect()
}

/// The fused SSIM map of two images.
struct FusedSsim;

/// The wanted gradients of [`FusedSsim`] by the two images (`[x, y]`), packed one after
/// another, from `(x, y, output gradient)`.
struct FusedSsimBwd([bool; 2]);

impl CustomOp3 for FusedSsimBwd {
    fn name(&self) -> &'static str {
        "fused-ssim-bwd"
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
        check_same_shape(self.name(), l1, l3)?;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |x, y, g| {
            packed_plane_gradients(x, y, g, h * w, |xp, yp, gp| {
                ssim_plane_bwd(xp, yp, gp, h, w, self.0)
            })
        });
        let n = l1.shape().elem_count();
        Ok((out, packed_shape(&[(self.0[0], n), (self.0[1], n)])))
    }
}

impl CustomOp2 for FusedSsim {
    fn name(&self) -> &'static str {
        "fused-ssim"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        let (h, w) = plane_size(self.name(), l1.dims(), l2.dims())?;
        fn run<T: WithDType>(x: &[T], y: &[T], h: usize, w: usize) -> Vec<T> {
            per_plane(x, y, h * w, |xp, yp, _| ssim_plane(xp, yp, h, w))
                .concat()
                .into_iter()
                .map(T::from_f64)
                .collect()
        }
        let op = self.name();
        let out = binary!(op, (s1, l1), (s2, l2), |x, y| run(x, y, h, w));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        y: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        packed_backward2(x, y, grad, FusedSsimBwd)
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::dispatch::test_values;
    use crate::testing::{check_finite_differences, check_same};
    use candle_core::{DType, Device};

    /// One build (dispatched or portable) of a plane's map kernel and of its gradient kernel.
    pub(crate) type PlaneKernels<'a> = (
        &'a dyn Fn(&[f64], &[f64]) -> Vec<f64>,
        &'a dyn Fn(&[f64], &[f64], &[f64]) -> (Vec<f64>, Vec<f64>),
    );

    /// Asserts that `fast` and `portable` give the same bits on `h x w` test planes.
    pub(crate) fn assert_same_plane_bits(
        h: usize,
        w: usize,
        fast: PlaneKernels,
        portable: PlaneKernels,
    ) {
        let f64s =
            |seed| -> Vec<f64> { test_values(h * w, seed).iter().map(|&v| v as f64).collect() };
        let (x, y, g) = (f64s(11), f64s(12), f64s(13));
        let bits = |v: &[f64]| v.iter().map(|a| a.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&fast.0(&x, &y)), bits(&portable.0(&x, &y)));
        let (a, b) = (fast.1(&x, &y, &g), portable.1(&x, &y, &g));
        assert_eq!((bits(&a.0), bits(&a.1)), (bits(&b.0), bits(&b.1)));
    }

    /// The SSIM kernels the CPU's widest SIMD runs give the portable build's bits.
    #[test]
    fn dispatched_planes_match_the_portable_build_bit_for_bit() {
        let (h, w) = (9, 13);
        assert_same_plane_bits(
            h,
            w,
            (&|x, y| ssim_plane(x, y, h, w), &|x, y, g| {
                ssim_plane_bwd(x, y, g, h, w, [true, true])
            }),
            (&|x, y| ssim_plane_body(x, y, h, w), &|x, y, g| {
                ssim_plane_bwd_body(x, y, g, h, w, [true, true])
            }),
        );
    }

    #[test]
    fn ssim_of_an_image_with_itself_is_one_and_lower_otherwise() {
        let dev = Device::Cpu;
        let a = Tensor::rand(0f32, 1.0, (2, 3, 8, 9), &dev).unwrap();
        let same: Vec<f32> = ssim(&a, &a)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(
            same.iter().all(|v| (v - 1.0).abs() < 1e-4),
            "{:?}",
            &same[..4]
        );
        let b = Tensor::rand(0f32, 1.0, (2, 3, 8, 9), &dev).unwrap();
        let mean: f32 = ssim(&a, &b)
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(mean < 0.5, "unrelated noise has low SSIM: {mean}");
    }

    #[test]
    fn box3_equals_a_grouped_box_convolution_of_the_replicate_padded_image() {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f32, 1.0, (2, 3, 5, 7), &dev).unwrap();
        let padded = x
            .pad_with_same(2, 1, 1)
            .unwrap()
            .pad_with_same(3, 1, 1)
            .unwrap();
        let kernel = Tensor::full(1f32 / 9.0, (3, 1, 3, 3), &dev).unwrap();
        let reference = padded.conv2d(&kernel, 0, 1, 1, 3).unwrap();
        let diff: f32 = (box3(&x).unwrap() - reference)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(diff < 1e-6, "box3 differs from the convolution by {diff}");
        // Corner pixel by hand: replicate padding repeats x[0,0] four times, x[0,1] and x[1,0] twice.
        let v: Vec<Vec<f32>> = x.get(0).unwrap().get(0).unwrap().to_vec2().unwrap();
        let corner = (4.0 * v[0][0] + 2.0 * v[0][1] + 2.0 * v[1][0] + v[1][1]) / 9.0;
        let got: f32 = box3(&x)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((got - corner).abs() < 1e-6, "{got} vs {corner}");
    }

    #[test]
    fn ssim_matches_a_hand_computed_window() {
        // Constant images c and d: means c, d, zero variances: SSIM = (2cd + C1) / (c^2 + d^2 + C1).
        let dev = Device::Cpu;
        let (c, d) = (0.2f64, 0.6f64);
        let a = Tensor::full(c as f32, (1, 1, 4, 4), &dev).unwrap();
        let b = Tensor::full(d as f32, (1, 1, 4, 4), &dev).unwrap();
        let expected = (2.0 * c * d + 1e-4) / (c * c + d * d + 1e-4);
        let got: Vec<f32> = ssim(&a, &b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // f32: E[x^2] - E[x]^2 of a constant leaves a variance of a few 1e-8 (vs C2 = 9e-4).
        assert!(
            got.iter().all(|v| (*v as f64 - expected).abs() < 1e-4),
            "{} vs {expected}",
            got[0]
        );
    }

    fn pair(dtype: DType) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f64, 1.0, (2, 2, 4, 5), &dev).unwrap();
        let y = Tensor::rand(0f64, 1.0, (2, 2, 4, 5), &dev).unwrap();
        let w = Tensor::randn(0f64, 1.0, (2, 2, 4, 5), &dev).unwrap();
        let cast = |t: Tensor| t.to_dtype(dtype).unwrap();
        (vec![cast(x), cast(y)], cast(w))
    }

    #[test]
    fn fused_ssim_gradients_match_finite_differences_in_f64() {
        let (inputs, w) = pair(DType::F64);
        check_finite_differences(&|t| ssim(&t[0], &t[1]), &inputs, &w, 1e-5);
    }

    #[test]
    fn fused_ssim_matches_the_composed_ops_in_value_and_gradient() {
        let (inputs, w) = pair(DType::F32);
        check_same(
            &|t| ssim(&t[0], &t[1]),
            &|t| ssim_composed(&t[0], &t[1]),
            &inputs,
            &w,
            1e-4,
        );
    }
}
