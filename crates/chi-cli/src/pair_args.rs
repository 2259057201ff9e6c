//! `--master` / `--reference` of the commands that read stereo pairs from a dataset (eval,
//! infer, focus, inspect): which two cameras of the dataset's rig are the pair.

use std::path::{Path, PathBuf};

use chi_dataset::{Dataset, DatasetError};
use chi_geometry::RigPair;
use chi_train::data::{DataError, StereoData};
use clap::Args;

/// The stereo pair of the dataset's rig.
#[derive(Args, Clone, Debug, Default)]
pub struct PairArgs {
    /// The rig camera whose depth is predicted, with --reference (any two cameras of the rig;
    /// lenses, intrinsics and sizes may differ, a reference of another size is read on the
    /// master's pixel grid; default: the rig's first pair, left/right for a stereo dataset).
    #[arg(long, value_name = "CAMERA", requires = "reference")]
    pub master: Option<String>,
    /// The rig camera of the second view, with --master.
    #[arg(long, value_name = "CAMERA", requires = "master")]
    pub reference: Option<String>,
}

impl PairArgs {
    /// The pair asked for, if any.
    pub fn pair(&self) -> Option<RigPair> {
        Some(RigPair {
            master: self.master.clone()?,
            reference: self.reference.clone()?,
        })
    }

    /// The dataset folders as a split of this pair.
    pub fn open_split(&self, dirs: &[PathBuf]) -> Result<StereoData, DataError> {
        StereoData::open_pair(dirs, self.pair().as_ref())
    }

    /// The dataset folder with this pair selected.
    pub fn open_dataset(&self, dir: &Path) -> Result<Dataset, DatasetError> {
        let dataset = Dataset::open(dir)?;
        match self.pair() {
            Some(p) => dataset.with_pair(&p.master, &p.reference),
            None => Ok(dataset),
        }
    }
}
