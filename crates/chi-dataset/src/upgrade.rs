//! Rewriting a version-1 dataset's manifest and calibration as version 2, in place.

use std::path::Path;

use crate::writer::to_json;
use crate::{write_atomic, Calibration, DatasetError, WriterLock, FORMAT_VERSION};

/// Rewrites `dir/dataset.json` and `dir/calibration.json` of a version-1 dataset as version 2
/// ([`crate::migrate_v1`]; frames untouched), keeping the old files as `dataset.v1.json` and
/// `calibration.v1.json` (never overwritten: a run that stopped half-way is finished by the
/// next without losing them). Holds the folder's writer lock meanwhile. Returns false,
/// changing nothing, for a dataset that already is version 2.
pub fn upgrade(dir: &Path) -> Result<bool, DatasetError> {
    let _lock = WriterLock::acquire(dir)?;
    let manifest_path = dir.join("dataset.json");
    let old = std::fs::read(&manifest_path).map_err(DatasetError::io(&manifest_path))?;
    let manifest = crate::reader::read_manifest(&manifest_path)?;
    let version: serde_json::Value =
        serde_json::from_slice(&old).map_err(|source| DatasetError::Json {
            path: manifest_path.clone(),
            source,
        })?;
    if version["format_version"] == FORMAT_VERSION {
        return Ok(false);
    }
    let backup = |name: &str, bytes: &[u8]| -> Result<(), DatasetError> {
        let path = dir.join(name);
        if path.exists() {
            return Ok(());
        }
        write_atomic(&path, bytes)
    };
    backup("dataset.v1.json", &old)?;
    let calibration_path = dir.join("calibration.json");
    if calibration_path.exists() {
        let bytes =
            std::fs::read(&calibration_path).map_err(DatasetError::io(&calibration_path))?;
        backup("calibration.v1.json", &bytes)?;
    }
    write_atomic(&calibration_path, &to_json(&Calibration::of(&manifest.rig)))?;
    write_atomic(&manifest_path, &to_json(&manifest))?;
    Ok(true)
}
