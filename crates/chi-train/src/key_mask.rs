//! The attention key mask of a fisheye rig: the reference tokens whose patch centre lies in
//! the lens's valid region ([`chi_geometry::Camera::patch_mask`]), the same for training,
//! evaluation, inference, `chi focus` and `chi inspect`.

use candle_core::{Device, Result, Tensor};
use chi_geometry::StereoRig;
use chi_model::ChiTransformer;

/// Key validity `(batch, N)` for `model`'s token grid on `rig`'s images; `None` for a pinhole
/// rig (every key valid).
pub fn key_mask(
    model: &ChiTransformer,
    rig: &StereoRig,
    batch: usize,
    device: &Device,
) -> Result<Option<Tensor>> {
    let Some(valid) = token_validity(model.config().patch_size(), rig) else {
        return Ok(None);
    };
    let mask = chi_model::tokens::key_validity(&valid, device)?;
    Ok(Some(mask.unsqueeze(0)?.repeat((batch, 1))?))
}

/// One flag per token of a `patch`-pixel grid on `rig`'s images (row-major): whether its
/// patch centre sees a ray of the lens ([`chi_geometry::Camera::patch_mask`]); `None` for a
/// pinhole rig.
fn token_validity(patch: usize, rig: &StereoRig) -> Option<Vec<bool>> {
    let cam = &rig.camera;
    let grid = (cam.height as usize / patch, cam.width as usize / patch);
    cam.patch_mask(grid, patch)
}
