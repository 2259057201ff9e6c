//! Random-dot stereo: a synthetic set where each image alone holds no depth cue, so depth can
//! only come from the second view (Julesz's stereograms). The whole-model check that the
//! cross-attention can learn correspondences at all, in seconds on a CPU: the test
//! `tests/stereo_from_second_view.rs` and `cargo run --release -p chi-train --example
//! random_dot` (the ablations of docs/results.md) both use it.
//!
//! Images are `32 x 64`, 2 x 2 px dots; the top and bottom halves are fronto-parallel planes,
//! each with a disparity of one or two 8 px tokens (`left(x) = right(x - d)`), depth
//! `f B / d` with `f B = 16` (f = 32 px, B = 0.5 m: 2 m and 1 m).

use candle_core::{Device, Result, Tensor};
use chi_model::{presets, ChiConfig, ChiTransformer, ForwardOptions};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::correspondence::{correspondence_loss, soft_targets};
use crate::optim::{Adam, OptimConfig};
use crate::train::TrainError;

/// Image height.
pub const HEIGHT: usize = 32;
/// Image width.
pub const WIDTH: usize = 64;
/// Token size of the model the set is made for ([`config`]).
pub const PATCH: usize = 8;
/// Focal length times baseline: depth = `F_B / disparity`.
pub const F_B: f32 = 16.0;

/// A batch of random-dot pairs.
pub struct DotBatch {
    /// Master (left) images `(B, 3, H, W)` in [0, 1].
    pub master: Tensor,
    /// Reference (right) images.
    pub reference: Tensor,
    /// Depth `(B, 1, H, W)`.
    pub depth: Tensor,
    /// Disparity in pixels of the top and bottom halves of each pair.
    pub disparities: Vec<[usize; 2]>,
}

impl DotBatch {
    /// `n` pairs drawn from `rng`.
    pub fn draw(rng: &mut ChaCha8Rng, n: usize) -> Result<Self> {
        let (h, w) = (HEIGHT, WIDTH);
        let margin = 2 * PATCH;
        let wide = w + margin;
        let (mut left, mut right, mut depth) = (vec![], vec![], vec![]);
        let mut disparities = vec![];
        for _ in 0..n {
            let halves = [PATCH * rng.gen_range(1..=2), PATCH * rng.gen_range(1..=2)];
            let dots: Vec<f32> = (0..h * wide / 4).map(|_| rng.gen::<f32>()).collect();
            let dot = |y: usize, x: usize| dots[(y / 2) * (wide / 2) + x / 2];
            let (mut l, mut r, mut z) = (vec![0f32; h * w], vec![0f32; h * w], vec![0f32; h * w]);
            for y in 0..h {
                let d = halves[y * 2 / h];
                for x in 0..w {
                    r[y * w + x] = dot(y, x + margin);
                    l[y * w + x] = dot(y, x + margin - d);
                    z[y * w + x] = F_B / d as f32;
                }
            }
            for _ in 0..3 {
                left.extend_from_slice(&l);
                right.extend_from_slice(&r);
            }
            depth.extend(z);
            disparities.push(halves);
        }
        let dev = Device::Cpu;
        Ok(Self {
            master: Tensor::from_vec(left, (n, 3, h, w), &dev)?,
            reference: Tensor::from_vec(right, (n, 3, h, w), &dev)?,
            depth: Tensor::from_vec(depth, (n, 1, h, w), &dev)?,
            disparities,
        })
    }

    /// The match token of every query token with a match in the image: `(batch, query, key)`.
    pub fn matches(&self) -> Vec<(usize, usize, usize)> {
        let (rows, cols) = (HEIGHT / PATCH, WIDTH / PATCH);
        let mut out = vec![];
        for (b, halves) in self.disparities.iter().enumerate() {
            for row in 0..rows {
                let shift = halves[row * 2 / rows] / PATCH;
                for col in shift..cols {
                    let q = row * cols + col;
                    out.push((b, q, q - shift));
                }
            }
        }
        out
    }

    /// One-hot targets `(B, N, N)` of [`DotBatch::matches`] and their count, for
    /// [`correspondence_loss`].
    pub fn match_targets(&self) -> Result<(Tensor, usize)> {
        let n = (HEIGHT / PATCH) * (WIDTH / PATCH);
        let matches = self.matches().into_iter().map(|(b, q, k)| (b, q, k, 1.0));
        soft_targets(matches, self.disparities.len(), n, &Device::Cpu)
    }
}

/// The micro model at the set's image size, stereo or monocular.
pub fn config(stereo: bool) -> ChiConfig {
    ChiConfig {
        image_size: [HEIGHT, WIDTH],
        stereo,
        ..presets::micro()
    }
}

/// How to fit a model to random dots.
#[derive(Debug, Clone, Copy)]
pub struct DotTraining {
    /// Adam steps of 8 pairs.
    pub steps: usize,
    /// Learning rate of both groups.
    pub lr: f64,
    /// Weight of the correspondence loss next to the `|log depth error|` (0: depth alone).
    pub correspondence: f64,
    /// Seed of the weights and of the pairs.
    pub seed: u64,
}

/// Trains `cfg` from its seeded initialisation.
pub fn fit(
    cfg: &ChiConfig,
    training: &DotTraining,
) -> std::result::Result<ChiTransformer, TrainError> {
    let (model, varmap) = chi_model::init::seeded_model(cfg, training.seed, &Device::Cpu)?;
    let mut opt = Adam::new(
        &varmap,
        OptimConfig {
            lr_embed: training.lr,
            lr_rest: training.lr,
            ..OptimConfig::default()
        },
    )?;
    let mut rng = ChaCha8Rng::seed_from_u64(training.seed ^ 0x5eed);
    let opts = ForwardOptions {
        both_views: true,
        ..Default::default()
    };
    for _ in 0..training.steps {
        let batch = DotBatch::draw(&mut rng, 8)?;
        let (out, traces) = model.forward_traced(&batch.master, &batch.reference, &opts)?;
        let mut loss = (out.master_depth.log()? - batch.depth.log()?)?
            .abs()?
            .mean_all()?;
        if training.correspondence > 0.0 {
            let (targets, count) = batch.match_targets()?;
            let matches = correspondence_loss(&traces, &targets, count)?;
            loss = (loss + matches.affine(training.correspondence, 0.0)?)?;
        }
        opt.apply(&loss.backward()?)?;
    }
    Ok(model)
}

/// A fitted model on 64 held-out pairs.
#[derive(Debug, Clone, Copy)]
pub struct DotScore {
    /// Mean `|log pred - log gt|`.
    pub log_error: f32,
    /// The same of the best constant (the median log depth of the pairs).
    pub constant: f32,
    /// The last DCR block's mean attention at the match, at the own position, and the share
    /// of shifted queries preferring the match (stereo models only).
    pub attention: Option<(f32, f32, f32)>,
}

/// Scores a model on 64 pairs that no [`fit`] draws.
pub fn score(model: &ChiTransformer) -> std::result::Result<DotScore, TrainError> {
    let batch = DotBatch::draw(&mut ChaCha8Rng::seed_from_u64(u64::MAX), 64)?;
    let (out, traces) =
        model.forward_traced(&batch.master, &batch.reference, &ForwardOptions::default())?;
    let log_z = batch.depth.log()?;
    let log_error = (out.master_depth.log()? - &log_z)?
        .abs()?
        .mean_all()?
        .to_scalar::<f32>()?;
    let mut logs: Vec<f32> = log_z.flatten_all()?.to_vec1()?;
    logs.sort_by(f32::total_cmp);
    let median = logs[logs.len() / 2];
    let constant = logs.iter().map(|v| (v - median).abs()).sum::<f32>() / logs.len() as f32;
    let attention = match traces.last() {
        Some(t) => {
            let att: Vec<Vec<Vec<f32>>> = t.combined.mean(1)?.to_vec3()?;
            let matches = batch.matches();
            let (mut at_match, mut at_own, mut preferred) = (0.0, 0.0, 0.0);
            for &(b, q, key) in &matches {
                let (m, o) = (att[b][q][key], att[b][q][q]);
                at_match += m;
                at_own += o;
                preferred += f32::from(m > o);
            }
            let n = matches.len().max(1) as f32;
            Some((at_match / n, at_own / n, preferred / n))
        }
        None => None,
    };
    Ok(DotScore {
        log_error,
        constant,
        attention,
    })
}
