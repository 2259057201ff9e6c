//! Exact (erf) GELU: a fused CPU kernel (one pass forward and backward, with the
//! vectorisable [`crate::fast_math::erf`] for f32) and [`gelu_composed`] (candle's
//! `gelu_erf`), which other devices run and the tests compare against.

use candle_core::{CpuStorage, CustomOp1, CustomOp2, Layout, Result, Shape, Tensor};

use crate::dispatch::{binary, check_same_shape, unary, Real};

const FRAC_1_SQRT_2PI: f64 = 0.398_942_280_401_432_7;

crate::simd_kernel! {
    /// GELU of every element.
    fn gelu_elems<T: Real>(x: &[T]) -> Vec<T> = gelu_body;
}

#[inline(always)]
fn gelu_body<T: Real>(x: &[T]) -> Vec<T> {
    let (half, r2) = (
        T::from_f64(0.5),
        T::from_f64(std::f64::consts::FRAC_1_SQRT_2),
    );
    x.iter()
        .map(|&v| half * v * (T::from_f64(1.0) + (v * r2).erf()))
        .collect()
}

crate::simd_kernel! {
    /// `g * (Phi(x) + x phi(x))`.
    fn gelu_bwd_elems<T: Real>(x: &[T], g: &[T]) -> Vec<T> = gelu_bwd_body;
}

#[inline(always)]
fn gelu_bwd_body<T: Real>(x: &[T], g: &[T]) -> Vec<T> {
    let (half, r2) = (
        T::from_f64(0.5),
        T::from_f64(std::f64::consts::FRAC_1_SQRT_2),
    );
    let c = T::from_f64(FRAC_1_SQRT_2PI);
    x.iter()
        .zip(g)
        .map(|(&v, &gi)| {
            let cdf = half * (T::from_f64(1.0) + (v * r2).erf());
            let pdf = c * (T::ZERO - half * v * v).exp();
            gi * (cdf + v * pdf)
        })
        .collect()
}

struct Gelu;
struct GeluBwd;

impl CustomOp1 for Gelu {
    fn name(&self) -> &'static str {
        "fused-gelu"
    }
    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        Ok((
            unary!(self.name(), s, l, |x| gelu_elems(x)),
            l.shape().clone(),
        ))
    }
    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(arg.apply_op2_no_bwd(&grad.contiguous()?, &GeluBwd)?))
    }
}

impl CustomOp2 for GeluBwd {
    fn name(&self) -> &'static str {
        "fused-gelu-bwd"
    }
    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> Result<(CpuStorage, Shape)> {
        check_same_shape(self.name(), l1, l2)?;
        let out = binary!(self.name(), (s1, l1), (s2, l2), |x, g| gelu_bwd_elems(x, g));
        Ok((out, l1.shape().clone()))
    }
}

/// Exact (erf) GELU `x Phi(x)`, one pass forward and backward.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if !x.device().is_cpu() {
        return gelu_composed(x);
    }
    x.contiguous()?.apply_op1(Gelu)
}

/// Exact (erf) GELU.
pub fn gelu_composed(x: &Tensor) -> Result<Tensor> {
    x.gelu_erf()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dispatch::{bits, test_values};

    /// The kernels the CPU's widest SIMD runs give the portable build's bits.
    #[test]
    fn dispatched_kernels_match_the_portable_build_bit_for_bit() {
        let (x, g) = (test_values(1001, 5), test_values(1001, 6));
        assert_eq!(bits(&gelu_elems(&x)), bits(&gelu_body(&x)));
        assert_eq!(bits(&gelu_bwd_elems(&x, &g)), bits(&gelu_bwd_body(&x, &g)));
    }
}
