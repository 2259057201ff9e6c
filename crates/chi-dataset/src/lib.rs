//! The chi stereo dataset format: `dataset.json` (manifest), `calibration.json` (OpenCV form),
//! and per frame and view `rgb.png`, `range.exr`, `mask.png`, plus `depth.exr` and
//! `disparity.exr` for pinhole rigs. See `docs/dataset-format.md`.
//!
//! [`DatasetWriter`] creates or resumes a folder and writes whole frames atomically;
//! [`Dataset`] opens one for reading; [`merge`] joins shards.

mod atomic;
mod calibration;
mod colormap;
mod error;
mod images;
mod lock;
mod manifest;
mod merge;
mod reader;
mod writer;

pub use atomic::{write_atomic, write_atomic_io};
pub use calibration::Calibration;
pub use colormap::turbo;
pub use error::DatasetError;
pub use images::{read_exr, read_png_gray, read_png_rgb, write_exr, write_png_gray, write_png_rgb};
pub use lock::{WriterLock, LOCK_FILE};
pub use manifest::{
    FrameInfo, Manifest, RenderInfo, SceneInfo, ToolInfo, ViewPose, FORMAT_NAME, FORMAT_VERSION,
};
pub use merge::{merge, MergeReport};
pub use reader::Dataset;
pub use writer::DatasetWriter;

/// The images of one view of one frame, row-major, top row first.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewData {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// sRGB 8-bit colour, 3 bytes per pixel.
    pub rgb: Vec<u8>,
    /// Euclidean distance along the pixel-centre ray, metres; 0 where invalid.
    pub range: Vec<f32>,
    /// z-depth (distance along the optical axis), metres; 0 where invalid. Pinhole only.
    pub depth: Option<Vec<f32>>,
    /// Disparity fx * baseline / z, pixels; 0 where invalid. Pinhole only.
    pub disparity: Option<Vec<f32>>,
    /// 255 where the pixel is inside the FOV and its ray hit geometry, else 0.
    pub mask: Vec<u8>,
    /// 255 where the pixel-centre ray hit a foreground object, else 0; only for scenes that
    /// mark foreground (file `foreground.png`).
    pub foreground: Option<Vec<u8>>,
}
