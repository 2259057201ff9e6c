//! Reprojection between the two views of a rig for every camera model: target-view depth ->
//! 3D points -> the rig transform -> projection into the source view -> sampled source image.
//! Depth is the quantity the model predicts: z-depth for pinhole rigs, range for fisheye rigs.

use candle_core::{Device, Result, Tensor};
use chi_geometry::{DepthKind, Projection, StereoRig, View};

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
    /// The rigid motion `(R (3, 3), T (1, 3, 1))` from the target view's camera frame into the
    /// source view's, for target = master and target = reference.
    to_source: [(Tensor, Tensor); 2],
}

/// `(R, T)` of `X_source = R X_target + T` as tensors: the calibration's extrinsics for the
/// master as target, their inverse `R^T (X - T)` for the reference. For a rectified rig R = I
/// and T = (-B, 0, 0).
fn motion_to_source(rig: &StereoRig, target: View, device: &Device) -> Result<(Tensor, Tensor)> {
    let (r, t) = rig.master_to_reference();
    let (r, t) = match target {
        View::Master => (r, t),
        View::Reference => (r.transpose(), -(r.transpose() * t)),
    };
    let rows: Vec<f32> = r
        .transpose()
        .to_cols_array()
        .iter()
        .map(|&v| v as f32)
        .collect();
    let t: Vec<f32> = t.to_array().iter().map(|&v| v as f32).collect();
    Ok((
        Tensor::from_vec(rows, (3, 3), device)?,
        Tensor::from_vec(t, (1, 3, 1), device)?,
    ))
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
            to_source: [
                motion_to_source(rig, View::Master, device)?,
                motion_to_source(rig, View::Reference, device)?,
            ],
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
        let (b, _, h, w) = depth.dims4()?;
        let moved = self.in_source(depth, target)?;
        let (x, y, in_source) = project(&self.rig.camera, &moved)?;
        let (warped, inside) = bilinear(source, &x, &y)?;
        let valid = in_source.mul(&inside)?.broadcast_mul(&self.target_valid)?;
        debug_assert_eq!(valid.dims(), &[b, 1, h, w]);
        Ok((warped, valid))
    }

    /// The depth `(B, 1, H, W)` that the other view's camera measures for the `target` view's
    /// points at `depth` (the same kind: z-depth for pinhole rigs, range otherwise). On a
    /// rectified pinhole rig it is `depth` itself.
    pub fn depth_in_source(&self, depth: &Tensor, target: View) -> Result<Tensor> {
        let moved = self.in_source(depth, target)?;
        match self.rig.camera.projection.depth_kind() {
            DepthKind::ZDepth => moved.narrow(1, 2, 1),
            DepthKind::Range => moved.sqr()?.sum_keepdim(1)?.sqrt(),
        }
    }

    /// The `target` view's points at `depth` in the other view's camera frame, `(B, 3, H, W)`.
    fn in_source(&self, depth: &Tensor, target: View) -> Result<Tensor> {
        let (r, t) = &self.to_source[match target {
            View::Master => 0,
            View::Reference => 1,
        }];
        let (b, _, h, w) = depth.dims4()?;
        r.broadcast_matmul(&self.points(depth)?.reshape((b, 3, h * w))?)?
            .broadcast_add(t)?
            .reshape((b, 3, h, w))
    }

    /// The target view's own validity (its lens circle), `(1, 1, H, W)`.
    pub fn target_valid(&self) -> &Tensor {
        &self.target_valid
    }

    /// The rig it warps between.
    pub fn rig(&self) -> &StereoRig {
        &self.rig
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::Camera;
    use glam::DVec2;

    /// The largest difference between `depth_in_source` of a master depth of 2 m and the depth
    /// of the same points computed in f64 from chi-geometry's rays and the rig's extrinsics, over
    /// the pixels inside the image (circle); and the largest change from 2 m.
    fn depth_in_reference_error(camera: Camera) -> (f64, f64) {
        let (w, h) = (camera.width as usize, camera.height as usize);
        let rig = StereoRig::new(camera, 0.5);
        let rep = Reprojector::new(&rig, &Device::Cpu).unwrap();
        let depth = Tensor::full(2f32, (1, 1, h, w), &Device::Cpu).unwrap();
        let seen = rep.depth_in_source(&depth, View::Master).unwrap();
        let seen: Vec<Vec<f32>> = seen.reshape((h, w)).unwrap().to_vec2().unwrap();
        let kind = camera.projection.depth_kind();
        let (mut error, mut change) = (0f64, 0f64);
        for (i, row) in seen.iter().enumerate() {
            for (j, &d) in row.iter().enumerate() {
                let Some(ray) = camera.unproject(DVec2::new(j as f64, i as f64)) else {
                    continue;
                };
                let point = rig.to_reference(kind.point_on_ray(ray.normalize(), 2.0));
                let expected = match kind {
                    DepthKind::ZDepth => point.z,
                    DepthKind::Range => point.length(),
                };
                error = error.max((d as f64 - expected).abs());
                change = change.max((d as f64 - 2.0).abs());
            }
        }
        (error, change)
    }

    #[test]
    fn the_reference_camera_measures_its_own_depth_of_the_masters_points() {
        // z-depth is the same in both cameras of a rectified pinhole rig; a range is not
        let (error, change) = depth_in_reference_error(Camera::pinhole_hfov(64, 48, 90.0).unwrap());
        assert!(error < 1e-5 && change < 1e-6, "pinhole: {error}, {change}");
        let (error, change) =
            depth_in_reference_error(Camera::equidistant_fov(64, 64, 190.0).unwrap());
        // a point 2 m away seen from 0.5 m to the side: up to sqrt(2^2 + 0.5^2) - 2 and more
        assert!(error < 1e-5 && change > 0.05, "fisheye: {error}, {change}");
    }
}
