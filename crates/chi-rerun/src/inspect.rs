//! `chi inspect`: run a model on one dataset frame and log its attention for chosen queries.

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use chi_dataset::Dataset;
use chi_geometry::{Projection, View};
use chi_model::{ChiConfig, ChiTransformer, ForwardOptions, Introspection, Queries};

use crate::attention::{attention_blueprint, log_attention, QueryToken};
use crate::dataset::{log_frame, log_rig, send_blueprint, DatasetLogOptions, FRAME_TIMELINE};
use crate::RerunError;

/// Where the inspected model comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    /// A checkpoint folder (`config.json` + `model.safetensors`).
    Checkpoint(PathBuf),
    /// A randomly initialised model of a preset (plumbing tests only: its attention means nothing).
    Preset(String),
}

/// Builds the model on the CPU.
pub fn load_model(source: &ModelSource) -> Result<(ChiConfig, ChiTransformer), RerunError> {
    let dev = Device::Cpu;
    match source {
        ModelSource::Checkpoint(dir) => {
            let (cfg, model, _weights) = chi_model::checkpoint::load(dir, &dev)?;
            Ok((cfg, model))
        }
        ModelSource::Preset(name) => {
            let cfg = chi_model::presets::preset(name)?;
            let (model, _weights) = ChiTransformer::fresh(&cfg, &dev)?;
            Ok((cfg, model))
        }
    }
}

/// Runs `model` on frame `frame_index` of `dataset` (master = left, reference = right; fisheye
/// keys outside the image circle masked) and logs the frame, the attention of `queries` and
/// the curves, with the attention blueprint. The images must be a multiple of the model's
/// input size multiple.
pub fn log_inspection(
    rec: &rerun::RecordingStream,
    model: &ChiTransformer,
    dataset: &Dataset,
    frame_index: usize,
    queries: &[QueryToken],
) -> Result<Introspection, RerunError> {
    let cfg = model.config();
    let rig = dataset.manifest.rig;
    let cam = rig.camera;
    let m = cfg.input_multiple();
    let (w, h) = (cam.width as usize, cam.height as usize);
    if w % m != 0 || h % m != 0 {
        return Err(RerunError::Input(format!(
            "{}: images are {w}x{h}; the model needs multiples of {m} (render at such a size)",
            dataset.dir.display()
        )));
    }
    let frame = dataset
        .manifest
        .frames
        .iter()
        .find(|f| f.index == frame_index)
        .ok_or_else(|| {
            RerunError::Input(format!(
                "{}: the dataset has no frame {frame_index}",
                dataset.dir.display()
            ))
        })?;
    let patch = cfg.patch_size();
    let grid = (h / patch, w / patch);
    if let Some(q) = queries.iter().find(|q| q.row >= grid.0 || q.col >= grid.1) {
        return Err(RerunError::Input(format!(
            "query ({},{}) is outside the {}x{} token grid (rows x columns)",
            q.row, q.col, grid.0, grid.1
        )));
    }
    let image = |view: View| -> Result<Tensor, RerunError> {
        let data = dataset.read_view(frame, view)?;
        let rgb: Vec<f32> = data.rgb.iter().map(|&v| v as f32 / 255.0).collect();
        Ok(Tensor::from_vec(rgb, (h, w, 3), &Device::Cpu)?
            .permute((2, 0, 1))?
            .unsqueeze(0)?
            .contiguous()?)
    };
    let (master, reference) = (image(View::Master)?, image(View::Reference)?);
    let key_valid = match cam.projection {
        Projection::Pinhole => None,
        _ => {
            let k = cam.intrinsics;
            let radius = k.fx * cam.projection.radius(cam.max_theta);
            let centre = (k.cx + 0.5, k.cy + 0.5);
            Some(
                chi_model::tokens::circular_token_mask(grid, patch, centre, radius, &Device::Cpu)?
                    .unsqueeze(0)?,
            )
        }
    };
    let opts = ForwardOptions {
        key_valid: key_valid.as_ref(),
        both_views: false,
    };
    let tokens = Queries::Tokens(queries.iter().map(|q| q.index(grid.1)).collect());
    let (_, intro) = model.introspect(&master, &reference, &opts, &tokens)?;
    send_blueprint(rec, attention_blueprint(&rig, &intro))?;
    log_rig(rec, &rig)?;
    rec.set_time_sequence(FRAME_TIMELINE, frame.index as i64);
    log_frame(
        rec,
        dataset,
        frame,
        DatasetLogOptions::default().point_stride,
    )?;
    log_attention(rec, &intro, cfg, &rig)?;
    Ok(intro)
}
