//! The DCR cross-attention can learn correspondence: on synthetic token pairs whose only
//! route to the loss is retrieving the reference token that matches each query, Adam training
//! of one `CrossAttention` (polarized attention, learned GPCA, heat, blend) drives the
//! attention from near uniform onto the matches. This separates "the implementation cannot
//! learn to match" from "a given training run did not" (docs/results.md, "Wide baseline").

use candle_core::{DType, Device, Tensor};
use candle_nn::{Optimizer, VarBuilder, VarMap};
use chi_model::dcr_block::CrossAttention;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const DIM: usize = 32;
/// Dimensions 0..8 identify a token in both views, 8..24 are independent noise per view,
/// 24..32 carry the payload: zero in the master, the token's payload in the reference.
const ID: std::ops::Range<usize> = 0..8;
const NOISE: std::ops::Range<usize> = 8..24;
const PAYLOAD: std::ops::Range<usize> = 24..32;
const TOKENS: usize = 16;
const BATCH: usize = 16;

fn normal(rng: &mut ChaCha8Rng) -> f32 {
    chi_model::init::standard_normal(rng) as f32
}

/// A batch of (master, reference, payload, shift): reference token `j` holds master position
/// `(j + shift) % TOKENS` (shift 1..=3 per pair), so query `i`'s match is `(i - shift) % TOKENS`.
fn pairs(rng: &mut ChaCha8Rng) -> (Tensor, Tensor, Tensor, Vec<usize>) {
    let n1 = TOKENS + 1;
    let mut master = vec![0f32; BATCH * n1 * DIM];
    let mut reference = master.clone();
    let mut payload = vec![0f32; BATCH * TOKENS * PAYLOAD.len()];
    let mut shifts = Vec::with_capacity(BATCH);
    for b in 0..BATCH {
        let shift = rng.gen_range(1..4);
        shifts.push(shift);
        let ids: Vec<f32> = (0..TOKENS * ID.len()).map(|_| normal(rng)).collect();
        let pays: Vec<f32> = (0..TOKENS * PAYLOAD.len()).map(|_| normal(rng)).collect();
        for i in 0..TOKENS {
            let at = (b * n1 + 1 + i) * DIM;
            let src = (i + shift) % TOKENS;
            for (k, d) in ID.enumerate() {
                master[at + d] = ids[i * ID.len() + k];
                reference[at + d] = ids[src * ID.len() + k];
            }
            for d in NOISE {
                master[at + d] = 2.0 * normal(rng);
                reference[at + d] = 2.0 * normal(rng);
            }
            for (k, d) in PAYLOAD.enumerate() {
                reference[at + d] = pays[src * PAYLOAD.len() + k];
                payload[(b * TOKENS + i) * PAYLOAD.len() + k] = pays[i * PAYLOAD.len() + k];
            }
        }
    }
    let dev = Device::Cpu;
    (
        Tensor::from_vec(master, (BATCH, n1, DIM), &dev).unwrap(),
        Tensor::from_vec(reference, (BATCH, n1, DIM), &dev).unwrap(),
        Tensor::from_vec(payload, (BATCH, TOKENS, PAYLOAD.len()), &dev).unwrap(),
        shifts,
    )
}

/// Mean combined attention (over modes) that the queries give their matches.
fn attention_at_match(combined: &Tensor, shifts: &[usize]) -> f32 {
    let a: Vec<f32> = combined
        .mean(1)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mut sum = 0.0;
    for (b, s) in shifts.iter().enumerate() {
        for i in 0..TOKENS {
            sum += a[(b * TOKENS + i) * TOKENS + (i + TOKENS - s) % TOKENS];
        }
    }
    sum / (shifts.len() * TOKENS) as f32
}

#[test]
fn cross_attention_learns_to_attend_to_the_matching_token() {
    let mut cfg = chi_model::presets::micro();
    cfg.dim = DIM;
    cfg.image_size = [8, 8 * TOKENS]; // patch 8: a 1 x 16 token grid
    let dev = Device::Cpu;
    let vm = VarMap::new();
    let ca = CrossAttention::new(
        &cfg,
        VarBuilder::from_varmap(&vm, DType::F32, &dev).pp("ca"),
    )
    .unwrap();
    if let Some((name, value)) = ca.polar().custom_init(&dev).unwrap() {
        vm.data().lock().unwrap()[&name].set(&value).unwrap();
    }
    let params = candle_nn::ParamsAdamW {
        lr: 3e-3,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut opt = candle_nn::AdamW::new(vm.all_vars(), params).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let uniform = 1.0 / TOKENS as f32;
    let mut history = Vec::new();
    for step in 0..=400 {
        let (master, reference, payload, shifts) = pairs(&mut rng);
        let (out, trace) = ca.forward(&master, &reference, (1, TOKENS), None).unwrap();
        let predicted = out
            .narrow(1, 1, TOKENS)
            .unwrap()
            .narrow(2, PAYLOAD.start, PAYLOAD.len());
        let loss = (predicted.unwrap() - &payload)
            .unwrap()
            .sqr()
            .unwrap()
            .mean_all()
            .unwrap();
        if step % 100 == 0 {
            let l = loss.to_scalar::<f32>().unwrap();
            history.push((step, l, attention_at_match(&trace.combined, &shifts)));
        }
        opt.backward_step(&loss).unwrap();
    }
    let (first, last) = (history[0], *history.last().unwrap());
    assert!(first.2 < 2.0 * uniform, "starts near uniform: {history:?}");
    // Measured 0.07 -> 0.477-0.486 at step 400 in 12 runs (the weights start unseeded; 1 and 2
    // threads), uniform 0.0625, loss 1.02 -> 0.25-0.26; 0.23 with the content-score gradient cut.
    assert!(
        last.2 > 5.0 * uniform,
        "attention moves onto the matches: {history:?}"
    );
    assert!(
        last.1 < 0.5 * first.1,
        "the payload is retrieved: {history:?}"
    );
}
