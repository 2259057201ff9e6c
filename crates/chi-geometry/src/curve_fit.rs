//! The analytic epipolar curves as GPCA coefficients: for every query token of a grid, the
//! curve of its patch centre sampled from a near range to (nearly) infinity, in key offsets
//! `(dx, dy)` (patches), fitted in the two score forms of chi's GPCA, whose per-query score is
//! `q = v . (1, dx, dy, dx dy, dx^2, dy^2)`:
//!
//! - [`CurveForm::Conic`] (score `-|tau| q^2`): the zero set of `q` through the samples. An
//!   algebraic conic fit, the eigenvector of the smallest eigenvalue of `sum phi phi^T +
//!   lambda diag(0, 0, 0, 1, 1, 1)` in coordinates scaled to at most 1 (the small
//!   `lambda`, 1e-6 of the mean eigenvalue, picks the straight line when the samples are
//!   collinear and the conic is otherwise undetermined). **Normalisation**: `v` is scaled so
//!   that the mean gradient magnitude `|grad q|` over the samples is 1, so near the curve `q`
//!   is the signed distance in patches; the sign makes the largest coefficient positive.
//! - [`CurveForm::Quadratic`] (score `-|tau| q`): the best straight valley, `q = 1 + (n . d +
//!   c)^2` with the total-least-squares line `n . d + c = 0` of the samples (unit normal
//!   `n`). A rectified pinhole rig of like cameras gives `q = 1 + dy^2`, the rectilinear prior.
//!
//! The residual of a fit is the RMS distance of the samples to the fitted curve, in patches
//! (Sampson's first-order distance `|q| / |grad q|` for the conic).
//!
//! Both hold the whole curve, which a quadratic form continues beyond the point at infinity
//! (the positional attention spreads as much mass there as on the side where matches are).
//! [`fit_segment`] is one-sided: the bowl `q = (u / a)^2 + (w / b)^2` over the samples' segment,
//! from the near limit to infinity, in coordinates along and across their principal axis,
//! centred on the samples' extent, with `a` and `b` its half-lengths plus [`SEGMENT_MARGIN`]: `q
//! <= 1` on a thin ellipse around the segment, so the conic score `-|tau| q^2` is nearly flat
//! over the segment and falls off as the fourth power outside it (the quadratic score `-|tau|
//! q` as a Gaussian). Its zero set is the ellipse's centre, not the curve.

use glam::DVec2;
use nalgebra::{Matrix2, Matrix6, Vector6};

use crate::{epipolar_curve, inverse_depth_samples, StereoRig, View};

/// Which GPCA score form the coefficients are for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum CurveForm {
    /// Zero set of `q` (score `-|tau| q^2`).
    Conic,
    /// Valley of `q` (score `-|tau| q`).
    Quadratic,
    /// A bowl over the curve's segment ([`fit_segment`]; either score).
    Segment,
}

/// The fitted coefficients of one query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurveFit {
    /// `v` of `q = v . (1, dx, dy, dx dy, dx^2, dy^2)`.
    pub coefficients: [f64; 6],
    /// RMS distance of the samples to the fitted curve, patches.
    pub residual: f64,
    /// Curve samples the fit used.
    pub samples: usize,
}

/// The six basis values of offset `d` (the GPCA score's monomials).
fn basis(d: DVec2) -> [f64; 6] {
    [1.0, d.x, d.y, d.x * d.y, d.x * d.x, d.y * d.y]
}

/// `q` and its gradient at `d`.
fn value_and_gradient(v: &[f64; 6], d: DVec2) -> (f64, DVec2) {
    let q = basis(d).iter().zip(v).map(|(b, c)| b * c).sum();
    let grad = DVec2::new(
        v[1] + v[3] * d.y + 2.0 * v[4] * d.x,
        v[2] + v[3] * d.x + 2.0 * v[5] * d.y,
    );
    (q, grad)
}

/// The conic through `points` (see the module doc); `None` with fewer than 2 points.
pub fn fit_conic(points: &[DVec2]) -> Option<CurveFit> {
    if points.len() < 2 {
        return None;
    }
    let scale = points
        .iter()
        .map(|p| p.abs().max_element())
        .fold(1e-12, f64::max);
    let mut m = Matrix6::<f64>::zeros();
    for p in points {
        let phi = Vector6::from(basis(*p / scale));
        m += phi * phi.transpose();
    }
    let lambda = 1e-6 * m.trace() / 6.0;
    for k in 3..6 {
        m[(k, k)] += lambda;
    }
    // the eigenvector of the smallest Rayleigh quotient (chosen by u^T M u rather than by the
    // solver's eigenvalue list, which can be off by rounding at near-ties)
    let eigen = m.symmetric_eigen();
    let u = eigen
        .eigenvectors
        .column_iter()
        .map(|u| (u.dot(&(m * u)), u.into_owned()))
        .min_by(|a, b| a.0.total_cmp(&b.0))?
        .1;
    // back to patch units: u . phi(d / s) = v . phi(d)
    let (s1, s2) = (1.0 / scale, 1.0 / (scale * scale));
    let mut v = [u[0], s1 * u[1], s1 * u[2], s2 * u[3], s2 * u[4], s2 * u[5]];
    let grad: f64 = points
        .iter()
        .map(|&p| value_and_gradient(&v, p).1.length())
        .sum::<f64>()
        / points.len() as f64;
    let largest = v
        .iter()
        .copied()
        .fold(0.0, |a: f64, b| if b.abs() > a.abs() { b } else { a });
    let norm = grad.max(1e-12) * largest.signum();
    v.iter_mut().for_each(|c| *c /= norm);
    let residual = rms(points.iter().map(|&p| {
        let (q, g) = value_and_gradient(&v, p);
        q / g.length().max(1e-12)
    }));
    Some(CurveFit {
        coefficients: v,
        residual,
        samples: points.len(),
    })
}

/// The centroid of `points` and the unit direction of their largest spread (the total
/// least-squares line's direction; on a tie the second eigenvector).
fn principal_axis(points: &[DVec2]) -> (DVec2, DVec2) {
    let centroid = points.iter().copied().sum::<DVec2>() / points.len() as f64;
    let mut cov = Matrix2::<f64>::zeros();
    for p in points {
        let d = *p - centroid;
        cov += Matrix2::new(d.x * d.x, d.x * d.y, d.x * d.y, d.y * d.y);
    }
    let eigen = cov.symmetric_eigen();
    let major = usize::from(eigen.eigenvalues[0] <= eigen.eigenvalues[1]);
    let along = DVec2::new(
        eigen.eigenvectors[(0, major)],
        eigen.eigenvectors[(1, major)],
    );
    (centroid, along.normalize())
}

/// The straight valley along `points` (see the module doc); `None` with fewer than 2 points.
pub fn fit_valley(points: &[DVec2]) -> Option<CurveFit> {
    if points.len() < 2 {
        return None;
    }
    let (centroid, along) = principal_axis(points);
    let n = along.perp();
    let c = -n.dot(centroid);
    let (a, b) = (n.x, n.y);
    let coefficients = [
        1.0 + c * c,
        2.0 * c * a,
        2.0 * c * b,
        2.0 * a * b,
        a * a,
        b * b,
    ];
    let residual = rms(points.iter().map(|&p| n.dot(p) + c));
    Some(CurveFit {
        coefficients,
        residual,
        samples: points.len(),
    })
}

/// Patches added to a segment's half-length and half-width in [`fit_segment`]: keys within half
/// a patch of the samples fall inside the ellipse.
pub const SEGMENT_MARGIN: f64 = 0.5;

/// The one-sided bowl over the segment `points` (see the module doc), for either score form;
/// its residual is the RMS distance of the samples from the ellipse's major axis (how far the
/// curve bends away from a line inside it). `None` with fewer than 2 points.
pub fn fit_segment(points: &[DVec2]) -> Option<CurveFit> {
    if points.len() < 2 {
        return None;
    }
    let (_, along) = principal_axis(points);
    let across = along.perp();
    // the samples' extent along each axis: its middle and half-length plus the margin
    let extent = |axis: DVec2| {
        let (lo, hi) = points
            .iter()
            .map(|p| axis.dot(*p))
            .fold((f64::MAX, f64::MIN), |(lo, hi), t| (lo.min(t), hi.max(t)));
        (0.5 * (lo + hi), 0.5 * (hi - lo) + SEGMENT_MARGIN)
    };
    // ((axis . d - mid) / half)^2 for both axes, expanded into the six monomials
    let mut v = [0.0; 6];
    let across_extent = extent(across);
    for (axis, (mid, half)) in [(along, extent(along)), (across, across_extent)] {
        let k = 1.0 / (half * half);
        let (x, y, c) = (axis.x, axis.y, -mid);
        let terms = [c * c, 2.0 * x * c, 2.0 * y * c, 2.0 * x * y, x * x, y * y];
        v.iter_mut().zip(terms).for_each(|(v, t)| *v += k * t);
    }
    let residual = rms(points.iter().map(|p| across.dot(*p) - across_extent.0));
    Some(CurveFit {
        coefficients: v,
        residual,
        samples: points.len(),
    })
}

fn rms(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v * v, n + 1));
    (sum / n.max(1) as f64).sqrt()
}

/// The analytic epipolar curve of query token `(row, col)` of a `patch`-pixel grid in key
/// offsets (patches): the reference-view positions of its patch centre's points from range
/// `near` to 1e4 m (64 samples, even in inverse depth), keeping those inside the image.
pub fn query_curve(
    rig: &StereoRig,
    patch: usize,
    (row, col): (usize, usize),
    near: f64,
) -> Vec<DVec2> {
    let p = patch as f64;
    let centre = DVec2::new((col as f64 + 0.5) * p - 0.5, (row as f64 + 0.5) * p - 0.5);
    let to_token = |px: DVec2| (px + 0.5) / p - 0.5;
    let query = to_token(centre);
    epipolar_curve(rig, centre, &inverse_depth_samples(near, 1e4, 64))
        .into_iter()
        .filter(|&px| rig.camera_of(View::Reference).in_image(px))
        .map(|px| to_token(px) - query)
        .collect()
}

/// [`query_curve`] of every query token of the `(rows, cols)` grid (row-major).
pub fn query_curves(
    rig: &StereoRig,
    patch: usize,
    (rows, cols): (usize, usize),
    near: f64,
) -> Vec<Vec<DVec2>> {
    (0..rows * cols)
        .map(|k| query_curve(rig, patch, (k / cols, k % cols), near))
        .collect()
}

/// [`fit_conic`], [`fit_valley`] or [`fit_segment`] (by `form`) of a query's curve.
pub fn fit_curve(curve: &[DVec2], form: CurveForm) -> Option<CurveFit> {
    match form {
        CurveForm::Conic => fit_conic(curve),
        CurveForm::Quadratic => fit_valley(curve),
        CurveForm::Segment => fit_segment(curve),
    }
}

/// [`fit_curve`] of the [`query_curve`] of query token `(row, col)`: `None` for a query whose
/// curve has fewer than 2 samples in the image (its patch centre outside a fisheye's image
/// circle, say).
pub fn fit_query_curve(
    rig: &StereoRig,
    patch: usize,
    query: (usize, usize),
    near: f64,
    form: CurveForm,
) -> Option<CurveFit> {
    fit_curve(&query_curve(rig, patch, query, near), form)
}

/// [`fit_curve`] of every query token of the `(rows, cols)` grid (row-major), as
/// [`fit_query_curve`].
pub fn fit_query_curves(
    rig: &StereoRig,
    patch: usize,
    grid: (usize, usize),
    near: f64,
    form: CurveForm,
) -> Vec<Option<CurveFit>> {
    query_curves(rig, patch, grid, near)
        .iter()
        .map(|curve| fit_curve(curve, form))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Camera;

    fn close(a: &[f64; 6], b: &[f64; 6], tol: f64) -> bool {
        a.iter().zip(b).all(|(x, y)| (x - y).abs() < tol)
    }

    #[test]
    fn a_known_conic_is_recovered_up_to_scale() {
        // the circle (dx - 1)^2 + dy^2 = 4: v ~ (-3, -2, 0, 0, 1, 1)
        let points: Vec<DVec2> = (0..40)
            .map(|i| {
                let t = i as f64 * std::f64::consts::TAU / 40.0;
                DVec2::new(1.0 + 2.0 * t.cos(), 2.0 * t.sin())
            })
            .collect();
        let fit = fit_conic(&points).unwrap();
        let v = fit.coefficients;
        let expect = [-3.0, -2.0, 0.0, 0.0, 1.0, 1.0].map(|c| c * v[4]);
        assert!(close(&v, &expect, 1e-4), "{v:?}");
        assert!(fit.residual < 1e-4, "{}", fit.residual);
        // normalised: |grad q| = 1 on average; on this circle |grad q| = 2 r v4 = 4 v4
        assert!((4.0 * v[4].abs() - 1.0).abs() < 1e-5, "{v:?}");
    }

    #[test]
    fn a_rectified_pinhole_rig_fits_the_row() {
        let rig = StereoRig::new(Camera::pinhole_hfov(192, 64, 90.0).unwrap(), 0.4);
        for (form, expect) in [
            (CurveForm::Quadratic, [1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
            (CurveForm::Conic, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
        ] {
            let fits = fit_query_curves(&rig, 8, (8, 24), 0.5, form);
            for (k, fit) in fits.iter().enumerate() {
                let fit = fit.unwrap_or_else(|| panic!("query {k} has a curve"));
                assert!(
                    close(&fit.coefficients, &expect, 1e-6),
                    "{form:?} query {k}: {:?}",
                    fit.coefficients
                );
                assert!(fit.residual < 1e-9 && fit.samples > 1);
            }
        }
    }

    #[test]
    fn a_190_degree_fisheye_rig_is_fitted_within_a_third_of_a_patch() {
        let rig = StereoRig::new(Camera::equidistant_fov(128, 128, 190.0).unwrap(), 0.12);
        let fits = fit_query_curves(&rig, 8, (16, 16), 0.3, CurveForm::Conic);
        let residuals: Vec<f64> = fits.iter().flatten().map(|f| f.residual).collect();
        assert!(
            residuals.len() > 150,
            "{} queries with a curve",
            residuals.len()
        );
        let worst = residuals.iter().copied().fold(0.0, f64::max);
        let mean = residuals.iter().sum::<f64>() / residuals.len() as f64;
        assert!(
            worst < 0.34 && mean < 0.05,
            "mean {mean}, worst {worst} patches"
        );
        // the valley, a straight line, is worse on the curved lines near the rim
        let valley = fit_query_curves(&rig, 8, (16, 16), 0.3, CurveForm::Quadratic);
        let worst_valley = valley
            .iter()
            .flatten()
            .map(|f| f.residual)
            .fold(0.0, f64::max);
        assert!(
            worst_valley > worst,
            "valley {worst_valley} vs conic {worst}"
        );
    }

    #[test]
    fn a_segment_fit_is_a_bowl_over_the_samples_and_only_them() {
        // samples along a tilted line from (0, 0) (the point at infinity) to (-4, -1): the
        // bowl's centre (-2, -0.5), half-length 0.5 sqrt(17) + 0.5 along it, 0.5 across
        let points: Vec<DVec2> = (0..=16)
            .map(|i| DVec2::new(-0.25 * i as f64, -0.0625 * i as f64))
            .collect();
        let fit = fit_segment(&points).unwrap();
        let q = |d: DVec2| value_and_gradient(&fit.coefficients, d).0;
        let along = DVec2::new(-4.0, -1.0).normalize();
        let (centre, a, b) = (DVec2::new(-2.0, -0.5), 0.5 * 17f64.sqrt() + 0.5, 0.5);
        for (d, want) in [
            (centre, 0.0),
            (centre + along * a, 1.0),
            (centre - along * a, 1.0),
            (centre + along.perp() * b, 1.0),
            (centre + along * (a * 0.5), 0.25),
            (centre + along.perp() * (2.0 * b), 4.0),
        ] {
            assert!((q(d) - want).abs() < 1e-9, "q({d}) = {} for {want}", q(d));
        }
        // the conic score -q^2: every sample within e^-0.65 of the centre's weight, one patch
        // beyond the point at infinity (the wrong side) below e^-2
        assert!(points.iter().all(|&p| q(p).powi(2) < 0.65), "{fit:?}");
        let beyond = DVec2::new(4.0, 1.0).normalize();
        assert!(q(beyond).powi(2) > 2.0, "{}", q(beyond));
        assert!(fit.residual < 1e-9, "a straight segment: {}", fit.residual);
        assert!(fit_segment(&points[..1]).is_none());
    }
}
