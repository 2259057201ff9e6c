//! The cross-attention against the analytic epipolar curves (issue 14's metrics): epipolar
//! recall, the share of positional and of combined attention mass on keys within one patch of
//! the query's analytic curve (1 for attention on the curve, the on-curve share of the keys
//! for uniform attention); the curve error, the mean distance in patches from the analytic
//! curve's samples to the learned curve (its valley in the quadratic form, its zero set in the
//! conic form, its spine for the one-sided bowls of `gpca.init = "calibrated_segment"`); and
//! the share of ground-truth matches the analytic curve keeps.

use candle_core::Device;
use chi_geometry::curve_fit::{query_curves, CurveForm};
use chi_geometry::View;
use chi_model::{ChiTransformer, Queries};
use glam::DVec2;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::curve_init::{curve_form, NEAR_M};
use crate::data::{mask_flags, StereoData};
use crate::focus::{match_tokens, FocusError};
use crate::rig_inputs::RigInputs;

/// Keys within this distance (patches) of a query's analytic curve are on the curve.
pub const ON_CURVE_PATCHES: f64 = 1.0;

/// One DCR block's curve metrics, means over the measured queries and frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BlockCurves {
    /// DCR block index.
    pub block: usize,
    /// Queries with an analytic curve in the image.
    pub queries: usize,
    /// Positional attention mass on the curve (`None` in GPCA mode `none`).
    pub positional_recall: Option<f64>,
    /// Combined attention mass on the curve.
    pub combined_recall: f64,
    /// The on-curve share of the valid keys: the recall of uniform attention.
    pub uniform_recall: f64,
    /// Mean distance (patches) from the analytic samples to the block's curves, over the
    /// queries that have a learned curve (`None` without curve coefficients, or when no query
    /// has one).
    pub curve_error: Option<f64>,
    /// Measured queries whose coefficients form no curve to measure against (a quadratic
    /// without positive curvature has no valley, e.g. the constant of `gpca.init = "zero"`
    /// at step 0); [`curve_error`](Self::curve_error) leaves them out.
    #[serde(default)]
    pub queries_without_curve: usize,
    /// Share of the queries' ground-truth match tokens that lie on the analytic curve.
    pub matches_on_curve: Option<f64>,
}

/// Distance from point `p` to the segment `a`-`b`.
fn segment_distance(p: DVec2, a: DVec2, b: DVec2) -> f64 {
    let ab = b - a;
    let t = if ab.length_squared() > 0.0 {
        ((p - a).dot(ab) / ab.length_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (a + ab * t).distance(p)
}

/// Distance from `p` to the polyline through `samples` (a single sample: to that point).
pub fn polyline_distance(p: DVec2, samples: &[DVec2]) -> f64 {
    match samples {
        [] => f64::INFINITY,
        [only] => only.distance(p),
        _ => samples
            .windows(2)
            .map(|w| segment_distance(p, w[0], w[1]))
            .fold(f64::INFINITY, f64::min),
    }
}

/// Which keys (row-major over `grid`) lie within [`ON_CURVE_PATCHES`] of the curve of
/// `samples` (key offsets from `query`, patches).
pub fn on_curve_keys(samples: &[DVec2], query: (usize, usize), grid: (usize, usize)) -> Vec<bool> {
    (0..grid.0 * grid.1)
        .map(|k| {
            let d = DVec2::new(
                (k % grid.1) as f64 - query.1 as f64,
                (k / grid.1) as f64 - query.0 as f64,
            );
            polyline_distance(d, samples) <= ON_CURVE_PATCHES
        })
        .collect()
}

/// Distance (patches) from offset `d` to the curve of `v` (`q = v . (1, dx, dy, dx dy, dx^2,
/// dy^2)`) in the form its coefficients were made for ([`curve_form`]):
/// - [`CurveForm::Conic`]: first-order distance to the zero set, `|q| / |grad q|`; a conic
///   with no zero set, a bowl of `q` or `-q` with its floor above 0, holds the attention around
///   its floor as the one-sided bowls do and is measured as they are (its spine, below);
/// - [`CurveForm::Quadratic`]: distance to the valley, the line through the stationary point
///   along the Hessian's smaller eigenvector (exact for `q = 1 + (n . d + c)^2`);
/// - [`CurveForm::Segment`]: distance to a bowl's spine, that line clipped to the rim `q = 1`
///   (the band the one-sided bowls hold the attention in, as `chi inspect` draws it); its zero
///   set is the centre point, so this is the distance comparable with a valley's. A bowl whose
///   rim is empty (`q > 1` everywhere) has its centre as the spine; a Hessian that is no
///   longer positive definite, the unclipped line. (Under the conic score a trained bowl whose
///   floor sinks below 0 holds its peak on the small ring `q = 0` inside the rim, which the
///   spine crosses.)
///
/// Infinite where there is no curve to measure against: in the quadratic and segment forms
/// when the Hessian has no positive curvature (no valley), in the conic form where `q` is
/// flat and not 0 (e.g. the constant `v = (1, 0, ..., 0)` of `gpca.init = "zero"`);
/// [`curve_error`] counts such queries apart.
pub fn curve_distance(v: &[f64; 6], form: CurveForm, d: DVec2) -> f64 {
    match form {
        CurveForm::Quadratic => valley_distance(v, d, false),
        CurveForm::Segment => valley_distance(v, d, true),
        CurveForm::Conic => match zero_free_bowl(v) {
            Some(bowl) => valley_distance(&bowl, d, true),
            // a flat q: no zero set unless q is 0 everywhere
            None if v[1..].iter().all(|c| c.abs() <= 1e-12) => {
                if v[0].abs() > 1e-12 {
                    f64::INFINITY
                } else {
                    0.0
                }
            }
            None => q_at(v, d).abs() / grad_at(v, d).length().max(1e-12),
        },
    }
}

/// `q = v . (1, dx, dy, dx dy, dx^2, dy^2)` at offset `d`.
fn q_at(v: &[f64; 6], d: DVec2) -> f64 {
    v[0] + v[1] * d.x + v[2] * d.y + v[3] * d.x * d.y + v[4] * d.x * d.x + v[5] * d.y * d.y
}

/// The gradient of `q` at `d`.
fn grad_at(v: &[f64; 6], d: DVec2) -> DVec2 {
    DVec2::new(
        v[1] + v[3] * d.y + 2.0 * v[4] * d.x,
        v[2] + v[3] * d.x + 2.0 * v[5] * d.y,
    )
}

/// The Hessian `[[a, b], [b, c]] = [[2 v4, v3], [v3, 2 v5]]` of `q`, as `(a, b, c)`.
fn hessian(v: &[f64; 6]) -> (f64, f64, f64) {
    (2.0 * v[4], v[3], 2.0 * v[5])
}

/// The Hessian's eigenvalues (larger first) and the larger's unit eigenvector (across the
/// valley).
fn curvature(v: &[f64; 6]) -> (f64, f64, DVec2) {
    let (a, b, c) = hessian(v);
    let mean = 0.5 * (a + c);
    let radius = (0.25 * (a - c) * (a - c) + b * b).sqrt();
    let lambda = mean + radius;
    let e = if b.abs() > 1e-12 {
        DVec2::new(lambda - c, b).normalize()
    } else if a >= c {
        DVec2::X
    } else {
        DVec2::Y
    };
    (lambda, mean - radius, e)
}

/// The stationary point of `q` (`None` where the Hessian is singular).
fn stationary_point(v: &[f64; 6]) -> Option<DVec2> {
    let (a, b, c) = hessian(v);
    let det = a * c - b * b;
    (det != 0.0).then(|| -DVec2::new(c * v[1] - b * v[2], a * v[2] - b * v[1]) / det)
}

/// `v` or `-v`, whichever is a bowl (positive definite Hessian) with its floor above 0, when
/// one is: a conic with no zero set. The conic score `-|tau| q^2` reads both signs alike and
/// holds the attention around the floor, as the one-sided bowls do.
fn zero_free_bowl(v: &[f64; 6]) -> Option<[f64; 6]> {
    [*v, v.map(|c| -c)]
        .into_iter()
        .find(|w| curvature(w).1 > 1e-12 && stationary_point(w).is_some_and(|c| q_at(w, c) > 0.0))
}

/// Distance from `d` to the valley of `v`, the line through its stationary point along the
/// Hessian's softer eigenvector (exact for `q = 1 + (n . d + c)^2`); with `clip` and a positive
/// definite Hessian, to the spine, that line inside the rim `q = 1` (its centre when the rim
/// is empty). Infinite without positive curvature.
fn valley_distance(v: &[f64; 6], d: DVec2, clip: bool) -> f64 {
    let (lambda, lambda_small, e) = curvature(v);
    if lambda <= 1e-12 {
        return f64::INFINITY;
    }
    // grad q(d) = H (d - centre), so this is (d - centre) . e: the signed distance across
    let across = grad_at(v, d).dot(e) / lambda;
    match stationary_point(v) {
        Some(centre) if clip && lambda_small > 1e-12 => {
            let half = (2.0 * (1.0 - q_at(v, centre)) / lambda_small)
                .max(0.0)
                .sqrt();
            let along = (d - centre).dot(e.perp()).abs();
            across.hypot((along - half).max(0.0))
        }
        _ => across.abs(),
    }
}

/// A block's curve error: the mean distance over the queries that have a curve, and how many
/// have none.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct CurveError {
    /// Mean distance (patches) over every sample of the queries with a curve.
    pub mean: Option<f64>,
    /// Queries with an infinite distance (no curve to measure against).
    pub without_curve: usize,
}

/// The curve error of queries given as their samples' distances to the learned curve: a
/// query with any infinite distance has no curve and is counted apart (NaN, from a diverged
/// model, stays in the mean).
pub fn curve_error<Q, D>(queries: Q) -> CurveError
where
    Q: IntoIterator<Item = D>,
    D: IntoIterator<Item = f64>,
{
    let (mut total, mut count, mut without_curve) = (0.0, 0usize, 0usize);
    for distances in queries {
        let d: Vec<f64> = distances.into_iter().collect();
        if !d.iter().any(|v| v.is_infinite()) {
            total += d.iter().sum::<f64>();
            count += d.len();
        } else {
            without_curve += 1;
        }
    }
    CurveError {
        mean: (count > 0).then(|| total / count as f64),
        without_curve,
    }
}

/// Attention mass of `row` on the keys of `on_curve`.
pub fn recall(row: &[f32], on_curve: &[bool]) -> f64 {
    row.iter()
        .zip(on_curve)
        .filter(|(_, &on)| on)
        .map(|(&a, _)| a as f64)
        .sum()
}

/// Measures the first `frames` frames of `data`: one [`BlockCurves`] per DCR block (none for a
/// monocular model).
pub fn curve_metrics(
    model: &ChiTransformer,
    data: &StereoData,
    frames: usize,
    device: &Device,
    progress: &ProgressBar,
) -> Result<Vec<BlockCurves>, FocusError> {
    let rig = *data.rig();
    let cfg = model.config();
    let patch = cfg.patch_size();
    let grid = (
        rig.camera.height as usize / patch,
        rig.camera.width as usize / patch,
    );
    let n = grid.0 * grid.1;
    let inputs = RigInputs::new(model, &rig, 1, device)?;
    let valid: Vec<bool> = match &inputs.key_valid {
        Some(m) => m
            .flatten_all()?
            .to_vec1::<f32>()?
            .iter()
            .map(|&v| v > 0.5)
            .collect(),
        None => vec![true; n],
    };
    // the master's tokens with a ray are the queries; `valid` flags the reference's keys
    let queries = crate::key_mask::view_tokens(patch, &rig, View::Master);
    let curves = query_curves(&rig, patch, grid, NEAR_M);
    let on_curve: Vec<Option<Vec<bool>>> = curves
        .iter()
        .enumerate()
        .map(|(q, s)| {
            (queries[q] && !s.is_empty()).then(|| {
                let keys = on_curve_keys(s, (q / grid.1, q % grid.1), grid);
                keys.iter().zip(&valid).map(|(&a, &b)| a && b).collect()
            })
        })
        .collect();
    let measured = on_curve.iter().flatten().count();
    let keys = valid.iter().filter(|&&v| v).count().max(1) as f64;
    let uniform = on_curve
        .iter()
        .flatten()
        .map(|k| k.iter().filter(|&&v| v).count() as f64 / keys)
        .sum::<f64>()
        / measured.max(1) as f64;
    let opts = inputs.options(false);
    let form = curve_form(cfg);
    // The curve error depends on the coefficients alone: once per block, before the frames.
    let blocks = model
        .dcr_blocks()
        .iter()
        .enumerate()
        .filter_map(|(j, b)| b.ca.as_ref().map(|ca| (j, ca)))
        .map(|(j, ca)| -> Result<(usize, CurveError), FocusError> {
            let error = match ca.gpca().coefficients(grid, device)? {
                Some(c) => {
                    let v: Vec<f32> = c.flatten_all()?.to_vec1()?;
                    let measured = curves
                        .iter()
                        .enumerate()
                        .filter(|(q, _)| on_curve[*q].is_some());
                    curve_error(measured.map(|(q, samples)| {
                        let vq: [f64; 6] = std::array::from_fn(|k| v[q * 6 + k] as f64);
                        samples.iter().map(move |&d| curve_distance(&vq, form, d))
                    }))
                }
                None => CurveError::default(),
            };
            Ok((j, error))
        })
        .collect::<Result<Vec<_>, _>>()?;
    let frames = frames.min(data.len());
    progress.set_length(frames as u64);
    // (positional, combined) attention mass on the curves, per block
    let mut sums = vec![(0.0, 0.0); blocks.len()];
    let (mut matched, mut matched_on) = (0usize, 0usize);
    for i in 0..frames {
        let batch = data.eval_batch(i, 1, device)?;
        let (_, intro) = model.introspect(&batch.master, &batch.reference, &opts, &Queries::All)?;
        let depth: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        for (q, m) in match_tokens(&rig, patch, &depth, &mask_flags(&batch.gt_valid)?)
            .into_iter()
            .enumerate()
        {
            if let (Some(m), Some(keys)) = (m, &on_curve[q]) {
                matched += 1;
                matched_on += usize::from(keys[m]);
            }
        }
        for (block, sum) in intro.blocks.iter().zip(&mut sums) {
            let combined: Vec<f32> = block.combined.mean(1)?.flatten_all()?.to_vec1()?;
            let positional: Option<Vec<f32>> = block
                .positional
                .as_ref()
                .map(|p| p.flatten_all()?.to_vec1())
                .transpose()?;
            for (q, keys) in on_curve.iter().enumerate() {
                let Some(keys) = keys else { continue };
                sum.1 += recall(&combined[q * n..(q + 1) * n], keys);
                if let Some(p) = &positional {
                    sum.0 += recall(&p[q * n..(q + 1) * n], keys);
                }
            }
        }
        progress.inc(1);
    }
    let per = (measured * frames).max(1) as f64;
    Ok(blocks
        .into_iter()
        .zip(sums)
        .map(|((block, error), (positional, combined))| BlockCurves {
            block,
            queries: measured,
            positional_recall: (cfg.gpca.mode != chi_model::config::GpcaMode::None)
                .then_some(positional / per),
            combined_recall: combined / per,
            uniform_recall: uniform,
            curve_error: error.mean,
            queries_without_curve: error.without_curve,
            matches_on_curve: (matched > 0).then(|| matched_on as f64 / matched as f64),
        })
        .collect())
}

/// The markdown table of [`curve_metrics`].
pub fn to_markdown(blocks: &[BlockCurves]) -> String {
    let opt = |v: Option<f64>, digits: usize| v.map_or("-".into(), |v| format!("{v:.digits$}"));
    let mut s = String::from("| DCR block | queries | epipolar recall, positional | epipolar recall, combined | uniform attention | curve error (patches) | queries without a learned curve | GT matches on the curve |\n|---|---|---|---|---|---|---|---|\n");
    for b in blocks {
        s += &format!(
            "| {} | {} | {} | {:.3} | {:.3} | {} | {} | {} |\n",
            b.block,
            b.queries,
            opt(b.positional_recall, 3),
            b.combined_recall,
            b.uniform_recall,
            opt(b.curve_error, 3),
            b.queries_without_curve,
            opt(b.matches_on_curve, 3)
        );
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::curve_fit::{fit_conic, fit_segment, fit_valley};

    #[test]
    fn recall_is_one_on_the_curve_and_the_on_curve_share_for_uniform_attention() {
        let grid = (5, 8);
        // a row curve through the query at (2, 5), leftwards
        let samples: Vec<DVec2> = (0..6).map(|k| DVec2::new(-(k as f64), 0.0)).collect();
        let keys = on_curve_keys(&samples, (2, 5), grid);
        let on = keys.iter().filter(|&&k| k).count();
        let on_curve_only: Vec<f32> = keys
            .iter()
            .map(|&k| if k { 1.0 / on as f32 } else { 0.0 })
            .collect();
        assert!((recall(&on_curve_only, &keys) - 1.0).abs() < 1e-6);
        let uniform = vec![1.0 / 40.0; 40];
        assert!((recall(&uniform, &keys) - on as f64 / 40.0).abs() < 1e-6);
        // within one patch of a row segment from column 0 to 5 of rows 1-3: 3 rows x 7 columns
        // (columns 0..=5 plus column 6, one patch right of the query), minus the 4 corners
        // more than one patch from the segment's ends
        assert_eq!(on, 3 * 7 - 2);
    }

    #[test]
    fn curve_error_is_zero_for_fitted_curves_and_grows_with_a_perturbation() {
        // a bent curve: dy = 0.1 dx^2
        let samples: Vec<DVec2> = (0..12)
            .map(|k| {
                let x = -(k as f64) * 0.5;
                DVec2::new(x, 0.1 * x * x)
            })
            .collect();
        let fit = fit_conic(&samples).unwrap();
        let conic = fit.coefficients;
        let error = |v: &[f64; 6], form| {
            samples
                .iter()
                .map(|&d| curve_distance(v, form, d))
                .sum::<f64>()
                / samples.len() as f64
        };
        // zero up to the fit residual (the mean distance is at most the RMS one)
        let fitted = error(&conic, CurveForm::Conic);
        assert!(
            fitted <= fit.residual + 1e-12 && fit.residual < 1e-3,
            "{fitted} {}",
            fit.residual
        );
        let mut bent = conic;
        bent[2] += 0.2;
        assert!(error(&bent, CurveForm::Conic) > 0.05);
        // a straight row and its valley: exact distances
        let row: Vec<DVec2> = (0..8).map(|k| DVec2::new(-(k as f64), 0.0)).collect();
        let valley = fit_valley(&row).unwrap().coefficients;
        assert!(curve_distance(&valley, CurveForm::Quadratic, DVec2::new(-3.0, 0.0)) < 1e-9);
        let d = curve_distance(&valley, CurveForm::Quadratic, DVec2::new(-3.0, 1.5));
        assert!((d - 1.5).abs() < 1e-9, "{d}");
    }

    #[test]
    fn queries_without_a_curve_are_counted_apart_from_the_mean() {
        // a constant has no valley: every distance is infinite
        let constant = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let d = curve_distance(&constant, CurveForm::Quadratic, DVec2::new(-2.0, 0.5));
        assert!(d.is_infinite());
        for form in [CurveForm::Conic, CurveForm::Segment] {
            assert!(curve_distance(&constant, form, DVec2::new(-2.0, 0.5)).is_infinite());
        }
        let e = curve_error([vec![1.0, 2.0], vec![d, 1.0], vec![3.0]]);
        assert_eq!(e.mean, Some(2.0));
        assert_eq!(e.without_curve, 1);
        let none = curve_error([vec![d], vec![f64::INFINITY, 0.0]]);
        assert_eq!(
            none,
            CurveError {
                mean: None,
                without_curve: 2
            }
        );
        // NaN (a diverged model) is not "no curve": it reaches the mean
        let nan = curve_error([vec![f64::NAN], vec![1.0]]);
        assert!(nan.mean.unwrap().is_nan() && nan.without_curve == 0);
        // the row valley q = 1 + dy^2 has one: 0.5 patches from (-2, 0.5)
        let row = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
        let d = curve_distance(&row, CurveForm::Quadratic, DVec2::new(-2.0, 0.5));
        assert!((d - 0.5).abs() < 1e-12);
    }

    #[test]
    fn a_conic_without_a_zero_set_is_measured_as_a_bowl() {
        // q = floor + ((dx + 2) / 2)^2 + (2 dy)^2: centre (-2, 0), spine along the row
        let bowl = |floor: f64| [floor + 1.0, 1.0, 0.0, 0.0, 0.25, 4.0];
        let d = DVec2::new(1.0, 0.5);
        // floor 0.5: no zero set; the rim q = 1 holds |dx + 2| <= sqrt(2) on the row, so the
        // spine ends at dx = -2 + sqrt(2): 0.5 across, 3 - sqrt(2) beyond its end
        let spine = 0.5f64.hypot(3.0 - 2f64.sqrt());
        for v in [bowl(0.5), bowl(0.5).map(|c| -c)] {
            assert!((curve_distance(&v, CurveForm::Conic, d) - spine).abs() < 1e-12);
        }
        assert_eq!(
            curve_distance(&bowl(0.5), CurveForm::Conic, d),
            curve_distance(&bowl(0.5), CurveForm::Segment, d)
        );
        // floor -0.5: an ellipse q = 0 exists; first-order distance to it, q = 2.75, grad (1.5, 4)
        let ring = curve_distance(&bowl(-0.5), CurveForm::Conic, d);
        assert!((ring - 2.75 / 1.5f64.hypot(4.0)).abs() < 1e-12);
        // a saddle always has a zero set: first order, q = 1 + dx^2 - dy^2 at (1, 0): 2 / 2
        let saddle = [1.0, 0.0, 0.0, 0.0, 1.0, -1.0];
        let at = DVec2::new(1.0, 0.0);
        assert!((curve_distance(&saddle, CurveForm::Conic, at) - 2.0 / 2.0).abs() < 1e-12);
        // ... and a sample at its centre, where grad q = 0, is far from it, not curveless
        assert!(curve_distance(&saddle, CurveForm::Conic, DVec2::ZERO).is_finite());
    }

    #[test]
    fn a_bowls_curve_error_is_the_distance_to_its_spine_inside_the_rim() {
        // the row from column 0 to -7: the bowl's centre (-3.5, 0), half-lengths 4 and 0.5, so
        // the spine inside q = 1 runs from x = -7.5 to 0.5
        let row: Vec<DVec2> = (0..8).map(|k| DVec2::new(-(k as f64), 0.0)).collect();
        let bowl = fit_segment(&row).unwrap().coefficients;
        let at = |v: &[f64; 6], x, y| curve_distance(v, CurveForm::Segment, DVec2::new(x, y));
        assert!(row.iter().all(|p| at(&bowl, p.x, p.y) < 1e-9));
        assert!((at(&bowl, -3.0, 0.3) - 0.3).abs() < 1e-9);
        assert!((at(&bowl, -7.5, -0.4) - 0.4).abs() < 1e-9);
        // two patches past the spine's end and one across
        assert!((at(&bowl, 2.5, 1.0) - 5f64.sqrt()).abs() < 1e-9);
        // the zero set is only the centre: the conic distance does not measure a bowl
        assert!(curve_distance(&bowl, CurveForm::Conic, DVec2::ZERO) > 1.0);
        // raised by 0.75 the rim shrinks to half the length: x from -5.5 to -1.5
        let mut raised = bowl;
        raised[0] += 0.75;
        assert!((at(&raised, 0.0, 0.0) - 1.5).abs() < 1e-9);
        // raised above 1 everywhere: the spine is the centre
        raised[0] += 1.0;
        assert!((at(&raised, 0.5, 0.0) - 4.0).abs() < 1e-9);
        // a bent curve: within its fit residual (the RMS distance from the major axis), and
        // worse when the bowl shrinks away from its ends
        let bent: Vec<DVec2> = (0..12)
            .map(|k| {
                let x = -(k as f64) * 0.5;
                DVec2::new(x, 0.1 * x * x)
            })
            .collect();
        let fit = fit_segment(&bent).unwrap();
        let error = |v: &[f64; 6]| {
            bent.iter()
                .map(|&d| curve_distance(v, CurveForm::Segment, d))
                .sum::<f64>()
                / bent.len() as f64
        };
        let fitted = error(&fit.coefficients);
        assert!(
            fitted > 0.1 && fitted <= fit.residual + 1e-12,
            "{fitted} {}",
            fit.residual
        );
        let mut shrunk = fit.coefficients;
        shrunk[0] += 0.9;
        assert!(error(&shrunk) > fitted + 0.3, "{} {fitted}", error(&shrunk));
    }
}
