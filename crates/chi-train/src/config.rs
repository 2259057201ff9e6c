//! Training configuration: one TOML file (serde, unknown keys rejected), copied into the run.

use std::path::{Path, PathBuf};

use chi_model::ChiConfig;
use serde::{Deserialize, Serialize};

use crate::data::DataConfig;
use crate::losses::LossConfig;
use crate::optim::OptimConfig;

/// Which network: a preset plus overrides of any of its fields.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelSpec {
    /// A preset's name (`chi_model::presets::PRESET_NAMES`).
    pub preset: String,
    /// Fields of the preset's `ChiConfig` to replace, as nested tables (e.g. `gpca.mode = "linear"`).
    #[serde(default)]
    pub overrides: toml::Table,
    /// A checkpoint folder whose variables initialise the model where name and shape match,
    /// the rest keeping their seeded initialisation: the monocular pre-training stage (a
    /// `stereo = false` run) followed by stereo training. Ignored on `--resume`.
    #[serde(default)]
    pub init_from: Option<PathBuf>,
}

/// Length and bookkeeping of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Optimiser steps.
    pub steps: usize,
    /// Write a checkpoint every this many steps (and at the end).
    pub checkpoint_every: usize,
    /// Append the loss terms to `log.jsonl` every this many steps.
    pub log_every: usize,
    /// Evaluate on up to `val_frames` validation frames every this many steps (0 = only at the end).
    pub val_every: usize,
    /// Validation frames per evaluation.
    pub val_frames: usize,
    /// Folder that holds run folders.
    pub runs_dir: PathBuf,
    /// Split every training batch into this many slices (as equal as possible, in order), each
    /// trained forward and backward on its own thread (with a pool of its own, the `--threads`
    /// shared out between the slices), with one Adam update on their gradients weighted by the
    /// slices' pair counts (1 = off, the whole batch on one thread). Use with `chi --threads
    /// 1`: candle's kernels then stay serial inside each slice, the level at which a second
    /// core pays (docs/performance.md, "Why the second thread does not pay").
    /// Masked means are taken per slice, so a split step is close to, not equal to, the whole
    /// batch's.
    pub data_parallel: usize,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            steps: 100,
            checkpoint_every: 50,
            log_every: 1,
            val_every: 0,
            val_frames: 8,
            runs_dir: PathBuf::from("runs"),
            data_parallel: 1,
        }
    }
}

/// A whole training configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Run name: the run folder is `<runs_dir>/<name>`.
    pub name: String,
    /// Seed of initialisation, data order and augmentation.
    #[serde(default)]
    pub seed: u64,
    /// The network.
    pub model: ModelSpec,
    /// Datasets and augmentation.
    pub data: DataConfig,
    /// Loss weights and variants.
    #[serde(default)]
    pub loss: LossConfig,
    /// Optimiser.
    #[serde(default)]
    pub optim: OptimConfig,
    /// Run length and bookkeeping.
    #[serde(default)]
    pub run: RunConfig,
}

/// Why a configuration is unusable.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file could not be read.
    #[error("{path}: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// TOML syntax, an unknown key or a wrong type (the message names the key and line).
    #[error("{path}: {source}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's message.
        source: toml::de::Error,
    },
    /// An override names a field the model config does not have, or has the wrong type.
    #[error("model.overrides.{key}: {problem}")]
    Override {
        /// Dotted key.
        key: String,
        /// What is wrong.
        problem: String,
    },
    /// A field whose value cannot train (zero steps, a learning rate that is not a positive
    /// finite number, ...).
    #[error("{field} = {value}: {problem}")]
    Invalid {
        /// Dotted key, e.g. `optim.lr_rest`.
        field: &'static str,
        /// The value given.
        value: String,
        /// What is required.
        problem: &'static str,
    },
    /// The preset is unknown or the resulting model config is invalid.
    #[error(transparent)]
    Model(#[from] chi_model::ModelError),
}

/// Replaces fields of `base` by `over`, failing on keys `base` lacks.
fn merge(
    base: &mut serde_json::Value,
    over: &toml::Table,
    prefix: &str,
) -> Result<(), ConfigError> {
    for (key, value) in over {
        let path = if prefix.is_empty() {
            key.clone()
        } else {
            format!("{prefix}.{key}")
        };
        let slot = base.get_mut(key).ok_or_else(|| ConfigError::Override {
            key: path.clone(),
            problem: "no such field in the model config".into(),
        })?;
        match (value, slot.is_object()) {
            (toml::Value::Table(t), true) => merge(slot, t, &path)?,
            _ => {
                *slot = serde_json::to_value(value).map_err(|e| ConfigError::Override {
                    key: path,
                    problem: e.to_string(),
                })?
            }
        }
    }
    Ok(())
}

impl TrainConfig {
    /// Reads and checks a TOML file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.into(),
            source,
        })?;
        let cfg: Self = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.into(),
            source,
        })?;
        cfg.model_config()?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks the run, optimiser and loss fields that no type rules out; the error names the
    /// field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let positive = "must be a positive, finite number";
        let is_positive = |x: f64| x > 0.0 && x.is_finite();
        let (o, l) = (&self.optim, &self.loss);
        let learns = l.photometric_weight >= 0.0
            && l.photometric_weight.is_finite()
            && (l.photometric_weight > 0.0 || l.supervised > 0.0 || l.depth_hints > 0.0);
        let non_negative = |x: f64| x >= 0.0 && x.is_finite();
        let model = self.model_config().ok();
        let blends = model.as_ref().is_some_and(|m| m.blends_disparity());
        let blend_weight = |x: f64| non_negative(x) && (x == 0.0 || blends);
        let blend_only = "must be finite and >= 0, and 0 unless the model blends the disparity \
                          (disparity_to_head = true, disparity_head = \"blend\")";
        let sweeps = model.as_ref().is_some_and(|m| m.sweeps_correlation());
        let sweep_weight = |x: f64| non_negative(x) && (x == 0.0 || sweeps);
        let hint_sweep = blends
            && sweeps
            && model
                .as_ref()
                .is_some_and(|m| m.correlation.is_some_and(|c| c.levels >= 3));
        let hint_weight = |x: f64| non_negative(x) && (x == 0.0 || hint_sweep);
        let hint_only = "must be finite and >= 0, and 0 unless the model sweeps a correlation \
                         volume of at least 3 levels and blends the disparity (model.correlation, \
                         disparity_to_head = true, disparity_head = \"blend\")";
        let checks: [(&'static str, f64, bool, &'static str); 20] = [
            ("run.steps", self.run.steps as f64, self.run.steps >= 1, "must be at least 1"),
            ("optim.lr_embed", o.lr_embed, is_positive(o.lr_embed), positive),
            ("optim.lr_rest", o.lr_rest, is_positive(o.lr_rest), positive),
            ("optim.decay_factor", o.decay_factor, is_positive(o.decay_factor), positive),
            ("optim.eps", o.eps, is_positive(o.eps), positive),
            ("optim.beta1", o.beta1, (0.0..1.0).contains(&o.beta1), "must lie in [0, 1)"),
            ("optim.beta2", o.beta2, (0.0..1.0).contains(&o.beta2), "must lie in [0, 1)"),
            ("optim.ema", o.ema, (0.0..1.0).contains(&o.ema), "must lie in [0, 1) (0 = off)"),
            (
                "loss.photometric_weight",
                l.photometric_weight,
                learns,
                "must be finite and >= 0, and not 0 unless loss.supervised or loss.depth_hints is > 0 \
                 (the model's depth would have no target)",
            ),
            ("loss.supervised", l.supervised, non_negative(l.supervised), "must be finite and >= 0"),
            (
                "loss.correspondence",
                l.correspondence,
                non_negative(l.correspondence),
                "must be finite and >= 0",
            ),
            ("loss.confidence", l.confidence, blend_weight(l.confidence), blend_only),
            ("loss.stereo_supervised", l.stereo_supervised, blend_weight(l.stereo_supervised), blend_only),
            ("loss.stereo_photometric", l.stereo_photometric, blend_weight(l.stereo_photometric), blend_only),
            (
                "loss.sweep_photometric",
                l.sweep_photometric,
                sweep_weight(l.sweep_photometric),
                "must be finite and >= 0, and 0 unless the model sweeps a correlation volume \
                 (model.correlation with disparity_to_head = true)",
            ),
            ("loss.mono_hints", l.mono_hints, hint_weight(l.mono_hints), hint_only),
            ("loss.hint_confidence", l.hint_confidence, hint_weight(l.hint_confidence), hint_only),
            ("loss.depth_hints", l.depth_hints, hint_weight(l.depth_hints), hint_only),
            (
                "loss.stereo_depth_hints",
                l.stereo_depth_hints,
                hint_weight(l.stereo_depth_hints),
                hint_only,
            ),
            (
                "loss.reference_depth_hints",
                l.reference_depth_hints,
                hint_weight(l.reference_depth_hints),
                hint_only,
            ),
        ];
        if let Some((field, value, _, problem)) = checks.into_iter().find(|c| !c.2) {
            return Err(ConfigError::Invalid {
                field,
                value: value.to_string(),
                problem,
            });
        }
        if self.run.data_parallel == 0 || self.run.data_parallel > self.data.batch_size.max(1) {
            return Err(ConfigError::Invalid {
                field: "run.data_parallel",
                value: self.run.data_parallel.to_string(),
                problem: "must be at least 1 and at most data.batch_size (each slice of the \
                          batch needs a pair)",
            });
        }
        if self.data.crop_placement == crate::data::CropPlacement::Centre
            && self.data.crop.is_none()
        {
            return Err(ConfigError::Invalid {
                field: "data.crop_placement",
                value: "\"centre\"".into(),
                problem:
                    "needs data.crop (the window to place); set it or leave crop_placement out",
            });
        }
        if self.data.full_frames && (self.data.crop.is_none() || !l.uses_hints()) {
            return Err(ConfigError::Invalid {
                field: "data.full_frames",
                value: "true".into(),
                problem: "must be false unless data.crop is set and a stereo-hint weight is > 0 \
                          (loss.mono_hints, hint_confidence, depth_hints, stereo_depth_hints, \
                          reference_depth_hints): the whole frames serve only the hints",
            });
        }
        Ok(())
    }

    /// The model's config: the preset with the overrides applied, validated.
    pub fn model_config(&self) -> Result<ChiConfig, ConfigError> {
        let preset = chi_model::presets::preset(&self.model.preset)?;
        let mut value = serde_json::to_value(&preset).expect("ChiConfig serialises");
        merge(&mut value, &self.model.overrides, "")?;
        let cfg: ChiConfig = serde_json::from_value(value).map_err(|e| ConfigError::Override {
            key: "*".into(),
            problem: e.to_string(),
        })?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The run folder.
    pub fn run_dir(&self) -> PathBuf {
        self.run.runs_dir.join(&self.name)
    }
}
