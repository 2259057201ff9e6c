//! The image-size rules every model run checks first: width and height positive multiples of
//! the model's input multiple ([`chi_model::ChiConfig::input_multiple`]), and one image size
//! for both cameras of the pair.

use std::path::{Path, PathBuf};

use chi_geometry::{RigPair, StereoRig, View};
use chi_model::ChiTransformer;

use crate::data::StereoData;

/// An image size the model cannot take.
#[derive(Debug, thiserror::Error)]
#[error("{path}: size {width}x{height} is not divisible by {multiple}, the model's input multiple (crop or pad it)")]
pub struct InputSizeError {
    /// The image file or dataset folder.
    pub path: PathBuf,
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// The required multiple.
    pub multiple: usize,
}

/// A pair whose two cameras take images of different sizes.
#[derive(Debug, thiserror::Error)]
#[error("{path}: pair {master}/{reference}: the master's images are {}x{} and the reference's {}x{}; the network reads both views on one pixel grid, so give the two cameras one image size (their lenses and intrinsics may differ)", master_size.0, master_size.1, reference_size.0, reference_size.1)]
pub struct PairSizeError {
    /// The dataset folder.
    pub path: PathBuf,
    /// The master camera's name.
    pub master: String,
    /// The reference camera's name.
    pub reference: String,
    /// The master's (width, height).
    pub master_size: (u32, u32),
    /// The reference's (width, height).
    pub reference_size: (u32, u32),
}

/// Fails naming the dataset folder `path` and the cameras of `pair` when the two cameras of
/// `rig` take images of different sizes (lenses and intrinsics may differ).
pub fn check_pair_size(path: &Path, pair: &RigPair, rig: &StereoRig) -> Result<(), PairSizeError> {
    let size = |view: View| {
        let c = rig.camera_of(view);
        (c.width, c.height)
    };
    let (master_size, reference_size) = (size(View::Master), size(View::Reference));
    if master_size == reference_size {
        return Ok(());
    }
    Err(PairSizeError {
        path: path.into(),
        master: pair.master.clone(),
        reference: pair.reference.clone(),
        master_size,
        reference_size,
    })
}

/// Fails naming `path` when `width` or `height` is not a positive multiple of `multiple`.
pub fn check_size(
    path: &Path,
    width: usize,
    height: usize,
    multiple: usize,
) -> Result<(), InputSizeError> {
    if width == 0
        || height == 0
        || !width.is_multiple_of(multiple)
        || !height.is_multiple_of(multiple)
    {
        return Err(InputSizeError {
            path: path.into(),
            width,
            height,
            multiple,
        });
    }
    Ok(())
}

/// Fails naming the split's first dataset folder when its frames do not fit the model.
pub fn check_data_size(model: &ChiTransformer, data: &StereoData) -> Result<(), InputSizeError> {
    let cam = &data.rig().camera;
    let dir = data.dirs().first().copied().unwrap_or(Path::new("dataset"));
    check_size(
        dir,
        cam.width as usize,
        cam.height as usize,
        model.config().input_multiple(),
    )
}
