//! The model a command measures: a checkpoint's trained weights, or (the untrained reference
//! row) its architecture with the initial weights of a seeded run.

use std::path::Path;

use anyhow::Context;
use candle_core::Device;
use chi_geometry::StereoRig;
use chi_model::ChiTransformer;

/// Loads the checkpoint in `dir`, or with `untrained = Some(seed)` builds its architecture with
/// the initial weights of a run seeded `seed` on data of `rig` (calibrated curves and stereo
/// scale included, [`chi_train::train::initial_model`]).
pub fn load_model(
    dir: &Path,
    untrained: Option<u64>,
    rig: &StereoRig,
    device: &Device,
) -> anyhow::Result<ChiTransformer> {
    let loading = || format!("loading checkpoint {}", dir.display());
    Ok(match untrained {
        Some(seed) => {
            let cfg = chi_model::checkpoint::load_config(dir).with_context(loading)?;
            chi_train::train::initial_model(&cfg, seed, rig, device)?.0
        }
        None => {
            chi_model::checkpoint::load(dir, device)
                .with_context(loading)?
                .1
        }
    })
}
