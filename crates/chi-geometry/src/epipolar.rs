//! Epipolar curves: where the points along a master pixel's ray appear in the reference view.
//! For a rectified pinhole rig of like cameras this is the pixel's row; for fisheye models it is
//! a curve.

use glam::DVec2;

use crate::{StereoRig, View};

/// Reference-view pixel positions of the points at the given ranges (metres, along the unit ray)
/// of master pixel `px`. Points the reference camera cannot see are left out, so the result
/// is the visible part of the epipolar curve, ordered as `ranges`.
pub fn epipolar_curve(rig: &StereoRig, px: DVec2, ranges: &[f64]) -> Vec<DVec2> {
    let Some(dir) = rig.camera.unproject(px) else {
        return Vec::new();
    };
    let reference = rig.camera_of(View::Reference);
    ranges
        .iter()
        .filter_map(|&s| reference.project(rig.to_reference(dir * s)))
        .collect()
}

/// Geometrically spaced ranges from `near` to `far` (inclusive), for sampling epipolar curves
/// evenly in inverse depth.
pub fn inverse_depth_samples(near: f64, far: f64, count: usize) -> Vec<f64> {
    let count = count.max(2);
    (0..count)
        .map(|i| {
            let a = i as f64 / (count - 1) as f64;
            1.0 / ((1.0 - a) / near + a / far)
        })
        .collect()
}

/// The epipole: the reference camera's optical centre projected into the master view, or `None`
/// when the master camera cannot see it (always for pinhole; visible for FOV > 180 degrees).
pub fn epipole_in_master(rig: &StereoRig) -> Option<DVec2> {
    rig.camera.project(rig.reference_centre())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Camera;

    #[test]
    fn pinhole_epipolar_curve_is_the_same_row_with_disparity_fb_over_z() {
        let cam = Camera::pinhole_hfov(416, 128, 90.0).unwrap();
        let rig = StereoRig::new(cam, 0.5);
        let px = DVec2::new(300.0, 40.0);
        let dir = cam.unproject(px).unwrap();
        let ranges = inverse_depth_samples(1.0, 100.0, 16);
        let curve = epipolar_curve(&rig, px, &ranges);
        assert_eq!(curve.len(), 16);
        for (q, s) in curve.iter().zip(&ranges) {
            assert!((q.y - 40.0).abs() < 1e-9);
            let z = dir.z * s;
            assert!((px.x - q.x - rig.focal_baseline() / z).abs() < 1e-9);
        }
    }

    #[test]
    fn fisheye_epipolar_curve_is_curved_and_tends_to_the_pixel_at_infinity() {
        let cam = Camera::equidistant_fov(320, 320, 190.0).unwrap();
        let rig = StereoRig::new(cam, 0.12);
        let px = DVec2::new(60.0, 60.0);
        let curve = epipolar_curve(&rig, px, &inverse_depth_samples(0.3, 1e6, 32));
        assert!(curve.len() > 20);
        assert!(
            (*curve.last().unwrap() - px).length() < 1e-3,
            "far points land on the same pixel"
        );
        // Not a straight line: the middle sample is off the chord between the ends.
        let (a, b, m) = (curve[0], *curve.last().unwrap(), curve[curve.len() / 2]);
        let chord = (b - a).normalize();
        let off = (m - a).perp_dot(chord).abs();
        assert!(off > 0.5, "curve deviates {off} px from its chord");
    }

    #[test]
    fn epipole_visible_only_beyond_180_degrees() {
        let wide = StereoRig::new(Camera::equidistant_fov(320, 320, 190.0).unwrap(), 0.1);
        let e = epipole_in_master(&wide).unwrap();
        // 90 degrees right of the axis: r = f * pi / 2.
        let k = wide.camera.intrinsics;
        assert!((e.x - (k.cx + k.fx * std::f64::consts::FRAC_PI_2)).abs() < 1e-9);
        let narrow = StereoRig::new(Camera::equidistant_fov(320, 320, 170.0).unwrap(), 0.1);
        assert!(epipole_in_master(&narrow).is_none());
    }
}
