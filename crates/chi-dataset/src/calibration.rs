//! `calibration.json`: the rig in OpenCV's terms, usable with `cv2.fisheye` or `cv2.stereoRectify`.

use chi_geometry::{Projection, StereoRig};
use serde::{Deserialize, Serialize};

/// OpenCV stereo calibration of the rig: camera 1 = left (master), camera 2 = right.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// "fisheye" (use `cv2.fisheye` with D) or "pinhole" (standard model, zero distortion).
    pub opencv_model: String,
    /// (width, height) in pixels.
    pub image_size: [u32; 2],
    /// Left camera matrix K, rows.
    pub k1: [[f64; 3]; 3],
    /// Left distortion: k1..k4 for fisheye, (k1, k2, p1, p2, k3) = 0 for pinhole.
    pub d1: Vec<f64>,
    /// Right camera matrix (equal to K1).
    pub k2: [[f64; 3]; 3],
    /// Right distortion (equal to D1).
    pub d2: Vec<f64>,
    /// Rotation from left to right camera coordinates (X2 = R X1 + T), rows.
    pub r: [[f64; 3]; 3],
    /// Translation from left to right camera coordinates, metres.
    pub t: [f64; 3],
    /// Largest ray angle from the optical axis the lens sees, degrees (the fisheye circle).
    pub max_theta_deg: f64,
}

impl Calibration {
    /// The calibration of a rig.
    pub fn of(rig: &StereoRig) -> Self {
        let (opencv_model, d) = match rig.camera.projection {
            Projection::Pinhole => ("pinhole", vec![0.0; 5]),
            Projection::Equidistant => ("fisheye", vec![0.0; 4]),
            Projection::KannalaBrandt { k } => ("fisheye", k.to_vec()),
        };
        let (r, t) = rig.master_to_reference();
        let k = rig.camera.intrinsics.k_matrix();
        Self {
            opencv_model: opencv_model.into(),
            image_size: [rig.camera.width, rig.camera.height],
            k1: k,
            d1: d.clone(),
            k2: k,
            d2: d,
            r: r.transpose().to_cols_array_2d(),
            t: t.to_array(),
            max_theta_deg: rig.camera.max_theta.to_degrees(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::Camera;

    #[test]
    fn fisheye_rig_has_zero_distortion_and_negative_baseline_translation() {
        let rig = StereoRig {
            camera: Camera::equidistant_fov(320, 320, 190.0).unwrap(),
            baseline: 0.12,
        };
        let c = Calibration::of(&rig);
        assert_eq!(c.opencv_model, "fisheye");
        assert_eq!(c.d1, vec![0.0; 4]);
        assert_eq!(c.t, [-0.12, 0.0, 0.0]);
        assert_eq!(c.r, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(c.k1[0][2], 159.5);
        assert!((c.k1[0][0] - 160.0 / 95f64.to_radians()).abs() < 1e-9);
    }
}
