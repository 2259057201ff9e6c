//! Polarized attention, GPCA, heat and regularisers against hand-computed values.

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use chi_model::config::*;
use chi_model::gpca::Gpca;
use chi_model::heat::Heat;
use chi_model::init::random_orthogonal;
use chi_model::polarized::PolarizedAttention;
use chi_model::regularizers::*;
use chi_nn::softmax::softmax;

const DEV: Device = Device::Cpu;

fn scalar(t: &Tensor) -> f32 {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()[0]
}

fn polar_cfg(modes: usize, combine: ModeCombine) -> PolarizedConfig {
    PolarizedConfig {
        variant: PolarVariant::Spectral,
        modes,
        combine,
        u_init: UInit::Orthogonal,
    }
}

/// softmax(q k^T / sqrt(d)) v computed with plain loops.
fn plain_attention(
    q: &[Vec<f32>],
    k: &[Vec<f32>],
    v: &[Vec<f32>],
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
    let d = q[0].len() as f32;
    let mut attn = Vec::new();
    let mut out = Vec::new();
    for qi in q {
        let s: Vec<f32> = k
            .iter()
            .map(|kj| qi.iter().zip(kj).map(|(a, b)| a * b).sum::<f32>() / d.sqrt())
            .collect();
        let m = s.iter().cloned().fold(f32::MIN, f32::max);
        let e: Vec<f32> = s.iter().map(|x| (x - m).exp()).collect();
        let z: f32 = e.iter().sum();
        let a: Vec<f32> = e.iter().map(|x| x / z).collect();
        let o: Vec<f32> = (0..v[0].len())
            .map(|c| a.iter().zip(v).map(|(w, vj)| w * vj[c]).sum())
            .collect();
        attn.push(a);
        out.push(o);
    }
    (attn, out)
}

#[test]
fn identity_u_and_lambda_give_plain_dot_product_attention() {
    let (d, nq, nk) = (6, 5, 7);
    for (modes, combine) in [(1, ModeCombine::HardRouting), (2, ModeCombine::Project)] {
        let mut ts = std::collections::HashMap::new();
        ts.insert("u".to_string(), Tensor::eye(d, DType::F32, &DEV).unwrap());
        ts.insert(
            "lambda".to_string(),
            Tensor::ones((modes, d), DType::F32, &DEV).unwrap(),
        );
        // W = [I/2, I/2]: the mean of two identical mode outputs.
        let half = (Tensor::eye(d, DType::F32, &DEV).unwrap() * 0.5).unwrap();
        ts.insert(
            "w.weight".to_string(),
            Tensor::cat(&[&half, &half], 1).unwrap(),
        );
        let vb = VarBuilder::from_tensors(ts, DType::F32, &DEV);
        let polar = PolarizedAttention::new(&polar_cfg(modes, combine), d, vb).unwrap();
        let q = Tensor::randn(0f32, 1.0, (1, nq, d), &DEV).unwrap();
        let k = Tensor::randn(0f32, 1.0, (1, nk, d), &DEV).unwrap();
        let v = Tensor::randn(0f32, 1.0, (1, nk, d), &DEV).unwrap();
        let attn = softmax(&polar.content_scores(&q, &k).unwrap()).unwrap();
        let entropy = Tensor::zeros((1, modes, nq), DType::F32, &DEV).unwrap();
        let out = polar.retrieve(&attn, &v, &entropy).unwrap();
        let rows = |t: &Tensor| t.squeeze(0).unwrap().to_vec2::<f32>().unwrap();
        let (ea, eo) = plain_attention(&rows(&q), &rows(&k), &rows(&v));
        for m in 0..modes {
            let a = attn
                .get(0)
                .unwrap()
                .get(m)
                .unwrap()
                .to_vec2::<f32>()
                .unwrap();
            for (ra, re) in a.iter().zip(&ea) {
                for (x, y) in ra.iter().zip(re) {
                    assert!((x - y).abs() < 1e-5);
                }
            }
        }
        for (ro, re) in rows(&out).iter().zip(&eo) {
            for (x, y) in ro.iter().zip(re) {
                assert!((x - y).abs() < 1e-5, "modes {modes}: {x} vs {y}");
            }
        }
    }
}

#[test]
fn hard_routing_takes_the_lowest_entropy_mode() {
    let d = 2;
    let vb = VarBuilder::from_varmap(&VarMap::new(), DType::F32, &DEV);
    let polar = PolarizedAttention::new(&polar_cfg(2, ModeCombine::HardRouting), d, vb).unwrap();
    // two keys with values e0, e1; mode 0 attends key 0, mode 1 key 1.
    let attn = Tensor::new(
        &[[[[1f32, 0.0], [1.0, 0.0]], [[0.0, 1.0], [0.0, 1.0]]]],
        &DEV,
    )
    .unwrap();
    let values = Tensor::new(&[[[1f32, 0.0], [0.0, 1.0]]], &DEV).unwrap();
    // query 0 prefers mode 1, query 1 prefers mode 0.
    let entropy = Tensor::new(&[[[0.9f32, 0.1], [0.2, 0.8]]], &DEV).unwrap();
    let out = polar.retrieve(&attn, &values, &entropy).unwrap();
    assert_eq!(
        out.squeeze(0).unwrap().to_vec2::<f32>().unwrap(),
        vec![vec![0.0, 1.0], vec![1.0, 0.0]]
    );
}

fn gpca(mode: GpcaMode, score: ScoreForm, grid: (usize, usize)) -> (Gpca, VarMap) {
    let varmap = VarMap::new();
    let cfg = GpcaConfig {
        mode,
        score,
        learn_constant: false,
        gate_init: 1.0,
        tau_init: 1.0,
        init: GpcaInit::Rectilinear,
        trainable: true,
    };
    let g = Gpca::new(
        &cfg,
        grid,
        VarBuilder::from_varmap(&varmap, DType::F32, &DEV),
    )
    .unwrap();
    (g, varmap)
}

/// Positional attention `(N, N)` including the `linear` zone bias.
fn positional(g: &Gpca, grid: (usize, usize)) -> Vec<Vec<f32>> {
    let mut s = g.positional_scores(grid, &DEV).unwrap().unwrap();
    if let Some(z) = g.zone_bias(grid, &DEV).unwrap() {
        s = (s + z).unwrap();
    }
    softmax(&s).unwrap().to_vec2().unwrap()
}

#[test]
fn rectilinear_prior_puts_most_mass_on_the_row_and_linear_all() {
    let grid = (5, 6);
    for score in [ScoreForm::Quadratic, ScoreForm::Conic] {
        let (g, _) = gpca(GpcaMode::Rectilinear, score, grid);
        let a = positional(&g, grid);
        for (i, row) in a.iter().enumerate() {
            let (yi, _) = (i / grid.1, i % grid.1);
            let on_row: f32 = (0..grid.1).map(|c| row[yi * grid.1 + c]).sum();
            // by hand: exp(-tau dy^2) (or dy^4) per key, equal along a row.
            let z: f32 = (0..grid.0)
                .map(|r| {
                    let dy = r as f32 - yi as f32;
                    let q = dy * dy;
                    (-(if score == ScoreForm::Conic { q * q } else { q })).exp()
                })
                .sum();
            assert!(
                (on_row - 1.0 / z).abs() < 1e-5,
                "query {i}: {on_row} vs {}",
                1.0 / z
            );
            assert!(on_row > 0.5);
            assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        }
        let (g, _) = gpca(GpcaMode::Linear, score, grid);
        for (i, row) in positional(&g, grid).iter().enumerate() {
            let yi = i / grid.1;
            let on_row: f32 = (0..grid.1).map(|c| row[yi * grid.1 + c]).sum();
            assert!((on_row - 1.0).abs() < 1e-6, "linear query {i}: {on_row}");
        }
    }
}

#[test]
fn learned_curve_scores_match_hand_computed_polynomial() {
    let grid = (3, 4);
    for score in [ScoreForm::Quadratic, ScoreForm::Conic] {
        let (g, mut varmap) = gpca(GpcaMode::Learned, score, grid);
        let n = grid.0 * grid.1;
        let offsets: Vec<f32> = (0..n * 5)
            .map(|i| ((i * 7) % 11) as f32 / 10.0 - 0.5)
            .collect();
        varmap
            .set_one(
                "coeffs",
                Tensor::from_vec(offsets.clone(), (n, 5), &DEV).unwrap(),
            )
            .unwrap();
        varmap
            .set_one("tau", Tensor::new(&[-0.7f32], &DEV).unwrap())
            .unwrap();
        let s = g
            .positional_scores(grid, &DEV)
            .unwrap()
            .unwrap()
            .to_vec2::<f32>()
            .unwrap();
        for (i, k) in [(0usize, 11usize), (5, 2), (7, 7), (10, 3)] {
            let (dx, dy) = (
                (k % 4) as f32 - (i % 4) as f32,
                (k / 4) as f32 - (i / 4) as f32,
            );
            let o = &offsets[i * 5..i * 5 + 5];
            // v = (1, o0, o1, o2, o3, 1 + o4)
            let q = 1.0
                + o[0] * dx
                + o[1] * dy
                + o[2] * dx * dy
                + o[3] * dx * dx
                + (1.0 + o[4]) * dy * dy;
            let expect = -0.7f32.abs() * if score == ScoreForm::Conic { q * q } else { q };
            assert!(
                (s[i][k] - expect).abs() < 1e-4,
                "{score:?} ({i},{k}): {} vs {expect}",
                s[i][k]
            );
        }
    }
}

#[test]
fn gpca_gate_mixes_content_and_positional() {
    let (g, _) = gpca(GpcaMode::Rectilinear, ScoreForm::Quadratic, (2, 2));
    let content = Tensor::new(&[[[[1f32, 0.0, 0.0, 0.0]]]], &DEV).unwrap();
    let pos = Tensor::new(&[[[0f32, 0.5, 0.5, 0.0]]], &DEV).unwrap();
    let a: Vec<f32> = g
        .combine(&content, Some(&pos))
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let s = 1.0 / (1.0 + (-1f32).exp());
    let expect = [1.0 - s, 0.5 * s, 0.5 * s, 0.0];
    for (x, e) in a.iter().zip(expect) {
        assert!((x - e).abs() < 1e-6);
    }
}

#[test]
fn heat_matches_hand_computed_values_and_lies_in_unit_interval() {
    let n = 8usize;
    let uniform = Tensor::full(1.0 / n as f32, (1, 1, 1, n), &DEV).unwrap();
    let onehot = Tensor::from_vec(
        (0..n)
            .map(|i| if i == 3 { 1f32 } else { 0.0 })
            .collect::<Vec<_>>(),
        (1, 1, 1, n),
        &DEV,
    )
    .unwrap();
    let sig = |x: f32| 1.0 / (1.0 + (-x).exp());
    for form in [
        HeatForm::Sigmoid {
            offset_init: 0.5,
            temperature_init: 0.1,
        },
        HeatForm::Official { h_init: 0.1 },
    ] {
        let cfg = HeatConfig { form, eps: 1e-8 };
        let heat = Heat::new(
            &cfg,
            VarBuilder::from_varmap(&VarMap::new(), DType::F32, &DEV),
        )
        .unwrap();
        let hu = heat.entropy(&uniform).unwrap();
        assert!((scalar(&hu) - (n as f32).ln()).abs() < 1e-5);
        let ho = heat.entropy(&onehot).unwrap();
        assert!(scalar(&ho).abs() < 1e-6);
        let (u, o) = (
            scalar(&heat.heat(&hu, n).unwrap()),
            scalar(&heat.heat(&ho, n).unwrap()),
        );
        let (eu, eo) = match form {
            HeatForm::Sigmoid { .. } => (
                1.0 - sig((1.0 - 0.5) / (0.1 + 1e-4)),
                1.0 - sig((0.0 - 0.5) / (0.1 + 1e-4)),
            ),
            HeatForm::Official { .. } => (2.0 - 2.0 * sig(0.1 * (n as f32).ln()), 1.0),
        };
        assert!(
            (u - eu).abs() < 1e-5 && (o - eo).abs() < 1e-5,
            "{form:?}: {u} {o}"
        );
        assert!(u > 0.0 && u <= 1.0 && o > 0.0 && o <= 1.0 && o > u);
    }
}

#[test]
fn orthogonality_regulariser_vanishes_for_orthogonal_u() {
    let d = 6;
    let u = random_orthogonal(d, &DEV).unwrap();
    assert!(scalar(&orthogonality_paper(&u).unwrap()) < 1e-6);
    assert!(scalar(&orthogonality_official(&u).unwrap()) < 1e-10);
    // a hand-built rotation
    let (c, s) = (0.6f32, 0.8f32);
    let r = Tensor::new(&[[c, -s], [s, c]], &DEV).unwrap();
    assert!(scalar(&orthogonality_paper(&r).unwrap()) < 1e-6);
    // U = 2I: U^T U - I = 3I, ||.||_F = 3 sqrt(d); mse = 9 / d.
    let two = (Tensor::eye(d, DType::F32, &DEV).unwrap() * 2.0).unwrap();
    let lp = scalar(&orthogonality_paper(&two).unwrap());
    assert!((lp - 3.0 * (d as f32).sqrt() / (d * d) as f32).abs() < 1e-6);
    let lo = scalar(&orthogonality_official(&two).unwrap());
    assert!((lo - 9.0 / d as f32).abs() < 1e-6);
}

#[test]
fn lambda_regulariser_matches_hand_computed_values() {
    // The paper's example: Lambda_1 = (5, 1/5), Lambda_2 = (1/5, 5): product I, so 0 / 25.04.
    let l = Tensor::new(&[[5f32, 0.2], [0.2, 5.0]], &DEV).unwrap();
    assert!(scalar(&lambda_paper(&l).unwrap()).abs() < 1e-6);
    // Lambda_1 = (2, 1), Lambda_2 = (1, 1): |(2,1) - (1,1)|_1 = 1 over sqrt(5) sqrt(2).
    let l = Tensor::new(&[[2f32, 1.0], [1.0, -1.0]], &DEV).unwrap();
    let v = scalar(&lambda_paper(&l).unwrap());
    assert!((v - 1.0 / 10f32.sqrt()).abs() < 1e-6, "{v}");
    // official: smoothL1 of (1, 0) = (0.5, 0), mean 0.25, same denominator.
    let v = scalar(&lambda_official(&l).unwrap());
    assert!((v - 0.25 / 10f32.sqrt()).abs() < 1e-6, "{v}");
    // Lambda_1 = (3, 1), Lambda_2 = (1, 1): official smoothL1(2) = 1.5, mean 0.75 / sqrt(20).
    let l = Tensor::new(&[[3f32, 1.0], [1.0, 1.0]], &DEV).unwrap();
    let v = scalar(&lambda_official(&l).unwrap());
    assert!((v - 0.75 / 20f32.sqrt()).abs() < 1e-6, "{v}");
}

#[test]
fn zero_init_is_uniform_frozen_curves_take_no_gradient_and_bad_inits_are_refused() {
    let grid = (3, 4);
    let make = |init: GpcaInit, trainable: bool| {
        let varmap = VarMap::new();
        let cfg = GpcaConfig {
            mode: GpcaMode::Learned,
            score: ScoreForm::Quadratic,
            learn_constant: false,
            gate_init: 1.0,
            tau_init: 1.0,
            init,
            trainable,
        };
        let vb = VarBuilder::from_varmap(&varmap, DType::F32, &DEV);
        (Gpca::new(&cfg, grid, vb).unwrap(), varmap)
    };
    // zero: every key of a query gets the same positional attention
    let (g, _) = make(GpcaInit::Zero, true);
    for row in positional(&g, grid) {
        assert!(row.iter().all(|p| (p - 1.0 / 12.0).abs() < 1e-6), "{row:?}");
    }
    // frozen: no gradient reaches the curve offsets; trainable: it does
    for (trainable, has_gradient) in [(false, false), (true, true)] {
        let (g, varmap) = make(GpcaInit::Rectilinear, trainable);
        let loss = g
            .positional_scores(grid, &DEV)
            .unwrap()
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        let coeffs = varmap.data().lock().unwrap()["coeffs"].clone();
        assert_eq!(grads.get(coeffs.as_tensor()).is_some(), has_gradient);
    }
    // the curve init replaces the offsets so that v equals the given curves
    let (g, _) = make(GpcaInit::Calibrated, true);
    let curves = vec![Some([1.0, 0.5, -0.5, 0.25, 0.0, 2.0]); 12];
    let (name, value) = g.curve_init(&curves, &DEV).unwrap().unwrap();
    assert_eq!(name, "coeffs");
    assert_eq!(
        value.to_vec2::<f32>().unwrap()[0],
        vec![0.5, -0.5, 0.25, 0.0, 1.0]
    );
    // a calibrated conic needs the learned constant; init applies to learned curves only
    let mut cfg = chi_model::presets::micro();
    cfg.gpca.score = ScoreForm::Conic;
    cfg.gpca.init = GpcaInit::Calibrated;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("learn_constant"), "{err}");
    cfg.gpca.mode = GpcaMode::Rectilinear;
    let err = cfg.validate().unwrap_err().to_string();
    assert!(err.contains("mode = \"learned\""), "{err}");
}
