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
mod upgrade;
mod writer;

pub use atomic::{write_atomic, write_atomic_io};
pub use calibration::{Calibration, CameraCalibration, PairCalibration};
pub use colormap::turbo;
pub use error::DatasetError;
pub use images::{
    read_exr, read_exr_vectors, read_png_gray, read_png_gray16, read_png_rgb, write_exr,
    write_exr_vectors, write_png_gray, write_png_gray16, write_png_rgb,
};
pub use lock::{WriterLock, LOCK_FILE};
pub use manifest::{
    from_rows, to_rows, FrameInfo, InstanceInfo, Manifest, RenderInfo, SceneInfo, ToolInfo,
    ViewPose, FORMAT_NAME, FORMAT_VERSION,
};
pub use merge::{merge, MergeReport};
pub use reader::{migrate_v1, Dataset};
pub use upgrade::upgrade;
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
    /// Normals, instance and class images and 2D boxes (`normal.exr`, `instance.png`,
    /// `class.png`, `boxes.json`); written when present. [`Dataset::read_view`] leaves them
    /// out (training does not need them): [`Dataset::read_labels`] reads them.
    pub labels: Option<ViewLabels>,
}

/// Ground truth beyond depth of one view, from the pixel-centre ray like the depth files.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewLabels {
    /// Unit surface normal in the camera frame (OpenCV axes), facing the camera, 3 values
    /// (x, y, z) per pixel; 0 where the mask is 0 (`normal.exr`, channels R, G, B = x, y, z).
    pub normal: Vec<f32>,
    /// Instance id per pixel, 1-based into the manifest's `scene.instances`; 0 where nothing
    /// was hit (`instance.png`, 16-bit); only for scenes with instances (glTF mesh nodes).
    pub instance: Option<Vec<u16>>,
    /// Semantic class id per pixel, 1-based into `scene.classes`; 0 for unlabelled or no hit
    /// (`class.png`, 16-bit); only for scenes that label classes.
    pub class: Option<Vec<u16>>,
    /// The 2D box of every instance visible in the view (`boxes.json`, written with
    /// `instance.png`).
    pub boxes: Vec<Box2d>,
    /// Forward flow to the next frame (`flow.exr`, `scene_flow.exr`, `flow_valid.png`); only
    /// for datasets rendered with flow.
    pub flow: Option<ViewFlow>,
}

/// Forward optical and scene flow of one view from its frame to the next, from the
/// pixel-centre ray like the depth files.
#[derive(Debug, Clone, PartialEq)]
pub struct ViewFlow {
    /// Where each pixel's surface point lands in the same view at the next frame, minus the
    /// pixel, (du, dv) pixels per pixel; 0 where the point has no projection there (invalid
    /// pixel, behind the camera or outside the lens's field; last frame). `flow.exr`,
    /// channels R, G = du, dv.
    pub flow: Vec<f32>,
    /// The point's position in the next frame's camera minus its position in this frame's
    /// camera, metres, (x, y, z) per pixel (static scenes: only the camera moves); 0 where the
    /// mask is 0 and in the last frame. `scene_flow.exr`, channels R, G, B.
    pub scene_flow: Vec<f32>,
    /// 255 where the point is visible in the next frame (inside its image, nothing in front),
    /// else 0 (occluded, out of view, invalid, last frame). `flow_valid.png`.
    pub visible: Vec<u8>,
}

/// The pixel extent of one instance in one view.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Box2d {
    /// Instance id (as in `instance.png`).
    pub instance: u16,
    /// Its class id (0 for unlabelled).
    pub class: u16,
    /// Leftmost and rightmost pixel columns, inclusive.
    pub x: [u32; 2],
    /// Top and bottom pixel rows, inclusive.
    pub y: [u32; 2],
    /// Pixels of the instance (visible, not occluded).
    pub pixels: u32,
}

impl Box2d {
    /// The boxes of every non-zero id of an instance image `width` pixels wide, in id order;
    /// `class_of` gives each instance's class.
    pub fn from_instances(
        instance: &[u16],
        width: u32,
        class_of: impl Fn(u16) -> u16,
    ) -> Vec<Box2d> {
        let mut boxes: std::collections::BTreeMap<u16, Box2d> = Default::default();
        for (k, &id) in instance.iter().enumerate() {
            if id == 0 {
                continue;
            }
            let (x, y) = ((k % width as usize) as u32, (k / width as usize) as u32);
            let b = boxes.entry(id).or_insert(Box2d {
                instance: id,
                class: class_of(id),
                x: [x, x],
                y: [y, y],
                pixels: 0,
            });
            b.x = [b.x[0].min(x), b.x[1].max(x)];
            b.y = [b.y[0].min(y), b.y[1].max(y)];
            b.pixels += 1;
        }
        boxes.into_values().collect()
    }
}
