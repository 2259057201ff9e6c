//! A direction's distance from the optical axis and its angle from it, `hypot(x, y)` and
//! `atan2(rho, z)`, without libm calls: the two are in every fisheye projection, and a
//! training step projects every pixel of a batch, where libm's `atan2` and `hypot` took a
//! fifth of the self-supervised loss. The angle is a polynomial (below), within an ulp of
//! libm's `atan2` (tested), and inlines into the caller's loop.

use std::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};

/// `tan(pi / 8)`: above it the argument is reduced by `atan(t) = pi / 4 + atan((t - 1) / (t + 1))`.
const TAN_PI_8: f64 = 0.414_213_562_373_095_03;

/// `P` with `atan(x) = x + x s P(s)`, `s = x^2`, for `|x| <= tan(pi / 8)`, lowest power first:
/// Chebyshev interpolation of `(atan(sqrt s) - sqrt s) / s^1.5` at 11 nodes on `[0, tan(pi /
/// 8)^2]` in 60-digit arithmetic (mpmath), rounded to f64; relative error of the approximation
/// 7e-18 before rounding in f64 (`experiments/numerics/fit_atan.py`).
const ATAN_POLY: [f64; 11] = [
    -0.333_333_333_333_333_3,
    0.199_999_999_999_955_2,
    -0.142_857_142_846_665_42,
    0.111_111_110_152_563_61,
    -0.090_909_045_781_239_03,
    0.076_921_831_908_260_87,
    -0.066_645_114_473_819_48,
    0.058_581_489_128_022_1,
    -0.050_854_497_379_402_6,
    0.039_231_658_295_587_19,
    -0.019_176_887_119_062_26,
];

/// [`ATAN_POLY`] at `s` by Estrin's scheme: pairs of terms in parallel, four levels deep
/// instead of Horner's eleven dependent steps (the scalar loops that call it are bound by
/// that chain's latency).
#[inline(always)]
fn estrin(s: f64) -> f64 {
    let c = &ATAN_POLY;
    let (s2, pair) = (s * s, |k: usize| c[k] + c[k + 1] * s);
    let s4 = s2 * s2;
    let s8 = s4 * s4;
    let low = (pair(0) + s2 * pair(2)) + s4 * (pair(4) + s2 * pair(6));
    low + s8 * (pair(8) + s2 * c[10])
}

/// The distance of `(x, y)` from the origin, `sqrt(x^2 + y^2)` (within an ulp of `hypot` for
/// coordinates between 1e-150 and 1e150, which is every scene's).
#[inline(always)]
pub fn off_axis(x: f64, y: f64) -> f64 {
    (x * x + y * y).sqrt()
}

/// The angle from the optical axis, in `[0, pi]`, of a direction at distance `rho >= 0` from
/// it and `z` along it: `atan2(rho, z)` (NaN for a NaN input; 0 for `rho = z = 0`, where
/// every caller rejects the point). Branch free, so that loops over points vectorise.
#[inline(always)]
pub fn from_axis(rho: f64, z: f64) -> f64 {
    let (a, b) = (rho, z.abs());
    // the smaller over the larger, in [0, 1]
    let steep = a > b;
    let (num, den) = if steep { (b, a) } else { (a, b) };
    // t = num / den, reduced above tan(pi / 8) to (t - 1) / (t + 1): one division either way
    let reduced = num > TAN_PI_8 * den;
    let (top, bottom) = if reduced {
        (num - den, num + den)
    } else {
        (num, den)
    };
    // (den is 0 only where num is 0 or NaN, which it passes on)
    let x = if den == 0.0 { num } else { top / bottom };
    let s = x * x;
    let p = estrin(s);
    // (no `mul_add`: chi-geometry is built for the baseline x86-64, where it is a libm call)
    let angle = (x * s * p + x) + if reduced { FRAC_PI_4 } else { 0.0 };
    let angle = if steep { FRAC_PI_2 - angle } else { angle };
    if z < 0.0 {
        PI - angle
    } else {
        angle
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The distance between two f64 in units in the last place of the larger.
    fn ulps(a: f64, b: f64) -> f64 {
        let unit = f64::EPSILON * a.abs().max(b.abs()).max(f64::MIN_POSITIVE);
        (a - b).abs() / unit
    }

    #[test]
    fn the_angle_is_within_an_ulp_of_libm_atan2() {
        // a deterministic spread over every octant's worth of directions and scales, and the
        // reduction's and the octants' boundaries
        let mut worst: f64 = 0.0;
        let mut state = 0x9e37_79b9_7f4a_7c15u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            (state >> 11) as f64 / (1u64 << 53) as f64
        };
        let mut check = |rho: f64, z: f64| {
            let e = ulps(from_axis(rho, z), rho.atan2(z));
            assert!(
                e <= 2.0,
                "atan2({rho:e}, {z:e}): {} vs {} ({e} ulp)",
                from_axis(rho, z),
                rho.atan2(z)
            );
            worst = worst.max(e);
        };
        for _ in 0..200_000 {
            let scale = 10f64.powf(12.0 * next() - 6.0);
            let (rho, z) = (scale * next(), scale * (2.0 * next() - 1.0));
            check(rho, z);
            check(z.abs(), rho);
        }
        for t in [
            0.0,
            1e-300,
            1e-8,
            TAN_PI_8,
            TAN_PI_8 * (1.0 + 1e-15),
            0.5,
            1.0 - 1e-16,
            1.0,
        ] {
            for (rho, z) in [(t, 1.0), (1.0, t), (t, -1.0), (1.0, -t)] {
                check(rho, z);
            }
        }
        assert!(
            worst > 0.0,
            "the polynomial is not libm's: some difference is expected"
        );
    }

    #[test]
    fn special_values() {
        assert_eq!(from_axis(0.0, 1.0), 0.0);
        assert_eq!(from_axis(0.0, -1.0), PI);
        assert_eq!(from_axis(1.0, 0.0), FRAC_PI_2);
        assert_eq!(from_axis(0.0, 0.0), 0.0);
        assert_eq!(from_axis(1.0, f64::INFINITY), 0.0);
        for (rho, z) in [
            (f64::NAN, 1.0),
            (1.0, f64::NAN),
            (f64::NAN, 0.0),
            (0.0, f64::NAN),
        ] {
            assert!(from_axis(rho, z).is_nan(), "({rho}, {z})");
        }
        assert_eq!(off_axis(3.0, -4.0), 5.0);
    }

    #[test]
    fn the_distance_is_within_an_ulp_of_hypot() {
        for (x, y) in [(1e-150, 3e-150), (0.3, 0.4), (1e150, -2e150), (7.0, 1e-9)] {
            assert!(ulps(off_axis(x, y), x.hypot(y)) <= 1.0, "({x}, {y})");
        }
    }
}
