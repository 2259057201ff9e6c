//! The attention key mask of a rig whose reference camera is a fisheye: the reference tokens
//! whose patch centre lies in that lens's valid region ([`chi_geometry::Camera::patch_mask`]), the same for training,
//! evaluation, inference, `chi focus` and `chi inspect`.

use candle_core::{Device, Result, Tensor};
use chi_geometry::{StereoRig, View};
use chi_model::ChiTransformer;

/// Key validity `(batch, N)` for `model`'s token grid on `rig`'s reference images; `None` for
/// a pinhole reference camera (every key valid).
pub fn key_mask(
    model: &ChiTransformer,
    rig: &StereoRig,
    batch: usize,
    device: &Device,
) -> Result<Option<Tensor>> {
    let Some(valid) = token_validity(model.config().patch_size(), rig, View::Reference) else {
        return Ok(None);
    };
    let mask = chi_model::tokens::key_validity(&valid, device)?;
    Ok(Some(mask.unsqueeze(0)?.repeat((batch, 1))?))
}

/// One flag per token of a `patch`-pixel grid on the images of `rig`'s `view`: whether the
/// token's patch centre sees a ray of that view's lens ([`chi_geometry::Camera::patch_mask`]);
/// every token for a pinhole camera. The master's flags say which queries have a ray, the
/// reference's which keys ([`key_mask`]).
pub fn view_tokens(patch: usize, rig: &StereoRig, view: View) -> Vec<bool> {
    let cam = rig.camera_of(view);
    let n = (cam.height as usize / patch) * (cam.width as usize / patch);
    token_validity(patch, rig, view).unwrap_or_else(|| vec![true; n])
}

/// [`view_tokens`], `None` for a pinhole camera.
fn token_validity(patch: usize, rig: &StereoRig, view: View) -> Option<Vec<bool>> {
    let cam = rig.camera_of(view);
    let grid = (cam.height as usize / patch, cam.width as usize / patch);
    cam.patch_mask(grid, patch)
}
