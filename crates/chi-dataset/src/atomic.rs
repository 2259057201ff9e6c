//! Atomic file writes, for every chi crate that publishes a file: write a temporary file
//! beside the target, sync it, rename it over the target, then sync the folder.

use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::DatasetError;

/// The temporary file written before `path` is replaced: `<path>.tmp`.
fn temporary_path(path: &Path) -> PathBuf {
    let mut name = path.as_os_str().to_owned();
    name.push(".tmp");
    PathBuf::from(name)
}

/// Writes `bytes` to `path` so that readers see either the old file or the whole new one, never
/// a partial one: the data goes to [`temporary_path`] in the same folder, is synced, renamed,
/// and the folder is synced so that the rename survives a crash. On failure the temporary
/// file is removed (best effort) and the error is returned as it came from the system.
/// Missing parent folders are created.
pub fn write_atomic_io(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)?;
    }
    let tmp = temporary_path(path);
    let written = File::create(&tmp).and_then(|mut file| {
        file.write_all(bytes)?;
        file.sync_all()
    });
    if let Err(e) = written.and_then(|()| std::fs::rename(&tmp, path)) {
        // The temporary file may not exist when creating it failed.
        let _ = std::fs::remove_file(&tmp);
        return Err(e);
    }
    match path.parent().filter(|d| !d.as_os_str().is_empty()) {
        Some(dir) => File::open(dir).and_then(|d| d.sync_all()),
        None => Ok(()),
    }
}

/// [`write_atomic_io`] with the error naming `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    write_atomic_io(path, bytes).map_err(DatasetError::io(path))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_the_file_and_leaves_no_temporary() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("a.json");
        write_atomic(&path, b"one").unwrap();
        write_atomic(&path, b"two").unwrap();
        assert_eq!(std::fs::read(&path).unwrap(), b"two");
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 1);
        // missing folders are created; a parent that is a file is an error naming the path
        write_atomic(&dir.path().join("new/folders/c.json"), b"x").unwrap();
        assert_eq!(
            std::fs::read(dir.path().join("new/folders/c.json")).unwrap(),
            b"x"
        );
        let err = write_atomic(&dir.path().join("a.json/d.json"), b"x").unwrap_err();
        assert!(err.to_string().contains("a.json/d.json"), "{err}");
        std::fs::remove_dir_all(dir.path().join("new")).unwrap();
        // a failed rename (the target is a folder) leaves no temporary behind
        std::fs::create_dir(dir.path().join("b")).unwrap();
        assert!(write_atomic(&dir.path().join("b"), b"x").is_err());
        assert!(!dir.path().join("b.tmp").exists());
    }
}
