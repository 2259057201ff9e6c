//! One writer per dataset folder: an advisory lock file that names the process holding it.

use std::fs::{File, OpenOptions, TryLockError};
use std::io::Write;
use std::path::{Path, PathBuf};

use crate::DatasetError;

/// The lock file's name inside a dataset folder (it exists only while a writer runs, or
/// after a writer was killed; a stale file is taken over, since the OS drops the lock of a
/// dead process).
pub const LOCK_FILE: &str = ".chi-writer.lock";

/// An exclusive lock on a dataset folder, released (and its file removed) on drop.
#[derive(Debug)]
pub struct WriterLock {
    file: File,
    path: PathBuf,
}

impl WriterLock {
    /// Takes the folder's lock, or fails at once with [`DatasetError::Locked`] naming the
    /// process that holds it.
    pub fn acquire(dir: &Path) -> Result<Self, DatasetError> {
        let path = dir.join(LOCK_FILE);
        loop {
            let mut file = OpenOptions::new()
                .read(true)
                .write(true)
                .create(true)
                .truncate(false)
                .open(&path)
                .map_err(DatasetError::io(&path))?;
            match file.try_lock() {
                Ok(()) => {}
                Err(TryLockError::WouldBlock) => {
                    let holder = std::fs::read_to_string(&path).unwrap_or_default();
                    return Err(DatasetError::Locked {
                        path: dir.into(),
                        holder: holder.trim().to_string(),
                    });
                }
                Err(TryLockError::Error(e)) => return Err(DatasetError::io(&path)(e)),
            }
            // A holder that finished between our open and our lock removed the file we
            // locked: lock the file that is there now instead.
            if !is_same_file(&file, &path) {
                continue;
            }
            file.set_len(0).map_err(DatasetError::io(&path))?;
            writeln!(file, "process {}", std::process::id()).map_err(DatasetError::io(&path))?;
            return Ok(Self { file, path });
        }
    }
}

#[cfg(unix)]
fn is_same_file(file: &File, path: &Path) -> bool {
    use std::os::unix::fs::MetadataExt;
    match (file.metadata(), std::fs::metadata(path)) {
        (Ok(a), Ok(b)) => a.dev() == b.dev() && a.ino() == b.ino(),
        _ => false,
    }
}

#[cfg(not(unix))]
fn is_same_file(_file: &File, path: &Path) -> bool {
    path.exists()
}

impl Drop for WriterLock {
    fn drop(&mut self) {
        // Removed while still locked, so no other process can lock this file and then lose it.
        let _ = std::fs::remove_file(&self.path);
        let _ = self.file.unlock();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_writer_is_refused_with_the_holder_named_until_the_first_is_dropped() {
        let dir = tempfile::tempdir().unwrap();
        let first = WriterLock::acquire(dir.path()).unwrap();
        let err = WriterLock::acquire(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains(&format!("process {}", std::process::id())) && err.contains("--out"),
            "{err}"
        );
        drop(first);
        assert!(
            !dir.path().join(LOCK_FILE).exists(),
            "the lock file is removed on release"
        );
        let again = WriterLock::acquire(dir.path()).unwrap();
        drop(again);
    }

    #[test]
    fn a_stale_lock_file_of_a_dead_writer_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(LOCK_FILE), "process 999999\n").unwrap();
        let lock = WriterLock::acquire(dir.path()).unwrap();
        let holder = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert_eq!(holder, format!("process {}\n", std::process::id()));
        drop(lock);
    }
}
