//! Depth and disparity metrics (Eigen et al. / KITTI practice).
//!
//! Per image: the pixels with `valid` and `0 < gt`; ground truth and prediction clamped to
//! `[MIN_DEPTH, cap]` (as Monodepth's KITTI evaluation clamps; note that Monodepth2 instead
//! drops pixels whose ground truth exceeds the cap); with median scaling the prediction is
//! multiplied by `median(gt) / median(pred)` (medians of the valid pixels, clamped gt, raw
//! pred) before its clamp. Over a test set, KITTI averages the per-image metrics over the
//! images (not over pixels); [`DepthMetrics::mean`] and [`D1::mean`] do that.

use serde::{Deserialize, Serialize};

/// Smallest depth of the evaluation clamp, metres.
pub const MIN_DEPTH: f32 = 1e-3;

/// Standard depth metrics of one image, or per-image means over a set.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct DepthMetrics {
    /// mean |gt - pred| / gt.
    pub abs_rel: f64,
    /// mean (gt - pred)^2 / gt.
    pub sq_rel: f64,
    /// sqrt(mean (gt - pred)^2), metres.
    pub rmse: f64,
    /// sqrt(mean (ln gt - ln pred)^2).
    pub rmse_log: f64,
    /// Share of pixels with max(gt / pred, pred / gt) < 1.25.
    pub a1: f64,
    /// ... < 1.25^2.
    pub a2: f64,
    /// ... < 1.25^3.
    pub a3: f64,
    /// Pixels evaluated (summed over images for a mean); 0: no valid pixel, all values 0.
    pub pixels: usize,
}

/// Median of a non-empty slice (mean of the two middle values for even lengths, as numpy).
pub(crate) fn median(v: &mut [f64]) -> f64 {
    let (mid, odd) = (v.len() / 2, v.len() % 2 == 1);
    let (low, &mut upper, _) = v.select_nth_unstable_by(mid, f64::total_cmp);
    if odd {
        upper
    } else {
        let lower = low.iter().copied().max_by(f64::total_cmp).unwrap_or(upper);
        0.5 * (lower + upper)
    }
}

/// Metrics of one image: `pred`, `gt` in metres, `valid` per pixel (see the module doc for
/// the clamp to `[MIN_DEPTH, cap]` and median scaling). Slices are zipped (the shortest wins).
pub fn depth_metrics(
    pred: &[f32],
    gt: &[f32],
    valid: &[bool],
    cap: f32,
    median_scaling: bool,
) -> DepthMetrics {
    let (lo, cap) = (MIN_DEPTH as f64, (cap as f64).max(MIN_DEPTH as f64));
    let clamp = |x: f64| x.max(lo).min(cap);
    let (mut p, g): (Vec<f64>, Vec<f64>) = pred
        .iter()
        .zip(gt)
        .zip(valid)
        .filter(|((_, &g), &v)| v && g > 0.0)
        .map(|((&p, &g), _)| (p as f64, clamp(g as f64)))
        .unzip();
    if p.is_empty() {
        return DepthMetrics::default();
    }
    let scale = if median_scaling {
        median(&mut g.clone()) / median(&mut p.clone()).max(lo)
    } else {
        1.0
    };
    p.iter_mut().for_each(|x| *x = clamp(*x * scale));
    let n = p.len() as f64;
    let mean =
        |f: &dyn Fn(f64, f64) -> f64| p.iter().zip(&g).map(|(&p, &g)| f(p, g)).sum::<f64>() / n;
    let within = |t: f64| mean(&|p, g| if (g / p).max(p / g) < t { 1.0 } else { 0.0 });
    DepthMetrics {
        abs_rel: mean(&|p, g| (g - p).abs() / g),
        sq_rel: mean(&|p, g| (g - p).powi(2) / g),
        rmse: mean(&|p, g| (g - p).powi(2)).sqrt(),
        rmse_log: mean(&|p, g| (g.ln() - p.ln()).powi(2)).sqrt(),
        a1: within(1.25),
        a2: within(1.25f64.powi(2)),
        a3: within(1.25f64.powi(3)),
        pixels: p.len(),
    }
}

impl DepthMetrics {
    /// Per-image mean (KITTI practice) over the images with at least one valid pixel;
    /// `pixels` is their sum.
    pub fn mean(images: &[DepthMetrics]) -> DepthMetrics {
        let used: Vec<&DepthMetrics> = images.iter().filter(|m| m.pixels > 0).collect();
        if used.is_empty() {
            return DepthMetrics::default();
        }
        let avg = |f: fn(&DepthMetrics) -> f64| {
            used.iter().map(|m| f(m)).sum::<f64>() / used.len() as f64
        };
        DepthMetrics {
            abs_rel: avg(|m| m.abs_rel),
            sq_rel: avg(|m| m.sq_rel),
            rmse: avg(|m| m.rmse),
            rmse_log: avg(|m| m.rmse_log),
            a1: avg(|m| m.a1),
            a2: avg(|m| m.a2),
            a3: avg(|m| m.a3),
            pixels: used.iter().map(|m| m.pixels).sum(),
        }
    }
}

/// KITTI 2015 D1 outlier rates (shares in [0, 1]) of one image, or per-image means.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct D1 {
    /// Background pixels (outside the foreground mask); `None` without a mask or such pixels.
    pub bg: Option<f64>,
    /// Foreground pixels; `None` without a mask or such pixels.
    pub fg: Option<f64>,
    /// All valid pixels.
    pub all: f64,
    /// Valid pixels (summed over images for a mean); 0: none, `all` is 0.
    pub pixels: usize,
}

/// D1 of one image: the share of valid pixels (`valid` and gt > 0) whose disparity error
/// exceeds both 3 px and 5 % of the ground truth; bg / fg split by `fg_mask` when given.
pub fn d1(pred_disp: &[f32], gt_disp: &[f32], valid: &[bool], fg_mask: Option<&[bool]>) -> D1 {
    // (pixels, outliers) of background and foreground.
    let mut counts = [(0usize, 0usize); 2];
    for (k, ((&p, &g), &v)) in pred_disp.iter().zip(gt_disp).zip(valid).enumerate() {
        if !(v && g > 0.0) {
            continue;
        }
        let err = (p - g).abs();
        // Written so that a NaN prediction counts as an outlier.
        let good = err <= 3.0 || err <= 0.05 * g;
        let class = usize::from(fg_mask.is_some_and(|m| m.get(k).copied().unwrap_or(false)));
        counts[class].0 += 1;
        counts[class].1 += usize::from(!good);
    }
    let share = |(n, bad): (usize, usize)| (n > 0).then(|| bad as f64 / n as f64);
    let pixels = counts[0].0 + counts[1].0;
    let all = share((pixels, counts[0].1 + counts[1].1)).unwrap_or(0.0);
    let split = |c| fg_mask.and_then(|_| share(c));
    D1 {
        bg: split(counts[0]),
        fg: split(counts[1]),
        all,
        pixels,
    }
}

impl D1 {
    /// Per-image means: `all` over images with valid pixels, `bg` / `fg` over the images
    /// that have them; `pixels` is the sum.
    pub fn mean(images: &[D1]) -> D1 {
        let avg = |values: Vec<f64>| {
            (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
        };
        D1 {
            bg: avg(images.iter().filter_map(|m| m.bg).collect()),
            fg: avg(images.iter().filter_map(|m| m.fg).collect()),
            all: avg(images
                .iter()
                .filter(|m| m.pixels > 0)
                .map(|m| m.all)
                .collect())
            .unwrap_or(0.0),
            pixels: images.iter().map(|m| m.pixels).sum(),
        }
    }
}
