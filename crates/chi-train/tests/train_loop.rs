//! The training pipeline end to end on tiny rendered datasets: reprojection with ground truth,
//! a micro training run that lowers the loss, exact resume, NaN stops, and config errors.

mod data_support;

use candle_core::{Device, Tensor};
use chi_geometry::{StereoRig, View};
use chi_train::config::{ConfigError, TrainConfig};
use chi_train::data::{DataConfig, StereoData};
use chi_train::losses::{
    master_photometric, photometric_error, sweep_errors, sweep_photometric, LossConfig,
};
use chi_train::reprojection::Reprojector;
use chi_train::stereo_hints::{batch_hints, stereo_hints};
use chi_train::train::{train, train_step, NoObserver, TrainError};

/// Mean photometric error of the master against the reference warped with `scale` x gt depth,
/// over pixels with ground truth whose warp is valid.
fn warp_pe(dir: &std::path::Path, scale: f64) -> f32 {
    warp_pe_on(dir, scale, |rig| rig)
}

/// [`warp_pe`] through the rig `rig_of` makes of the dataset's.
fn warp_pe_on(dir: &std::path::Path, scale: f64, rig_of: impl Fn(StereoRig) -> StereoRig) -> f32 {
    let data = StereoData::open(&[dir.to_path_buf()]).unwrap();
    let batch = data.eval_batch(0, 1, &Device::Cpu).unwrap();
    let rep = Reprojector::new(&rig_of(batch.rig), &Device::Cpu).unwrap();
    let depth = (batch.gt_depth.affine(scale, 0.0).unwrap()
        + batch.gt_valid.affine(-1.0, 1.0).unwrap())
    .unwrap();
    let (warped, valid) = rep.warp(&batch.reference, &depth, View::Master).unwrap();
    let mask = valid.mul(&batch.gt_valid).unwrap();
    let pe = photometric_error(&batch.master, &warped, &LossConfig::default()).unwrap();
    let sum: f32 = pe
        .mul(&mask)
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar()
        .unwrap();
    let n: f32 = mask.sum_all().unwrap().to_scalar().unwrap();
    assert!(n > 500.0, "{n} pixels compared");
    sum / n
}

/// The first frame of the pinhole fixture as a batch, and its rig's reprojector.
fn first_pinhole_batch() -> (chi_train::data::Batch, Reprojector) {
    let data = StereoData::open(&[data_support::pinhole().dir.clone()]).unwrap();
    let batch = data.eval_batch(0, 1, &Device::Cpu).unwrap();
    let rep = Reprojector::new(&batch.rig, &Device::Cpu).unwrap();
    (batch, rep)
}

/// The one frame of a `(1, 1, H, W)` map as rows.
fn rows(t: &Tensor) -> Vec<Vec<f32>> {
    t.squeeze(0).unwrap().squeeze(0).unwrap().to_vec2().unwrap()
}

#[test]
fn the_stereo_photometric_term_is_lowest_at_the_true_depth() {
    // loss.stereo_photometric scores the blend's stereo-only depth with `master_photometric`
    let (batch, rep) = first_pinhole_batch();
    let cfg = LossConfig::default();
    let at = |scale: f64| -> f32 {
        // sky (no ground truth) at 1 km: no parallax, as the truth has there
        let depth = (batch.gt_depth.affine(scale, 0.0).unwrap()
            + batch.gt_valid.affine(-1000.0, 1000.0).unwrap())
        .unwrap();
        master_photometric(&batch, &rep, &depth, &cfg)
            .unwrap()
            .to_scalar()
            .unwrap()
    };
    // measured: 0.082 at the truth, 0.273 at 0.6x, 0.210 at 1.6x
    let (truth, near, far) = (at(1.0), at(0.6), at(1.6));
    eprintln!("true depth {truth}, 0.6x {near}, 1.6x {far}");
    assert!(
        truth < 0.7 * near && truth < 0.7 * far,
        "true depth {truth}, 0.6x {near}, 1.6x {far}"
    );
}

#[test]
fn the_sweep_photometric_term_is_lowest_on_the_true_steps_and_scores_every_step() {
    // loss.sweep_photometric scores the correlation's step distribution against every step's
    // warp: one-hot on the true step of each cell must beat one-hot on any constant step
    let (batch, rep) = first_pinhole_batch();
    let cfg = LossConfig::default();
    let (levels, step) = (24, 1);
    let sweep = sweep_errors(&batch, &rep, levels, step, &cfg).unwrap();
    let errors = sweep.errors;
    // every cell of a pinhole view has valid pixels
    assert_eq!(
        chi_nn::testing::max_diff(&sweep.covered, &sweep.covered.ones_like().unwrap()),
        0.0
    );
    let (h, w) = (16, 32);
    assert_eq!(errors.dims(), [1, levels, h, w]);
    // the true step of each cell: f B / depth at its centre pixel (4i, 4j), in steps
    let fb = batch.rig.focal_baseline();
    let gt = rows(&batch.gt_depth);
    let valid = rows(&batch.gt_valid);
    let e: Vec<Vec<Vec<f32>>> = errors.squeeze(0).unwrap().to_vec3().unwrap();
    let mut truth = vec![None; h * w];
    for i in 0..h {
        for j in 0..w {
            let k = (fb / gt[4 * i][4 * j] as f64 / step as f64).round() as usize;
            // cells whose match stays inside the sweep and the reference image
            if valid[4 * i][4 * j] > 0.5 && k < levels && 4 * j >= k * step + 2 {
                truth[i * w + j] = Some(k);
            }
        }
    }
    let known: Vec<usize> = (0..h * w).filter(|&c| truth[c].is_some()).collect();
    assert!(
        known.len() > 200,
        "{} cells with a match in the sweep",
        known.len()
    );
    // winner-take-all of the per-step errors finds the true step (within one) on most cells
    let found = known
        .iter()
        .filter(|&&c| {
            let (i, j) = (c / w, c % w);
            let best = (0..levels)
                .min_by(|&a, &b| e[a][i][j].total_cmp(&e[b][i][j]))
                .unwrap();
            best.abs_diff(truth[c].unwrap()) <= 1
        })
        .count();
    let share = found as f64 / known.len() as f64;
    // the expected error of one-hot distributions over the cells with a known step
    let one_hot = |step_of: &dyn Fn(usize) -> usize| -> f32 {
        let mut p = vec![0f32; levels * h * w];
        let mut mask = vec![0f32; h * w];
        for &c in &known {
            p[step_of(c) * h * w + c] = 1.0;
            mask[c] = 1.0;
        }
        let p = Tensor::from_vec(p, (1, levels, h, w), &Device::Cpu).unwrap();
        let all: f32 = sweep_photometric(&batch, &rep, &p, step, &cfg)
            .unwrap()
            .to_scalar()
            .unwrap();
        all * (h * w) as f32 / mask.iter().sum::<f32>()
    };
    let at_truth = one_hot(&|c| truth[c].unwrap());
    let best_constant = (0..levels)
        .map(|k| one_hot(&|_| k))
        .fold(f32::INFINITY, f32::min);
    // measured: winner-take-all within one step on 0.850 of the cells; one-hot on the truth
    // 0.099, on the best constant step 0.166
    eprintln!("winner-take-all within one step on {share:.3}; truth {at_truth}, best constant {best_constant}");
    assert!(share > 0.6, "winner-take-all within one step on {share}");
    assert!(
        at_truth < 0.7 * best_constant,
        "one-hot on the true steps {at_truth}, best constant step {best_constant}"
    );
    // the gradient on the weights is the per-step error itself (every step is scored)
    let p = candle_core::Var::from_tensor(
        &(errors.zeros_like().unwrap() + 1.0 / levels as f64).unwrap(),
    )
    .unwrap();
    let loss = sweep_photometric(&batch, &rep, p.as_tensor(), step, &cfg).unwrap();
    let grad = loss.backward().unwrap();
    let g = grad
        .get(p.as_tensor())
        .unwrap()
        .affine((h * w) as f64, 0.0)
        .unwrap();
    let diff = chi_nn::testing::max_diff(&g, &errors);
    assert!(
        diff < 1e-5,
        "gradient differs from the per-step errors by {diff}"
    );
}

/// Hint statistics of a fixture's first frame against the rendered depth: (share of the
/// matchable pixels with a hint, share of the hints within 1.25 of the truth, share of the
/// pixels whose match lies clearly outside the reference image that still got a hint, and the
/// counts of the matchable and of the unmatched pixels).
fn hint_quality(data: &data_support::Rendered, levels: usize, step: usize) -> [f64; 5] {
    let data = StereoData::open(std::slice::from_ref(&data.dir)).unwrap();
    let batch = data.eval_batch(0, 1, &Device::Cpu).unwrap();
    let rep = Reprojector::new(&batch.rig, &Device::Cpu).unwrap();
    let cfg = LossConfig::default();
    let master = sweep_errors(&batch, &rep, levels, step, &cfg).unwrap();
    let hints = stereo_hints(&batch, &rep, &master, &cfg).unwrap();
    // the truth's own match: inside the reference image (and its circle), or outside even at
    // 1.25 times the true depth (clearly unmatched; the pixels between are neither)
    let gt = (batch.gt_depth.clone() + batch.gt_valid.affine(-1.0, 1.0).unwrap()).unwrap();
    let reach = |scale: f64| {
        let depth = gt.affine(scale, 0.0).unwrap();
        rows(&rep.warp(&batch.reference, &depth, View::Master).unwrap().1)
    };
    let (reachable, farther) = (reach(1.0), reach(1.25));
    let fb = batch.rig.focal_baseline();
    let (gt, gt_valid) = (rows(&gt), rows(&batch.gt_valid));
    let (depth, valid) = (rows(&hints.depth), rows(&hints.valid));
    let (mut matchable, mut matchable_hinted, mut unmatched, mut unmatched_hinted) = (0, 0, 0, 0);
    let (mut hinted, mut right) = (0, 0);
    for (i, row) in gt.iter().enumerate() {
        for (j, &z) in row.iter().enumerate() {
            if gt_valid[i][j] < 0.5 {
                continue;
            }
            let has_hint = valid[i][j] > 0.5;
            if reachable[i][j] < 0.5 && farther[i][j] < 0.5 {
                unmatched += 1;
                unmatched_hinted += has_hint as usize;
            } else if reachable[i][j] > 0.5 && fb / z as f64 / (step as f64) < (levels - 2) as f64 {
                matchable += 1;
                matchable_hinted += has_hint as usize;
            }
            if has_hint {
                hinted += 1;
                right += ((depth[i][j] / z).ln().abs() < 1.25f32.ln()) as usize;
            }
        }
    }
    let share = |a: usize, b: usize| a as f64 / b.max(1) as f64;
    [
        share(matchable_hinted, matchable),
        share(right, hinted),
        share(unmatched_hinted, unmatched),
        matchable as f64,
        unmatched as f64,
    ]
}

#[test]
fn the_stereo_hints_match_the_rendered_depth_where_they_pass_the_left_right_check() {
    // the proxy depths of loss.mono_hints / loss.hint_confidence come from the images alone;
    // the renderer's depth is the independent truth they are checked against, on a rectified
    // pinhole rig and on a fisheye rig (range: the two cameras measure different depths)
    // measured: pinhole coverage 0.958, accuracy 0.992, leak 0.007 of 297 (without the
    // left-right check, any tolerance: 0.988, 0.968, 0.118); fisheye 0.842, 0.780, 0.000 of 34
    for (name, data, [min_coverage, min_accuracy, max_leak, min_unmatched]) in [
        ("pinhole", data_support::pinhole(), [0.6, 0.98, 0.03, 100.0]),
        ("fisheye", data_support::fisheye(), [0.6, 0.7, 0.1, 20.0]),
    ] {
        let [coverage, accuracy, leak, matchable, unmatched] = hint_quality(data, 24, 1);
        eprintln!(
            "{name}: hints on {coverage:.3} of {matchable} matchable pixels, within 1.25 of the \
             truth on {accuracy:.3}; on {leak:.3} of {unmatched} pixels whose match is outside"
        );
        assert!(
            unmatched > min_unmatched && matchable > 1000.0,
            "{name}: {unmatched} / {matchable}"
        );
        assert!(
            coverage > min_coverage,
            "{name}: hints on {coverage} of the matchable pixels"
        );
        assert!(
            accuracy > min_accuracy,
            "{name}: hints within 1.25 of the truth on {accuracy}"
        );
        assert!(
            leak < max_leak,
            "{name}: hints on {leak} of the unmatched pixels"
        );
    }
}

#[test]
fn the_reference_views_hints_match_its_rendered_depth_and_cover_the_masters_unmatched_side() {
    // loss.reference_depth_hints: the reference view's own proxy depths, checked against the
    // renderer's depth of the right camera (right/depth.exr, or range.exr on the fisheye rig,
    // read by chi-dataset); on the rectified pinhole rig its unmatched strip is on the right,
    // so the left columns, where the master's unmatched strip has few hints, get them
    // measured: pinhole 7325 hints, 0.989 within 1.25, left columns 0.791 against the master's
    // 0.221 (its far points there are matchable); fisheye 2691 hints, 0.840 within 1.25
    for (name, data, min_hints, min_accuracy) in [
        ("pinhole", data_support::pinhole(), 2000, 0.95),
        ("fisheye", data_support::fisheye(), 200, 0.7),
    ] {
        let data = StereoData::open(std::slice::from_ref(&data.dir)).unwrap();
        let batch = data.eval_batch(0, 1, &Device::Cpu).unwrap();
        let rep = Reprojector::new(&batch.rig, &Device::Cpu).unwrap();
        let cfg = LossConfig::default();
        let master = sweep_errors(&batch, &rep, 24, 1, &cfg).unwrap();
        let [master_hints, reference_hints] =
            chi_train::stereo_hints::both_view_hints(&batch, &rep, &master, &cfg).unwrap();
        let alone = stereo_hints(&batch, &rep, &master, &cfg).unwrap();
        assert_eq!(rows(&master_hints.valid), rows(&alone.valid));
        assert_eq!(rows(&master_hints.depth), rows(&alone.depth));
        let (dir, id) = &batch.frames[0];
        let dataset = chi_dataset::Dataset::open(dir).unwrap();
        let frame = dataset
            .manifest
            .frames
            .iter()
            .find(|f| &f.id == id)
            .unwrap();
        let truth = dataset.read_view(frame, View::Reference).unwrap();
        let w = truth.width as usize;
        let z = truth.depth.unwrap_or(truth.range);
        let (depth, valid) = (rows(&reference_hints.depth), rows(&reference_hints.valid));
        let master_valid = rows(&master_hints.valid);
        let (mut hinted, mut right) = (0, 0);
        let (mut left_columns, mut left_hinted, mut master_left) = (0, 0, 0);
        for (i, row) in valid.iter().enumerate() {
            for (j, &v) in row.iter().enumerate() {
                let t = z[i * w + j];
                if t <= 0.0 {
                    continue;
                }
                if j < 8 {
                    left_columns += 1;
                    left_hinted += (v > 0.5) as usize;
                    master_left += (master_valid[i][j] > 0.5) as usize;
                }
                if v > 0.5 {
                    hinted += 1;
                    right += ((depth[i][j] / t).ln().abs() < 1.25f32.ln()) as usize;
                }
            }
        }
        let share = |a: usize, b: usize| a as f64 / b.max(1) as f64;
        eprintln!(
            "{name}: reference hints {hinted}, within 1.25 of the truth {:.3}; the 8 left \
             columns: reference {:.3}, master {:.3} of {left_columns}",
            share(right, hinted),
            share(left_hinted, left_columns),
            share(master_left, left_columns)
        );
        assert!(hinted > min_hints, "{name}: {hinted} reference hints");
        assert!(
            share(right, hinted) > min_accuracy,
            "{name}: {right} of {hinted} right"
        );
        if name == "pinhole" {
            assert!(share(left_hinted, left_columns) > 0.5);
            assert!(share(left_hinted, left_columns) > share(master_left, left_columns) + 0.3);
        }
    }
}

/// Mean of `|ln a - ln b|` where `valid`, element by element on the host.
fn host_log_error(a: &Tensor, b: &Tensor, valid: &Tensor) -> f64 {
    let v = |t: &Tensor| -> Vec<f32> { t.flatten_all().unwrap().to_vec1().unwrap() };
    let (a, b, valid) = (v(a), v(b), v(valid));
    let (sum, n) = a
        .iter()
        .zip(&b)
        .zip(&valid)
        .filter(|(_, &m)| m > 0.5)
        .fold((0.0, 0.0), |(s, n), ((x, y), _)| {
            (s + (x.ln() as f64 - y.ln() as f64).abs(), n + 1.0)
        });
    assert!(n > 100.0, "{n} hinted pixels");
    sum / n
}

#[test]
fn the_depth_hint_terms_score_the_blend_its_stereo_depth_and_the_reference_view_at_their_hints() {
    // loss.depth_hints and loss.stereo_depth_hints put the hints where rung (c) puts the
    // renderer's depth: on the model's (blended) depth and on the stereo-only depth;
    // loss.reference_depth_hints puts the reference view's own hints on its depth. Each term
    // is checked against the host's log error at hints computed on their own, and the total
    // changes by exactly the three terms
    let runs = tempfile::tempdir().unwrap();
    let overrides = "disparity_to_head = true\ndisparity_head = \"blend\"\n\
                     correlation = { levels = 24, channels = 4, step = 1 }";
    let mut cfg = micro_config_on(runs.path(), "hints", 1, data_support::pinhole(), overrides);
    cfg.loss.supervised = 0.0;
    cfg.loss.sweep_photometric = 1.0;
    let (model, _) =
        chi_model::init::seeded_model(&cfg.model_config().unwrap(), 9, &Device::Cpu).unwrap();
    let (batch, rep) = first_pinhole_batch();
    let (out, without) = chi_train::train::step_loss(&model, &batch, &cfg).unwrap();
    cfg.loss.photometric_weight = 0.0;
    cfg.loss.depth_hints = 1.0;
    cfg.loss.stereo_depth_hints = 0.5;
    cfg.loss.reference_depth_hints = 0.25;
    cfg.validate().unwrap();
    let (_, with) = chi_train::train::step_loss(&model, &batch, &cfg).unwrap();
    let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap() as f64;
    let sweep = sweep_errors(&batch, &rep, 24, 1, &cfg.loss).unwrap();
    let [hints, reference_hints] =
        chi_train::stereo_hints::both_view_hints(&batch, &rep, &sweep, &cfg.loss).unwrap();
    let readout = out.master_readout.as_ref().unwrap();
    let blend = host_log_error(&out.master_depth, &hints.depth, &hints.valid);
    let stereo = host_log_error(&readout.depth, &hints.depth, &hints.valid);
    let reference = host_log_error(
        out.reference_depth.as_ref().unwrap(),
        &reference_hints.depth,
        &reference_hints.valid,
    );
    assert!((scalar(&with.reference_depth_hints) - reference).abs() < 1e-4 * reference.max(1.0));
    assert!((scalar(&with.depth_hints) - blend).abs() < 1e-4 * blend.max(1.0));
    assert!((scalar(&with.stereo_depth_hints) - stereo).abs() < 1e-4 * stereo.max(1.0));
    // the fresh blend is not its stereo-only depth, so the two terms are not one number twice
    assert!((blend - stereo).abs() > 1e-3, "{blend} vs {stereo}");
    assert_eq!(scalar(&without.depth_hints), 0.0);
    let photometric = scalar(&without.photometric);
    let expected = scalar(&without.total) - photometric + blend + 0.5 * stereo + 0.25 * reference;
    assert!(
        (scalar(&with.total) - expected).abs() < 1e-4 * expected,
        "total {} vs {expected}",
        scalar(&with.total)
    );
    // without the reference term the master's terms stay and the reference's is 0
    cfg.loss.reference_depth_hints = 0.0;
    let (_, master_only) = chi_train::train::step_loss(&model, &batch, &cfg).unwrap();
    assert_eq!(scalar(&master_only.reference_depth_hints), 0.0);
    assert_eq!(scalar(&master_only.depth_hints), scalar(&with.depth_hints));
}

#[test]
fn ground_truth_reprojection_reproduces_the_master_for_both_models_and_a_rotated_rig() {
    for data in [
        data_support::pinhole(),
        data_support::fisheye(),
        data_support::rotated(),
    ] {
        let good = warp_pe(&data.dir, 1.0);
        let wrong = warp_pe(&data.dir, 0.6);
        let far = warp_pe(&data.dir, 1e6);
        // The residual with ground truth is occlusion and 8-bit resampling at 64-128 px (measured:
        // pinhole 0.082, fisheye 0.118); a 40 % too small depth and infinite depth (no parallax)
        // roughly double it (pinhole 0.27 / 0.30, fisheye 0.22 / 0.26).
        eprintln!(
            "{}: ground truth {good}, 0.6x depth {wrong}, infinite depth {far}",
            data.dir.display()
        );
        assert!(
            good < 0.15,
            "{}: photometric error with ground truth {good}",
            data.dir.display()
        );
        assert!(
            wrong > 1.5 * good,
            "{}: a wrong depth must reproject worse: {wrong} vs {good}",
            data.dir.display()
        );
        assert!(
            far > 2.0 * good,
            "{}: infinite depth must reproject worse: {far} vs {good}",
            data.dir.display()
        );
    }
}

#[test]
fn ground_truth_reprojection_of_an_unlike_pair_goes_through_each_cameras_own_model() {
    let data = data_support::unlike_pinholes();
    let good = warp_pe(&data.dir, 1.0);
    let wrong = warp_pe(&data.dir, 0.6);
    // the reference's images taken for the master camera's (f 64 instead of 52)
    let as_like = warp_pe_on(&data.dir, 1.0, |rig| StereoRig {
        reference_camera: None,
        ..rig
    });
    eprintln!("unlike pair: ground truth {good}, 0.6x depth {wrong}, one camera model {as_like}");
    assert!(good < 0.15, "photometric error with ground truth {good}");
    assert!(wrong > 1.5 * good, "a wrong depth: {wrong} vs {good}");
    assert!(
        as_like > 1.5 * good,
        "the master's model for the reference must reproject worse: {as_like} vs {good}"
    );
}

/// A reference of another size is read on the master's grid: its camera resampled (the
/// geometry exact), its images resampled, so the ground truth reprojects about as well as on
/// a pair of one size and a wrong depth worse.
#[test]
fn a_pair_of_two_sizes_reprojects_on_the_masters_grid() {
    let data = data_support::unlike_sizes();
    let opened = StereoData::open(&[data.dir.clone()]).unwrap();
    let batch = opened.eval_batch(0, 1, &Device::Cpu).unwrap();
    assert_eq!(batch.reference.dims(), batch.master.dims());
    let reference = batch.rig.camera_of(View::Reference);
    assert_eq!((reference.width, reference.height), (128, 64));
    let (good, wrong) = (warp_pe(&data.dir, 1.0), warp_pe(&data.dir, 0.6));
    // the one-size pinhole fixture of the same scene, for scale
    let like = warp_pe(&data_support::pinhole().dir, 1.0);
    eprintln!("pair of two sizes: ground truth {good}, 0.6x depth {wrong}; one size {like}");
    assert!(good < 0.15, "photometric error with ground truth {good}");
    assert!(wrong > 1.5 * good, "a wrong depth: {wrong} vs {good}");
}

/// A run on a pair of two sizes trains on the master's grid and starts its curves at the
/// resampled pair's geometry.
#[test]
fn a_run_on_a_pair_of_two_sizes_trains_on_the_masters_grid() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let overrides = frozen_conic("[64, 128]");
    let cfg = micro_config_on(
        runs.path(),
        "sizes",
        2,
        data_support::unlike_sizes(),
        &overrides,
    );
    let model_cfg = cfg.model_config().unwrap();
    let rig = *StereoData::open(&cfg.data.train).unwrap().rig();
    let report = train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    assert_eq!(report.steps, 2);
    let expected: Vec<Vec<f32>> = chi_train::curve_init::calibrated_curves(&model_cfg, &rig)
        .unwrap()
        .iter()
        .map(|c| {
            (0..6)
                .map(|k| c.map_or(0.0, |v| v[k] as f32 - chi_model::gpca::LEARNED_BASE[k]))
                .collect()
        })
        .collect();
    assert_eq!(stored_curves(&report), expected);
}

fn micro_config(runs: &std::path::Path, name: &str, steps: usize) -> TrainConfig {
    micro_config_on(runs, name, steps, data_support::pinhole(), "")
}

/// [`micro_config`] on another dataset, with `[model.overrides]` lines.
fn micro_config_on(
    runs: &std::path::Path,
    name: &str,
    steps: usize,
    data: &data_support::Rendered,
    overrides: &str,
) -> TrainConfig {
    let text = format!(
        r#"
name = "{name}"
seed = 3
[model]
preset = "micro"
[model.overrides]
{overrides}
[data]
train = ["{train}"]
val = []
test = []
flip = false
color_jitter = 0.0
batch_size = 2
[loss]
heat_mask = false
# A micro model's photometric loss falls too slowly to see in 30 steps (the self-supervised
# decrease is shown by the CPU-scale runs of docs/results.md); the ground-truth term is not.
supervised = 1.0
[optim]
lr_rest = 1e-3
lr_embed = 1e-3
[run]
steps = {steps}
checkpoint_every = 5
runs_dir = "{runs}"
"#,
        train = data.dir.display(),
        runs = runs.display()
    );
    let path = runs.join(format!("{name}.toml"));
    std::fs::create_dir_all(runs).unwrap();
    std::fs::write(&path, text).unwrap();
    TrainConfig::load(&path).unwrap()
}

fn totals(report: &chi_train::train::TrainReport) -> Vec<f32> {
    report.losses.iter().map(|l| l.terms[0].1).collect()
}

#[test]
fn micro_training_lowers_the_loss_and_resume_continues_exactly() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let whole = train(
        &micro_config(runs.path(), "whole", 30),
        false,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    let loss = totals(&whole);
    assert_eq!(loss.len(), 30);
    // 4 frames, batch 2: steps 0..4 and 26..30 each see every frame twice.
    let first: f32 = loss[..4].iter().sum::<f32>() / 4.0;
    let last: f32 = loss[26..].iter().sum::<f32>() / 4.0;
    assert!(
        last < 0.97 * first,
        "the loss must go down: first 4 steps {first}, last 4 {last}"
    );
    assert!(whole.run_dir.join("best/model.safetensors").is_file());
    // Interrupt after 15 steps, then resume to 30: the same losses, bit for bit.
    let part = train(
        &micro_config(runs.path(), "part", 15),
        false,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(totals(&part), loss[..15].to_vec());
    let resumed = train(
        &micro_config(runs.path(), "part", 30),
        true,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(resumed.steps_this_run, 15);
    assert_eq!(totals(&resumed), loss[15..].to_vec());
    // Another configuration cannot resume the run.
    let mut other = micro_config(runs.path(), "part", 30);
    other.loss.omega = 0.5;
    let err = train(&other, true, &Device::Cpu, &bar, &mut NoObserver).unwrap_err();
    assert!(
        matches!(err, TrainError::ResumeMismatch { ref field, .. } if field == "loss"),
        "{err}"
    );
}

/// The f32 tensors of a safetensors file, flattened to f64, by name.
fn tensors(path: &std::path::Path) -> std::collections::BTreeMap<String, Vec<f64>> {
    candle_core::safetensors::load(path, &Device::Cpu)
        .unwrap()
        .into_iter()
        .filter(|(_, t)| t.dtype() == candle_core::DType::F32)
        .map(|(name, t)| {
            let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
            (name, v.into_iter().map(f64::from).collect())
        })
        .collect()
}

#[test]
fn checkpoints_hold_the_moving_average_of_the_weights_and_resume_continues_exactly() {
    // optim.ema: the average does not feed back into training (the losses are those of the
    // run without it), the model file holds avg_t = d_t avg + (1 - d_t) w_t over the training
    // weights w_t of each step (recomputed here in f64 from runs of 0..n steps without it),
    // the optimizer file holds w_n, and a resumed run continues bit for bit.
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let run = |cfg: &TrainConfig, resume| {
        train(cfg, resume, &Device::Cpu, &bar, &mut NoObserver).unwrap()
    };
    let averaged_config = |name: &str, steps| {
        let mut cfg = micro_config(runs.path(), name, steps);
        cfg.optim.ema = 0.3;
        cfg
    };
    let n = 6;
    let averaged = run(&averaged_config("averaged", n), false);
    let plain = micro_config(runs.path(), "plain", 1);
    let rig = *StereoData::open(&plain.data.train).unwrap().rig();
    let (_, varmap) = chi_train::train::initial_model(
        &plain.model_config().unwrap(),
        plain.seed,
        &rig,
        &Device::Cpu,
    )
    .unwrap();
    let initial = runs.path().join("initial.safetensors");
    varmap.save(&initial).unwrap();
    let mut expected = tensors(&initial);
    let mut weights = expected.clone();
    for t in 1..=n {
        let plain = run(&micro_config(runs.path(), &format!("plain-{t}"), t), false);
        assert_eq!(totals(&plain), totals(&averaged)[..t].to_vec(), "step {t}");
        weights = tensors(&plain.run_dir.join("last/model.safetensors"));
        let d = 0.3f64.min((1.0 + t as f64) / (10.0 + t as f64));
        for (name, avg) in expected.iter_mut() {
            for (a, w) in avg.iter_mut().zip(&weights[name]) {
                *a = d * *a + (1.0 - d) * w;
            }
        }
    }
    let model = tensors(&averaged.run_dir.join("last/model.safetensors"));
    let optimizer = tensors(&averaged.run_dir.join("last/optimizer.safetensors"));
    let mut moved = 0;
    for (name, avg) in &expected {
        for ((got, want), w) in model[name].iter().zip(avg).zip(&weights[name]) {
            assert!(
                (got - want).abs() <= 1e-5 * (1.0 + want.abs()),
                "{name}: {got} vs {want}"
            );
            moved += usize::from((got - w).abs() > 1e-4);
        }
        assert_eq!(optimizer[&format!("train.{name}")], weights[name], "{name}");
    }
    assert!(
        moved > 100,
        "the average should differ from the last weights ({moved} values do)"
    );
    // interrupted after 3 steps and resumed: the same losses and the same average
    run(&averaged_config("part", 3), false);
    let resumed = run(&averaged_config("part", n), true);
    assert_eq!(totals(&resumed), totals(&averaged)[3..].to_vec());
    assert_eq!(
        tensors(&resumed.run_dir.join("last/model.safetensors")),
        model
    );
}

#[test]
fn monocular_pretraining_initialises_the_stereo_model() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let mut mono = micro_config(runs.path(), "mono", 3);
    mono.model
        .overrides
        .insert("stereo".into(), toml::Value::Boolean(false));
    let mono_run = train(&mono, false, &Device::Cpu, &bar, &mut NoObserver)
        .unwrap()
        .run_dir;
    let ckpt = mono_run.join("last");
    // The stereo model's variables: every shared one comes from the monocular checkpoint,
    // exactly the cross-attention ones keep their initialisation.
    let cfg = micro_config(runs.path(), "stereo", 2);
    let (_, varmap) =
        chi_model::init::seeded_model(&cfg.model_config().unwrap(), 9, &Device::Cpu).unwrap();
    let report = chi_train::train::init_from_checkpoint(&varmap, &ckpt, &Device::Cpu).unwrap();
    assert!(
        !report.kept.is_empty() && report.kept.iter().all(|n| n.contains(".ca.")),
        "{:?}",
        report.kept
    );
    let file =
        candle_core::safetensors::load(ckpt.join("model.safetensors"), &Device::Cpu).unwrap();
    let data = varmap.data().lock().unwrap();
    for name in &report.loaded {
        let diff: f32 = (data[name].as_tensor() - &file[name])
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert_eq!(diff, 0.0, "{name}");
    }
    drop(data);
    // Through the config: the run starts from the checkpoint; a folder without weights is an
    // error naming the file.
    let mut stereo = micro_config(runs.path(), "stereo", 2);
    stereo.model.init_from = Some(ckpt);
    train(&stereo, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let mut bad = micro_config(runs.path(), "bad", 2);
    bad.model.init_from = Some(runs.path().join("no-such-run"));
    let err = train(&bad, false, &Device::Cpu, &bar, &mut NoObserver)
        .unwrap_err()
        .to_string();
    assert!(err.contains("no-such-run"), "{err}");
}

#[test]
fn a_nan_in_the_input_stops_training_naming_the_step_and_term() {
    let runs = tempfile::tempdir().unwrap();
    let cfg = micro_config(runs.path(), "nan", 1);
    let data = StereoData::open(&cfg.data.train).unwrap();
    let mut batch = data
        .train_batch(&cfg.data, cfg.seed, 0, &Device::Cpu)
        .unwrap();
    let (model, varmap) =
        chi_model::init::seeded_model(&cfg.model_config().unwrap(), 0, &Device::Cpu).unwrap();
    let mut opt = chi_train::optim::Adam::new(&varmap, cfg.optim.clone()).unwrap();
    let mut pixels: Vec<f32> = batch.master.flatten_all().unwrap().to_vec1().unwrap();
    pixels[100] = f32::NAN;
    batch.master = Tensor::from_vec(pixels, batch.master.dims(), &Device::Cpu).unwrap();
    let err = train_step(&model, &mut opt, &batch, &cfg, 7, "runs/nan/last").unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.starts_with("step 7: loss term total is not finite"),
        "{msg}"
    );
    assert!(msg.contains("runs/nan/last"), "{msg}");
}

/// `batch` with each tensor's first pair repeated twice.
fn twice_the_first_pair(batch: &chi_train::data::Batch) -> chi_train::data::Batch {
    let first = batch.slice(0, 1).unwrap();
    let two = |t: &Tensor| Tensor::cat(&[t, t], 0).unwrap();
    chi_train::data::Batch {
        master: two(&first.master),
        reference: two(&first.reference),
        gt_depth: two(&first.gt_depth),
        gt_valid: two(&first.gt_valid),
        gt_foreground: first.gt_foreground.as_ref().map(two),
        frames: [first.frames.clone(), first.frames.clone()].concat(),
        ..first
    }
}

#[test]
fn a_data_parallel_step_weights_its_slices_to_the_whole_batchs_loss_and_gradient() {
    let runs = tempfile::tempdir().unwrap();
    let whole = micro_config(runs.path(), "whole", 1);
    let mut split = whole.clone();
    split.run.data_parallel = 2;
    split.validate().unwrap();
    let data = StereoData::open(&whole.data.train).unwrap();
    let batch = data
        .train_batch(&whole.data, whole.seed, 0, &Device::Cpu)
        .unwrap();
    let sizes = |parts: usize| -> Vec<usize> {
        let slices = batch.split(parts).unwrap();
        slices.iter().map(|b| b.master.dim(0).unwrap()).collect()
    };
    assert_eq!(sizes(2), [1, 1]);
    assert_eq!(sizes(7), [1, 1], "clamped to the batch size");
    let second = batch.slice(1, 1).unwrap();
    assert_eq!(second.frames, batch.frames[1..]);
    let diff: f32 = (second.master - batch.master.narrow(0, 1, 1).unwrap())
        .unwrap()
        .abs()
        .unwrap()
        .sum_all()
        .unwrap()
        .to_scalar()
        .unwrap();
    assert_eq!(diff, 0.0);
    // Two equal pairs: each slice's masked means are the whole batch's, so the weighted step
    // must equal the whole one; a slice weight of 1, or the parameter-only regularisers
    // counted per slice, would double the gradient's norm.
    let same = twice_the_first_pair(&batch);
    let step = |cfg: &TrainConfig| {
        let (model, varmap) =
            chi_model::init::seeded_model(&cfg.model_config().unwrap(), 0, &Device::Cpu).unwrap();
        let mut opt = chi_train::optim::Adam::new(&varmap, cfg.optim.clone()).unwrap();
        train_step(&model, &mut opt, &same, cfg, 0, "none")
            .unwrap()
            .0
    };
    let (a, b) = (step(&whole), step(&split));
    let close = |x: f32, y: f32| (x - y).abs() <= 1e-5 * x.abs().max(y.abs()).max(1e-3);
    assert!(
        close(a.grad_norm, b.grad_norm),
        "{} vs {}",
        a.grad_norm,
        b.grad_norm
    );
    assert!(a.grad_norm > 0.0);
    for ((name, x), (_, y)) in a.terms.iter().zip(&b.terms) {
        assert!(close(*x, *y), "{name}: {x} vs {y}");
    }
    // Different pairs: the step's terms are the mean of its slices' own.
    let (model, varmap) =
        chi_model::init::seeded_model(&split.model_config().unwrap(), 0, &Device::Cpu).unwrap();
    let mut opt = chi_train::optim::Adam::new(&varmap, split.optim.clone()).unwrap();
    let own: Vec<f32> = batch
        .split(2)
        .unwrap()
        .iter()
        .map(|s| {
            let (_, t) = chi_train::train::step_loss(&model, s, &split).unwrap();
            t.values().unwrap()[0].1
        })
        .collect();
    let (line, _) = train_step(&model, &mut opt, &batch, &split, 0, "none").unwrap();
    assert!(
        close(line.terms[0].1, 0.5 * (own[0] + own[1])),
        "{:?} vs {own:?}",
        line.terms[0]
    );
}

/// A config with every required key: the micro preset and empty splits.
const MINIMAL_CONFIG: &str = "name = \"x\"\n[model]\npreset = \"micro\"\n[data]\ntrain = []\nval = []\ntest = []\nflip = false\ncolor_jitter = 0.0\nbatch_size = 1\n";

/// Writes `text` as `dir/c.toml` and loads it.
fn load_config(dir: &std::path::Path, text: &str) -> Result<TrainConfig, ConfigError> {
    let p = dir.join("c.toml");
    std::fs::write(&p, text).unwrap();
    TrainConfig::load(&p)
}

#[test]
fn config_errors_name_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let write = |text: &str| load_config(dir.path(), text);
    let base = MINIMAL_CONFIG;
    let unknown = write(&format!("{base}[loss]\nomegaa = 0.5\n"))
        .unwrap_err()
        .to_string();
    assert!(unknown.contains("omegaa"), "{unknown}");
    let wrong = write(&format!("{base}[run]\nsteps = \"many\"\n"))
        .unwrap_err()
        .to_string();
    assert!(
        wrong.contains("steps") && wrong.contains("c.toml"),
        "{wrong}"
    );
    let over = write(&base.replace(
        "preset = \"micro\"\n",
        "preset = \"micro\"\n[model.overrides]\ngpca = { modee = \"linear\" }\n",
    ))
    .unwrap_err();
    assert!(
        matches!(over, ConfigError::Override { ref key, .. } if key == "gpca.modee"),
        "{over}"
    );
    let preset = write(&base.replace("micro", "huge"))
        .unwrap_err()
        .to_string();
    assert!(preset.contains("huge"), "{preset}");
}

#[test]
fn unusable_values_are_refused_naming_the_field() {
    let dir = tempfile::tempdir().unwrap();
    let write = |text: &str| load_config(dir.path(), text);
    let base = MINIMAL_CONFIG;
    assert!(write(base).is_ok());
    for (section, field, value) in [
        ("run", "steps", "0"),
        ("run", "data_parallel", "0"),
        // MINIMAL_CONFIG's batch has one pair
        ("run", "data_parallel", "2"),
        ("optim", "lr_rest", "-1e-4"),
        ("optim", "lr_embed", "nan"),
        ("optim", "lr_rest", "inf"),
        ("optim", "beta2", "1.0"),
        ("optim", "ema", "1.0"),
        ("optim", "ema", "-0.5"),
        ("loss", "photometric_weight", "0.0"),
        // the micro preset does not blend the disparity into its head
        ("loss", "confidence", "0.5"),
        ("loss", "stereo_supervised", "1.0"),
        ("loss", "stereo_photometric", "1.0"),
        // nor sweep a correlation volume
        ("loss", "sweep_photometric", "1.0"),
        ("loss", "mono_hints", "1.0"),
        ("loss", "hint_confidence", "0.5"),
        ("loss", "depth_hints", "1.0"),
        ("loss", "stereo_depth_hints", "1.0"),
        ("loss", "reference_depth_hints", "1.0"),
    ] {
        let err = write(&format!("{base}[{section}]\n{field} = {value}\n")).unwrap_err();
        assert!(
            matches!(err, ConfigError::Invalid { field: f, .. } if f == format!("{section}.{field}")),
            "{section}.{field} = {value}: {err}"
        );
    }
    // a confidence loss on a model that blends is a valid config
    let blend = "disparity_to_head = true\ndisparity_head = \"blend\"\n";
    let with_blend = base.replacen(
        "preset = \"micro\"\n",
        &format!("preset = \"micro\"\n[model.overrides]\n{blend}"),
        1,
    );
    assert!(
        write(&format!(
            "{with_blend}[loss]\nconfidence = 0.5\nstereo_supervised = 1.0\nstereo_photometric = 1.0\n"
        ))
        .is_ok(),
        "{with_blend}"
    );
    // the sweep's photometric term on a model with the correlation readout is a valid config
    let with_correlation = with_blend.replacen(
        blend,
        &format!("{blend}correlation = {{ levels = 4, channels = 4 }}\n"),
        1,
    );
    assert!(
        write(&format!(
            "{with_correlation}[loss]\nsweep_photometric = 1.0\nmono_hints = 1.0\nhint_confidence = 0.5\n\
             depth_hints = 1.0\nstereo_depth_hints = 1.0\nreference_depth_hints = 1.0\n\
             photometric_weight = 0.0\n"
        ))
        .is_ok(),
        "{with_correlation}"
    );
    // hints on the stereo-only or mono depth alone leave the model's depth without a target
    let err = write(&format!(
        "{with_correlation}[loss]\nphotometric_weight = 0.0\nstereo_depth_hints = 1.0\nmono_hints = 1.0\n"
    ))
    .unwrap_err();
    assert!(
        matches!(
            err,
            ConfigError::Invalid {
                field: "loss.photometric_weight",
                ..
            }
        ),
        "{err}"
    );
    // hints need the blend too: a correlation without it is refused
    let correlation_only = base.replacen(
        "preset = \"micro\"\n",
        "preset = \"micro\"\n[model.overrides]\ndisparity_to_head = true\ncorrelation = { levels = 4, channels = 4 }\n",
        1,
    );
    assert!(write(&correlation_only).is_ok(), "{correlation_only}");
    let err = write(&format!("{correlation_only}[loss]\nmono_hints = 1.0\n")).unwrap_err();
    assert!(
        matches!(
            err,
            ConfigError::Invalid {
                field: "loss.mono_hints",
                ..
            }
        ),
        "{err}"
    );
    // a supervised-only loss is a valid config
    assert!(write(&format!(
        "{base}[loss]\nphotometric_weight = 0.0\nsupervised = 1.0\n"
    ))
    .is_ok());
    // data.full_frames serves only the hints, and only a crop has frames beyond the batch
    let full_frames = |data: &str, loss: &str| {
        let base =
            with_correlation.replacen("batch_size = 1\n", &format!("batch_size = 1\n{data}"), 1);
        write(&format!("{base}[loss]\n{loss}"))
    };
    let crop = "crop = [32, 64]\nfull_frames = true\n";
    assert!(full_frames(crop, "depth_hints = 1.0\n").is_ok());
    for (data, loss) in [
        ("full_frames = true\n", "depth_hints = 1.0\n"),
        (crop, "photometric_weight = 1.0\n"),
    ] {
        let err = full_frames(data, loss).unwrap_err();
        assert!(
            matches!(
                err,
                ConfigError::Invalid {
                    field: "data.full_frames",
                    ..
                }
            ),
            "{data}{loss}: {err}"
        );
    }
    // a centre crop needs a crop
    let err = full_frames("crop_placement = \"centre\"\n", "depth_hints = 1.0\n").unwrap_err();
    assert!(
        matches!(
            err,
            ConfigError::Invalid {
                field: "data.crop_placement",
                ..
            }
        ),
        "{err}"
    );
    assert!(full_frames(
        "crop = [32, 64]\ncrop_placement = \"centre\"\n",
        "depth_hints = 1.0\n"
    )
    .is_ok());
}

#[test]
fn a_finished_run_is_not_overwritten_without_resume() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let cfg = micro_config(runs.path(), "keep", 3);
    train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let log = std::fs::read(runs.path().join("keep/log.jsonl")).unwrap();
    let weights = std::fs::read(runs.path().join("keep/last/model.safetensors")).unwrap();
    let err = train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap_err();
    assert!(matches!(err, TrainError::Exists { step: 3, .. }), "{err}");
    let message = err.to_string();
    assert!(
        message.contains("--resume") && message.contains("keep"),
        "{message}"
    );
    assert_eq!(
        std::fs::read(runs.path().join("keep/log.jsonl")).unwrap(),
        log
    );
    assert_eq!(
        std::fs::read(runs.path().join("keep/last/model.safetensors")).unwrap(),
        weights
    );
}

fn copy_dir(from: &std::path::Path, to: &std::path::Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let path = entry.unwrap().path();
        std::fs::copy(&path, to.join(path.file_name().unwrap())).unwrap();
    }
}

#[test]
fn resume_recovers_a_checkpoint_caught_between_its_two_renames_and_names_a_missing_one() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let whole = train(
        &micro_config(runs.path(), "whole", 15),
        false,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    train(
        &micro_config(runs.path(), "cut", 10),
        false,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    // The crash of publish(): the previous `last` renamed to `.last.old`, the new, complete
    // copy still in `.last.tmp`.
    let run = runs.path().join("cut");
    copy_dir(&run.join("last"), &run.join(".last.old"));
    std::fs::rename(run.join("last"), run.join(".last.tmp")).unwrap();
    let resumed = train(
        &micro_config(runs.path(), "cut", 15),
        true,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap();
    assert_eq!(resumed.steps_this_run, 5);
    assert_eq!(totals(&resumed), totals(&whole)[10..].to_vec());

    // Killed before its first checkpoint: nothing to recover, and the error says what to do.
    let err = train(
        &micro_config(runs.path(), "early", 15),
        true,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap_err();
    assert!(
        matches!(err, TrainError::NoCheckpoint { first: 5, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("without --resume"), "{err}");
}

#[test]
fn a_checkpoint_that_cannot_be_written_names_the_step_the_file_and_the_checkpoint_kept() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let run = runs.path().join("blocked");
    std::fs::create_dir_all(&run).unwrap();
    // A file where the temporary checkpoint folder goes fails the write as a full disk would.
    std::fs::write(run.join(".last.tmp"), b"in the way").unwrap();
    let err = train(
        &micro_config(runs.path(), "blocked", 10),
        false,
        &Device::Cpu,
        &bar,
        &mut NoObserver,
    )
    .unwrap_err();
    let message = err.to_string();
    assert!(
        matches!(err, TrainError::Checkpoint { step: 5, .. })
            && message.contains(".last.tmp")
            && message.contains("none yet")
            && message.contains("--resume"),
        "{message}"
    );
}

/// `[model.overrides]` of a model of `image_size` whose conic curves start at the rig's
/// calibrated curves and stay frozen.
fn frozen_conic(image_size: &str) -> String {
    format!(
        "image_size = {image_size}\ngpca = {{ mode = \"learned\", score = \"conic\", \
         learn_constant = true, init = \"calibrated\", trainable = false }}"
    )
}

/// The first DCR block's learned curve coefficients in a run's last checkpoint.
fn stored_curves(report: &chi_train::train::TrainReport) -> Vec<Vec<f32>> {
    let weights: std::collections::HashMap<String, Tensor> =
        candle_core::safetensors::load(report.run_dir.join("last/model.safetensors"), &Device::Cpu)
            .unwrap();
    weights["dcr.0.ca.gpca.coeffs"].to_vec2().unwrap()
}

#[test]
fn calibrated_curves_start_at_the_rig_and_stay_bit_exact_when_frozen() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let data = data_support::fisheye();
    let base = chi_model::gpca::LEARNED_BASE;
    // with and without the moving average of the weights (a frozen variable has no gradient,
    // so no average either)
    for ema in [0.0, 0.5] {
        let name = format!("frozen-{ema}");
        let mut cfg = micro_config_on(runs.path(), &name, 4, data, &frozen_conic("[64, 64]"));
        cfg.optim.ema = ema;
        let model_cfg = cfg.model_config().unwrap();
        let rig = StereoData::open(&cfg.data.train).unwrap().rig().clone();
        let curves = chi_train::curve_init::calibrated_curves(&model_cfg, &rig).unwrap();
        let report = train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
        let stored = stored_curves(&report);
        let mut bent = 0;
        for (row, curve) in stored.iter().zip(&curves) {
            let want: Vec<f32> = (0..6)
                .map(|k| curve.map_or(0.0, |v| v[k] as f32 - base[k]))
                .collect();
            assert_eq!(
                row, &want,
                "ema {ema}: frozen calibrated curves must not move"
            );
            bent += usize::from(row[3..].iter().any(|c| c.abs() > 0.01));
        }
        assert!(bent > 0, "a 190-degree fisheye's curves are not all rows");
    }
    // A rectified pinhole rig's calibrated quadratic curves are the rectilinear prior.
    let pinhole = micro_config_on(
        runs.path(),
        "pinhole",
        1,
        data_support::pinhole(),
        "image_size = [64, 128]\ngpca = { mode = \"learned\", score = \"quadratic\", init = \"calibrated\" }",
    );
    let model_cfg = pinhole.model_config().unwrap();
    let rig = StereoData::open(&pinhole.data.train).unwrap().rig().clone();
    for v in chi_train::curve_init::calibrated_curves(&model_cfg, &rig)
        .unwrap()
        .into_iter()
        .flatten()
    {
        let scale = v[5];
        let expect = base.map(|b| b as f64 * scale);
        assert!(
            v.iter()
                .zip(&expect)
                .skip(1)
                .all(|(a, b)| (a - b).abs() < 1e-6 * scale.abs().max(1.0)),
            "{v:?}"
        );
    }
}

#[test]
fn every_validation_and_its_curve_metrics_are_kept_in_the_checkpoint_state() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let config = |steps: usize| {
        let mut cfg = micro_config(runs.path(), "validated", steps);
        cfg.data.val = vec![data_support::pinhole_other_scene().dir.clone()];
        cfg.run.val_every = 5;
        cfg.run.val_frames = 2;
        cfg
    };
    train(&config(10), false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let state = |run: &str| -> chi_train::train::TrainState {
        let path = runs.path().join(format!("validated/{run}/state.json"));
        serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
    };
    let after_ten = state("last");
    let steps: Vec<usize> = after_ten.validations.iter().map(|v| v.step).collect();
    assert_eq!(steps, [5, 10]);
    let blocks = chi_model::presets::micro().l_dcr;
    for v in &after_ten.validations {
        assert_eq!(
            v.curves.len(),
            blocks,
            "one entry per DCR block at step {}",
            v.step
        );
        assert!(v.abs_rel.is_finite() && v.abs_rel > 0.0);
    }
    let best = after_ten
        .validations
        .iter()
        .map(|v| v.abs_rel)
        .fold(f64::INFINITY, f64::min);
    assert_eq!(after_ten.best_abs_rel, Some(best));
    // a resumed run keeps the history and adds to it
    train(&config(15), true, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let after_fifteen = state("last");
    assert_eq!(after_fifteen.validations[..2], after_ten.validations[..]);
    assert_eq!(after_fifteen.validations.len(), 3);
}

#[test]
fn hints_found_on_the_whole_frames_cover_the_crops_unmatched_strip() {
    // data.full_frames: a crop's left-border pixels whose match leaves the cropped reference
    // but not the whole one get hints, within 1.25 of the renderer's depth; the crop's own
    // sweep gives them none. Checked against the truth's match in both rigs.
    let data = StereoData::open(&[data_support::pinhole().dir.clone()]).unwrap();
    let cfg = DataConfig {
        train: vec![],
        val: vec![],
        test: vec![],
        crop: Some([64, 96]),
        flip: true,
        color_jitter: 0.0,
        batch_size: 2,
        crop_placement: Default::default(),
        full_frames: true,
        pair: None,
    };
    let loss = LossConfig::default();
    let (mut strip, mut strip_whole, mut strip_own, mut strip_right) = (0, 0, 0, 0);
    let mut interior_agree = (0, 0);
    let mut steps_used = 0;
    let mut flips = Vec::new();
    // the loss reads the same hints: a micro model with the correlation, at the crop's size
    let runs = tempfile::tempdir().unwrap();
    let overrides = "disparity_to_head = true\ndisparity_head = \"blend\"\n\
                     correlation = { levels = 24, channels = 4, step = 1 }";
    let mut train_cfg =
        micro_config_on(runs.path(), "whole", 1, data_support::pinhole(), overrides);
    train_cfg.data = cfg.clone();
    train_cfg.loss.supervised = 0.0;
    train_cfg.loss.photometric_weight = 0.0;
    train_cfg.loss.depth_hints = 1.0;
    train_cfg.loss.reference_depth_hints = 0.5;
    train_cfg.validate().unwrap();
    let (model, _) =
        chi_model::init::seeded_model(&train_cfg.model_config().unwrap(), 9, &Device::Cpu).unwrap();
    for step in 0..16 {
        let batch = data.train_batch(&cfg, 2, step, &Device::Cpu).unwrap();
        let context = batch.context.as_ref().unwrap();
        if context.x0 < 16 {
            continue;
        }
        steps_used += 1;
        let frame: usize = batch.frames[0].1.parse().unwrap();
        let plain = data.eval_batch(frame, 1, &Device::Cpu).unwrap();
        let first = context.full.master.narrow(0, 0, 1).unwrap();
        let flat = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        flips.push(flat(&first) != flat(&plain.master));
        let rep = Reprojector::new(&batch.rig, &Device::Cpu).unwrap();
        let sweep = sweep_errors(&batch, &rep, 24, 1, &loss).unwrap();
        let whole = batch_hints(&batch, &rep, &sweep, &loss, false).unwrap();
        assert_eq!(whole.len(), 1);
        let own_batch = chi_train::data::Batch {
            context: None,
            ..batch.clone()
        };
        let own = batch_hints(&own_batch, &rep, &sweep, &loss, false).unwrap();
        let both = batch_hints(&batch, &rep, &sweep, &loss, true).unwrap();
        assert_eq!(both.len(), 2);
        let (out, terms) = chi_train::train::step_loss(&model, &batch, &train_cfg).unwrap();
        let scalar = |t: &Tensor| t.to_scalar::<f32>().unwrap() as f64;
        let blend = host_log_error(&out.master_depth, &whole[0].depth, &whole[0].valid);
        let reference = host_log_error(
            out.reference_depth.as_ref().unwrap(),
            &both[1].depth,
            &both[1].valid,
        );
        assert!((scalar(&terms.depth_hints) - blend).abs() < 1e-4 * blend.max(1.0));
        assert!(
            (scalar(&terms.reference_depth_hints) - reference).abs() < 1e-4 * reference.max(1.0)
        );
        // the truth's match: inside the crop's reference, and inside the whole reference
        let gt = (batch.gt_depth.clone() + batch.gt_valid.affine(-1.0, 1.0).unwrap()).unwrap();
        let (_, in_crop) = rep.warp(&batch.reference, &gt, View::Master).unwrap();
        let full = &context.full;
        let full_rep = Reprojector::new(&full.rig, &Device::Cpu).unwrap();
        let full_gt = (full.gt_depth.clone() + full.gt_valid.affine(-1.0, 1.0).unwrap()).unwrap();
        let (_, in_full) = full_rep
            .warp(&full.reference, &full_gt, View::Master)
            .unwrap();
        let in_full = context.crop(&in_full).unwrap();
        for b in 0..2 {
            let pick = |t: &Tensor| rows(&t.narrow(0, b, 1).unwrap());
            let (gt, valid) = (pick(&batch.gt_depth), pick(&batch.gt_valid));
            let (in_crop, in_full) = (pick(&in_crop), pick(&in_full));
            let (w_valid, w_depth) = (pick(&whole[0].valid), pick(&whole[0].depth));
            let o_valid = pick(&own[0].valid);
            for i in 0..64 {
                for j in 0..96 {
                    if valid[i][j] < 0.5 {
                        continue;
                    }
                    if in_crop[i][j] < 0.5 && in_full[i][j] > 0.5 {
                        strip += 1;
                        strip_own += (o_valid[i][j] > 0.5) as usize;
                        if w_valid[i][j] > 0.5 {
                            strip_whole += 1;
                            strip_right +=
                                ((w_depth[i][j] / gt[i][j]).ln().abs() < 1.25f32.ln()) as usize;
                        }
                    } else if in_crop[i][j] > 0.5 && o_valid[i][j] > 0.5 {
                        interior_agree.1 += 1;
                        interior_agree.0 += (w_valid[i][j] > 0.5) as usize;
                    }
                }
            }
        }
    }
    let share = |a: usize, b: usize| a as f64 / b.max(1) as f64;
    let (covered, own, right, interior) = (
        share(strip_whole, strip),
        share(strip_own, strip),
        share(strip_right, strip_whole),
        share(interior_agree.0, interior_agree.1),
    );
    eprintln!(
        "{steps_used} batches: {strip} strip pixels, hinted {covered:.3} from the whole frames \
         ({right:.3} within 1.25), {own:.3} from the crop; interior hints kept {interior:.3}"
    );
    assert!(
        steps_used >= 3 && strip > 300,
        "{steps_used} batches, {strip} strip pixels"
    );
    assert!(
        flips.iter().any(|&f| f) && flips.iter().any(|&f| !f),
        "flips {flips:?}"
    );
    assert!(
        covered > 0.6,
        "strip hinted from the whole frames: {covered}"
    );
    assert!(own < 0.05, "strip hinted from the crop itself: {own}");
    assert!(
        right > 0.95,
        "strip hints within 1.25 of the truth: {right}"
    );
    assert!(
        interior > 0.8,
        "interior hints the whole frames keep: {interior}"
    );
}

#[test]
fn a_run_on_another_pair_of_a_rig_starts_its_curves_at_that_pairs_geometry() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let data = data_support::trinocular_and_fisheye();
    let overrides = frozen_conic("[64, 128]");
    let mut cfg = micro_config_on(runs.path(), "middle-left", 2, data, &overrides);
    let pair = chi_geometry::RigPair {
        master: "middle".into(),
        reference: "left".into(),
    };
    cfg.data.pair = Some(pair.clone());
    let model_cfg = cfg.model_config().unwrap();
    let curves_of = |p: Option<&chi_geometry::RigPair>| {
        let rig = *StereoData::open_pair(&cfg.data.train, p).unwrap().rig();
        chi_train::curve_init::calibrated_curves(&model_cfg, &rig).unwrap()
    };
    let (ours, default) = (curves_of(Some(&pair)), curves_of(None));
    let report = train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let stored = stored_curves(&report);
    let base = chi_model::gpca::LEARNED_BASE;
    let as_stored = |curves: &[Option<[f64; 6]>]| -> Vec<Vec<f32>> {
        curves
            .iter()
            .map(|c| {
                (0..6)
                    .map(|k| c.map_or(0.0, |v| v[k] as f32 - base[k]))
                    .collect()
            })
            .collect()
    };
    assert_eq!(
        stored,
        as_stored(&ours),
        "the curves of the pair middle/left"
    );
    assert_ne!(
        stored,
        as_stored(&default),
        "not those of the default pair left/right"
    );
    // the run's config keeps the pair
    let kept = std::fs::read_to_string(report.run_dir.join("config.toml")).unwrap();
    assert!(kept.contains("master = \"middle\""), "{kept}");
}

#[test]
fn a_run_on_an_unlike_pair_starts_its_curves_at_both_cameras_geometry() {
    let runs = tempfile::tempdir().unwrap();
    let bar = indicatif::ProgressBar::hidden();
    let data = data_support::unlike_pinholes();
    let overrides = frozen_conic("[64, 128]");
    let cfg = micro_config_on(runs.path(), "unlike", 2, data, &overrides);
    let model_cfg = cfg.model_config().unwrap();
    let rig = *StereoData::open(&cfg.data.train).unwrap().rig();
    assert!(!rig.has_like_cameras() && rig.is_rectified() && !rig.has_disparity());
    let curves_of = |rig: &StereoRig| {
        chi_train::curve_init::calibrated_curves(&model_cfg, rig)
            .unwrap()
            .iter()
            .map(|c| {
                (0..6)
                    .map(|k| c.map_or(0.0, |v| v[k] as f32 - chi_model::gpca::LEARNED_BASE[k]))
                    .collect::<Vec<f32>>()
            })
            .collect::<Vec<_>>()
    };
    let report = train(&cfg, false, &Device::Cpu, &bar, &mut NoObserver).unwrap();
    let stored = stored_curves(&report);
    assert_eq!(stored, curves_of(&rig), "the curves of the unlike pair");
    let one_model = StereoRig {
        reference_camera: None,
        ..rig
    };
    assert_ne!(
        stored,
        curves_of(&one_model),
        "not those of the master's camera twice"
    );
}
