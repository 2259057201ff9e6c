//! The training loop: seeded, deterministic, resumable, and stopped with a clear message on NaN.
//!
//! A run folder `<runs_dir>/<name>/` holds `config.toml` (the configuration used), `log.jsonl`
//! (loss terms per logged step), and the checkpoints `last/` and `best/` (lowest validation
//! AbsRel; `last` when there is no validation split), each with `config.json` and
//! `model.safetensors` (loadable by `chi_model::checkpoint::load`), `optimizer.safetensors` and
//! `state.json` (steps done, best validation AbsRel, and every validation with its curve
//! metrics, [`TrainState`]). A checkpoint is written to a temporary folder and renamed into
//! place.

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::backprop::GradStore;
use candle_core::Device;
use candle_nn::VarMap;
use chi_model::dcr_block::CaTrace;
use chi_model::ChiTransformer;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::config::{ConfigError, TrainConfig};
use crate::data::{Batch, DataError, StereoData};
use crate::losses::{compute, LossTerms};
use crate::optim::Adam;
use crate::reprojection::Reprojector;
use crate::rig_inputs::RigInputs;
use crate::step_times::{lap, StepTimes};

/// Loads the variables of checkpoint folder `dir` that `varmap` shares by name and shape
/// ([`chi_model::checkpoint::load_matching`]); fails naming the folder when none match.
pub fn init_from_checkpoint(
    varmap: &VarMap,
    dir: &Path,
    device: &Device,
) -> Result<chi_model::checkpoint::PartialLoad, TrainError> {
    let weights = dir.join("model.safetensors");
    if !weights.is_file() {
        return Err(TrainError::Run {
            path: weights,
            problem: "not found (model.init_from must be a checkpoint folder)".into(),
        });
    }
    let report = chi_model::checkpoint::load_matching(varmap, &weights, device)?;
    if report.loaded.is_empty() {
        return Err(TrainError::Run {
            path: weights,
            problem: "model.init_from shares no variable with this model".into(),
        });
    }
    log::info!(
        "{}: {} variables loaded, {} kept at their initialisation",
        dir.display(),
        report.loaded.len(),
        report.kept.len()
    );
    Ok(report)
}

/// Why training stopped.
#[derive(Debug, thiserror::Error)]
pub enum TrainError {
    /// The configuration is unusable.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// Data could not be read.
    #[error(transparent)]
    Data(#[from] DataError),
    /// A loss term or gradient became NaN or infinite.
    #[error("step {step}: {term} is not finite ({value}); training stopped, the last good checkpoint is {checkpoint}")]
    NonFinite {
        /// The step at which it happened.
        step: usize,
        /// Which loss term or variable's gradient.
        term: String,
        /// Its value.
        value: f32,
        /// Folder of the last checkpoint written.
        checkpoint: String,
    },
    /// `--resume` pointed at a run written with another configuration.
    #[error("{path}: the run was started with another configuration (first difference: {field}); resume with the same config")]
    ResumeMismatch {
        /// The run's config copy.
        path: PathBuf,
        /// First differing top-level key.
        field: String,
    },
    /// The run folder already holds a training and `--resume` was not given.
    #[error("{path} already holds a training (its last checkpoint is at step {step}); pass --resume to continue it, or give the run another name so that nothing is overwritten")]
    Exists {
        /// The run folder.
        path: PathBuf,
        /// Step of its `last` checkpoint (0: a log without a checkpoint).
        step: usize,
    },
    /// `--resume` on a run folder without any checkpoint to continue from.
    #[error("{path}: no checkpoint to resume from (`last/` is missing: the run stopped before its first checkpoint at step {first}); run the same command without --resume to start it again")]
    NoCheckpoint {
        /// The run folder.
        path: PathBuf,
        /// The step of the run's first checkpoint.
        first: usize,
    },
    /// Writing a checkpoint (or the log beside it) failed, e.g. on a full disk.
    #[error("step {step}: writing the checkpoint failed: {problem}; the last complete checkpoint is {kept}: free space (or fix the folder) and continue with --resume")]
    Checkpoint {
        /// The step whose checkpoint failed.
        step: usize,
        /// What failed, naming the file.
        problem: String,
        /// The last checkpoint written completely ("none yet" before the first).
        kept: String,
    },
    /// `gpca.init = "calibrated"` or `"calibrated_segment"` cannot be applied to this data.
    #[error("gpca.init = \"calibrated\" / \"calibrated_segment\": {0}")]
    Calibration(String),
    /// A file of the run folder could not be read or written.
    #[error("{path}: {problem}")]
    Run {
        /// The file or folder.
        path: PathBuf,
        /// What went wrong.
        problem: String,
    },
    /// Measuring the attention failed.
    #[error(transparent)]
    Focus(#[from] crate::focus::FocusError),
    /// A tensor operation failed.
    #[error(transparent)]
    Model(#[from] chi_model::ModelError),
    /// A tensor operation failed.
    #[error(transparent)]
    Tensor(#[from] candle_core::Error),
}

fn run_err(path: &Path, e: impl ToString) -> TrainError {
    TrainError::Run {
        path: path.into(),
        problem: e.to_string(),
    }
}

/// Progress saved with each checkpoint.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Steps completed.
    pub step: usize,
    /// Best validation AbsRel so far.
    pub best_abs_rel: Option<f64>,
    /// Every validation so far, in step order (since the first checkpoint written with this
    /// field: absent in older checkpoints, which resume with an empty history).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub validations: Vec<Validation>,
}

/// `blocks` with non-finite optional metrics (e.g. NaN from a diverged model) left out: JSON
/// has no infinity or NaN, and `null` reads back as absent anyway.
fn finite_curves(blocks: &crate::curve_metrics::BlockCurves) -> crate::curve_metrics::BlockCurves {
    let finite = |v: Option<f64>| v.filter(|v| v.is_finite());
    crate::curve_metrics::BlockCurves {
        positional_recall: finite(blocks.positional_recall),
        curve_error: finite(blocks.curve_error),
        matches_on_curve: finite(blocks.matches_on_curve),
        ..blocks.clone()
    }
}

/// One validation pass: the AbsRel on the validation frames and, for stereo models, the curve
/// metrics of every DCR block (so a run without Rerun keeps how its curves moved).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Validation {
    /// Steps completed when it ran.
    pub step: usize,
    /// Validation AbsRel.
    pub abs_rel: f64,
    /// Curve metrics per DCR block (empty for a monocular model).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub curves: Vec<crate::curve_metrics::BlockCurves>,
}

/// One line of `log.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogLine {
    /// Step index (0-based) whose loss this is.
    pub step: usize,
    /// Loss terms by name.
    pub terms: Vec<(String, f32)>,
    /// Learning rates (embedding, rest).
    pub lr: (f64, f64),
    /// Global gradient norm.
    pub grad_norm: f32,
}

/// Receives what training does (the Rerun logger implements it; the default does nothing).
pub trait TrainObserver {
    /// After every optimiser step.
    fn on_step(&mut self, _line: &LogLine) {}
    /// After a validation pass.
    fn on_validation(&mut self, _step: usize, _abs_rel: f64) {}
    /// At validation time, the first validation batch and its prediction.
    fn on_prediction(&mut self, _step: usize, _batch: &Batch, _output: &chi_model::ChiOutput) {}
    /// After every optimiser step, the model itself (e.g. to log per-layer parameters).
    fn on_model(&mut self, _step: usize, _model: &ChiTransformer) {}
    /// At validation time (stereo models), the curve metrics on the first validation frames.
    fn on_curves(&mut self, _step: usize, _blocks: &[crate::curve_metrics::BlockCurves]) {}
}

/// Validation frames the curve metrics are measured on during training.
pub const CURVE_FRAMES: usize = 4;

/// An observer that does nothing.
pub struct NoObserver;
impl TrainObserver for NoObserver {}

/// What a run did.
#[derive(Debug, Clone)]
pub struct TrainReport {
    /// The run folder.
    pub run_dir: PathBuf,
    /// Steps completed in total.
    pub steps: usize,
    /// Steps run by this call (fewer when resumed).
    pub steps_this_run: usize,
    /// Loss terms of every step run by this call.
    pub losses: Vec<LogLine>,
    /// Training throughput of this call, pairs per second.
    pub pairs_per_second: f64,
    /// The median time of each phase of this call's steps.
    pub step_times: StepTimes,
    /// Last validation AbsRel, if there is a validation split.
    pub val_abs_rel: Option<f64>,
}

/// The model on a batch, with the rig's key mask; `both_views` also predicts the reference
/// view's depth (training's loss needs it).
fn forward(
    model: &ChiTransformer,
    batch: &Batch,
    both_views: bool,
) -> Result<chi_model::ChiOutput, TrainError> {
    Ok(forward_traced(model, batch, both_views)?.0)
}

/// [`forward`] with the cross-attention traces.
fn forward_traced(
    model: &ChiTransformer,
    batch: &Batch,
    both_views: bool,
) -> Result<(chi_model::ChiOutput, Vec<CaTrace>), TrainError> {
    let inputs = RigInputs::new(
        model,
        &batch.rig,
        batch.master.dim(0)?,
        batch.master.device(),
    )?;
    Ok(model.forward_traced(&batch.master, &batch.reference, &inputs.options(both_views))?)
}

/// Forward pass and loss terms of one batch.
pub fn step_loss(
    model: &ChiTransformer,
    batch: &Batch,
    cfg: &TrainConfig,
) -> Result<(chi_model::ChiOutput, LossTerms), TrainError> {
    let (out, traces) = forward_traced(model, batch, true)?;
    let terms = loss_terms(model, batch, cfg, &out, &traces)?;
    Ok((out, terms))
}

/// The loss terms of a batch from the model's forward output and traces.
fn loss_terms(
    model: &ChiTransformer,
    batch: &Batch,
    cfg: &TrainConfig,
    out: &chi_model::ChiOutput,
    traces: &[CaTrace],
) -> Result<LossTerms, TrainError> {
    let rep = Reprojector::shared(&batch.rig, batch.master.device())?;
    Ok(compute(out, traces, batch, &rep, model, &cfg.loss)?)
}

/// One optimiser step on `batch`: loss, finiteness checks of every term and gradient, Adam.
/// `checkpoint` names the last good checkpoint for the error message. Returns the step's log
/// line and the time of its phases (no data wait: the caller's).
pub fn train_step(
    model: &ChiTransformer,
    opt: &mut Adam,
    batch: &Batch,
    cfg: &TrainConfig,
    step: usize,
    checkpoint: &str,
) -> Result<(LogLine, StepTimes), TrainError> {
    let (values, grads, mut times) = batch_gradients(model, opt, batch, cfg)?;
    let mut clock = Instant::now();
    let non_finite = |term: String, value: f32| TrainError::NonFinite {
        step,
        term,
        value,
        checkpoint: checkpoint.to_string(),
    };
    if let Some((name, v)) = values.iter().find(|(_, v)| !v.is_finite()) {
        return Err(non_finite(format!("loss term {name}"), *v));
    }
    if let Some(name) = opt.bad_gradients(&grads)?.first() {
        return Err(non_finite(format!("gradient of {name}"), f32::NAN));
    }
    let line = LogLine {
        step,
        terms: values.iter().map(|(n, v)| (n.to_string(), *v)).collect(),
        lr: opt.learning_rates(),
        grad_norm: opt.grad_norm(&grads)?,
    };
    opt.apply(&grads)?;
    times.update = lap(&mut clock);
    Ok((line, times))
}

/// Loss terms, gradients and the phase times (forward, loss, backward) of one batch: on this
/// thread, or with `run.data_parallel` > 1 over that many slices of it on as many threads,
/// the terms and gradients weighted by the slices' pair counts (summed in slice order, so the
/// step does not depend on thread timing) and the times those of the slowest slice.
fn batch_gradients(
    model: &ChiTransformer,
    opt: &Adam,
    batch: &Batch,
    cfg: &TrainConfig,
) -> Result<(Vec<(&'static str, f32)>, GradStore, StepTimes), TrainError> {
    let one = |slice: &Batch| -> Result<_, TrainError> {
        let mut clock = Instant::now();
        let (out, traces) = forward_traced(model, slice, true)?;
        let forward = lap(&mut clock);
        let terms = loss_terms(model, slice, cfg, &out, &traces)?;
        let values = terms.values()?;
        let loss = lap(&mut clock);
        let grads = terms.total.backward()?;
        let times = StepTimes {
            forward,
            loss,
            backward: lap(&mut clock),
            ..StepTimes::default()
        };
        Ok((values, grads, times))
    };
    if cfg.run.data_parallel <= 1 {
        return one(batch);
    }
    let slices = batch.split(cfg.run.data_parallel)?;
    // each slice's kernels in a pool of its own (the global pool's threads shared out), so
    // that their parallel loops run on the slice's thread instead of queueing for the global
    // pool's (with `chi --threads 1`, one for every slice)
    let threads = rayon::current_num_threads() / slices.len();
    let results: Vec<Result<_, TrainError>> = std::thread::scope(|s| {
        let handles: Vec<_> = slices
            .iter()
            .map(|b| s.spawn(|| chi_nn::runtime::in_own_pool(threads, "chi-slice", || one(b))))
            .collect();
        handles
            .into_iter()
            .map(|h| {
                h.join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            })
            .collect()
    });
    let pairs = batch.master.dim(0)? as f64;
    let mut values: Vec<(&'static str, f32)> = Vec::new();
    let mut parts = Vec::with_capacity(slices.len());
    let mut times = StepTimes::default();
    for (slice, result) in slices.iter().zip(results) {
        let (slice_values, grads, slice_times) = result?;
        let weight = slice.master.dim(0)? as f64 / pairs;
        if values.is_empty() {
            values = slice_values.iter().map(|&(n, _)| (n, 0.0)).collect();
        }
        for ((_, sum), (_, v)) in values.iter_mut().zip(&slice_values) {
            *sum += (weight * *v as f64) as f32;
        }
        parts.push((weight, grads));
        times = times.max(slice_times);
    }
    Ok((values, opt.weighted_gradients(parts)?, times))
}

/// Writes the checkpoint into `<run>/<name>` via a temporary folder.
fn publish(
    run: &Path,
    name: &str,
    cfg: &TrainConfig,
    varmap: &VarMap,
    opt: &Adam,
    state: &TrainState,
) -> Result<PathBuf, TrainError> {
    let tmp = run.join(format!(".{name}.tmp"));
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp).map_err(|e| run_err(&tmp, e))?;
    }
    chi_model::checkpoint::save(&tmp, &cfg.model_config()?, varmap)
        .map_err(|e| run_err(&tmp, e))?;
    let optimizer = tmp.join("optimizer.safetensors");
    opt.save(&optimizer).map_err(|e| run_err(&optimizer, e))?;
    let state_json = serde_json::to_vec_pretty(state).expect("state serialises");
    chi_dataset::write_atomic(&tmp.join("state.json"), &state_json)
        .map_err(|e| run_err(&tmp, e))?;
    let dst = run.join(name);
    let old = run.join(format!(".{name}.old"));
    if dst.exists() {
        if old.exists() {
            std::fs::remove_dir_all(&old).map_err(|e| run_err(&old, e))?;
        }
        std::fs::rename(&dst, &old).map_err(|e| run_err(&dst, e))?;
    }
    std::fs::rename(&tmp, &dst).map_err(|e| run_err(&dst, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| run_err(&old, e))?;
    }
    Ok(dst)
}

/// Whether a checkpoint folder was written to the end ([`publish`] writes `state.json` last).
fn is_complete(dir: &Path) -> bool {
    [
        "config.json",
        "model.safetensors",
        "optimizer.safetensors",
        "state.json",
    ]
    .iter()
    .all(|f| dir.join(f).is_file())
}

/// Puts back `<run>/<name>` after a crash inside [`publish`]: between its two renames the
/// new copy is complete in `.<name>.tmp` and the previous one in `.<name>.old`. Returns
/// whether `<name>` exists afterwards.
fn recover(run: &Path, name: &str) -> Result<bool, TrainError> {
    let dst = run.join(name);
    if dst.exists() {
        return Ok(true);
    }
    let (tmp, old) = (
        run.join(format!(".{name}.tmp")),
        run.join(format!(".{name}.old")),
    );
    // `old` exists only once `tmp` was complete: then `tmp` is the newer copy.
    let source = if old.exists() && is_complete(&tmp) {
        tmp
    } else if is_complete(&old) {
        old.clone()
    } else {
        return Ok(false);
    };
    log::warn!(
        "{}: recovered from {} (the run stopped while publishing it)",
        dst.display(),
        source.display()
    );
    std::fs::rename(&source, &dst).map_err(|e| run_err(&dst, e))?;
    if old.exists() {
        std::fs::remove_dir_all(&old).map_err(|e| run_err(&old, e))?;
    }
    Ok(true)
}

/// Mean validation AbsRel (no median scaling) over up to `frames` validation frames.
fn validate(
    model: &ChiTransformer,
    val: &StereoData,
    device: &Device,
    frames: usize,
    cap: f32,
    observer: &mut dyn TrainObserver,
    step: usize,
) -> Result<f64, TrainError> {
    let count = frames.min(val.len());
    let mut sum = 0.0;
    for start in 0..count {
        let batch = val.eval_batch(start, 1, device)?;
        let out = forward(model, &batch, false)?;
        if start == 0 {
            observer.on_prediction(step, &batch, &out);
        }
        let pred: Vec<f32> = out.master_depth.flatten_all()?.to_vec1()?;
        let gt: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        let valid = crate::data::mask_flags(&batch.gt_valid)?;
        sum += crate::metrics::depth_metrics(&pred, &gt, &valid, cap, false).abs_rel;
    }
    Ok(sum / count.max(1) as f64)
}

/// The weights a run seeded `seed` starts from on data of `rig`: the seeded initialisation, with
/// the learned curves at the rig's calibrated curves (`gpca.init = "calibrated"`) and the
/// blend's stereo scale at the rig's `f B` (`disparity_head = "blend"`). The untrained
/// reference rows of `chi eval` and `chi focus` use the same.
pub fn initial_model(
    cfg: &chi_model::ChiConfig,
    seed: u64,
    rig: &chi_geometry::StereoRig,
    device: &Device,
) -> Result<(ChiTransformer, candle_nn::VarMap), TrainError> {
    let (model, varmap) = chi_model::init::seeded_model(cfg, seed, device)?;
    crate::curve_init::apply_calibrated(&model, &varmap, rig, device)?;
    crate::stereo_scale_init::apply_stereo_scale(cfg, &varmap, rig)?;
    Ok((model, varmap))
}

/// Batches prepared ahead of the step that trains ([`crate::prefetch`]).
const PREFETCH_DEPTH: usize = 2;

/// Trains (or resumes) the run described by `cfg`, advancing `progress` once per step.
/// With `resume`, the run folder must hold the same configuration (only `run.steps` may grow);
/// training continues from its `last` checkpoint with identical optimiser state and data order;
/// the batches of the next steps are read on a second thread meanwhile ([`crate::prefetch`]).
pub fn train(
    cfg: &TrainConfig,
    resume: bool,
    device: &Device,
    progress: &ProgressBar,
    observer: &mut dyn TrainObserver,
) -> Result<TrainReport, TrainError> {
    let device = device.clone();
    cfg.validate()?;
    let run = cfg.run_dir();
    if !resume && (run.join("last").exists() || run.join("log.jsonl").exists()) {
        let step = std::fs::read(run.join("last").join("state.json"))
            .ok()
            .and_then(|b| serde_json::from_slice::<TrainState>(&b).ok())
            .map_or(0, |s| s.step);
        return Err(TrainError::Exists { path: run, step });
    }
    std::fs::create_dir_all(&run).map_err(|e| run_err(&run, e))?;
    if resume {
        recover(&run, "best")?;
        if !recover(&run, "last")? {
            return Err(TrainError::NoCheckpoint {
                path: run,
                first: cfg.run.checkpoint_every.max(1).min(cfg.run.steps),
            });
        }
    }
    crate::data::check_split(&cfg.data)?;
    let train_data = StereoData::open_pair(&cfg.data.train, cfg.data.pair.as_ref())?;
    let val_data = if cfg.data.val.is_empty() {
        None
    } else {
        Some(StereoData::open_pair(
            &cfg.data.val,
            cfg.data.pair.as_ref(),
        )?)
    };
    let config_copy = run.join("config.toml");
    let text = toml::to_string_pretty(cfg).map_err(|e| run_err(&config_copy, e))?;
    if resume {
        let mut old = TrainConfig::load(&config_copy)?;
        // A resumed run may be extended: only the step count may change.
        old.run.steps = cfg.run.steps;
        if &old != cfg {
            let (a, b) = (
                serde_json::to_value(&old).unwrap_or_default(),
                serde_json::to_value(cfg).unwrap_or_default(),
            );
            let field = a
                .as_object()
                .and_then(|o| {
                    o.iter()
                        .find(|(k, v)| b.get(k.as_str()) != Some(v))
                        .map(|(k, _)| k.clone())
                })
                .unwrap_or_default();
            return Err(TrainError::ResumeMismatch {
                path: config_copy,
                field,
            });
        }
    }
    chi_dataset::write_atomic(&config_copy, text.as_bytes())
        .map_err(|e| run_err(&config_copy, e))?;
    let model_cfg = cfg.model_config()?;
    let (model, varmap) = initial_model(&model_cfg, cfg.seed, train_data.rig(), &device)?;
    let mut opt = Adam::new(&varmap, cfg.optim.clone())?;
    let mut state = TrainState {
        step: 0,
        best_abs_rel: None,
        validations: Vec::new(),
    };
    let last = run.join("last");
    if let (false, Some(dir)) = (resume, &cfg.model.init_from) {
        init_from_checkpoint(&varmap, dir, &device)?;
    }
    if resume {
        chi_model::checkpoint::load_into(&varmap, &last.join("model.safetensors"), &device)?;
        opt.load(&last.join("optimizer.safetensors"), &device)?;
        let state_path = last.join("state.json");
        let bytes = std::fs::read(&state_path).map_err(|e| run_err(&state_path, e))?;
        state = serde_json::from_slice(&bytes).map_err(|e| run_err(&state_path, e))?;
    }
    let log_path = run.join("log.jsonl");
    let mut log: Vec<LogLine> = if resume {
        read_log(&log_path)?
            .into_iter()
            .filter(|l| l.step < state.step)
            .collect()
    } else {
        Vec::new()
    };
    let first_new = log.len();
    progress.set_length(cfg.run.steps as u64);
    progress.set_position(state.step as u64);
    let mut checkpoint = if resume {
        last.display().to_string()
    } else {
        "none yet".to_string()
    };
    let start = Instant::now();
    let start_step = state.step;
    let mut val_abs_rel = None;
    let steps = state.step..cfg.run.steps;
    let produce = |step| -> Result<Batch, TrainError> {
        Ok(train_data.train_batch(&cfg.data, cfg.seed, step, &device)?)
    };
    let mut step_times = Vec::with_capacity(steps.len());
    // since the end of the previous step's training work: the wait for this step's batch
    let mut since_last = Instant::now();
    crate::prefetch::pipelined(steps, PREFETCH_DEPTH, produce, |step, batch| {
        let data_wait = lap(&mut since_last);
        let (line, times) = train_step(&model, &mut opt, &batch, cfg, step, &checkpoint)?;
        step_times.push(StepTimes { data_wait, ..times });
        state.step = step + 1;
        observer.on_step(&line);
        observer.on_model(step, &model);
        let pairs = ((state.step - start_step) * cfg.data.batch_size) as f64
            / start.elapsed().as_secs_f64().max(1e-9);
        progress.set_message(format!("loss {:.4} {:.2} pairs/s", line.terms[0].1, pairs));
        progress.inc(1);
        log.push(line);
        let last_step = state.step == cfg.run.steps;
        let validate_now = val_data.is_some()
            && (last_step
                || (cfg.run.val_every > 0 && state.step.is_multiple_of(cfg.run.val_every)));
        let checkpoint_now =
            last_step || state.step.is_multiple_of(cfg.run.checkpoint_every.max(1));
        if !(validate_now || checkpoint_now) {
            since_last = Instant::now();
            return Ok(());
        }
        // validation and checkpoints see the moving average of the weights (optim.ema)
        opt.swap_average()?;
        let outcome = (|| -> Result<(), TrainError> {
            if validate_now {
                let abs_rel = validate(
                    &model,
                    val_data.as_ref().expect("checked"),
                    &device,
                    cfg.run.val_frames,
                    80.0,
                    observer,
                    state.step,
                )?;
                observer.on_validation(state.step, abs_rel);
                let curves = if model.config().stereo {
                    let curves = crate::curve_metrics::curve_metrics(
                        &model,
                        val_data.as_ref().expect("checked"),
                        CURVE_FRAMES.min(cfg.run.val_frames.max(1)),
                        &device,
                        &ProgressBar::hidden(),
                    )?;
                    observer.on_curves(state.step, &curves);
                    curves
                } else {
                    Vec::new()
                };
                state.validations.push(Validation {
                    step: state.step,
                    abs_rel,
                    curves: curves.iter().map(finite_curves).collect(),
                });
                val_abs_rel = Some(abs_rel);
            }
            if checkpoint_now {
                let improved =
                    val_abs_rel.is_some_and(|v| state.best_abs_rel.is_none_or(|b| v < b));
                if improved {
                    state.best_abs_rel = val_abs_rel;
                }
                let saved = (|| {
                    write_log(&log_path, &log)?;
                    let last = publish(&run, "last", cfg, &varmap, &opt, &state)?;
                    if improved || (val_data.is_none() && last_step) {
                        publish(&run, "best", cfg, &varmap, &opt, &state)?;
                    }
                    Ok::<_, TrainError>(last.display().to_string())
                })();
                checkpoint = saved.map_err(|e| TrainError::Checkpoint {
                    step: state.step,
                    problem: e.to_string(),
                    kept: checkpoint.clone(),
                })?;
            }
            Ok(())
        })();
        opt.swap_average()?;
        since_last = Instant::now();
        outcome
    })?;
    let pairs_per_second = ((state.step - start_step) * cfg.data.batch_size) as f64
        / start.elapsed().as_secs_f64().max(1e-9);
    Ok(TrainReport {
        run_dir: run,
        steps: state.step,
        steps_this_run: state.step - start_step,
        losses: log[first_new..].to_vec(),
        pairs_per_second,
        step_times: StepTimes::median(&step_times),
        val_abs_rel,
    })
}

fn read_log(path: &Path) -> Result<Vec<LogLine>, TrainError> {
    if !path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(path).map_err(|e| run_err(path, e))?;
    text.lines()
        .map(|l| serde_json::from_str(l).map_err(|e| run_err(path, e)))
        .collect()
}

fn write_log(path: &Path, log: &[LogLine]) -> Result<(), TrainError> {
    let mut text = String::new();
    for line in log {
        text.push_str(&serde_json::to_string(line).expect("log line serialises"));
        text.push('\n');
    }
    chi_dataset::write_atomic(path, text.as_bytes()).map_err(|e| run_err(path, e))
}
