//! Dataset errors: each names the file or field.

use std::path::PathBuf;

/// Why a dataset could not be read, written or merged.
#[derive(Debug, thiserror::Error)]
pub enum DatasetError {
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// A JSON file is malformed or does not match the format.
    #[error("{path}: {source}")]
    Json {
        /// The file.
        path: PathBuf,
        /// The parse error (names the field and line).
        source: serde_json::Error,
    },
    /// An image file could not be encoded or decoded, or has the wrong size or channels.
    #[error("{path}: {problem}")]
    Image {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        problem: String,
    },
    /// The manifest is of another format or version.
    #[error(
        "{path}: format {found:?} version {version} is not {expected:?} version 1 to {expected_version}"
    )]
    Format {
        /// The manifest.
        path: PathBuf,
        /// Format name found.
        found: String,
        /// Version found.
        version: u32,
        /// Format name expected.
        expected: &'static str,
        /// Version expected.
        expected_version: u32,
    },
    /// The manifest's rig, or the pair asked of it, is unusable.
    #[error("{path}: {source}")]
    Rig {
        /// The manifest.
        path: PathBuf,
        /// Why.
        source: chi_geometry::RigError,
    },
    /// The manifest contradicts itself.
    #[error("{path}: {problem}")]
    Manifest {
        /// The manifest.
        path: PathBuf,
        /// What disagrees.
        problem: String,
    },
    /// A folder already holds a dataset made with other settings.
    #[error("{path}: holds a dataset with different settings ({field}: existing {existing}, requested {requested}); use another --out or delete it")]
    Mismatch {
        /// The existing manifest.
        path: PathBuf,
        /// The first differing field, as a JSON path.
        field: String,
        /// Its existing value.
        existing: String,
        /// The requested value.
        requested: String,
    },
    /// Two inputs of a merge were not rendered by one command (shards of one render).
    #[error("{other} and {first} were rendered with different settings ({field}: {other_value} vs {first_value}); merge only the shards of one render command (same options, different --shard)")]
    InputsDiffer {
        /// The first input.
        first: PathBuf,
        /// The input that differs from it.
        other: PathBuf,
        /// The first differing manifest field, as a JSON path.
        field: String,
        /// Its value in the first input.
        first_value: String,
        /// Its value in the other input.
        other_value: String,
    },
    /// Another process is writing the dataset folder.
    #[error("{path}: another chi process ({holder}) is writing this dataset; wait for it to finish, or write to another --out")]
    Locked {
        /// The dataset folder.
        path: PathBuf,
        /// Who holds the lock, as its lock file says (e.g. "process 1234").
        holder: String,
    },
    /// A frame listed in the manifest is missing from the folder.
    #[error("{path}: frame {frame} is missing ({missing} not found)")]
    MissingFrame {
        /// The dataset folder.
        path: PathBuf,
        /// Frame id.
        frame: String,
        /// The missing file or folder.
        missing: PathBuf,
    },
}

impl DatasetError {
    /// Wraps an I/O error with the path it concerns.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| DatasetError::Io { path, source }
    }
}
