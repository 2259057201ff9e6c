//! Branch-free f32 `exp` and `erf` for the fused kernels: plain arithmetic, compares and
//! selects, so loops over a row compile to SIMD code instead of one libm call per element
//! (glibc `expf`, the `erff` candle uses, which itself calls `expf`).
//!
//! Accuracy, measured against f64 in the tests: `exp` within 3e-7 relative on the normal
//! range, `erf` within 5e-7 absolute. NaN stays NaN (the training loop's NaN check relies on it).

/// Clamps `x` to `[lo, hi]` keeping NaN (`f32::clamp` would too, but panics on bad bounds
/// and its branches keep loops scalar).
#[inline(always)]
fn clamp_keep_nan(x: f32, lo: f32, hi: f32) -> f32 {
    let x = if x > hi { hi } else { x };
    if x < lo {
        lo
    } else {
        x
    }
}

/// Inputs below this give 0: `exp` of them is under the smallest normal f32.
const EXP_MIN: f32 = -87.33;
/// Inputs above this give `+inf` (f32 overflow).
const EXP_MAX: f32 = 88.72;

/// `e^x` (Cephes `expf`: `2^n e^r` with `|r| <= ln 2 / 2` and a degree-5 polynomial).
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // adding and subtracting 1.5 * 2^23 rounds to the nearest integer without a libm call
    const ROUND: f32 = 12_582_912.0;
    let xc = clamp_keep_nan(x, EXP_MIN, EXP_MAX);
    let t = xc * LOG2E + ROUND;
    let n = t - ROUND;
    // the integer n is in t's low mantissa bits: no float-to-int cast (which stays scalar)
    let n_int = t.to_bits() as i32 - ROUND.to_bits() as i32;
    let r = xc - n * LN2_HI - n * LN2_LO;
    let p = 1.987_569_1e-4;
    let p = p * r + 1.398_199_9e-3;
    let p = p * r + 8.333_452e-3;
    let p = p * r + 4.166_579_6e-2;
    let p = p * r + 0.166_666_65;
    let p = p * r + 0.5;
    let e_r = p * r * r + r + 1.0;
    // 2^n as two normal factors: n lies in -126..=128 after the clamp
    let half = n_int >> 1;
    let scale_a = f32::from_bits(((half + 127) as u32) << 23);
    let scale_b = f32::from_bits(((n_int - half + 127) as u32) << 23);
    let y = e_r * scale_a * scale_b;
    if x < EXP_MIN {
        0.0
    } else if x > EXP_MAX {
        f32::INFINITY
    } else {
        y
    }
}

/// The error function (the rational approximation of Eigen's `generic_fast_erf_float`:
/// odd degree-13 over even degree-8 polynomial on `[-4, 4]`, `+-1` outside).
#[inline(always)]
pub fn erf(x: f32) -> f32 {
    let x = clamp_keep_nan(x, -4.0, 4.0);
    let x2 = x * x;
    let p = -2.726_142_3e-10;
    let p = p * x2 + 2.770_681_4e-8;
    let p = p * x2 - 2.101_024e-6;
    let p = p * x2 - 5.692_506_4e-5;
    let p = p * x2 - 7.349_906_3e-4;
    let p = p * x2 - 2.954_6e-3;
    let p = p * x2 - 1.609_603_3e-2;
    let q = -1.456_607_2e-5;
    let q = q * x2 - 2.133_740_6e-4;
    let q = q * x2 - 1.682_827e-3;
    let q = q * x2 - 7.373_329e-3;
    let q = q * x2 - 1.426_474e-2;
    x * p / q
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Evenly spaced f32 points of `[lo, hi]`.
    fn grid(lo: f32, hi: f32, n: usize) -> impl Iterator<Item = f32> {
        (0..=n).map(move |i| lo + (hi - lo) * i as f32 / n as f32)
    }

    #[test]
    fn exp_matches_f64_to_a_few_ulp() {
        let worst = grid(-87.0, 88.5, 400_000)
            .map(|x| {
                let e = (x as f64).exp();
                ((exp(x) as f64 - e) / e).abs()
            })
            .fold(0.0, f64::max);
        assert!(worst < 3e-7, "relative error {worst}");
        assert_eq!(exp(0.0), 1.0);
        assert_eq!(exp(-100.0), 0.0);
        assert_eq!(exp(f32::NEG_INFINITY), 0.0);
        assert_eq!(exp(100.0), f32::INFINITY);
        assert!(exp(f32::NAN).is_nan());
    }

    #[test]
    fn erf_matches_f64_to_a_few_ulp() {
        let worst = grid(-6.0, 6.0, 200_000)
            .map(|x| (erf(x) as f64 - libm::erf(x as f64)).abs())
            .fold(0.0, f64::max);
        assert!(worst < 5e-7, "absolute error {worst}");
        // odd, and relatively exact near 0 (erf(x) ~ 2x / sqrt(pi))
        assert_eq!(erf(-0.7), -erf(0.7));
        let tiny = 1e-6f32;
        let rel = (erf(tiny) as f64 / (2.0 / std::f64::consts::PI.sqrt() * tiny as f64)) - 1.0;
        assert!(rel.abs() < 1e-6, "{rel}");
        assert!((erf(f32::INFINITY) - 1.0).abs() < 2e-7);
        assert!(erf(f32::NAN).is_nan());
    }
}
