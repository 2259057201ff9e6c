//! Checkpoints: `model.safetensors` (every variable, f32) and `config.json` side by side.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use crate::config::ChiConfig;
use crate::error::{ModelError, Result};
use crate::model::ChiTransformer;

/// File name of the weights inside a checkpoint directory.
pub const WEIGHTS_FILE: &str = "model.safetensors";
/// File name of the config inside a checkpoint directory.
pub const CONFIG_FILE: &str = "config.json";

fn io_err(path: &Path, source: std::io::Error) -> ModelError {
    ModelError::Io {
        path: path.display().to_string(),
        source,
    }
}

/// Writes `config.json` and `model.safetensors` into `dir` (created if missing).
pub fn save(dir: &Path, cfg: &ChiConfig, varmap: &VarMap) -> Result<()> {
    std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
    let cfg_path = dir.join(CONFIG_FILE);
    let json = serde_json::to_string_pretty(cfg).map_err(|source| ModelError::Json {
        path: cfg_path.display().to_string(),
        source,
    })?;
    std::fs::write(&cfg_path, json).map_err(|e| io_err(&cfg_path, e))?;
    varmap.save(dir.join(WEIGHTS_FILE))?;
    Ok(())
}

/// Reads `config.json` of a checkpoint directory.
pub fn load_config(dir: &Path) -> Result<ChiConfig> {
    let path = dir.join(CONFIG_FILE);
    let text = std::fs::read_to_string(&path).map_err(|e| io_err(&path, e))?;
    serde_json::from_str(&text).map_err(|source| ModelError::Json {
        path: path.display().to_string(),
        source,
    })
}

/// What [`load_matching`] did, each list in sorted name order.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct PartialLoad {
    /// Variables set from the file.
    pub loaded: Vec<String>,
    /// Variables the file lacks, left at their current value (e.g. `dcr.{j}.ca.*` when a
    /// stereo model starts from a monocular checkpoint).
    pub kept: Vec<String>,
    /// Tensors of the file the model does not have (ignored).
    pub unused: Vec<String>,
}

/// Checks names and shapes of a safetensors file against `varmap` in sorted name order and,
/// when the check passes, copies the tensors. `strict`: every variable must be in the file
/// and nothing else; otherwise only a shape mismatch is an error. Nothing is modified when
/// the check fails.
fn copy_checked(
    varmap: &VarMap,
    weights: &Path,
    dev: &Device,
    strict: bool,
) -> Result<PartialLoad> {
    let file: HashMap<String, Tensor> =
        candle_core::safetensors::load(weights, dev).map_err(|source| ModelError::Read {
            path: weights.display().to_string(),
            source,
        })?;
    let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    let mut report = PartialLoad::default();
    for name in names {
        let var = &data[name];
        let Some(t) = file.get(name) else {
            if strict {
                return Err(ModelError::MissingTensor(name.clone()));
            }
            report.kept.push(name.clone());
            continue;
        };
        if t.dims() != var.dims() {
            return Err(ModelError::ShapeMismatch {
                name: name.clone(),
                expected: var.dims().to_vec(),
                found: t.dims().to_vec(),
            });
        }
        report.loaded.push(name.clone());
    }
    report.unused = file
        .keys()
        .filter(|k| !data.contains_key(*k))
        .cloned()
        .collect();
    report.unused.sort();
    if let (true, Some(name)) = (strict, report.unused.first()) {
        return Err(ModelError::UnexpectedTensor(name.clone()));
    }
    for name in &report.loaded {
        if let Some(index) = first_non_finite(&file[name])? {
            return Err(ModelError::NonFinite {
                path: weights.display().to_string(),
                name: name.clone(),
                index,
            });
        }
    }
    for name in &report.loaded {
        data[name].set(&file[name].to_dtype(data[name].dtype())?)?;
    }
    Ok(report)
}

/// The flat index of a tensor's first NaN or infinity, if any.
fn first_non_finite(t: &Tensor) -> Result<Option<usize>> {
    let values = t
        .to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?;
    Ok(values.iter().position(|v| !v.is_finite()))
}

/// Copies the tensors of a safetensors file into `varmap`, checking names and shapes first
/// in sorted name order: the error names the first missing or mismatching variable, an
/// extra tensor of the file, or the first tensor holding a NaN or infinity. Nothing is
/// modified when the check fails.
pub fn load_into(varmap: &VarMap, weights: &Path, dev: &Device) -> Result<()> {
    copy_checked(varmap, weights, dev, true).map(|_| ())
}

/// Partial load for warm starts: copies every tensor whose name the file and `varmap`
/// share, keeps variables the file lacks at their current (initial) value and ignores
/// tensors the model lacks. A shared name with another shape is still an error naming it
/// (first in sorted order), and then nothing is modified.
///
/// Monocular pre-training then stereo: train `presets::small_mono()`, build the stereo
/// model with `ChiTransformer::fresh(&presets::small(), ..)` and call this on the
/// monocular `model.safetensors`; the report's `kept` lists exactly the `dcr.{j}.ca.*`
/// cross-attention variables, which stay at their fresh initialisation.
pub fn load_matching(varmap: &VarMap, weights: &Path, dev: &Device) -> Result<PartialLoad> {
    copy_checked(varmap, weights, dev, false)
}

/// Loads a checkpoint directory: its config, a model built from it and the `VarMap`
/// holding the (bit-exact) weights.
pub fn load(dir: &Path, dev: &Device) -> Result<(ChiConfig, ChiTransformer, VarMap)> {
    let cfg = load_config(dir)?;
    let varmap = VarMap::new();
    let model = ChiTransformer::new(
        &cfg,
        VarBuilder::from_varmap(&varmap, candle_core::DType::F32, dev),
    )?;
    load_into(&varmap, &dir.join(WEIGHTS_FILE), dev)?;
    Ok((cfg, model, varmap))
}
