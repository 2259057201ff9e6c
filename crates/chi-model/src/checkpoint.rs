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

/// Copies the tensors of a safetensors file into `varmap`, checking names and shapes first
/// in sorted name order: the error names the first missing or mismatching variable, or an
/// extra tensor of the file. Nothing is modified when the check fails.
pub fn load_into(varmap: &VarMap, weights: &Path, dev: &Device) -> Result<()> {
    let file: HashMap<String, Tensor> = candle_core::safetensors::load(weights, dev)?;
    let data = varmap.data().lock().unwrap_or_else(|e| e.into_inner());
    let mut names: Vec<&String> = data.keys().collect();
    names.sort();
    for name in &names {
        let var = &data[*name];
        let t = file
            .get(*name)
            .ok_or_else(|| ModelError::MissingTensor((*name).clone()))?;
        if t.dims() != var.dims() {
            return Err(ModelError::ShapeMismatch {
                name: (*name).clone(),
                expected: var.dims().to_vec(),
                found: t.dims().to_vec(),
            });
        }
    }
    let mut extra: Vec<&String> = file.keys().filter(|k| !data.contains_key(*k)).collect();
    extra.sort();
    if let Some(name) = extra.first() {
        return Err(ModelError::UnexpectedTensor((*name).clone()));
    }
    for name in names {
        data[name].set(&file[name].to_dtype(data[name].dtype())?)?;
    }
    Ok(())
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
