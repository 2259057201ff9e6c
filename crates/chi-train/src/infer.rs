//! Depth inference for a stereo pair or a whole dataset: a float32 EXR (metres, channel "Y")
//! and a colourised PNG beside it.
//!
//! The PNG colours **inverse depth** with a turbo-like colormap (polynomial fit of Google's
//! Turbo): `x = (1/d - 1/far) / (1/near - 1/far)` clamped to [0, 1], so depths at or beyond
//! `far` get the map's dark end (near-black violet), then blue, cyan, green, yellow, and depths at
//! or below `near` dark red; pixels without depth (outside a fisheye circle) are pure black. Defaults: near 0.5 m, far 80 m ([`ColorRange`]).
//!
//! Fisheye rigs pass the key mask of [`crate::key_mask`] to the model (reference patches whose centre lies outside the image circle are no keys).
//! A bare image pair carries no rig, so it is run without a mask; a dataset is run with it and
//! its output is 0 outside the image circle.

use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
pub use chi_dataset::turbo;
use chi_dataset::DatasetError;
use chi_geometry::{StereoRig, View};
use chi_model::{ChiOutput, ChiTransformer, ForwardOptions, ModelError};
use indicatif::ProgressBar;

use crate::data::{rgb_planes, DataError, StereoData};
use crate::input_size::{check_data_size, check_size, InputSizeError};
use crate::rig_inputs::RigInputs;

/// Why inference failed.
#[derive(Debug, thiserror::Error)]
pub enum InferError {
    /// An image whose size the model cannot take.
    #[error(transparent)]
    Size(#[from] InputSizeError),
    /// The two images of a pair differ in size.
    #[error("{right}: size {right_size:?} differs from {left} ({left_size:?})")]
    PairSize {
        /// Left image.
        left: PathBuf,
        /// Its (width, height).
        left_size: (u32, u32),
        /// Right image.
        right: PathBuf,
        /// Its (width, height).
        right_size: (u32, u32),
    },
    /// An image of the pair is not the size of its camera in the rig given for it.
    #[error("{image}: size {size:?} is not its rig camera's {rig:?}; give the dataset whose cameras took the pair")]
    RigSize {
        /// The left or right image.
        image: PathBuf,
        /// Its (width, height).
        size: (u32, u32),
        /// The rig camera's (width, height).
        rig: (u32, u32),
    },
    /// A depth output path that does not end in `.exr` (the colour PNG would take its name).
    #[error("{path}: the depth output must end in .exr (the colour PNG is written beside it with .png); nothing was written")]
    OutputName {
        /// The path given.
        path: PathBuf,
    },
    /// A colour range with `near` not in (0, far).
    #[error("colour range near {near} m, far {far} m: need 0 < near < far")]
    Range {
        /// Near depth.
        near: f32,
        /// Far depth.
        far: f32,
    },
    /// Reading an image or writing an output file failed (names the file).
    #[error(transparent)]
    File(#[from] DatasetError),
    /// Reading the dataset failed.
    #[error(transparent)]
    Data(#[from] DataError),
    /// The model failed.
    #[error(transparent)]
    Model(#[from] ModelError),
    /// A tensor operation failed.
    #[error("inference tensor: {0}")]
    Tensor(#[from] candle_core::Error),
}

/// The last component of a dataset folder ("dataset" when it has none), for output paths.
pub(crate) fn folder_name(dir: &Path) -> String {
    dir.file_name()
        .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned())
}

/// Master-view depth `(B, 1, H, W)` of a batch of pairs in [0, 1], with the fisheye key mask
/// when the rig is known and is a fisheye.
pub fn predict_depth(
    model: &ChiTransformer,
    master: &Tensor,
    reference: &Tensor,
    rig: Option<&StereoRig>,
) -> Result<Tensor, InferError> {
    Ok(predict(model, master, reference, rig)?.master_depth)
}

/// The master view's whole [`ChiOutput`] as [`predict_depth`] computes it (with its
/// [`ChiOutput::master_readout`] for a blending model).
pub fn predict(
    model: &ChiTransformer,
    master: &Tensor,
    reference: &Tensor,
    rig: Option<&StereoRig>,
) -> Result<ChiOutput, InferError> {
    let inputs = rig
        .map(|rig| RigInputs::new(model, rig, master.dim(0)?, master.device()))
        .transpose()?;
    let opts = inputs
        .as_ref()
        .map_or_else(ForwardOptions::default, |i| i.options(false));
    Ok(model.forward_with(master, reference, &opts)?)
}

/// Depths mapped to the PNG's colours (see the module doc).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ColorRange {
    /// Depth drawn dark red (and anything nearer), metres.
    pub near: f32,
    /// Depth drawn in the map's dark end (and anything farther), metres.
    pub far: f32,
}

impl Default for ColorRange {
    fn default() -> Self {
        Self {
            near: 0.5,
            far: 80.0,
        }
    }
}

/// Interleaved RGB of `values` through [`turbo`] of `to_unit(value)`; black where `valid` is false.
pub fn colorize(values: &[f32], valid: &[bool], to_unit: impl Fn(f32) -> f32) -> Vec<u8> {
    values
        .iter()
        .zip(valid)
        .flat_map(|(&v, &ok)| if ok { turbo(to_unit(v)) } else { [0; 3] })
        .collect()
}

/// Writes `depth` (metres, 0 = none) as a float32 EXR at `exr` and its colourised PNG beside
/// it (same stem, `.png`), creating the folder; returns the PNG's path. Both are written
/// atomically.
pub fn write_depth(
    exr: &Path,
    depth: &[f32],
    width: u32,
    height: u32,
    range: ColorRange,
) -> Result<PathBuf, InferError> {
    if !exr
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("exr"))
    {
        return Err(InferError::OutputName { path: exr.into() });
    }
    if !(range.near > 0.0 && range.near < range.far) {
        return Err(InferError::Range {
            near: range.near,
            far: range.far,
        });
    }
    if let Some(dir) = exr.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(DatasetError::io(dir))?;
    }
    chi_dataset::write_exr(exr, depth, width, height)?;
    let (inv_far, inv_near) = (1.0 / range.far, 1.0 / range.near);
    let valid: Vec<bool> = depth.iter().map(|&d| d > 0.0 && d.is_finite()).collect();
    let rgb = colorize(depth, &valid, |d| {
        (1.0 / d - inv_far) / (inv_near - inv_far)
    });
    let png = exr.with_extension("png");
    chi_dataset::write_png_rgb(&png, &rgb, width, height)?;
    Ok(png)
}

/// Reads a PNG as a `(1, 3, H, W)` tensor in [0, 1]: (tensor, width, height).
fn read_image(
    path: &Path,
    multiple: usize,
    device: &Device,
) -> Result<(Tensor, u32, u32), InferError> {
    let (rgb, w, h) = chi_dataset::read_png_rgb(path)?;
    check_size(path, w as usize, h as usize, multiple)?;
    Ok((
        Tensor::from_vec(
            rgb_planes(&rgb, w as usize, h as usize),
            (1, 3, h as usize, w as usize),
            device,
        )?,
        w,
        h,
    ))
}

/// Depth of the left (master) image of a PNG pair taken by `rig` (needed by a correlation model;
/// a fisheye's key mask comes from it), written to `out` (EXR) and its PNG beside it; returns
/// the PNG's path. Sizes not divisible by the model's input multiple fail naming
/// the file and the multiple.
pub fn infer_pair(
    model: &ChiTransformer,
    left: &Path,
    right: &Path,
    rig: Option<&StereoRig>,
    out: &Path,
    range: ColorRange,
    device: &Device,
) -> Result<PathBuf, InferError> {
    let multiple = model.config().input_multiple();
    let (master, w, h) = read_image(left, multiple, device)?;
    let (reference, rw, rh) = read_image(right, multiple, device)?;
    if (w, h) != (rw, rh) {
        return Err(InferError::PairSize {
            left: left.into(),
            left_size: (w, h),
            right: right.into(),
            right_size: (rw, rh),
        });
    }
    if let Some(rig) = rig {
        for (view, image) in [(View::Master, left), (View::Reference, right)] {
            let camera = rig.camera_of(view);
            let size = (camera.width, camera.height);
            if size != (w, h) {
                return Err(InferError::RigSize {
                    image: image.into(),
                    size: (w, h),
                    rig: size,
                });
            }
        }
    }
    let depth: Vec<f32> = predict_depth(model, &master, &reference, rig)?
        .flatten_all()?
        .to_vec1()?;
    write_depth(out, &depth, w, h, range)
}

/// Depth of every frame of a split: `<out_dir>/<dataset folder name>/<frame id>.exr` and
/// `.png`, 0 outside the fisheye image circle. Advances `progress` per frame; returns the
/// number of frames written.
pub fn infer_dataset(
    model: &ChiTransformer,
    data: &StereoData,
    out_dir: &Path,
    range: ColorRange,
    device: &Device,
    progress: &ProgressBar,
) -> Result<usize, InferError> {
    let rig = *data.rig();
    let cam = &rig.camera;
    let (w, h) = (cam.width, cam.height);
    check_data_size(model, data)?;
    let inside: Vec<bool> = (0..h)
        .flat_map(|j| (0..w).map(move |i| (i, j)))
        .map(|(i, j)| cam.pixel_valid(i, j))
        .collect();
    progress.set_length(data.len() as u64);
    for k in 0..data.len() {
        let batch = data.eval_batch(k, 1, device)?;
        let depth: Vec<f32> = predict_depth(model, &batch.master, &batch.reference, Some(&rig))?
            .flatten_all()?
            .to_vec1()?;
        let depth: Vec<f32> = depth
            .iter()
            .zip(&inside)
            .map(|(&d, &ok)| if ok { d } else { 0.0 })
            .collect();
        let (dir, id) = &batch.frames[0];
        write_depth(
            &out_dir.join(folder_name(dir)).join(format!("{id}.exr")),
            &depth,
            w,
            h,
            range,
        )?;
        progress.inc(1);
    }
    Ok(data.len())
}
