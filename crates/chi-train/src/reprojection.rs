//! Reprojection between the two views of a rig for every camera model: target-view depth ->
//! 3D points -> the rig transform -> projection into the source view -> sampled source image.
//! Depth is the quantity the model predicts: z-depth for pinhole rigs, range for fisheye rigs.

use std::sync::{Arc, Mutex};

use candle_core::{Device, DeviceLocation, Result, Tensor};
use chi_geometry::{DepthKind, Projection, StereoRig, View};
use glam::{DMat3, DVec3};

use crate::camera_tensor::{pixel_rays, project_depth, DepthPoints};
use chi_nn::grid_sample::bilinear_samples;

/// Warps images between the views of one rig at one image size (each view through its own
/// camera model, [`StereoRig::camera_of`]).
pub struct Reprojector {
    rig: StereoRig,
    /// Per view (master, reference): the per-pixel factors turning the view's depth into a 3D
    /// point, ray / ray.z for a pinhole camera, the unit ray otherwise; `(1, 3, H, W)`.
    point_per_depth: [Tensor; 2],
    /// Per target view: its points in the other (source) view's camera frame,
    /// `depth * (R factor) + T` with the rigid motion of [`motion_to_source`].
    in_source: [DepthPoints; 2],
    /// Per view: 1 inside the view's own image circle, `(1, 1, H, W)`.
    own_valid: [Tensor; 2],
}

/// The reprojectors of the most recently warped rigs (at most `capacity`, the newest first).
struct RecentRigs {
    entries: Mutex<Vec<(StereoRig, DeviceLocation, Arc<Reprojector>)>>,
    capacity: usize,
}

impl RecentRigs {
    const fn new(capacity: usize) -> Self {
        Self {
            entries: Mutex::new(Vec::new()),
            capacity,
        }
    }

    /// The kept reprojector of `rig` on `device`, or a new one, kept.
    fn get(&self, rig: &StereoRig, device: &Device) -> Result<Arc<Reprojector>> {
        let location = device.location();
        type Entries = [(StereoRig, DeviceLocation, Arc<Reprojector>)];
        let found = |entries: &Entries| {
            entries
                .iter()
                .find(|(r, l, _)| r == rig && *l == location)
                .map(|(_, _, rep)| rep.clone())
        };
        // a panic elsewhere while the lock was held leaves a usable list
        let lock = || {
            self.entries
                .lock()
                .unwrap_or_else(|poisoned| poisoned.into_inner())
        };
        if let Some(rep) = found(&lock()) {
            return Ok(rep);
        }
        let rep = Arc::new(Reprojector::new(rig, device)?);
        let mut entries = lock();
        if found(&entries).is_none() {
            entries.insert(0, (*rig, location, rep.clone()));
            entries.truncate(self.capacity);
        }
        Ok(rep)
    }
}

/// The process's reprojectors of [`Reprojector::shared`].
static SHARED: RecentRigs = RecentRigs::new(4);

/// The index of a view in the per-view arrays of a [`Reprojector`].
fn slot(view: View) -> usize {
    match view {
        View::Master => 0,
        View::Reference => 1,
    }
}

/// `(R, T)` of `X_source = R X_target + T`: the calibration's extrinsics for the master as
/// target, their inverse `R^T (X - T)` for the reference. For a rectified rig R = I and
/// T = (-B, 0, 0).
fn motion_to_source(rig: &StereoRig, target: View) -> (DMat3, DVec3) {
    let (r, t) = rig.master_to_reference();
    match target {
        View::Master => (r, t),
        View::Reference => (r.transpose(), -(r.transpose() * t)),
    }
}

impl Reprojector {
    /// Precomputes the pixel rays of the rig's cameras.
    pub fn new(rig: &StereoRig, device: &Device) -> Result<Self> {
        let per_view = |view: View| -> Result<(Tensor, Tensor)> {
            let camera = rig.camera_of(view);
            let (rays, valid) = pixel_rays(camera, device)?;
            let point_per_depth = match camera.projection {
                Projection::Pinhole => rays.broadcast_div(&rays.narrow(1, 2, 1)?)?,
                _ => rays,
            };
            Ok((point_per_depth, valid))
        };
        let (master, reference) = (per_view(View::Master)?, per_view(View::Reference)?);
        let in_source = |target: View, factors: &Tensor| -> Result<DepthPoints> {
            let (r, t) = motion_to_source(rig, target);
            DepthPoints::new(factors, r, t)
        };
        Ok(Self {
            rig: *rig,
            in_source: [
                in_source(View::Master, &master.0)?,
                in_source(View::Reference, &reference.0)?,
            ],
            point_per_depth: [master.0, reference.0],
            own_valid: [master.1, reference.1],
        })
    }

    /// The reprojector of `rig` on `device`, built once and reused while the rig is among the
    /// last few asked for: a training run's batches share their rig from step to step (unless
    /// random crops move its principal points), and building one unprojects every pixel of
    /// both views in f64.
    pub fn shared(rig: &StereoRig, device: &Device) -> Result<Arc<Self>> {
        SHARED.get(rig, device)
    }

    /// 3D points `(B, 3, H, W)` in the camera frame of `view` from its depth `(B, 1, H, W)`.
    pub fn points(&self, depth: &Tensor, view: View) -> Result<Tensor> {
        self.point_per_depth[slot(view)].broadcast_mul(depth)
    }

    /// Reconstructs the `target` view from the other view's image `source` `(B, 3, H, W)` using
    /// the target's `depth` `(B, 1, H, W)`. Returns the warped image and the validity mask
    /// `(B, 1, H, W)`: inside the target's lens circle, and projecting inside the source image
    /// (`[0, W - 1] x [0, H - 1]`, where all four taps of the bilinear sample lie in it) and its
    /// lens circle.
    pub fn warp(&self, source: &Tensor, depth: &Tensor, target: View) -> Result<(Tensor, Tensor)> {
        let (b, _, h, w) = depth.dims4()?;
        let camera = self.rig.camera_of(target.other());
        let (_, _, sh, sw) = source.dims4()?;
        if (sw, sh) != (camera.width as usize, camera.height as usize) {
            candle_core::bail!(
                "warp: source image {sw}x{sh} is not the {}x{} of its camera; warp images of the \
                 rig's own size",
                camera.width,
                camera.height
            );
        }
        let (x, y, in_source) = project_depth(camera, &self.in_source[slot(target)], depth)?;
        let warped = bilinear_samples(source, &x, &y)?;
        let valid = in_source.broadcast_mul(&self.own_valid[slot(target)])?;
        debug_assert_eq!(valid.dims(), &[b, 1, h, w]);
        Ok((warped, valid))
    }

    /// The depth `(B, 1, H, W)` that the other view's camera measures for the `target` view's
    /// points at `depth` (its own kind: z-depth for a pinhole camera, range otherwise). On a
    /// rectified pinhole rig it is `depth` itself.
    pub fn depth_in_source(&self, depth: &Tensor, target: View) -> Result<Tensor> {
        let moved = self.in_source(depth, target)?;
        match self.rig.camera_of(target.other()).projection.depth_kind() {
            DepthKind::ZDepth => moved.narrow(1, 2, 1),
            DepthKind::Range => moved.sqr()?.sum_keepdim(1)?.sqrt(),
        }
    }

    /// The `target` view's points at `depth` in the other view's camera frame, `(B, 3, H, W)`.
    fn in_source(&self, depth: &Tensor, target: View) -> Result<Tensor> {
        self.in_source[slot(target)].of(depth)
    }

    /// A view's own validity (its lens circle), `(1, 1, H, W)`.
    pub fn own_valid(&self, view: View) -> &Tensor {
        &self.own_valid[slot(view)]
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

    #[test]
    fn a_kept_reprojector_is_reused_for_the_same_rig_and_rebuilt_for_another() {
        let camera = Camera::pinhole_hfov(16, 12, 90.0).unwrap();
        let (a, b) = (StereoRig::new(camera, 0.5), StereoRig::new(camera, 0.25));
        let recent = RecentRigs::new(3);
        let first = recent.get(&a, &Device::Cpu).unwrap();
        assert!(Arc::ptr_eq(&first, &recent.get(&a, &Device::Cpu).unwrap()));
        let other = recent.get(&b, &Device::Cpu).unwrap();
        assert!(!Arc::ptr_eq(&first, &other));
        assert_eq!(*other.rig(), b);
        assert!(Arc::ptr_eq(&first, &recent.get(&a, &Device::Cpu).unwrap()));
        // pushed out by newer rigs, it is built again, for the same rig
        for k in 0..3 {
            let rig = StereoRig::new(camera, 1.0 + k as f64);
            recent.get(&rig, &Device::Cpu).unwrap();
        }
        let again = recent.get(&a, &Device::Cpu).unwrap();
        assert!(!Arc::ptr_eq(&first, &again));
        assert_eq!(*again.rig(), a);
        assert_eq!(*Reprojector::shared(&a, &Device::Cpu).unwrap().rig(), a);
    }

    /// A ramp image `(1, 3, h, w)`: the pixel's column and row in the first two channels.
    fn ramp(h: usize, w: usize) -> Tensor {
        let ramp: Vec<f32> = (0..3 * h * w)
            .map(|k| match k / (h * w) {
                0 => (k % w) as f32,
                1 => ((k / w) % h) as f32,
                _ => 0.0,
            })
            .collect();
        Tensor::from_vec(ramp, (1, 3, h, w), &Device::Cpu).unwrap()
    }

    /// The master's points at 2 m warped from a ramp in the reference: over the pixels that
    /// land inside the reference (a pixel clear of its edge), how many, the largest distance
    /// of the warped coordinates from chi-geometry's f64 `reference_pixel`, and the largest
    /// difference of `depth_in_source` from `expected` (of the master's ray at the pixel).
    fn master_warp_errors(rig: &StereoRig, expected: impl Fn(DVec3) -> f64) -> (usize, f64, f64) {
        let master = rig.camera_of(View::Master);
        let (w, h) = (master.width as usize, master.height as usize);
        let rep = Reprojector::new(rig, &Device::Cpu).unwrap();
        let depth = Tensor::full(2f32, (1, 1, h, w), &Device::Cpu).unwrap();
        let (warped, valid) = rep.warp(&ramp(h, w), &depth, View::Master).unwrap();
        let warped: Vec<Vec<Vec<f32>>> = warped.squeeze(0).unwrap().to_vec3().unwrap();
        let valid: Vec<Vec<f32>> = valid.reshape((h, w)).unwrap().to_vec2().unwrap();
        let seen = rep.depth_in_source(&depth, View::Master).unwrap();
        let seen: Vec<Vec<f32>> = seen.reshape((h, w)).unwrap().to_vec2().unwrap();
        let (mut checked, mut error, mut depth_error) = (0, 0f64, 0f64);
        for i in 0..h {
            for j in 0..w {
                let px = DVec2::new(j as f64, i as f64);
                let q = rig.reference_pixel(px, 0.5).unwrap();
                let inner = q.x > 1.0 && q.y > 1.0 && q.x < w as f64 - 2.0 && q.y < h as f64 - 2.0;
                if valid[i][j] < 0.5 || !inner {
                    continue;
                }
                checked += 1;
                let got = DVec2::new(warped[0][i][j] as f64, warped[1][i][j] as f64);
                error = error.max((got - q).length());
                let ray = master.unproject(px).unwrap();
                depth_error = depth_error.max((seen[i][j] as f64 - expected(ray)).abs());
            }
        }
        (checked, error, depth_error)
    }

    /// A turned rig (toe-in, pitch and roll): the master's points at 2 m land where
    /// chi-geometry's f64 `reference_pixel` puts them, the reference measures the depth of
    /// chi-geometry's `to_reference` point, and the reference's points at its own depth come
    /// back to the master pixel they were seen at (the inverse motion).
    #[test]
    fn a_turned_rig_warps_where_the_geometry_says_in_both_directions() {
        let (w, h) = (64usize, 48usize);
        let camera = Camera::pinhole_hfov(w as u32, h as u32, 90.0).unwrap();
        let rig = StereoRig::new(camera, 0.5).with_rotation(chi_geometry::RigRotation {
            toe_in_deg: 4.0,
            pitch_deg: -2.0,
            roll_deg: 3.0,
        });
        let (checked, error, depth_error) =
            master_warp_errors(&rig, |ray| rig.to_reference(ray / ray.z * 2.0).z);
        assert!(checked > h * w / 4, "only {checked} pixels land inside");
        assert!(error < 1e-3, "warped coordinates off by {error} px");
        assert!(depth_error < 1e-5, "reference depth off by {depth_error} m");
        // the reference's points at the depth it measures go back to the master's pixels
        let rep = Reprojector::new(&rig, &Device::Cpu).unwrap();
        let depth = Tensor::full(2f32, (1, 1, h, w), &Device::Cpu).unwrap();
        let back_depth = rep.depth_in_source(&depth, View::Reference).unwrap();
        let (back, valid) = rep.warp(&ramp(h, w), &depth, View::Reference).unwrap();
        let back: Vec<Vec<Vec<f32>>> = back.squeeze(0).unwrap().to_vec3().unwrap();
        let valid: Vec<Vec<f32>> = valid.reshape((h, w)).unwrap().to_vec2().unwrap();
        let back_depth: Vec<Vec<f32>> = back_depth.reshape((h, w)).unwrap().to_vec2().unwrap();
        let (mut checked, mut error) = (0, 0f64);
        for i in 2..h - 2 {
            for j in 2..w - 2 {
                if valid[i][j] < 0.5 {
                    continue;
                }
                // the master pixel of the reference pixel (j, i) at 2 m, and back
                let q = DVec2::new(back[0][i][j] as f64, back[1][i][j] as f64);
                let d = back_depth[i][j] as f64;
                if let Some(p) = rig.reference_pixel(q, 1.0 / d) {
                    checked += 1;
                    error = error.max((p - DVec2::new(j as f64, i as f64)).length());
                }
            }
        }
        assert!(checked > h * w / 4, "only {checked} pixels come back");
        assert!(error < 1e-2, "round trip off by {error} px");
    }

    /// A pair of unlike cameras (a pinhole master, an equidistant fisheye reference of the same
    /// size): the master's points at 2 m land where chi-geometry's f64 `reference_pixel` puts
    /// them (a ramp image in the reference gives back the pixel coordinates), and the reference
    /// measures them as ranges, its own depth kind.
    #[test]
    fn each_view_goes_through_its_own_camera_in_an_unlike_pair() {
        let (w, h) = (64usize, 48usize);
        let master = Camera::pinhole_hfov(w as u32, h as u32, 90.0).unwrap();
        let fisheye = Camera::equidistant_fov(w as u32, h as u32, 190.0).unwrap();
        let rig = StereoRig::new(master, 0.5).with_reference_camera(fisheye);
        let (checked, error, depth_error) =
            master_warp_errors(&rig, |ray| rig.to_reference(ray / ray.z * 2.0).length());
        assert!(checked > h * w / 4, "only {checked} pixels land inside");
        assert!(error < 1e-3, "warped coordinates off by {error} px");
        assert!(depth_error < 1e-5, "reference range off by {depth_error} m");
        // the same rig with a pinhole reference would put them elsewhere
        let like = StereoRig::new(master, 0.5);
        let far = (0..h * w)
            .filter_map(|k| {
                let px = DVec2::new((k % w) as f64, (k / w) as f64);
                Some((like.reference_pixel(px, 0.5)? - rig.reference_pixel(px, 0.5)?).length())
            })
            .fold(0f64, f64::max);
        assert!(
            far > 5.0,
            "the two reference models differ by only {far} px"
        );
    }
}
