//! The stereo rig: two identical cameras with parallel optical axes, `baseline` metres apart
//! along the rig's x axis. The left camera is the master view and defines the rig frame.

use glam::{DMat3, DMat4, DVec3};
use serde::{Deserialize, Serialize};

use crate::Camera;

/// One of the two views of the rig.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    /// The left camera, at the rig origin (the view whose depth the network predicts).
    Master,
    /// The right camera, `baseline` metres along +x of the master.
    Reference,
}

impl View {
    /// Both views, master first.
    pub const BOTH: [View; 2] = [View::Master, View::Reference];

    /// Folder / file-name stem of the view ("left" / "right").
    pub fn name(self) -> &'static str {
        match self {
            View::Master => "left",
            View::Reference => "right",
        }
    }
}

/// Two identical cameras separated by `baseline` along the rig's x axis, optical axes parallel.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoRig {
    /// The camera model shared by both views.
    pub camera: Camera,
    /// Distance between the optical centres, metres.
    pub baseline: f64,
}

impl StereoRig {
    /// Pose of a view's camera in the rig frame (the master's OpenCV camera frame).
    pub fn view_to_rig(&self, view: View) -> DMat4 {
        match view {
            View::Master => DMat4::IDENTITY,
            View::Reference => DMat4::from_translation(DVec3::new(self.baseline, 0.0, 0.0)),
        }
    }

    /// Camera-to-world matrix of a view for a rig whose master camera-to-world pose is `rig_to_world`.
    pub fn view_to_world(&self, rig_to_world: DMat4, view: View) -> DMat4 {
        rig_to_world * self.view_to_rig(view)
    }

    /// OpenCV `stereoCalibrate` extrinsics (R, T) mapping master camera coordinates to reference
    /// camera coordinates: X_ref = R X_master + T. For this rig R = I and T = (-baseline, 0, 0).
    pub fn master_to_reference(&self) -> (DMat3, DVec3) {
        (DMat3::IDENTITY, DVec3::new(-self.baseline, 0.0, 0.0))
    }

    /// Maps a point in master camera coordinates into reference camera coordinates.
    pub fn to_reference(&self, p_master: DVec3) -> DVec3 {
        let (r, t) = self.master_to_reference();
        r * p_master + t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::look_at;

    #[test]
    fn reference_is_baseline_to_the_right_of_master_in_world() {
        let rig = StereoRig {
            camera: Camera::pinhole_hfov(64, 32, 90.0).unwrap(),
            baseline: 0.12,
        };
        let pose = look_at(
            DVec3::new(0.0, 1.5, 0.0),
            DVec3::new(0.0, 1.5, -1.0),
            DVec3::Y,
        )
        .unwrap();
        let right = rig
            .view_to_world(pose, View::Reference)
            .transform_point3(DVec3::ZERO);
        // Camera looking down world -z: its right (+x) is world +x.
        assert!((right - DVec3::new(0.12, 1.5, 0.0)).length() < 1e-12);
        // A world point seen by both: reference coordinates = master coordinates - (B, 0, 0).
        let p_world = DVec3::new(0.3, 1.2, -4.0);
        let p_master = pose.inverse().transform_point3(p_world);
        let p_ref = rig
            .view_to_world(pose, View::Reference)
            .inverse()
            .transform_point3(p_world);
        assert!((rig.to_reference(p_master) - p_ref).length() < 1e-12);
    }
}
