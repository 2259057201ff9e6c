//! Logging chi to the Rerun viewer (0.36): datasets (images, ground-truth depth, masks, the rig
//! in 3D, the scene mesh), ChiTransformer attention maps and learned versus analytic epipolar
//! curves, training curves and validation images ([`RerunTrainLog`]), with blueprints that lay
//! them out. The only library crate that links `rerun`, and it only logs: models run in
//! chi-train (`chi_train::inspect`), whose traces this crate turns into entities.
//!
//! Entity paths are listed in `docs/rerun.md`. The world is the glTF world (y up); cameras are
//! OpenCV (x right, y down, z forward). 2D positions are logged in Rerun's image coordinates, in
//! which pixel (i, j) covers `[i, i + 1] x [j, j + 1]`: chi's (OpenCV) pixel centre `(i, j)` is
//! Rerun's `(i + 0.5, j + 0.5)` (see [`to_rerun_px`]).

mod attention;
mod curves;
mod dataset;
mod inspect;
mod target;
mod training;

pub use attention::{
    attention_blueprint, attention_entity, epipolar_entity, log_attention, QueryToken,
};
pub use chi_dataset::turbo;
pub use curves::{learned_curve_segments, marching_zero_set, Segment};
pub use dataset::{
    dataset_blueprint, log_dataset, log_frame, log_rig, log_scene, send_blueprint,
    DatasetLogOptions, FRAME_TIMELINE,
};
pub use inspect::log_inspection;
pub use target::{Recording, RerunTarget};
pub use training::RerunTrainLog;

pub use rerun;

/// Everything that can go wrong while logging.
#[derive(Debug, thiserror::Error)]
pub enum RerunError {
    /// A `--rerun` value that is not `off`, `save[=PATH]`, `connect[=URL]` or `spawn`.
    #[error("--rerun '{given}': {problem}")]
    Target {
        /// The value given.
        given: String,
        /// What is wrong with it.
        problem: String,
    },
    /// The recording stream could not be opened.
    #[error("cannot open the Rerun recording ({target}): {source}")]
    Open {
        /// The target, in `--rerun` form.
        target: String,
        /// Why.
        source: rerun::RecordingStreamError,
    },
    /// Logging failed.
    #[error("logging {entity}: {source}")]
    Log {
        /// The entity path.
        entity: String,
        /// Why.
        source: rerun::RecordingStreamError,
    },
    /// Flushing the stream failed.
    #[error("flushing the Rerun recording: {0}")]
    Flush(String),
    /// A file could not be written or renamed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: std::path::PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// The dataset could not be read.
    #[error(transparent)]
    Dataset(#[from] chi_dataset::DatasetError),
    /// The scene could not be loaded.
    #[error(transparent)]
    Scene(#[from] chi_scene::SceneError),
    /// The model could not be built, loaded or run.
    #[error(transparent)]
    Model(#[from] chi_model::ModelError),
    /// A tensor of the introspection output had an unexpected shape or type.
    #[error("introspection output: {0}")]
    Tensor(#[from] candle_core::Error),
    /// Inconsistent inputs (e.g. a query outside the token grid).
    #[error("{0}")]
    Input(String),
}

/// Logs `value` at `entity`, naming the entity in the error.
pub(crate) fn log(
    rec: &rerun::RecordingStream,
    entity: &str,
    value: &impl rerun::AsComponents,
) -> Result<(), RerunError> {
    rec.log(entity, value).map_err(|source| RerunError::Log {
        entity: entity.to_string(),
        source,
    })
}

/// Logs a static (timeless) `value` at `entity`.
pub(crate) fn log_static(
    rec: &rerun::RecordingStream,
    entity: &str,
    value: &impl rerun::AsComponents,
) -> Result<(), RerunError> {
    rec.log_static(entity, value)
        .map_err(|source| RerunError::Log {
            entity: entity.to_string(),
            source,
        })
}

/// chi (OpenCV) continuous pixel coordinates to Rerun's image coordinates (+0.5 px).
pub fn to_rerun_px(x: f64, y: f64) -> [f32; 2] {
    [(x + 0.5) as f32, (y + 0.5) as f32]
}
