//! Evaluation of a model on a split against the exact ground truth.
//!
//! Every frame is run through [`ChiTransformer::forward_master_only`]'s path (with the fisheye
//! key mask, see [`crate::infer::predict_depth`]); the depth metrics are computed on the valid
//! ground-truth pixels (fisheye: inside the image circle, which `gt_valid` is) of the
//! quantity the model predicts ([`crate::data::target_depth`]: z-depth for pinhole, range for
//! fisheye), with and without median scaling, and D1 for rectified pinhole pairs on the
//! disparity `fx * baseline / z`. The report holds per-image metrics and their per-image
//! means (KITTI practice, see [`crate::metrics`]).
//!
//! Per-frame error maps (with an output folder): `errors/<dataset folder>/<frame>_abs_rel.exr`
//! (float32 |gt - pred| / gt of the clamped raw prediction, 0 where invalid) and a `.png`
//! beside it (turbo of abs-rel / `error_map_max`, black where invalid).

use std::path::{Path, PathBuf};

use candle_core::Device;
use chi_dataset::DatasetError;
use chi_model::decoder::head::StereoReadout;
use chi_model::ChiTransformer;
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};

use crate::data::{mask_flags, Batch, DataError, StereoData};
use crate::focus::{attention_focus, BlockFocus, FocusError};
use crate::infer::{colorize, folder_name, predict, InferError};
use crate::input_size::{check_data_size, InputSizeError};
use crate::metrics::{d1, depth_metrics, DepthMetrics, D1, MIN_DEPTH};

/// Evaluation settings.
#[derive(Debug, Clone)]
pub struct EvalConfig {
    /// Depth cap, metres: ground truth and predictions are clamped to [1e-3, cap] (default 80).
    pub cap: f32,
    /// Frames per forward pass (default 1).
    pub batch_size: usize,
    /// Abs-rel error drawn red in the error-map PNGs (default 0.5).
    pub error_map_max: f32,
    /// Where the model runs (default: the CPU).
    pub device: Device,
    /// Frames on which a stereo model's cross-attention is measured against the ground-truth
    /// correspondences (`chi focus`'s summary; default 64, 0: not measured).
    pub correspondence_frames: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            cap: 80.0,
            batch_size: 1,
            error_map_max: 0.5,
            device: Device::Cpu,
            correspondence_frames: 64,
        }
    }
}

/// Why an evaluation failed.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    /// An [`EvalConfig`] field is unusable.
    #[error("eval config `{field}`: {problem}")]
    Config {
        /// The field.
        field: &'static str,
        /// What is wrong.
        problem: String,
    },
    /// The dataset's images do not fit the model.
    #[error(transparent)]
    Size(#[from] InputSizeError),
    /// Running the model failed.
    #[error(transparent)]
    Infer(#[from] InferError),
    /// No frame had a valid ground-truth pixel: a metric of nothing would read as perfect.
    #[error("{datasets}: nothing to evaluate ({frames} frames, no pixel with valid ground truth in mask.png and the depth file); check the dataset with `chi dataset check`")]
    Nothing {
        /// The dataset folders, comma-separated.
        datasets: String,
        /// Frames read.
        frames: usize,
    },
    /// Measuring the cross-attention failed.
    #[error(transparent)]
    Focus(#[from] FocusError),
    /// Reading the split failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// Writing an output file failed (names the file).
    #[error(transparent)]
    File(#[from] DatasetError),
    /// A tensor operation failed.
    #[error("evaluation tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// The report could not be serialised.
    #[error("eval report json: {0}")]
    Json(#[from] serde_json::Error),
}

impl EvalError {
    /// [`EvalError::Nothing`] for `frames` frames of `data`'s folders.
    fn nothing(data: &StereoData, frames: usize) -> Self {
        EvalError::Nothing {
            datasets: data
                .dirs()
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            frames,
        }
    }
}

/// Metrics of one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameEval {
    /// Dataset folder.
    pub dataset: PathBuf,
    /// Frame id.
    pub frame: String,
    /// Metrics of the raw prediction.
    pub raw: DepthMetrics,
    /// Metrics after median scaling.
    pub median_scaled: DepthMetrics,
    /// D1 of the raw prediction (rectified pinhole rigs only).
    pub d1: Option<D1>,
}

/// The result of [`evaluate`]: per-image means and every frame's metrics.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Dataset folders evaluated.
    pub datasets: Vec<PathBuf>,
    /// Camera model of the rig (`pinhole`, `equidistant`, `kannala_brandt`).
    pub camera: String,
    /// The rig cameras evaluated as master and reference (absent in older reports).
    #[serde(default)]
    pub pair: Option<chi_geometry::RigPair>,
    /// The depth quantity evaluated: `z-depth` (pinhole) or `range` (fisheye).
    pub depth: String,
    /// Depth cap, metres.
    pub cap: f32,
    /// Frames evaluated.
    pub frames: usize,
    /// Per-image mean of the raw metrics.
    pub raw: DepthMetrics,
    /// Per-image mean of the median-scaled metrics.
    pub median_scaled: DepthMetrics,
    /// Per-image mean D1 (rectified pinhole rigs only).
    pub d1: Option<D1>,
    /// Whether the model uses the second view: per DCR block, its attention at the
    /// ground-truth matches against its own position and uniform attention, over the first
    /// [`EvalConfig::correspondence_frames`] frames ([`crate::focus::attention_focus`]);
    /// `None` for a monocular model, prediction files or when not measured.
    #[serde(default)]
    pub correspondence: Option<Correspondence>,
    /// Epipolar recall and curve error per DCR block on the same frames
    /// ([`crate::curve_metrics`]); stereo models only.
    #[serde(default)]
    pub curves: Option<Vec<crate::curve_metrics::BlockCurves>>,
    /// The blend's stereo-only depth (`disparity_head = "blend"`: `f B / disparity`, the
    /// [`chi_model::decoder::head::StereoReadout`]) scored like the depth, and its confidence;
    /// `None` for other models and prediction files.
    #[serde(default)]
    pub stereo_readout: Option<ReadoutEval>,
    /// Every frame.
    pub per_frame: Vec<FrameEval>,
}

/// The blend's two parts measured apart: its stereo-only depth and how much it was trusted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ReadoutEval {
    /// Per-image mean of the raw metrics of the stereo-only depth.
    pub raw: DepthMetrics,
    /// Per-image mean of its median-scaled metrics.
    pub median_scaled: DepthMetrics,
    /// Mean confidence `c` over the valid ground-truth pixels (1: the stereo depth alone).
    pub mean_confidence: f64,
}

/// The cross-attention measured against the ground-truth correspondences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Correspondence {
    /// Frames measured.
    pub frames: usize,
    /// One summary per DCR block.
    pub blocks: Vec<BlockFocus>,
}

/// `value` as a percentage with one decimal, or "n/a".
fn percent(value: Option<f64>) -> String {
    value.map_or_else(|| "n/a".into(), |v| format!("{:.1} %", 100.0 * v))
}

impl EvalReport {
    /// The summary as a markdown table (plus D1 and what was averaged).
    pub fn to_markdown(&self) -> String {
        let mut md = String::from("| | AbsRel | SqRel | RMSE | RMSE log | δ < 1.25 | δ < 1.25² | δ < 1.25³ |\n|---|---|---|---|---|---|---|---|\n");
        for (name, m) in [("raw", &self.raw), ("median-scaled", &self.median_scaled)] {
            md += &format!(
                "| {name} | {:.4} | {:.4} | {:.3} | {:.4} | {:.4} | {:.4} | {:.4} |\n",
                m.abs_rel, m.sq_rel, m.rmse, m.rmse_log, m.a1, m.a2, m.a3
            );
        }
        if let Some(d) = &self.d1 {
            let why = if d.bg.is_none() || d.fg.is_none() {
                "; n/a: no foreground.png in the dataset, or no such pixels"
            } else {
                ""
            };
            md += &format!(
                "\nD1-all {} (bg {}, fg {}{why})\n",
                percent(Some(d.all)),
                percent(d.bg),
                percent(d.fg)
            );
        }
        if let Some(r) = &self.stereo_readout {
            md += &format!(
                "\nThe blend's stereo-only depth: AbsRel {:.4} raw, {:.4} median-scaled, δ < 1.25 {:.4}; mean confidence {:.3}.\n",
                r.raw.abs_rel, r.median_scaled.abs_rel, r.raw.a1, r.mean_confidence
            );
        }
        if let Some(c) = &self.correspondence {
            md += &format!(
                "\nCross-attention at the ground-truth correspondences (first {} frames; `chi focus` has the per-token data):\n\n{}",
                c.frames,
                crate::focus::to_markdown(&c.blocks)
            );
        }
        if let Some(curves) = &self.curves {
            md += &format!(
                "\nCross-attention against the analytic epipolar curves (same frames; on the curve = within {} patch):\n\n{}",
                crate::curve_metrics::ON_CURVE_PATCHES,
                crate::curve_metrics::to_markdown(curves)
            );
        }
        md += &format!(
            "\n{} frames of {} ({} camera{}), {} capped at {} m; per-image means over frames (KITTI practice), {} valid pixels.\n",
            self.frames,
            self.datasets.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join(", "),
            self.camera,
            self.pair.as_ref().map_or(String::new(), |p| format!(", pair {}/{}", p.master, p.reference)),
            self.depth,
            self.cap,
            self.raw.pixels
        );
        md
    }

    /// Writes `eval.json` and `eval.md` into `dir` (created if missing), each atomically.
    pub fn write(&self, dir: &Path) -> Result<(), EvalError> {
        std::fs::create_dir_all(dir).map_err(DatasetError::io(dir))?;
        chi_dataset::write_atomic(&dir.join("eval.json"), &serde_json::to_vec_pretty(self)?)?;
        chi_dataset::write_atomic(&dir.join("eval.md"), self.to_markdown().as_bytes())?;
        Ok(())
    }
}

/// Writes one frame's abs-rel error map (EXR and PNG) under `out_dir/errors/`.
fn write_error_map(
    out_dir: &Path,
    frame: &(PathBuf, String),
    pred: &[f32],
    gt: &[f32],
    valid: &[bool],
    cfg: &EvalConfig,
    size: (u32, u32),
) -> Result<(), EvalError> {
    let clamp = |x: f32| x.max(MIN_DEPTH).min(cfg.cap);
    let err: Vec<f32> = pred
        .iter()
        .zip(gt)
        .zip(valid)
        .map(|((&p, &g), &v)| {
            if v {
                (clamp(g) - clamp(p)).abs() / clamp(g)
            } else {
                0.0
            }
        })
        .collect();
    let folder = out_dir.join("errors").join(folder_name(&frame.0));
    std::fs::create_dir_all(&folder).map_err(DatasetError::io(&folder))?;
    let exr = folder.join(format!("{}_abs_rel.exr", frame.1));
    chi_dataset::write_exr(&exr, &err, size.0, size.1)?;
    let rgb = colorize(&err, valid, |e| e / cfg.error_map_max);
    chi_dataset::write_png_rgb(&exr.with_extension("png"), &rgb, size.0, size.1)?;
    Ok(())
}

/// Evaluates `model` on every frame of `data` (see the module doc); with `out_dir`, writes
/// the per-frame error maps there. Advances `progress` per frame.
pub fn evaluate(
    model: &ChiTransformer,
    data: &StereoData,
    cfg: &EvalConfig,
    out_dir: Option<&Path>,
    progress: &ProgressBar,
) -> Result<EvalReport, EvalError> {
    check_config(cfg)?;
    check_data_size(model, data)?;
    // a blending model's stereo-only depth is scored in the same pass
    let mut readout = model.config().blends_disparity().then(ReadoutSums::default);
    let mut report = evaluate_with(data, cfg, out_dir, progress, &mut |batch| {
        let out = predict(model, &batch.master, &batch.reference, Some(&batch.rig))?;
        if let Some(sums) = readout.as_mut() {
            sums.add(batch, out.master_readout.as_ref(), cfg.cap)?;
        }
        Ok(out.master_depth.flatten_all()?.to_vec1()?)
    })?;
    report.stereo_readout = readout.map(ReadoutSums::finish);
    if model.config().stereo && cfg.correspondence_frames > 0 {
        let frames = cfg.correspondence_frames.min(data.len());
        let blocks = attention_focus(model, data, frames, &cfg.device, &ProgressBar::hidden())?;
        report.correspondence = Some(Correspondence {
            frames,
            blocks: blocks.into_iter().map(|(block, _)| block).collect(),
        });
        report.curves = Some(crate::curve_metrics::curve_metrics(
            model,
            data,
            frames,
            &cfg.device,
            &ProgressBar::hidden(),
        )?);
    }
    Ok(report)
}

/// Per-frame metrics of a blend's stereo-only depth and its confidence sum, gathered frame by
/// frame as [`evaluate`] runs (one forward pass for both).
#[derive(Default)]
struct ReadoutSums {
    raw: Vec<DepthMetrics>,
    median_scaled: Vec<DepthMetrics>,
    confidence: f64,
    pixels: usize,
}

impl ReadoutSums {
    /// Adds the frames of `batch` with their `readout` (the model's; an error if it has none).
    fn add(
        &mut self,
        batch: &Batch,
        readout: Option<&StereoReadout>,
        cap: f32,
    ) -> Result<(), EvalError> {
        let readout = readout.ok_or_else(|| EvalError::Config {
            field: "model",
            problem: "a blending model returned no stereo readout".into(),
        })?;
        let depth: Vec<f32> = readout.depth.flatten_all()?.to_vec1()?;
        let c: Vec<f32> = readout.confidence.flatten_all()?.to_vec1()?;
        let gt: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        let valid = mask_flags(&batch.gt_valid)?;
        for (c, _) in c.iter().zip(&valid).filter(|(_, &v)| v) {
            self.confidence += f64::from(*c);
            self.pixels += 1;
        }
        let hw = depth.len() / batch.frames.len().max(1);
        for b in 0..batch.frames.len() {
            let s = b * hw..(b + 1) * hw;
            let (pred, gt, valid) = (&depth[s.clone()], &gt[s.clone()], &valid[s]);
            self.raw.push(depth_metrics(pred, gt, valid, cap, false));
            self.median_scaled
                .push(depth_metrics(pred, gt, valid, cap, true));
        }
        Ok(())
    }

    /// The per-image means and the mean confidence.
    fn finish(self) -> ReadoutEval {
        ReadoutEval {
            raw: DepthMetrics::mean(&self.raw),
            median_scaled: DepthMetrics::mean(&self.median_scaled),
            mean_confidence: self.confidence / self.pixels.max(1) as f64,
        }
    }
}

/// Evaluates depth predictions made elsewhere (OpenCV SGBM, another network) exactly as
/// [`evaluate`] evaluates a model: one float32 EXR per frame, `predictions/<frame id>.exr`
/// (channel `Y`, metres, the dataset's depth kind, the dataset's image size). Every valid
/// ground-truth pixel is evaluated: a pixel without a prediction (0 or not finite) counts as
/// [`MIN_DEPTH`], so fill the holes of a sparse method first.
pub fn evaluate_predictions(
    predictions: &Path,
    data: &StereoData,
    cfg: &EvalConfig,
    out_dir: Option<&Path>,
    progress: &ProgressBar,
) -> Result<EvalReport, EvalError> {
    check_config(cfg)?;
    let cam = data.rig().camera;
    evaluate_with(data, cfg, out_dir, progress, &mut |batch| {
        let mut depth = Vec::new();
        for (_, id) in &batch.frames {
            let path = predictions.join(format!("{id}.exr"));
            let (values, w, h) = chi_dataset::read_exr(&path)?;
            if (w, h) != (cam.width, cam.height) {
                return Err(EvalError::Config {
                    field: "predictions",
                    problem: format!(
                        "{} is {w}x{h}, the dataset's frames are {}x{} (predict at the dataset's size)",
                        path.display(),
                        cam.width,
                        cam.height
                    ),
                });
            }
            depth.extend(values);
        }
        Ok(depth)
    })
}

/// The constant-median reference row: the median valid ground-truth depth of every frame of
/// `train` (the quantity its rig's models predict, [`crate::data::target_depth`]), the one
/// depth that predictor writes everywhere.
pub fn median_depth(train: &StereoData, device: &Device) -> Result<f32, EvalError> {
    let mut values = Vec::new();
    for start in 0..train.len() {
        let batch = train.eval_batch(start, 1, device)?;
        let gt: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        let valid = mask_flags(&batch.gt_valid)?;
        values.extend(gt.iter().zip(&valid).filter(|(_, &v)| v).map(|(&d, _)| d));
    }
    if values.is_empty() {
        return Err(EvalError::nothing(train, train.len()));
    }
    let mid = values.len() / 2;
    Ok(*values.select_nth_unstable_by(mid, f32::total_cmp).1)
}

/// Evaluates the prediction of `depth` metres at every pixel of every frame of `data`, as
/// [`evaluate`] evaluates a model: with [`median_depth`] of the training data, the
/// constant-median reference row any model must beat.
pub fn evaluate_constant(
    depth: f32,
    data: &StereoData,
    cfg: &EvalConfig,
    progress: &ProgressBar,
) -> Result<EvalReport, EvalError> {
    check_config(cfg)?;
    if !(depth > 0.0 && depth.is_finite()) {
        return Err(EvalError::Config {
            field: "constant depth",
            problem: format!("{depth} m must be finite and positive"),
        });
    }
    let cam = data.rig().camera;
    let hw = cam.width as usize * cam.height as usize;
    evaluate_with(data, cfg, None, progress, &mut |batch| {
        Ok(vec![depth; batch.frames.len() * hw])
    })
}

/// Errors unless `cfg` is usable.
fn check_config(cfg: &EvalConfig) -> Result<(), EvalError> {
    if !(cfg.cap > MIN_DEPTH && cfg.cap.is_finite()) {
        return Err(EvalError::Config {
            field: "cap",
            problem: format!("{} m must be finite and above {MIN_DEPTH} m", cfg.cap),
        });
    }
    if cfg.batch_size == 0 {
        return Err(EvalError::Config {
            field: "batch_size",
            problem: "must be at least 1".into(),
        });
    }
    if !(cfg.error_map_max > 0.0) {
        return Err(EvalError::Config {
            field: "error_map_max",
            problem: format!("{} must be positive", cfg.error_map_max),
        });
    }
    Ok(())
}

/// The per-frame loop of [`evaluate`] and [`evaluate_predictions`]: `predict` gives the
/// depth `(B H W)` of a batch's master views.
fn evaluate_with(
    data: &StereoData,
    cfg: &EvalConfig,
    out_dir: Option<&Path>,
    progress: &ProgressBar,
    predict: &mut dyn FnMut(&Batch) -> Result<Vec<f32>, EvalError>,
) -> Result<EvalReport, EvalError> {
    let rig = *data.rig();
    // D1 reads disparities: rectified pinhole pairs only
    let pinhole = rig.has_disparity();
    let fb = rig.focal_baseline() as f32;
    let disparity = |z: &[f32]| -> Vec<f32> { z.iter().map(|&z| fb / z).collect() };
    let size = (rig.camera.width, rig.camera.height);
    let hw = size.0 as usize * size.1 as usize;
    progress.set_length(data.len() as u64);
    let mut per_frame = Vec::with_capacity(data.len());
    for start in (0..data.len()).step_by(cfg.batch_size) {
        let batch = data.eval_batch(start, cfg.batch_size.min(data.len() - start), &cfg.device)?;
        let pred = predict(&batch)?;
        let gt: Vec<f32> = batch.gt_depth.flatten_all()?.to_vec1()?;
        let valid = mask_flags(&batch.gt_valid)?;
        let foreground = batch.gt_foreground.as_ref().map(mask_flags).transpose()?;
        for (b, frame) in batch.frames.iter().enumerate() {
            let s = b * hw..(b + 1) * hw;
            let fg = foreground.as_ref().map(|m| &m[s.clone()]);
            let (pred, gt, valid) = (&pred[s.clone()], &gt[s.clone()], &valid[s]);
            per_frame.push(FrameEval {
                dataset: frame.0.clone(),
                frame: frame.1.clone(),
                raw: depth_metrics(pred, gt, valid, cfg.cap, false),
                median_scaled: depth_metrics(pred, gt, valid, cfg.cap, true),
                d1: pinhole.then(|| d1(&disparity(pred), &disparity(gt), valid, fg)),
            });
            if let Some(out) = out_dir {
                write_error_map(out, frame, pred, gt, valid, cfg, size)?;
            }
            progress.inc(1);
        }
    }
    let images = |f: fn(&FrameEval) -> DepthMetrics| {
        DepthMetrics::mean(&per_frame.iter().map(f).collect::<Vec<_>>())
    };
    if images(|f| f.raw).pixels == 0 {
        return Err(EvalError::nothing(data, per_frame.len()));
    }
    Ok(EvalReport {
        datasets: data.dirs().into_iter().map(Path::to_path_buf).collect(),
        camera: rig.camera.projection.name().into(),
        pair: Some(data.pair().clone()),
        depth: rig.camera.projection.depth_kind().name().into(),
        cap: cfg.cap,
        frames: per_frame.len(),
        raw: images(|f| f.raw),
        median_scaled: images(|f| f.median_scaled),
        d1: pinhole.then(|| D1::mean(&per_frame.iter().filter_map(|f| f.d1).collect::<Vec<_>>())),
        correspondence: None,
        curves: None,
        stereo_readout: None,
        per_frame,
    })
}
