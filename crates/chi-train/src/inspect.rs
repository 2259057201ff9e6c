//! The model run behind `chi inspect`: one dataset frame through a model, with the
//! attention traces of chosen query tokens (chi-rerun logs them).

use std::path::PathBuf;

use candle_core::{Device, Tensor};
use chi_dataset::{Dataset, DatasetError, FrameInfo};
use chi_geometry::curve_fit::fit_query_curve;
use chi_geometry::View;
use chi_model::{ChiConfig, ChiTransformer, Introspection, ModelError, Queries};

use crate::input_size::{check_size, InputSizeError};
use crate::rig_inputs::RigInputs;

/// Why an inspection could not run.
#[derive(Debug, thiserror::Error)]
pub enum InspectError {
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The model could not be built, loaded or run.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A tensor op failed.
    #[error("inspection tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// The dataset's images do not fit the model.
    #[error(transparent)]
    Size(#[from] InputSizeError),
    /// Inconsistent inputs (a frame the dataset lacks, a query outside the token grid).
    #[error("{0}")]
    Input(String),
}

/// Where the inspected model comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ModelSource {
    /// A checkpoint folder (`config.json` + `model.safetensors`).
    Checkpoint(PathBuf),
    /// A randomly initialised model of a preset (plumbing tests only: its attention means nothing).
    Preset(String),
}

/// Builds the model on the CPU.
pub fn load_model(source: &ModelSource) -> Result<(ChiConfig, ChiTransformer), ModelError> {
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

/// One frame through a model: the frame and the attention traces of its queries.
#[derive(Debug, Clone)]
pub struct FrameInspection {
    /// The dataset frame.
    pub frame: FrameInfo,
    /// The traces of the inspected queries.
    pub intro: Introspection,
    /// Per query, its calibrated curve: the coefficients `v` its analytic epipolar curve fits
    /// in the model's form ([`crate::curve_init::curve_form`]; what `gpca.init = "calibrated"`
    /// or `"calibrated_segment"` starts from), `None` outside the image (and for every query
    /// of a monocular model).
    pub calibrated: Vec<Option<[f64; 6]>>,
}

/// Runs `model` on frame `frame_index` of `dataset` (master and reference: its selected pair;
/// fisheye keys outside the image circle masked, [`crate::key_mask`]) and returns the
/// attention traces of the `queries` (token-grid `(row, column)`). The images must be a
/// multiple of the model's input size multiple.
pub fn inspect_frame(
    model: &ChiTransformer,
    dataset: &Dataset,
    frame_index: usize,
    queries: &[(usize, usize)],
) -> Result<FrameInspection, InspectError> {
    let cfg = model.config();
    let rig = crate::pair_grid::on_master_grid(&dataset.rig);
    let cam = rig.camera;
    let (w, h) = (cam.width as usize, cam.height as usize);
    check_size(&dataset.dir, w, h, cfg.input_multiple())?;
    let frame = dataset.frame(frame_index).ok_or_else(|| {
        InspectError::Input(format!(
            "{}: the dataset has no frame {frame_index}",
            dataset.dir.display()
        ))
    })?;
    let patch = cfg.patch_size();
    let grid = (h / patch, w / patch);
    if let Some((row, col)) = queries.iter().find(|q| q.0 >= grid.0 || q.1 >= grid.1) {
        return Err(InspectError::Input(format!(
            "query ({row},{col}) is outside the {}x{} token grid (rows x columns)",
            grid.0, grid.1
        )));
    }
    let image = |view: View| -> Result<Tensor, InspectError> {
        let data =
            crate::pair_grid::resample_view(dataset.read_view(frame, view)?, cam.width, cam.height);
        let rgb: Vec<f32> = data.rgb.iter().map(|&v| v as f32 / 255.0).collect();
        Ok(Tensor::from_vec(rgb, (h, w, 3), &Device::Cpu)?
            .permute((2, 0, 1))?
            .unsqueeze(0)?
            .contiguous()?)
    };
    let (master, reference) = (image(View::Master)?, image(View::Reference)?);
    let inputs = RigInputs::new(model, &rig, 1, &Device::Cpu)?;
    let opts = inputs.options(false);
    let tokens = Queries::Tokens(queries.iter().map(|q| q.0 * grid.1 + q.1).collect());
    let (_, intro) = model.introspect(&master, &reference, &opts, &tokens)?;
    let form = crate::curve_init::curve_form(cfg);
    let calibrated = queries
        .iter()
        .map(|&q| {
            cfg.stereo
                .then(|| fit_query_curve(&rig, patch, q, crate::curve_init::NEAR_M, form))
                .flatten()
                .map(|fit| fit.coefficients)
        })
        .collect();
    Ok(FrameInspection {
        frame: frame.clone(),
        intro,
        calibrated,
    })
}
