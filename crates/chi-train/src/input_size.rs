//! The image-size rules every model run checks first: width and height positive multiples of
//! the model's input multiple ([`chi_model::ChiConfig::input_multiple`]) (a pair of two sizes
//! is put on the master's grid first: [`crate::pair_grid`]).

use std::path::{Path, PathBuf};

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
