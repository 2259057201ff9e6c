//! Errors of scene generation and writing.

use std::path::PathBuf;

/// Everything that can go wrong while generating or writing a scene.
#[derive(Debug, thiserror::Error)]
pub enum SceneGenError {
    /// A requested triangle count outside the supported range.
    #[error("requested {requested} triangles; supported targets are {min}..={max}")]
    TriangleTarget {
        /// The requested count.
        requested: u64,
        /// Smallest supported target.
        min: u64,
        /// Largest supported target.
        max: u64,
    },
    /// A texture could not be encoded as PNG.
    #[error("encoding texture `{name}` as PNG: {source}")]
    Png {
        /// Name of the material whose texture failed.
        name: String,
        /// The encoder's error.
        source: image::ImageError,
    },
    /// The glTF JSON could not be serialised.
    #[error("serialising the glTF JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The binary chunk or the whole file exceeds the 4 GiB limit of the GLB container.
    #[error("the GLB would be {bytes} bytes, over the format's 4 GiB limit")]
    TooLarge {
        /// Size the file would have had.
        bytes: u64,
    },
    /// Writing the output file failed.
    #[error("writing {path}: {source}", path = .path.display())]
    Io {
        /// The file or temporary file being written.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
}
