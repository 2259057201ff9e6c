//! Atomic file writes: write a temporary file beside the target, sync it, then rename.

use std::io::Write;
use std::path::Path;

use crate::DatasetError;

/// Writes `bytes` to `path` so that readers see either the old file or the whole new one, never
/// a partial one: the data goes to `<path>.tmp` in the same folder, is synced, then renamed.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), DatasetError> {
    let mut tmp = path.as_os_str().to_owned();
    tmp.push(".tmp");
    let tmp = std::path::PathBuf::from(tmp);
    let mut file = std::fs::File::create(&tmp).map_err(DatasetError::io(&tmp))?;
    file.write_all(bytes)
        .and_then(|_| file.sync_all())
        .map_err(DatasetError::io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(DatasetError::io(path))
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
        let err = write_atomic(&dir.path().join("no/such/dir.json"), b"x").unwrap_err();
        assert!(err.to_string().contains("no/such/dir.json"), "{err}");
    }
}
