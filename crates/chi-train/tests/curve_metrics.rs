//! Curve metrics of untrained models on a 190-degree fisheye dataset: calibrated curves sit on
//! the analytic ones (curve error near the fit residual), the rectilinear prior does not, and
//! the positional attention's mass on the curve is several times uniform attention's, and most
//! of it with the one-sided segments.

mod data_support;

use candle_core::Device;
use chi_model::config::{GpcaInit, GpcaMode, ScoreForm};
use chi_model::presets;
use chi_train::curve_metrics::curve_metrics;
use chi_train::data::StereoData;
use chi_train::train::initial_model;

#[test]
fn calibrated_curves_follow_the_fisheye_epipolar_curves_and_the_row_prior_does_not() {
    let data = StereoData::open(&[data_support::fisheye().dir.clone()]).unwrap();
    let measure = |init: GpcaInit| {
        let mut cfg = presets::micro();
        cfg.image_size = [64, 64];
        cfg.gpca.mode = GpcaMode::Learned;
        cfg.gpca.score = ScoreForm::Conic;
        cfg.gpca.learn_constant = true;
        cfg.gpca.init = init;
        cfg.gpca.tau_init = 4.0;
        // a run's initial weights: seeded, then the calibrated curves where asked for
        let (model, _) = initial_model(&cfg, 1, data.rig(), &Device::Cpu).unwrap();
        let blocks = curve_metrics(
            &model,
            &data,
            1,
            &Device::Cpu,
            &indicatif::ProgressBar::hidden(),
        )
        .unwrap();
        assert_eq!(blocks.len(), 1);
        blocks[0].clone()
    };
    let calibrated = measure(GpcaInit::Calibrated);
    let rows = measure(GpcaInit::Rectilinear);
    eprintln!("calibrated {calibrated:?}\nrectilinear {rows:?}");
    let (c, r) = (calibrated.curve_error.unwrap(), rows.curve_error.unwrap());
    assert!(
        c < 0.1 && r > 3.0 * c,
        "curve error: calibrated {c}, rectilinear {r}"
    );
    let (pc, pr) = (
        calibrated.positional_recall.unwrap(),
        rows.positional_recall.unwrap(),
    );
    // On this 8 x 8-token grid the row is within a patch of most curves, so the recall of both
    // is several times uniform attention's (the 0.9 target of issue 14 is a benchmark).
    let uniform = calibrated.uniform_recall;
    assert!(
        pc > 3.0 * uniform && pr > 3.0 * uniform,
        "positional recall: calibrated {pc}, rectilinear {pr}, uniform {uniform}"
    );
    // the analytic curves keep the ground-truth matches
    assert!(calibrated.matches_on_curve.unwrap() > 0.9, "{calibrated:?}");
    // the one-sided segments keep the positional mass off the curves' continuation beyond
    // the point at infinity, where the zero sets of `calibrated` spread about half of it
    let segment = measure(GpcaInit::CalibratedSegment);
    eprintln!("calibrated_segment {segment:?}");
    let ps = segment.positional_recall.unwrap();
    assert!(
        ps > 0.8 && ps > pc + 0.2,
        "positional recall: segment {ps}, calibrated {pc}"
    );
}
