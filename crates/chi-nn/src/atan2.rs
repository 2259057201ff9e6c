//! The four-quadrant arctangent `atan2(y, x)` of two tensors of one shape, with its gradients
//! `x / (x^2 + y^2)` by y and `-y / (x^2 + y^2)` by x (candle has no arctangent). The fisheye
//! projections of the training loss take a point's angle from the optical axis with it.
//!
//! On the CPU [`atan2`] is one op (a candle `CustomOp2` in the inputs' precision, and one
//! more for the wanted gradients); elsewhere it is [`atan2_composed`], from candle's basic
//! ops: `4 atan(tan(angle / 4))` by two half-angle steps and a Taylor series, accurate to
//! about 1e-8 for angles up to 125 degrees in the upper half-plane (`y >= 0`), which the
//! tests compare it against.

use crate::dispatch::{binary, check_same_shape, packed_backward2, packed_shape, ternary};
use candle_core::{CpuStorage, CustomOp2, CustomOp3, Layout, Result, Shape, Tensor, WithDType};

/// `atan2(y, x)` elementwise, in radians in `(-pi, pi]`.
pub fn atan2(y: &Tensor, x: &Tensor) -> Result<Tensor> {
    if !y.device().is_cpu() {
        return atan2_composed(y, x);
    }
    y.contiguous()?.apply_op2(&x.contiguous()?, Atan2)
}

/// atan(u) for |u| <= 0.61 by its Taylor series u * sum_k (-1)^k u^(2k) / (2k + 1), 15 terms
/// (error below 1e-8 there).
fn atan_small(u: &Tensor) -> Result<Tensor> {
    const TERMS: usize = 15;
    let coefficient =
        |k: usize| (if k.is_multiple_of(2) { 1.0 } else { -1.0 }) / (2 * k + 1) as f64;
    let s = u.sqr()?;
    let mut acc = Tensor::ones_like(u)?.affine(coefficient(TERMS - 1), 0.0)?;
    for k in (0..TERMS - 1).rev() {
        acc = (acc.mul(&s)? + coefficient(k))?;
    }
    acc.mul(u)
}

/// [`atan2`] from candle's ops (any device) for `y >= 0` and angles up to about 125 degrees:
/// `4 atan(tan(angle / 4))`, tan(angle / 4) from two half-angle steps so that the series
/// argument stays below 0.6.
pub fn atan2_composed(y: &Tensor, x: &Tensor) -> Result<Tensor> {
    let norm = (y.sqr()? + x.sqr()?)?.sqrt()?;
    let half = y.div(&(norm + x)?.clamp(1e-9, f64::INFINITY)?)?; // tan(angle / 2)
    let quarter = half.div(&(half.sqr()? + 1.0)?.sqrt()?.affine(1.0, 1.0)?)?; // tan(angle / 4)
    atan_small(&quarter)?.affine(4.0, 0.0)
}

/// `atan2(y, x)`.
struct Atan2;

/// The wanted gradients of [`Atan2`] (`[by y, by x]`), packed one after another, from
/// `(y, x, output gradient)`.
struct Atan2Bwd([bool; 2]);

/// `atan2` in the inputs' own precision.
trait Atan2Real: WithDType {
    fn atan2(self, x: Self) -> Self;
}

impl Atan2Real for f32 {
    fn atan2(self, x: Self) -> Self {
        f32::atan2(self, x)
    }
}

impl Atan2Real for f64 {
    fn atan2(self, x: Self) -> Self {
        f64::atan2(self, x)
    }
}

fn forward<T: Atan2Real>(y: &[T], x: &[T]) -> Vec<T> {
    y.iter().zip(x).map(|(&y, &x)| y.atan2(x)).collect()
}

/// The wanted gradients of `sum(g * atan2(y, x))`, in f64: `g x / r^2` by y, `-g y / r^2` by
/// x (NaN at the origin, where atan2 has no derivative).
fn backward<T: WithDType>(y: &[T], x: &[T], g: &[T], wanted: [bool; 2]) -> Vec<T> {
    let slopes: Vec<(f64, f64)> = y
        .iter()
        .zip(x)
        .zip(g)
        .map(|((y, x), g)| {
            let (y, x, g) = (y.to_f64(), x.to_f64(), g.to_f64());
            let r2 = x * x + y * y;
            (g * x / r2, -g * y / r2)
        })
        .collect();
    let mut out = Vec::new();
    if wanted[0] {
        out.extend(slopes.iter().map(|s| T::from_f64(s.0)));
    }
    if wanted[1] {
        out.extend(slopes.iter().map(|s| T::from_f64(s.1)));
    }
    out
}

impl CustomOp2 for Atan2 {
    fn name(&self) -> &'static str {
        "atan2"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_same_shape(self.name(), l1, l2)?;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |y, x| forward(y, x));
        Ok((out, l1.shape().clone()))
    }

    fn bwd(
        &self,
        y: &Tensor,
        x: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> Result<(Option<Tensor>, Option<Tensor>)> {
        packed_backward2(y, x, grad, Atan2Bwd)
    }
}

impl CustomOp3 for Atan2Bwd {
    fn name(&self) -> &'static str {
        "atan2-bwd"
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
        check_same_shape(self.name(), l1, l2)?;
        check_same_shape(self.name(), l1, l3)?;
        let out = ternary!(self.name(), (s1, l1), (s2, l2), (s3, l3), |y, x, g| {
            backward(y, x, g, self.0)
        });
        let n = l1.shape().elem_count();
        Ok((out, packed_shape(&[(self.0[0], n), (self.0[1], n)])))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testing::{check_constant_inputs, check_finite_differences, check_same};
    use candle_core::{DType, Device};

    /// Points in the upper half-plane at angles 0-120 degrees and radii 0.5-3, `(2, 1, 3, 7)`,
    /// as `[y, x]`, and the tests' output weights.
    fn points(dtype: DType) -> (Vec<Tensor>, Tensor) {
        let dev = Device::Cpu;
        let n = 2 * 3 * 7;
        let angle: Vec<f64> = (0..n).map(|k| (k as f64 / n as f64) * 2.09).collect();
        let radius: Vec<f64> = (0..n)
            .map(|k| 0.5 + 2.5 * ((k * 7) % n) as f64 / n as f64)
            .collect();
        let make = |f: &dyn Fn(usize) -> f64| {
            let v: Vec<f64> = (0..n).map(f).collect();
            Tensor::from_vec(v, (2, 1, 3, 7), &dev)
                .unwrap()
                .to_dtype(dtype)
                .unwrap()
        };
        let y = make(&|k| radius[k] * angle[k].sin());
        let x = make(&|k| radius[k] * angle[k].cos());
        let w = Tensor::randn(0f64, 1.0, (2, 1, 3, 7), &dev)
            .unwrap()
            .to_dtype(dtype)
            .unwrap();
        (vec![y, x], w)
    }

    #[test]
    fn values_are_those_of_f64_atan2_in_every_quadrant() {
        let dev = Device::Cpu;
        let ys = [0.0f64, 1.0, 1.0, -1.0, -2.0, 0.0, 3.0, -0.5];
        let xs = [1.0f64, 1.0, -1.0, -1.0, 0.5, -1.0, 0.0, 2.0];
        let y = Tensor::new(&ys, &dev).unwrap();
        let x = Tensor::new(&xs, &dev).unwrap();
        let got: Vec<f64> = atan2(&y, &x).unwrap().to_vec1().unwrap();
        let pi = std::f64::consts::PI;
        let expected = [0.0, pi / 4.0, 3.0 * pi / 4.0, -3.0 * pi / 4.0];
        for (k, e) in expected.iter().enumerate() {
            assert!((got[k] - e).abs() < 1e-15, "{k}: {} vs {e}", got[k]);
        }
        assert_eq!(got[5], pi);
        for k in 0..8 {
            assert_eq!(got[k], ys[k].atan2(xs[k]), "{k}");
        }
    }

    #[test]
    fn gradients_match_finite_differences_in_f64() {
        let (inputs, w) = points(DType::F64);
        check_finite_differences(&|t| atan2(&t[0], &t[1]), &inputs, &w, 1e-7);
    }

    #[test]
    fn matches_the_composed_ops_in_value_and_gradient() {
        let (inputs, w) = points(DType::F32);
        check_same(
            &|t| atan2(&t[0], &t[1]),
            &|t| atan2_composed(&t[0], &t[1]),
            &inputs,
            &w,
            1e-5,
        );
    }

    #[test]
    fn an_input_that_is_data_gets_no_gradient() {
        let (inputs, w) = points(DType::F64);
        for constant in [&[0][..], &[1]] {
            check_constant_inputs(&|t| atan2(&t[0], &t[1]), &inputs, &w, constant);
        }
    }

    #[test]
    fn series_atan_is_accurate() {
        let u: Vec<f32> = (0..61).map(|i| i as f32 * 0.01).collect();
        let t = Tensor::new(u.as_slice(), &Device::Cpu).unwrap();
        let a: Vec<f32> = atan_small(&t).unwrap().to_vec1().unwrap();
        for (x, y) in u.iter().zip(&a) {
            assert!(
                (x.atan() - y).abs() < 1e-6,
                "atan({x}) = {} vs {y}",
                x.atan()
            );
        }
    }
}
