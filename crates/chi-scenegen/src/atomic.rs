//! Atomic file writes: a temporary file in the same folder, fsync, then rename.

use std::ffi::OsString;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::SceneGenError;

/// The temporary file written before `path` is replaced: `<path>.tmp`.
pub(crate) fn temporary_path(path: &Path) -> PathBuf {
    let mut name = OsString::from(path.as_os_str());
    name.push(".tmp");
    PathBuf::from(name)
}

/// Writes `bytes` to `path` so that readers see either the old file or the complete new one.
pub(crate) fn write(path: &Path, bytes: &[u8]) -> Result<(), SceneGenError> {
    let io = |source| SceneGenError::Io {
        path: path.to_path_buf(),
        source,
    };
    let tmp = temporary_path(path);
    let written = File::create(&tmp).and_then(|mut file| {
        file.write_all(bytes)?;
        file.sync_all()
    });
    let result = written.and_then(|()| std::fs::rename(&tmp, path));
    if let Err(e) = result {
        // Best effort: the temporary file may not exist when creating it failed.
        let _ = std::fs::remove_file(&tmp);
        return Err(io(e));
    }
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        File::open(dir).and_then(|d| d.sync_all()).map_err(io)?;
    }
    Ok(())
}
