//! End-to-end evaluation of a random-init `micro` model on tiny rendered datasets.

mod data_support;

use candle_core::Device;
use chi_dataset::{read_exr, read_png_rgb, Dataset};
use chi_geometry::View;
use chi_model::ChiTransformer;
use chi_train::data::StereoData;
use chi_train::eval::{
    evaluate, evaluate_constant, evaluate_predictions, median_depth, EvalConfig, EvalReport,
};
use data_support::{fisheye, pinhole};
use indicatif::ProgressBar;

fn model() -> ChiTransformer {
    ChiTransformer::fresh(&chi_model::presets::micro(), &Device::Cpu)
        .unwrap()
        .0
}

fn cfg() -> EvalConfig {
    EvalConfig {
        batch_size: 2,
        device: Device::Cpu,
        ..EvalConfig::default()
    }
}

#[test]
fn pinhole_eval_writes_report_and_error_maps() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let out = tempfile::tempdir().unwrap();
    let report = evaluate(
        &model(),
        &data,
        &cfg(),
        Some(out.path()),
        &ProgressBar::hidden(),
    )
    .unwrap();
    assert_eq!((report.frames, report.per_frame.len()), (4, 4));
    assert_eq!(
        (report.camera.as_str(), report.depth.as_str()),
        ("pinhole", "z-depth")
    );
    let ds = Dataset::open(&r.dir).unwrap();
    let valid_pixels: usize = ds
        .manifest
        .frames
        .iter()
        .map(|f| {
            ds.read_view(f, View::Master)
                .unwrap()
                .mask
                .iter()
                .filter(|&&m| m > 0)
                .count()
        })
        .sum();
    assert_eq!(report.raw.pixels, valid_pixels);
    assert_eq!(report.median_scaled.pixels, valid_pixels);
    let d1 = report.d1.expect("pinhole rigs get D1");
    // Room scenes mark their furniture foreground: D1 splits into bg and fg, and each
    // frame's D1-all, a pixel-weighted mean of the two, lies between them.
    assert!((0.0..=1.0).contains(&d1.all) && d1.bg.is_some() && d1.fg.is_some());
    for f in &report.per_frame {
        let d = f.d1.unwrap();
        if let (Some(bg), Some(fg)) = (d.bg, d.fg) {
            assert!(
                bg.min(fg) - 1e-12 <= d.all && d.all <= bg.max(fg) + 1e-12,
                "{d:?}"
            );
        }
    }
    for m in [&report.raw, &report.median_scaled] {
        assert!(
            m.abs_rel.is_finite()
                && m.abs_rel > 0.0
                && (0.0..=1.0).contains(&m.a1)
                && m.a1 <= m.a2
                && m.a2 <= m.a3
        );
    }
    // The per-frame abs-rel map's mean over valid pixels is the frame's AbsRel.
    for f in &report.per_frame {
        let (err, w, h) = read_exr(
            &out.path()
                .join("errors/pinhole")
                .join(format!("{}_abs_rel.exr", f.frame)),
        )
        .unwrap();
        assert_eq!((w, h), (128, 64));
        let mask = ds
            .read_view(
                ds.manifest.frames.iter().find(|x| x.id == f.frame).unwrap(),
                View::Master,
            )
            .unwrap()
            .mask;
        let mean = err
            .iter()
            .zip(&mask)
            .filter(|(_, &m)| m > 0)
            .map(|(&e, _)| e as f64)
            .sum::<f64>()
            / f.raw.pixels as f64;
        assert!(
            (mean - f.raw.abs_rel).abs() < 1e-5 * f.raw.abs_rel,
            "{mean} vs {}",
            f.raw.abs_rel
        );
        assert!(err.iter().zip(&mask).all(|(&e, &m)| m > 0 || e == 0.0));
        let (_, pw, ph) = read_png_rgb(
            &out.path()
                .join("errors/pinhole")
                .join(format!("{}_abs_rel.png", f.frame)),
        )
        .unwrap();
        assert_eq!((pw, ph), (128, 64));
    }
    // Per-image means.
    let mean_abs_rel = report.per_frame.iter().map(|f| f.raw.abs_rel).sum::<f64>() / 4.0;
    assert!((report.raw.abs_rel - mean_abs_rel).abs() < 1e-12);
    // JSON round trip and the markdown table.
    report.write(out.path()).unwrap();
    let back: EvalReport =
        serde_json::from_slice(&std::fs::read(out.path().join("eval.json")).unwrap()).unwrap();
    assert_eq!(back, report);
    let md = std::fs::read_to_string(out.path().join("eval.md")).unwrap();
    assert_eq!(md, report.to_markdown());
    assert!(
        md.contains("| AbsRel |")
            && md.contains(&format!("| raw | {:.4} |", report.raw.abs_rel))
            && md.contains("D1-all"),
        "{md}"
    );
}

#[test]
fn fisheye_eval_uses_range_inside_the_circle() {
    let r = fisheye();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let report = evaluate(&model(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    assert_eq!(
        (report.camera.as_str(), report.depth.as_str(), report.d1),
        ("equidistant", "range", None)
    );
    let ds = Dataset::open(&r.dir).unwrap();
    let cam = ds.rig.camera;
    let mut valid = 0;
    for f in &ds.manifest.frames {
        let v = ds.read_view(f, View::Master).unwrap();
        for (k, &m) in v.mask.iter().enumerate() {
            if m > 0 {
                valid += 1;
                assert!(
                    cam.pixel_valid(k as u32 % 64, k as u32 / 64),
                    "mask pixel {k} outside the circle"
                );
            }
        }
    }
    assert_eq!(report.raw.pixels, valid);
    assert!(
        valid < 2 * 64 * 64 * 80 / 100,
        "the circle covers about pi/4 of the image"
    );
}

#[test]
fn bad_eval_configs_and_sizes_fail_with_the_reason() {
    let data = StereoData::open(std::slice::from_ref(&pinhole().dir)).unwrap();
    let bar = ProgressBar::hidden();
    let err = evaluate(
        &model(),
        &data,
        &EvalConfig { cap: 0.0, ..cfg() },
        None,
        &bar,
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("`cap`"), "{err}");
    let odd = data_support::odd_size();
    let data = StereoData::open(std::slice::from_ref(&odd.dir)).unwrap();
    let err = evaluate(&model(), &data, &cfg(), None, &bar)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&odd.dir.display().to_string())
            && err.contains("40x24")
            && err.contains("by 16"),
        "{err}"
    );
}

#[test]
fn prediction_files_are_evaluated_like_a_model() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let ds = Dataset::open(&r.dir).unwrap();
    let (w, h) = (ds.rig.camera.width, ds.rig.camera.height);
    let dir = tempfile::tempdir().unwrap();
    // twice the ground truth everywhere: AbsRel exactly 1, no pixel within 1.25, median
    // scaling recovers the truth
    for f in &ds.manifest.frames {
        let gt = ds.read_view(f, View::Master).unwrap().depth.unwrap();
        let doubled: Vec<f32> = gt.iter().map(|&z| 2.0 * z).collect();
        chi_dataset::write_exr(&dir.path().join(format!("{}.exr", f.id)), &doubled, w, h).unwrap();
    }
    let report =
        evaluate_predictions(dir.path(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    assert_eq!(report.frames, 4);
    assert!((report.raw.abs_rel - 1.0).abs() < 1e-6, "{:?}", report.raw);
    assert_eq!(report.raw.a1, 0.0);
    assert!(
        report.median_scaled.abs_rel < 1e-6,
        "{:?}",
        report.median_scaled
    );
    // a model's own predictions written as files give the model's report
    let model = model();
    let from_model = evaluate(&model, &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    for f in &ds.manifest.frames {
        let pair = data.eval_batch(f.index, 1, &Device::Cpu).unwrap();
        assert_eq!(pair.frames[0].1, f.id);
        let pred =
            chi_train::infer::predict_depth(&model, &pair.master, &pair.reference, Some(&pair.rig))
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
        chi_dataset::write_exr(&dir.path().join(format!("{}.exr", f.id)), &pred, w, h).unwrap();
    }
    let from_files =
        evaluate_predictions(dir.path(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    assert_eq!(from_files.raw, from_model.raw);
    assert_eq!(from_files.median_scaled, from_model.median_scaled);
    assert_eq!(from_files.d1, from_model.d1);
    // a prediction of the wrong size is refused, naming the file
    let f = &ds.manifest.frames[0];
    chi_dataset::write_exr(&dir.path().join(format!("{}.exr", f.id)), &[1.0; 4], 2, 2).unwrap();
    let err = evaluate_predictions(dir.path(), &data, &cfg(), None, &ProgressBar::hidden())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&format!("{}.exr", f.id)) && err.contains("2x2"),
        "{err}"
    );
}

#[test]
fn eval_reports_the_cross_attention_at_the_ground_truth_matches() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let model = model();
    let report = evaluate(&model, &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    let c = report
        .correspondence
        .as_ref()
        .expect("a stereo model is measured");
    assert_eq!((c.frames, c.blocks.len()), (4, model.config().l_dcr));
    // the same numbers as chi focus on those frames
    let focus =
        chi_train::focus::attention_focus(&model, &data, 4, &Device::Cpu, &ProgressBar::hidden())
            .unwrap();
    assert_eq!(
        c.blocks,
        focus.into_iter().map(|(b, _)| b).collect::<Vec<_>>()
    );
    let m = c.blocks[0]
        .matching
        .as_ref()
        .expect("the 0.3 m baseline shifts some matches");
    assert!(m.shifted > 0 && (0.0..=1.0).contains(&m.match_preferred));
    assert!(report
        .to_markdown()
        .contains("ground-truth correspondences"));
    // eval.json round-trips with it (NaN cells of the profile are null in JSON)
    let json = serde_json::to_vec(&report).unwrap();
    let back: EvalReport = serde_json::from_slice(&json).unwrap();
    assert_eq!(
        back.correspondence.as_ref().unwrap().blocks.len(),
        c.blocks.len()
    );
    // not measured: a monocular model, or when switched off
    let mono = ChiTransformer::fresh(
        &chi_model::ChiConfig {
            stereo: false,
            ..chi_model::presets::micro()
        },
        &Device::Cpu,
    )
    .unwrap()
    .0;
    let report = evaluate(&mono, &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    assert!(report.correspondence.is_none());
    let off = EvalConfig {
        correspondence_frames: 0,
        ..cfg()
    };
    let report = evaluate(&model, &data, &off, None, &ProgressBar::hidden()).unwrap();
    assert!(report.correspondence.is_none());
}

#[test]
fn a_dataset_without_a_valid_pixel_is_an_error_not_a_perfect_score() {
    let r = pinhole();
    let copy = tempfile::tempdir().unwrap();
    data_support::copy_dir(&r.dir, copy.path());
    let ds = Dataset::open(copy.path()).unwrap();
    let (w, h) = (ds.rig.camera.width, ds.rig.camera.height);
    for f in &ds.manifest.frames {
        let mask = ds.view_dir(f, View::Master).join("mask.png");
        chi_dataset::write_png_gray(&mask, &vec![0u8; (w * h) as usize], w, h).unwrap();
    }
    let data = StereoData::open(&[copy.path().to_path_buf()]).unwrap();
    let err = evaluate(&model(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap_err();
    assert!(
        matches!(err, chi_train::eval::EvalError::Nothing { frames: 4, .. }),
        "{err}"
    );
    assert!(err.to_string().contains("nothing to evaluate"), "{err}");
}

#[test]
fn the_constant_median_row_is_the_median_ground_truth_written_everywhere() {
    for r in [pinhole(), fisheye()] {
        let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
        let ds = Dataset::open(&r.dir).unwrap();
        let pinhole_rig = ds.rig.camera.projection == chi_geometry::Projection::Pinhole;
        // the median of the files, read without chi-train: z-depth for pinhole, range for
        // fisheye, where mask.png is 255 and the depth positive
        let mut values = Vec::new();
        for f in &ds.manifest.frames {
            let v = ds.read_view(f, View::Master).unwrap();
            let depth = if pinhole_rig {
                v.depth.unwrap()
            } else {
                v.range
            };
            values.extend(
                depth
                    .iter()
                    .zip(&v.mask)
                    .filter(|(&d, &m)| m == 255 && d > 0.0)
                    .map(|(&d, _)| d),
            );
        }
        values.sort_by(f32::total_cmp);
        let median = median_depth(&data, &Device::Cpu).unwrap();
        assert_eq!(median, values[values.len() / 2]);
        // the same as the constant written as prediction files
        let (w, h) = (ds.rig.camera.width, ds.rig.camera.height);
        let dir = tempfile::tempdir().unwrap();
        for f in &ds.manifest.frames {
            let constant = vec![median; (w * h) as usize];
            chi_dataset::write_exr(&dir.path().join(format!("{}.exr", f.id)), &constant, w, h)
                .unwrap();
        }
        let files =
            evaluate_predictions(dir.path(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
        let constant = evaluate_constant(median, &data, &cfg(), &ProgressBar::hidden()).unwrap();
        assert_eq!(
            (constant.raw, constant.median_scaled),
            (files.raw, files.median_scaled)
        );
        assert!(constant.raw.abs_rel > 0.0);
        let err = evaluate_constant(f32::NAN, &data, &cfg(), &ProgressBar::hidden()).unwrap_err();
        assert!(err.to_string().contains("constant depth"), "{err}");
    }
}

#[test]
fn a_blending_model_reports_its_stereo_only_depth_which_is_its_depth_at_full_confidence() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let mut config = chi_model::presets::micro();
    config.disparity_to_head = true;
    config.disparity_head = chi_model::config::DisparityHead::Blend;
    config.correlation = Some(chi_model::config::CorrelationConfig {
        levels: 4,
        channels: 4,
        step: 4,
        aggregate: 0,
        in_image_share: false,
        cosine: false,
    });
    let (model, varmap) = ChiTransformer::fresh(&config, &Device::Cpu).unwrap();
    let set_bias = |value: f32| {
        let data = varmap.data().lock().unwrap();
        let weight = &data["decoder.head.confidence.weight"];
        weight
            .set(&weight.as_tensor().zeros_like().unwrap())
            .unwrap();
        data["decoder.head.confidence.bias"]
            .set(&candle_core::Tensor::new(&[value], &Device::Cpu).unwrap())
            .unwrap();
    };
    // c = 1: the blended depth is the stereo-only depth
    set_bias(40.0);
    let report = evaluate(&model, &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    let stereo = report.stereo_readout.clone().expect("a blending model");
    assert!((stereo.mean_confidence - 1.0).abs() < 1e-6);
    assert!(
        (stereo.raw.abs_rel - report.raw.abs_rel).abs() <= 1e-5 * report.raw.abs_rel,
        "{} vs {}",
        stereo.raw.abs_rel,
        report.raw.abs_rel
    );
    assert!(report.to_markdown().contains("stereo-only depth"));
    // c = 0: the depth is the monocular half, the readout is still the stereo one
    set_bias(-40.0);
    let mono_half = evaluate(&model, &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    let again = mono_half.stereo_readout.expect("a blending model");
    assert!(again.mean_confidence < 1e-6);
    assert_eq!(again.raw, stereo.raw);
    assert_ne!(mono_half.raw, report.raw);
    // other models have none
    let plain = evaluate(&self::model(), &data, &cfg(), None, &ProgressBar::hidden()).unwrap();
    assert!(plain.stereo_readout.is_none());
}
