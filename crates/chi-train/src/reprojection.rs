//! Reprojection between the two views of a rig for every camera model: target-view depth ->
//! 3D points -> the rig transform -> projection into the source view -> sampled source image.
//! Depth is the quantity the model predicts: z-depth for pinhole rigs, range for fisheye rigs.

use candle_core::{Device, Result, Tensor};
use chi_geometry::{Projection, StereoRig, View};

use crate::camera_tensor::{pixel_rays, project};
use chi_nn::grid_sample::bilinear;

/// Warps images between the views of one rig at one image size.
pub struct Reprojector {
    rig: StereoRig,
    /// Per-pixel factors turning depth into a 3D point: ray / ray.z for pinhole, the unit ray
    /// otherwise; `(1, 3, H, W)`.
    point_per_depth: Tensor,
    /// 1 inside the target view's own image circle.
    target_valid: Tensor,
}

impl Reprojector {
    /// Precomputes the pixel rays of the rig's camera.
    pub fn new(rig: &StereoRig, device: &Device) -> Result<Self> {
        let (rays, valid) = pixel_rays(&rig.camera, device)?;
        let point_per_depth = match rig.camera.projection {
            Projection::Pinhole => rays.broadcast_div(&rays.narrow(1, 2, 1)?)?,
            _ => rays,
        };
        Ok(Self {
            rig: *rig,
            point_per_depth,
            target_valid: valid,
        })
    }

    /// 3D points `(B, 3, H, W)` in the camera frame of a view from its depth `(B, 1, H, W)`.
    pub fn points(&self, depth: &Tensor) -> Result<Tensor> {
        self.point_per_depth.broadcast_mul(depth)
    }

    /// Reconstructs the `target` view from the other view's image `source` `(B, 3, H, W)` using
    /// the target's `depth` `(B, 1, H, W)`. Returns the warped image and the validity mask
    /// `(B, 1, H, W)`: inside the target's lens circle, and projecting inside the source image
    /// (and its lens circle).
    pub fn warp(&self, source: &Tensor, depth: &Tensor, target: View) -> Result<(Tensor, Tensor)> {
        // Master -> reference is R X + T (the calibration's extrinsics); reference -> master is
        // R^T (X - T). For a rectified rig R = I and T = (-B, 0, 0).
        let (r, t) = self.rig.master_to_reference();
        let (r, t) = match target {
            View::Master => (r, t),
            View::Reference => (r.transpose(), -(r.transpose() * t)),
        };
        let (b, _, h, w) = depth.dims4()?;
        let rows: Vec<f32> = r
            .transpose()
            .to_cols_array()
            .iter()
            .map(|&v| v as f32)
            .collect();
        let r = Tensor::from_vec(rows, (3, 3), depth.device())?;
        let t = t.to_array().map(|v| v as f32);
        let t = Tensor::from_vec(t.to_vec(), (1, 3, 1), depth.device())?;
        let moved = r
            .broadcast_matmul(&self.points(depth)?.reshape((b, 3, h * w))?)?
            .broadcast_add(&t)?
            .reshape((b, 3, h, w))?;
        let (x, y, in_source) = project(&self.rig.camera, &moved)?;
        let (warped, inside) = bilinear(source, &x, &y)?;
        let valid = in_source.mul(&inside)?.broadcast_mul(&self.target_valid)?;
        debug_assert_eq!(valid.dims(), &[b, 1, h, w]);
        Ok((warped, valid))
    }

    /// The target view's own validity (its lens circle), `(1, 1, H, W)`.
    pub fn target_valid(&self) -> &Tensor {
        &self.target_valid
    }
}
