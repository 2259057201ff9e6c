//! Loader errors: each names the file and what is wrong with it.

use std::path::PathBuf;

/// Why a scene could not be loaded. Every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum SceneError {
    /// The file is not valid glTF / GLB (or cannot be read at all).
    #[error("{path}: cannot parse glTF: {source}")]
    Parse {
        /// The scene file.
        path: PathBuf,
        /// The parser's error.
        source: gltf::Error,
    },
    /// An image's data source is malformed in a way the gltf crate's validation passes (and
    /// its accessors would panic on).
    #[error("{path}: image {image} {problem}; fix or remove the image")]
    InvalidImage {
        /// The glTF file.
        path: PathBuf,
        /// The image's index.
        image: usize,
        /// What is wrong.
        problem: &'static str,
    },
    /// A buffer view reaching past the end of its buffer's data (the gltf crate slices images'
    /// views unchecked and panics).
    #[error("{path}: bufferView {view} ends at byte {end}, past the {length} bytes of buffer {buffer}; the file or its .bin is truncated or inconsistent: re-export it")]
    ViewOutOfBuffer {
        /// The scene file.
        path: PathBuf,
        /// The view's index.
        view: usize,
        /// Its end (offset + length).
        end: usize,
        /// The buffer's index.
        buffer: usize,
        /// The buffer's data length.
        length: usize,
    },
    /// A GLB header whose declared total length is shorter than the header itself (the gltf
    /// crate subtracts without a check and panics).
    #[error("{path}: the GLB header declares a total length of {length} bytes, less than its own 12; the file is truncated or not GLB: re-export it")]
    InvalidGlbHeader {
        /// The scene file.
        path: PathBuf,
        /// The declared length.
        length: u32,
    },
    /// A buffer or image URI names a file that does not exist.
    #[error("{path}: {what} refers to missing file {missing}")]
    MissingFile {
        /// The scene file.
        path: PathBuf,
        /// Which resource, e.g. "buffer 0".
        what: String,
        /// The missing file.
        missing: PathBuf,
    },
    /// Buffers or images could not be read or decoded.
    #[error("{path}: cannot load {what}: {source}")]
    Resource {
        /// The scene file.
        path: PathBuf,
        /// Which resource failed ("buffers", "images").
        what: &'static str,
        /// The underlying error.
        source: gltf::Error,
    },
    /// The file has no scene to render.
    #[error("{path}: the file contains no scene")]
    NoScene {
        /// The scene file.
        path: PathBuf,
    },
    /// Mesh data that cannot be used: out-of-range indices, non-finite positions, missing
    /// positions, mismatched attribute counts, or a node cycle.
    #[error("{path}: mesh {mesh} primitive {primitive}: {problem}")]
    InvalidMesh {
        /// The scene file.
        path: PathBuf,
        /// Mesh index (or name).
        mesh: String,
        /// Primitive index inside the mesh.
        primitive: usize,
        /// What is wrong.
        problem: String,
    },
    /// The node hierarchy refers back to itself.
    #[error("{path}: node {node} is its own ancestor (cycle in the node hierarchy)")]
    NodeCycle {
        /// The scene file.
        path: PathBuf,
        /// The node index.
        node: usize,
    },
    /// More labels than the 16-bit label images hold.
    #[error("{path}: more than 65,535 {what}; the instance and class images are 16-bit: merge nodes or split the scene")]
    TooManyLabels {
        /// The scene file.
        path: PathBuf,
        /// What overflowed ("mesh nodes (instances)", "semantic classes").
        what: &'static str,
    },
}
