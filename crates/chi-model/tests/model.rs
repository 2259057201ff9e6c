//! Whole-model tests: shapes for every preset, gradients to every variable, checkpoints,
//! introspection, input errors, parameter counts.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use chi_model::checkpoint;
use chi_model::config::*;
use chi_model::correlation::SweepGrid;
use chi_model::presets;
use chi_model::tokens::key_validity;
use chi_model::{
    regularization, ChiTransformer, ForwardOptions, ModelError, ModelInfo, ParamGroups, Queries,
    RegularizerForm,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DEV: Device = Device::Cpu;

/// The tests' networks and images are seeded, so every run checks the same ones (candle's own
/// CPU generator cannot be seeded).
const SEED: u64 = 7;

/// A seeded `(B, 3, h, w)` tensor, uniform in `[0, 1)` (or normal with `normal`).
fn seeded(shape: (usize, usize, usize, usize), rng: &mut ChaCha8Rng, normal: bool) -> Tensor {
    let n = shape.0 * shape.1 * shape.2 * shape.3;
    let draw = |rng: &mut ChaCha8Rng| -> f32 {
        if normal {
            chi_model::init::standard_normal(rng) as f32
        } else {
            rng.gen()
        }
    };
    Tensor::from_vec((0..n).map(|_| draw(rng)).collect(), shape, &DEV).unwrap()
}

fn images(b: usize, h: usize, w: usize) -> (Tensor, Tensor) {
    images_from(b, h, w, SEED)
}

/// Another pair of images, one for each `seed`.
fn images_from(b: usize, h: usize, w: usize, seed: u64) -> (Tensor, Tensor) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let master = seeded((b, 3, h, w), &mut rng, false);
    (master, seeded((b, 3, h, w), &mut rng, false))
}

fn build(cfg: &ChiConfig) -> (ChiTransformer, VarMap) {
    chi_model::init::seeded_model(cfg, SEED, &DEV).unwrap()
}

fn assert_depth_in_range(t: &Tensor, cfg: &ChiConfig) {
    let v: Vec<f32> = t.flatten_all().unwrap().to_vec1().unwrap();
    assert!(v.iter().all(|d| d.is_finite()
        && (*d as f64) >= cfg.min_depth * 0.999
        && (*d as f64) <= cfg.max_depth * 1.001));
}

#[test]
fn output_shapes_for_every_preset() {
    for name in presets::PRESET_NAMES {
        let cfg = presets::preset(name).unwrap();
        // large presets: built without the orthogonal init, micro-sized input
        let varmap = VarMap::new();
        let model =
            ChiTransformer::new(&cfg, VarBuilder::from_varmap(&varmap, DType::F32, &DEV)).unwrap();
        let m = cfg.input_multiple();
        let (h, w) = (m, 2 * m);
        let (a, b) = images(2, h, w);
        let out = model.forward(&a, &b).unwrap();
        let p = cfg.patch_size();
        assert_eq!(out.master_depth.dims(), &[2, 1, h, w], "{name}");
        assert_eq!(
            out.reference_depth.as_ref().unwrap().dims(),
            &[2, 1, h, w],
            "{name}"
        );
        assert_eq!(out.last_heat.dims(), &[2, 1, h / p, w / p], "{name}");
        assert_depth_in_range(&out.master_depth, &cfg);
        let inf = model.forward_master_only(&a, &b).unwrap();
        assert_eq!(inf.master_depth.dims(), &[2, 1, h, w]);
        assert!(inf.reference_depth.is_none());
    }
}

#[test]
fn a_fresh_model_starts_with_an_unsaturated_depth_head() {
    // A saturated sigmoid (depth pinned at min_depth or max_depth) has no gradient: training
    // cannot start. With PyTorch's conv init the head's logits stay within a few tenths of
    // the initial bias; candle's wider Kaiming normal gave logits ~100.
    for (name, seed) in [("small", 1), ("small_mono", 2), ("micro", 3)] {
        let cfg = presets::preset(name).unwrap();
        let m = cfg.input_multiple();
        let (h, w) = (2 * m, 6 * m);
        DEV.set_seed(seed).ok();
        let (a, b) = images(2, h, w);
        let out = build(&cfg).0.forward(&a, &b).unwrap();
        let mut v: Vec<f32> = out.master_depth.flatten_all().unwrap().to_vec1().unwrap();
        // Depths where the sigmoid's input is +-6 (slope below 1/100 of its peak beyond).
        let disp = |s: f64| 1.0 / cfg.max_depth + (1.0 / cfg.min_depth - 1.0 / cfg.max_depth) * s;
        let sig = |x: f64| 1.0 / (1.0 + (-x).exp());
        let (near, far) = (1.0 / disp(sig(6.0)), 1.0 / disp(sig(-6.0)));
        let saturated = v
            .iter()
            .filter(|&&d| (d as f64) < near || (d as f64) > far)
            .count();
        assert_eq!(
            saturated,
            0,
            "{name}: {saturated} of {} pixels outside ({near}, {far}) m",
            v.len()
        );
        // The median starts near sqrt(0.1 m * 100 m) = 3.16 m.
        v.sort_by(f32::total_cmp);
        let median = v[v.len() / 2] as f64;
        assert!(
            (median / 10f64.sqrt()).ln().abs() < 0.7,
            "{name}: median depth {median} m"
        );
    }
}

#[test]
fn master_only_matches_training_forward_and_other_sizes_work() {
    let cfg = presets::micro();
    let (model, varmap) = build(&cfg);
    let (a, b) = images(1, 32, 32);
    let full = model.forward(&a, &b).unwrap();
    let inf = model.forward_master_only(&a, &b).unwrap();
    let frozen = ChiTransformer::frozen(&cfg, &varmap, &DEV).unwrap();
    let fz = frozen.forward_master_only(&a, &b).unwrap();
    assert_eq!(
        fz.master_depth
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap(),
        inf.master_depth
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    );
    let diff = (full.master_depth - inf.master_depth)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap();
    assert!(diff.to_scalar::<f32>().unwrap() < 1e-4);
    // a grid other than the training grid: positional embedding and GPCA curves resized
    let (a, b) = images(1, 48, 64);
    let out = model.forward(&a, &b).unwrap();
    assert_eq!(out.master_depth.dims(), &[1, 1, 48, 64]);
    assert_eq!(out.last_heat.dims(), &[1, 1, 6, 8]);
}

/// Variants that together switch every option on at least once.
fn gradient_variants() -> Vec<ChiConfig> {
    let micro = presets::micro();
    let mut resnet = micro.clone();
    resnet.embed = EmbedConfig::Resnet {
        layers: [1, 1, 1],
        width: 8,
    };
    resnet.polarized.variant = PolarVariant::Direct;
    resnet.polarized.combine = ModeCombine::HardRouting;
    resnet.heat.form = HeatForm::Official { h_init: 0.1 };
    resnet.towers = Towers::Shared;
    resnet.readd_pos_embed = true;
    resnet.gpca.score = ScoreForm::Conic;
    resnet.gpca.learn_constant = true;
    resnet.image_size = [64, 64];
    resnet.decoder.align_corners = true;
    // a last tap coarser than stride 4: bilinear upsampling of the head output
    resnet.decoder.taps.pop();
    let mut rect = micro.clone();
    rect.match_offset = true;
    rect.disparity_to_head = true;
    rect.match_offset_window = Some(1);
    rect.gpca.mode = GpcaMode::Linear;
    rect.polarized.u_init = UInit::XavierUniform;
    rect.l_sa = 0;
    rect.decoder.taps = vec![
        Tap::Level {
            level: 1,
            stride: 16,
        },
        Tap::Level {
            level: 0,
            stride: 8,
        },
        Tap::Embed { index: 1 },
        Tap::Embed { index: 0 },
    ];
    let mut rectilinear = presets::micro();
    rectilinear.gpca.mode = GpcaMode::Rectilinear;
    rectilinear.decoder.taps.pop();
    rectilinear.disparity_to_head = true;
    rectilinear.disparity_head = DisparityHead::Blend;
    // the blend reading a stride-4 correlation of the stem instead of the attention, its
    // confidence also reading the in-image share
    let mut correlated = rectilinear.clone();
    correlated.gpca.mode = GpcaMode::Learned;
    correlated.correlation = Some(CorrelationConfig {
        levels: 5,
        channels: 6,
        step: 4,
        aggregate: 1,
        in_image_share: true,
        cosine: false,
    });
    vec![micro, resnet, rect, rectilinear, correlated]
}

/// A rectified rig's sweep: step k of stride-4 cell j is cell j - k.
fn rows_sweep(levels: usize, (h, w): (usize, usize), batch: usize) -> SweepGrid {
    let mut positions = Vec::new();
    for k in 0..levels {
        for i in 0..h {
            for j in 0..w {
                let px = |c: usize| 4.0 * c as f64;
                positions.push(Some((px(j) - 4.0 * k as f64, px(i))));
            }
        }
    }
    SweepGrid::from_pixels(&positions, levels, (h, w), batch, &DEV).unwrap()
}

#[test]
fn one_backward_pass_reaches_every_variable() {
    for (i, cfg) in gradient_variants().into_iter().enumerate() {
        let (model, varmap) = build(&cfg);
        // a fresh aggregation block's second convolution is zero, which stops the gradient to
        // its first: give it weights, as training does after one step
        for (name, var) in varmap.data().lock().unwrap().iter() {
            if name.starts_with("correlation.aggregate.") && name.ends_with(".b.weight") {
                var.set(&Tensor::randn(0f32, 0.1, var.shape(), &DEV).unwrap())
                    .unwrap();
            }
        }
        let [h, w] = cfg.image_size;
        let (a, b) = images(2, h, w);
        let sweep = cfg
            .correlation
            .map(|c| rows_sweep(c.levels, (h / 4, w / 4), 2));
        let opts = ForwardOptions {
            both_views: true,
            sweep: sweep.as_ref(),
            ..Default::default()
        };
        let out = model.forward_with(&a, &b, &opts).unwrap();
        // a correlation model returns its step distribution of every master cell
        assert_eq!(out.sweep_weights.is_some(), cfg.sweeps_correlation());
        if let (Some(p), Some(c)) = (&out.sweep_weights, cfg.correlation) {
            assert_eq!(p.dims(), [2, c.levels, h / 4, w / 4]);
            let sums: Vec<f32> = p.sum(1).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert!(sums.iter().all(|s| (s - 1.0).abs() < 1e-4), "{sums:?}");
        }
        let wm = Tensor::randn(0f32, 1.0, out.master_depth.dims(), &DEV).unwrap();
        let wr = Tensor::randn(0f32, 1.0, out.master_depth.dims(), &DEV).unwrap();
        let form = if i % 2 == 0 {
            RegularizerForm::Paper
        } else {
            RegularizerForm::Official
        };
        let reg = regularization(&model, form).unwrap();
        let loss = ((out.master_depth * wm).unwrap().sum_all().unwrap()
            + (out.reference_depth.unwrap() * wr)
                .unwrap()
                .sum_all()
                .unwrap()
            + out.last_heat.sum_all().unwrap()
            + reg.orthogonality
            + reg.lambda)
            .unwrap();
        let grads = loss.backward().unwrap();
        let data = varmap.data().lock().unwrap();
        assert!(!data.is_empty());
        for (name, var) in data.iter() {
            let g = grads
                .get(var)
                .unwrap_or_else(|| panic!("{name}: no gradient ({:?})", cfg.embed));
            let v: Vec<f32> = g.flatten_all().unwrap().to_vec1().unwrap();
            assert!(
                v.iter().all(|x| x.is_finite()),
                "{name}: non-finite gradient"
            );
            assert!(v.iter().any(|x| *x != 0.0), "{name}: zero gradient");
        }
    }
}

#[test]
fn attention_rows_sum_to_one_heat_in_unit_interval_and_masks_hold() {
    let modes = [
        GpcaMode::Learned,
        GpcaMode::Rectilinear,
        GpcaMode::Linear,
        GpcaMode::None,
    ];
    for (i, mode) in modes.into_iter().enumerate() {
        let mut cfg = presets::micro();
        cfg.gpca.mode = mode;
        cfg.gpca.score = if i % 2 == 0 {
            ScoreForm::Quadratic
        } else {
            ScoreForm::Conic
        };
        if i == 3 {
            cfg.heat.form = HeatForm::Official { h_init: 0.1 };
        }
        let (model, _) = build(&cfg);
        let (a, b) = images(2, 32, 32);
        let p = cfg.patch_size();
        // patch centres ((i + 0.5) p) within 16 px of the image point (16, 16)
        let inside: Vec<bool> = (0..16)
            .map(|k| {
                let (x, y) = (
                    ((k % 4) as f64 + 0.5) * p as f64,
                    ((k / 4) as f64 + 0.5) * p as f64,
                );
                (x - 16.0).hypot(y - 16.0) <= 16.0
            })
            .collect();
        let valid = key_validity(&inside, &DEV).unwrap();
        let valid = valid.unsqueeze(0).unwrap().repeat((2, 1)).unwrap();
        let vv: Vec<f32> = valid.get(0).unwrap().to_vec1().unwrap();
        // corner patches (centre distance 17) lie outside the circle of radius 16
        assert_eq!(vv.iter().filter(|v| **v == 0.0).count(), 4);
        let opts = ForwardOptions {
            key_valid: Some(&valid),
            both_views: true,
            sweep: None,
        };
        let (out, intro) = model.introspect(&a, &b, &opts, &Queries::All).unwrap();
        assert_eq!(intro.blocks.len(), cfg.l_dcr);
        let blk = &intro.blocks[0];
        let mut maps = vec![blk.content.clone(), blk.combined.clone()];
        if let Some(p) = &blk.positional {
            maps.push(p.unsqueeze(1).unwrap());
        } else {
            assert_eq!(mode, GpcaMode::None);
        }
        for m in &maps {
            let sums: Vec<f32> = m.sum(3).unwrap().flatten_all().unwrap().to_vec1().unwrap();
            assert!(
                sums.iter().all(|s| (s - 1.0).abs() < 1e-5),
                "{mode:?}: {sums:?}"
            );
            // masked keys get no attention
            let masked = m
                .broadcast_mul(
                    &valid
                        .affine(-1.0, 1.0)
                        .unwrap()
                        .reshape((2, 1, 1, 16))
                        .unwrap(),
                )
                .unwrap();
            assert!(
                masked
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
                    < 1e-6
            );
        }
        let heat: Vec<f32> = out.last_heat.flatten_all().unwrap().to_vec1().unwrap();
        assert!(
            heat.iter().all(|h| *h > 0.0 && *h <= 1.0),
            "{mode:?}: {heat:?}"
        );
        if mode == GpcaMode::Linear {
            // all combined attention of query 5 (row 1) lies in row 1
            let row: Vec<f32> = blk
                .combined
                .get(0)
                .unwrap()
                .get(0)
                .unwrap()
                .get(5)
                .unwrap()
                .to_vec1()
                .unwrap();
            assert!((row[4..8].iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
    }
}

#[test]
fn introspection_of_chosen_queries_reports_consistent_quantities() {
    let cfg = presets::micro();
    let (model, _) = build(&cfg);
    let (a, b) = images(1, 32, 32);
    let opts = ForwardOptions::default();
    let (out, all) = model.introspect(&a, &b, &opts, &Queries::All).unwrap();
    let (_, some) = model
        .introspect(&a, &b, &opts, &Queries::Tokens(vec![3, 9]))
        .unwrap();
    let (ba, bs) = (&all.blocks[0], &some.blocks[0]);
    assert_eq!(bs.content.dims(), &[1, 2, 2, 16]);
    assert_eq!(bs.positional.as_ref().unwrap().dims(), &[1, 2, 16]);
    assert_eq!(bs.heat.dims(), &[1, 4, 4]);
    assert_eq!(bs.coefficients.as_ref().unwrap().dims(), &[4, 4, 6]);
    assert_eq!(bs.lambdas.as_ref().unwrap().dims(), &[2, 16]);
    let row_all: Vec<f32> = ba
        .combined
        .get(0)
        .unwrap()
        .get(1)
        .unwrap()
        .get(9)
        .unwrap()
        .to_vec1()
        .unwrap();
    let row_some: Vec<f32> = bs
        .combined
        .get(0)
        .unwrap()
        .get(1)
        .unwrap()
        .get(1)
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(row_all, row_some);
    // fresh model: sigmoid(1), |tau| = 1, Lambda = 1, U orthogonal, v = (1,0,0,0,0,1)
    let g = bs.gate.as_ref().unwrap().to_vec1::<f32>().unwrap()[0];
    assert!((g - 1.0 / (1.0 + (-1f32).exp())).abs() < 1e-6);
    assert_eq!(
        bs.tau.as_ref().unwrap().to_vec1::<f32>().unwrap(),
        vec![1.0]
    );
    assert!(
        bs.orthogonality_error
            .as_ref()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            < 1e-5
    );
    let v: Vec<f32> = bs
        .coefficients
        .as_ref()
        .unwrap()
        .get(2)
        .unwrap()
        .get(1)
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(v, vec![1.0, 0.0, 0.0, 0.0, 0.0, 1.0]);
    // combined = (1 - g) content + g positional, from the reported pieces
    let c: Vec<f32> = bs
        .content
        .get(0)
        .unwrap()
        .get(0)
        .unwrap()
        .get(0)
        .unwrap()
        .to_vec1()
        .unwrap();
    let p: Vec<f32> = bs
        .positional
        .as_ref()
        .unwrap()
        .get(0)
        .unwrap()
        .get(0)
        .unwrap()
        .to_vec1()
        .unwrap();
    let m: Vec<f32> = bs
        .combined
        .get(0)
        .unwrap()
        .get(0)
        .unwrap()
        .get(0)
        .unwrap()
        .to_vec1()
        .unwrap();
    for k in 0..16 {
        assert!((m[k] - ((1.0 - g) * c[k] + g * p[k])).abs() < 1e-6);
    }
    // the heat map is the one returned by the forward
    let h1: Vec<f32> = bs.heat.flatten_all().unwrap().to_vec1().unwrap();
    let h2: Vec<f32> = out.last_heat.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(h1, h2);
    assert!(model
        .introspect(&a, &b, &opts, &Queries::Tokens(vec![16]))
        .is_err());
}

#[test]
fn save_load_forward_gives_identical_outputs() {
    let cfg = presets::micro();
    let (model, varmap) = build(&cfg);
    let dir = std::env::temp_dir().join(format!("chi-model-ckpt-{}", std::process::id()));
    checkpoint::save(&dir, &cfg, &varmap).unwrap();
    let (cfg2, model2, varmap2) = checkpoint::load(&dir, &DEV).unwrap();
    assert_eq!(cfg, cfg2);
    let (a, b) = images(1, 32, 32);
    let o1: Vec<f32> = model
        .forward(&a, &b)
        .unwrap()
        .master_depth
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let o2: Vec<f32> = model2
        .forward(&a, &b)
        .unwrap()
        .master_depth
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(o1, o2);
    let d1 = varmap.data().lock().unwrap();
    let d2 = varmap2.data().lock().unwrap();
    for (name, v) in d1.iter() {
        let x: Vec<f32> = v.flatten_all().unwrap().to_vec1().unwrap();
        let y: Vec<f32> = d2[name].flatten_all().unwrap().to_vec1().unwrap();
        assert!(
            x.iter().zip(&y).all(|(p, q)| p.to_bits() == q.to_bits()),
            "{name}"
        );
    }
    drop((d1, d2));

    // a model of another shape: the error names the first mismatching tensor (sorted order)
    let mut other = cfg.clone();
    other.dim = 24;
    other.heads = 2;
    let vm_other = VarMap::new();
    ChiTransformer::new(&other, VarBuilder::from_varmap(&vm_other, DType::F32, &DEV)).unwrap();
    let expected = {
        let a = varmap.data().lock().unwrap();
        let b = vm_other.data().lock().unwrap();
        let mut names: Vec<&String> = b.keys().collect();
        names.sort();
        names
            .into_iter()
            .find(|n| a.get(*n).map(|t| t.dims() != b[*n].dims()).unwrap_or(true))
            .unwrap()
            .clone()
    };
    let before: Vec<f32> = vm_other.all_vars()[0]
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    match checkpoint::load_into(&vm_other, &dir.join(checkpoint::WEIGHTS_FILE), &DEV) {
        Err(ModelError::ShapeMismatch { name, .. }) => assert_eq!(name, expected),
        other => panic!("expected a shape mismatch, got {other:?}"),
    }
    let after: Vec<f32> = vm_other.all_vars()[0]
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    assert_eq!(before, after, "a failed load must not modify the model");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_inputs_and_configs_are_errors_not_panics() {
    let cfg = presets::micro();
    let (model, _) = build(&cfg);
    let (a, b) = images(1, 32, 32);
    let gray = Tensor::rand(0f32, 1.0, (1, 1, 32, 32), &DEV).unwrap();
    assert!(matches!(
        model.forward(&gray, &gray),
        Err(ModelError::Input { .. })
    ));
    let odd = Tensor::rand(0f32, 1.0, (1, 3, 36, 32), &DEV).unwrap();
    assert!(matches!(
        model.forward(&odd, &odd),
        Err(ModelError::Input { .. })
    ));
    let other = Tensor::rand(0f32, 1.0, (2, 3, 32, 32), &DEV).unwrap();
    assert!(matches!(
        model.forward(&a, &other),
        Err(ModelError::Input { .. })
    ));
    let mask = Tensor::ones((1, 3), DType::F32, &DEV).unwrap();
    let opts = ForwardOptions {
        key_valid: Some(&mask),
        both_views: false,
        sweep: None,
    };
    assert!(matches!(
        model.forward_with(&a, &b, &opts),
        Err(ModelError::Input { .. })
    ));
    let mut bad = cfg.clone();
    bad.heads = 3;
    assert!(matches!(
        ChiTransformer::fresh(&bad, &DEV),
        Err(ModelError::Config(_))
    ));
    let mut bad = cfg.clone();
    (bad.stereo, bad.disparity_to_head) = (false, true);
    assert!(matches!(bad.validate(), Err(ModelError::Config(_))));
    let mut bad = cfg.clone();
    bad.correlation = Some(CorrelationConfig {
        levels: 8,
        channels: 8,
        step: 4,
        aggregate: 0,
        in_image_share: false,
        cosine: false,
    });
    let message = bad.validate().unwrap_err().to_string();
    assert!(
        message.contains("correlation") && message.contains("disparity_to_head"),
        "{message}"
    );
    // a correlation model run without its rig's sweep grid names what is missing
    bad.disparity_to_head = true;
    let mut zero_step = bad.clone();
    zero_step.correlation = Some(CorrelationConfig {
        step: 0,
        ..bad.correlation.clone().unwrap()
    });
    let message = zero_step.validate().unwrap_err().to_string();
    assert!(message.contains("step >= 1"), "{message}");
    // the in-image share feeds the blend's confidence: refused for the additive head
    let mut share = bad.clone();
    share.disparity_head = chi_model::config::DisparityHead::Add;
    share.correlation = Some(CorrelationConfig {
        in_image_share: true,
        ..bad.correlation.clone().unwrap()
    });
    let message = share.validate().unwrap_err().to_string();
    assert!(
        message.contains("in_image_share") && message.contains("blend"),
        "{message}"
    );
    // a config written before `step` existed reads with the one-cell step
    let old: CorrelationConfig = serde_json::from_str(r#"{"levels": 8, "channels": 8}"#).unwrap();
    assert_eq!(old.step, 4);
    let (correlated, _) = ChiTransformer::fresh(&bad, &DEV).unwrap();
    let [h, w] = bad.image_size;
    let (l, r) = images(1, h, w);
    match correlated.forward_master_only(&l, &r) {
        Err(ModelError::Input { name, reason }) => {
            assert!(
                name == "sweep" && reason.contains("ForwardOptions::sweep"),
                "{reason}"
            )
        }
        other => panic!("expected a missing-sweep error, got {other:?}"),
    }
    let mut bad = cfg.clone();
    bad.decoder.taps.reverse();
    assert!(matches!(bad.validate(), Err(ModelError::Config(_))));
    assert!(matches!(
        presets::preset("huge"),
        Err(ModelError::UnknownPreset(_))
    ));
    let message = presets::preset("huge").unwrap_err().to_string();
    for name in presets::PRESET_NAMES {
        assert!(message.contains(name), "{message} lists {name}");
    }
    // small8: 8-pixel tokens, 24 x 8 of them at 192 x 64, decoder down to the stem's stride 4
    let mut cfg = presets::preset("small8").unwrap();
    cfg.image_size = [64, 192];
    assert_eq!((cfg.patch_size(), cfg.train_grid()), (8, (8, 24)));
    assert_eq!(cfg.input_multiple(), 16);
}

#[test]
fn presets_validate_and_round_trip_through_json() {
    for name in presets::PRESET_NAMES {
        let cfg = presets::preset(name).unwrap();
        cfg.validate().unwrap();
        let json = serde_json::to_string(&cfg).unwrap();
        let back: ChiConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(cfg, back);
    }
}

#[test]
fn parameter_counts_and_groups() {
    let cfg = presets::micro();
    let info = ModelInfo::new(&cfg, None).unwrap();
    // one SA layer at D = 16, MLP ratio 2, by hand: 2 norms + qkv + proj + fc1 + fc2
    let sa = 2 * 32 + (16 * 48 + 48) + (16 * 16 + 16) + (16 * 32 + 32) + (32 * 16 + 16);
    let block = info
        .blocks
        .iter()
        .find(|b| b.name == "master.sa.0")
        .unwrap();
    assert_eq!(block.params, sa);
    // patch projection 16 -> 16 (1x1 with bias)
    assert_eq!(
        info.blocks
            .iter()
            .find(|b| b.name == "embed.proj")
            .unwrap()
            .params,
        16 * 16 + 16
    );
    assert_eq!(
        info.total_params,
        info.blocks.iter().map(|b| b.params).sum::<usize>()
    );
    assert!(info.flops_per_pair > info.flops_inference && info.flops_inference > 0.0);
    let text = info.to_string();
    assert!(text.contains("dcr.0") && text.contains("GFLOP"));
    let (_, varmap) = build(&cfg);
    let groups = ParamGroups::split(&varmap);
    let n = |v: &[candle_core::Var]| v.iter().map(|x| x.elem_count()).sum::<usize>();
    assert_eq!(n(&groups.embed), info.embed_params);
    assert_eq!(n(&groups.embed) + n(&groups.rest), info.total_params);
}

#[test]
fn patch_embeddings_give_tokens_and_taps_at_strides_4_and_8() {
    use chi_model::embed::PatchEmbed;
    let x = Tensor::rand(-1f32, 1.0, (2, 3, 64, 96), &DEV).unwrap();
    let cases = [
        (
            EmbedConfig::Resnet {
                layers: [3, 4, 9],
                width: 8,
            },
            [32, 64],
            16,
        ),
        (
            EmbedConfig::Stem {
                widths: vec![4, 8, 12],
            },
            [8, 12],
            8,
        ),
        (
            EmbedConfig::Stem {
                widths: vec![4, 8, 12, 16],
            },
            [8, 12],
            16,
        ),
    ];
    for (cfg, channels, stride) in cases {
        assert_eq!(cfg.patch_size(), stride);
        let vm = VarMap::new();
        let embed =
            PatchEmbed::new(&cfg, 20, VarBuilder::from_varmap(&vm, DType::F32, &DEV)).unwrap();
        let e = embed.forward(&x).unwrap();
        assert_eq!(e.grid, (64 / stride, 96 / stride));
        assert_eq!(e.tokens.dims(), &[2, (64 / stride) * (96 / stride), 20]);
        assert_eq!(e.taps[0].dims(), &[2, channels[0], 16, 24]);
        assert_eq!(e.taps[1].dims(), &[2, channels[1], 8, 12]);
    }
}

/// A loss on the heat map: it depends on every parameter of the attention layers and the
/// rectification through smooth ops only (no decoder ReLUs).
fn heat_loss(model: &ChiTransformer, a: &Tensor, b: &Tensor, w: &Tensor) -> Tensor {
    let out = model.forward_master_only(a, b).unwrap();
    let reg = regularization(model, RegularizerForm::Paper).unwrap();
    ((out.last_heat * w).unwrap().sum_all().unwrap() + reg.lambda).unwrap()
}

#[test]
fn gradients_of_rectification_parameters_match_finite_differences() {
    let mut cfg = presets::micro();
    cfg.heat.form = HeatForm::Sigmoid {
        offset_init: 0.3,
        temperature_init: 0.5,
    };
    // Seeded: with candle's unseeded init about 1 run in 100 put a mode-selection or |lambda|
    // kink of the loss inside a finite-difference step (always `dcr.0.ca.polar.lambda`).
    let (model, mut varmap) = build(&cfg);
    let (a, b) = images(1, 32, 32);
    let w = seeded((1, 1, 4, 4), &mut ChaCha8Rng::seed_from_u64(SEED + 1), true);
    let loss = heat_loss(&model, &a, &b, &w);
    let grads = loss.backward().unwrap();
    let names = [
        "dcr.0.ca.gpca.gate",
        "dcr.0.ca.gpca.tau",
        "dcr.0.ca.heat.offset",
        "dcr.0.ca.heat.temperature",
        "dcr.0.ca.polar.lambda",
        "dcr.0.ca.polar.u",
        "dcr.0.ca.gpca.coeffs",
        "tokens.pos_embed",
    ];
    let mut failures = Vec::new();
    for name in names {
        let var = varmap.data().lock().unwrap()[name].clone();
        let analytic: Vec<f32> = grads
            .get(&var)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let base: Vec<f32> = var.flatten_all().unwrap().to_vec1().unwrap();
        // the element with the largest gradient, so that the finite difference is well above
        // noise; the cls row of the positional embedding is skipped: the cls token is tiny at
        // init, so LayerNorm makes the loss too curved there for finite differences
        let skip = if name == "tokens.pos_embed" {
            cfg.dim
        } else {
            0
        };
        let (i, g) = analytic
            .iter()
            .enumerate()
            .skip(skip)
            .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
            .map(|(i, g)| (i, *g))
            .unwrap();
        let eval = |delta: f32, varmap: &mut VarMap| -> f32 {
            let mut v = base.clone();
            v[i] += delta;
            varmap
                .set_one(name, Tensor::from_vec(v, var.dims(), &DEV).unwrap())
                .unwrap();
            heat_loss(&model, &a, &b, &w).to_scalar::<f32>().unwrap()
        };
        // ReLU and mode-selection kinks can spoil one step size: take the median of three
        let mut estimates: Vec<f32> = [1e-3f32, 5e-4, 2.5e-4]
            .iter()
            .map(|&h| (eval(h, &mut varmap) - eval(-h, &mut varmap)) / (2.0 * h))
            .collect();
        estimates.sort_by(f32::total_cmp);
        let numeric = estimates[1];
        eval(0.0, &mut varmap);
        if (numeric - g).abs() >= 0.1 * g.abs() + 5e-4 {
            failures.push(format!("{name}[{i}]: numeric {numeric} analytic {g}"));
        }
    }
    assert!(failures.is_empty(), "{failures:#?}");
}

#[test]
fn a_few_adam_steps_fit_a_target_depth() {
    use candle_nn::{AdamW, Optimizer, ParamsAdamW};
    let cfg = presets::micro();
    let (model, varmap) = build(&cfg);
    let (a, b) = images(2, 32, 32);
    // 1.5 m everywhere, from the initial sqrt(0.1 * 100) = 3.16 m. Halving the loss needs the
    // depth below 2.54 m, which the head's last bias alone reaches (logit -3.45 -> -3.30; Adam
    // moves it up to lr = 1e-2 per step): with micro's few head channels about one random
    // initialisation in 25 has every head ReLU dead, and a far target then stalls (0.5 m at
    // lr 3e-3 did: loss 7.5 -> 5.63, both views stuck at 2.68 m).
    let target = Tensor::full(1.5f32.ln(), (2, 1, 32, 32), &DEV).unwrap();
    let params = ParamsAdamW {
        lr: 1e-2,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params).unwrap();
    let loss_of = |out: chi_model::ChiOutput| {
        let m = (out.master_depth.log().unwrap() - &target)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        let r = (out.reference_depth.unwrap().log().unwrap() - &target)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        (m + r).unwrap()
    };
    let first = loss_of(model.forward(&a, &b).unwrap())
        .to_scalar::<f32>()
        .unwrap();
    // 60 steps: with 40, about one random initialisation in ten stopped just short of half
    for _ in 0..60 {
        let loss = loss_of(model.forward(&a, &b).unwrap());
        opt.backward_step(&loss).unwrap();
    }
    let last = loss_of(model.forward(&a, &b).unwrap())
        .to_scalar::<f32>()
        .unwrap();
    let out = model.forward(&a, &b).unwrap();
    let dm = out
        .master_depth
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    let dr = out
        .reference_depth
        .unwrap()
        .mean_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(
        last < 0.5 * first,
        "loss {first} -> {last} (mean depths {dm} {dr})"
    );
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn monocular_model_ignores_the_reference_and_trains_every_variable() {
    let mut cfg = presets::micro();
    cfg.stereo = false;
    let (model, varmap) = build(&cfg);
    let (a, b) = images(2, 32, 32);
    let (_, other) = images_from(2, 32, 32, SEED + 1);
    let out = model.forward(&a, &b).unwrap();
    let out2 = model.forward(&a, &other).unwrap();
    assert_eq!(values(&out.master_depth), values(&out2.master_depth));
    assert_ne!(
        values(out.reference_depth.as_ref().unwrap()),
        values(out2.reference_depth.as_ref().unwrap())
    );
    assert_eq!(out.last_heat.dims(), [2, 1, 4, 4]);
    assert!(values(&out.last_heat).iter().all(|h| *h == 1.0));
    let only = model.forward_master_only(&a, &other).unwrap();
    assert_eq!(values(&out.master_depth), values(&only.master_depth));

    let wm = Tensor::randn(0f32, 1.0, out.master_depth.dims(), &DEV).unwrap();
    let loss = ((out.master_depth * &wm).unwrap().sum_all().unwrap()
        + (out.reference_depth.unwrap() * wm)
            .unwrap()
            .sum_all()
            .unwrap())
    .unwrap();
    let grads = loss.backward().unwrap();
    let data = varmap.data().lock().unwrap();
    assert!(
        data.keys().all(|n| !n.contains(".ca.")),
        "no cross-attention variables"
    );
    for (name, var) in data.iter() {
        let g = values(
            grads
                .get(var)
                .unwrap_or_else(|| panic!("{name}: no gradient")),
        );
        assert!(
            g.iter().all(|x| x.is_finite()),
            "{name}: non-finite gradient"
        );
        assert!(g.iter().any(|x| *x != 0.0), "{name}: zero gradient");
    }
    let reg = regularization(&model, RegularizerForm::Paper).unwrap();
    assert_eq!(reg.orthogonality.to_scalar::<f32>().unwrap(), 0.0);
}

#[test]
fn monocular_checkpoint_warm_starts_the_stereo_model() {
    let mono_cfg = presets::small_mono();
    assert!(!mono_cfg.stereo);
    let mut mono = presets::micro();
    mono.stereo = false;
    let (_, mono_vm) = build(&mono);
    let dir = std::env::temp_dir().join(format!("chi-model-mono-{}", std::process::id()));
    checkpoint::save(&dir, &mono, &mono_vm).unwrap();
    let weights = dir.join(checkpoint::WEIGHTS_FILE);
    // a config file without the field loads as stereo
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join(checkpoint::CONFIG_FILE)).unwrap())
            .unwrap();
    json.as_object_mut().unwrap().remove("stereo");
    let cfg: ChiConfig = serde_json::from_value(json).unwrap();
    assert!(cfg.stereo);

    let stereo = presets::micro();
    let (_, stereo_vm) = build(&stereo);
    // the strict loader refuses the monocular file
    assert!(matches!(
        checkpoint::load_into(&stereo_vm, &weights, &DEV),
        Err(ModelError::MissingTensor(n)) if n.contains(".ca.")
    ));
    let report = checkpoint::load_matching(&stereo_vm, &weights, &DEV).unwrap();
    assert!(!report.kept.is_empty() && report.kept.iter().all(|n| n.contains(".ca.")));
    assert!(report.unused.is_empty());
    let (m, s) = (
        mono_vm.data().lock().unwrap(),
        stereo_vm.data().lock().unwrap(),
    );
    assert_eq!(report.loaded.len(), m.len());
    for name in &report.loaded {
        assert_eq!(
            values(m[name].as_tensor()),
            values(s[name].as_tensor()),
            "{name}"
        );
    }
    drop((m, s));

    // a shared name with another shape is an error naming it, and nothing changes
    let mut wide = stereo.clone();
    wide.dim = 24;
    wide.heads = 2;
    let (_, wide_vm) = build(&wide);
    let before: Vec<Vec<f32>> = wide_vm.all_vars().iter().map(|v| values(v)).collect();
    match checkpoint::load_matching(&wide_vm, &weights, &DEV) {
        Err(ModelError::ShapeMismatch { name, .. }) => assert!(!name.contains(".ca."), "{name}"),
        other => panic!("expected a shape mismatch, got {other:?}"),
    }
    let after: Vec<Vec<f32>> = wide_vm.all_vars().iter().map(|v| values(v)).collect();
    assert_eq!(before, after);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn a_checkpoint_with_a_non_finite_weight_or_a_missing_file_is_refused_naming_it() {
    let cfg = presets::micro();
    let (_, varmap) = build(&cfg);
    let dir = tempfile::tempdir().unwrap();
    checkpoint::save(dir.path(), &cfg, &varmap).unwrap();
    let weights = dir.path().join(checkpoint::WEIGHTS_FILE);
    let mut tensors: std::collections::HashMap<String, Tensor> =
        candle_core::safetensors::load(&weights, &DEV).unwrap();
    let mut names: Vec<String> = tensors.keys().cloned().collect();
    names.sort();
    let victim = names[names.len() / 2].clone();
    let mut values: Vec<f32> = tensors[&victim].flatten_all().unwrap().to_vec1().unwrap();
    let at = 1.min(values.len() - 1);
    values[at] = f32::NAN;
    let shape = tensors[&victim].dims().to_vec();
    tensors.insert(
        victim.clone(),
        Tensor::from_vec(values, shape, &DEV).unwrap(),
    );
    candle_core::safetensors::save(&tensors, &weights).unwrap();
    let err = checkpoint::load(dir.path(), &DEV)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains(&victim) && err.contains("non-finite") && err.contains("earlier checkpoint"),
        "{err}"
    );

    std::fs::remove_file(&weights).unwrap();
    let err = checkpoint::load(dir.path(), &DEV)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains(&weights.display().to_string()), "{err}");
}
