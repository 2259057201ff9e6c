//! Error type of the crate.

use thiserror::Error;

/// Everything that can go wrong when building, running or loading a ChiTransformer.
#[derive(Debug, Error)]
pub enum ModelError {
    /// A tensor operation failed inside candle.
    #[error("tensor operation failed: {0}")]
    Candle(#[from] candle_core::Error),
    /// The configuration is inconsistent; the message names the offending field.
    #[error("invalid config: {0}")]
    Config(String),
    /// An input tensor has the wrong rank, channel count or size.
    #[error("bad input `{name}`: {reason}")]
    Input {
        /// Name of the input (e.g. `master`).
        name: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A checkpoint tensor has a shape other than the model's.
    #[error("checkpoint tensor `{name}` has shape {found:?}, the model expects {expected:?}")]
    ShapeMismatch {
        /// Parameter name.
        name: String,
        /// Shape the model needs.
        expected: Vec<usize>,
        /// Shape stored in the checkpoint.
        found: Vec<usize>,
    },
    /// The model needs a tensor the checkpoint lacks.
    #[error("checkpoint lacks tensor `{0}`")]
    MissingTensor(String),
    /// The checkpoint holds a tensor the model does not have.
    #[error("checkpoint holds tensor `{0}` that the model does not have")]
    UnexpectedTensor(String),
    /// A checkpoint's weights file could not be read or is not safetensors.
    #[error("checkpoint weights `{path}` cannot be read ({source}); check the path, or use another checkpoint of the run")]
    Read {
        /// The file concerned.
        path: String,
        /// What candle reported.
        source: candle_core::Error,
    },
    /// A checkpoint tensor holds a NaN or an infinity (the training that wrote it diverged).
    #[error("checkpoint weights `{path}`: tensor `{name}` holds a non-finite value at element {index}; the training that wrote it diverged, use an earlier checkpoint")]
    NonFinite {
        /// The file concerned.
        path: String,
        /// The first such tensor in sorted name order.
        name: String,
        /// Flat index of its first non-finite element.
        index: usize,
    },
    /// Reading or writing a checkpoint file failed.
    #[error("i/o on `{path}`: {source}")]
    Io {
        /// The file concerned.
        path: String,
        /// The underlying error.
        source: std::io::Error,
    },
    /// The config JSON could not be (de)serialised.
    #[error("config json `{path}`: {source}")]
    Json {
        /// The file concerned.
        path: String,
        /// The underlying error.
        source: serde_json::Error,
    },
    /// No preset has this name.
    #[error("unknown preset `{0}` (known: {known})", known = crate::presets::PRESET_NAMES.join(", "))]
    UnknownPreset(String),
}

/// Result alias of the crate.
pub type Result<T> = std::result::Result<T, ModelError>;
