//! The stereo pair: two cameras `baseline` metres apart (along the master's x axis unless a
//! `direction` says otherwise), with parallel optical axes unless the reference camera is turned
//! by a [`RigRotation`] (toe-in, pitch, roll). The two are one camera model unless the pair
//! names a `reference_camera` of its own (another lens, other intrinsics or another size). The master view defines the pair's
//! frame. A pair of an N-camera [`crate::Rig`] is one of these ([`crate::Rig::stereo_pair`]).

use glam::{DMat3, DMat4, DVec2, DVec3};
use serde::{Deserialize, Serialize};

use crate::{Camera, Orientation};

/// One of the two views of a stereo pair.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum View {
    /// The view whose depth the network predicts (its camera defines the pair's frame).
    Master,
    /// The second view, `baseline` metres along the pair's `direction` from the master.
    Reference,
}

impl View {
    /// Both views, master first.
    pub const BOTH: [View; 2] = [View::Master, View::Reference];

    /// The other view of the pair.
    pub fn other(self) -> View {
        match self {
            View::Master => View::Reference,
            View::Reference => View::Master,
        }
    }

    /// The camera name of the view in the two-camera rig of a [`StereoRig`]
    /// ([`crate::Rig::from_stereo`]: "left" / "right"). A dataset's folders are named by its
    /// rig's cameras, which need not be these: `chi_dataset::Dataset::camera_of` names them.
    pub fn name(self) -> &'static str {
        match self {
            View::Master => "left",
            View::Reference => "right",
        }
    }
}

/// How the reference camera is turned about its optical centre relative to the master (zero
/// for a rectified rig): first rolled about its optical axis, then pitched about the master's x
/// axis, then toed in about its y axis. Any one makes even pinhole epipolar lines leave the rows.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct RigRotation {
    /// Toe-in, degrees: positive turns the reference's optical axis towards the master's (the
    /// axes cross in front of the rig); minus the reference's [`Orientation::yaw_deg`].
    pub toe_in_deg: f64,
    /// Pitch, degrees: positive turns the reference's optical axis up (towards the master's
    /// -y). Absent in a file (written before pitch existed): 0.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub pitch_deg: f64,
    /// Roll about the reference's optical axis, degrees (positive turns the camera's x axis
    /// towards its y axis, clockwise as seen from behind it; the scene then appears turned
    /// counter-clockwise in its image).
    pub roll_deg: f64,
}

fn is_zero(v: &f64) -> bool {
    *v == 0.0
}

impl RigRotation {
    /// No rotation: a rectified rig.
    pub const NONE: Self = Self {
        toe_in_deg: 0.0,
        pitch_deg: 0.0,
        roll_deg: 0.0,
    };

    /// The same turn as an orientation of the reference in the master's frame.
    pub fn orientation(&self) -> Orientation {
        Orientation {
            yaw_deg: -self.toe_in_deg,
            pitch_deg: self.pitch_deg,
            roll_deg: self.roll_deg,
        }
    }

    /// The turn of a reference camera oriented as `o` in the master's frame.
    pub fn from_orientation(o: Orientation) -> Self {
        Self {
            toe_in_deg: -o.yaw_deg,
            pitch_deg: o.pitch_deg,
            roll_deg: o.roll_deg,
        }
    }

    /// Orientation of the reference camera in the rig frame (its axes as columns).
    pub fn matrix(&self) -> DMat3 {
        self.orientation().matrix()
    }

    /// Whether this is no rotation at all.
    pub fn is_none(&self) -> bool {
        *self == Self::NONE
    }
}

/// Two cameras separated by `baseline` along `direction` (the master's x axis unless given);
/// optical axes parallel unless `rotation` turns the reference camera. [`Self::camera_of`]
/// gives each view's camera.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct StereoRig {
    /// The master camera, and the reference's too unless `reference_camera` is given.
    pub camera: Camera,
    /// Distance between the optical centres, metres.
    pub baseline: f64,
    /// The reference camera's rotation relative to the master (absent in a file: none).
    #[serde(default, skip_serializing_if = "RigRotation::is_none")]
    pub rotation: RigRotation,
    /// Unit direction from the master's optical centre to the reference's, master camera
    /// frame (absent in a file: +x, a horizontal pair with the reference on the right).
    #[serde(default = "x_axis", skip_serializing_if = "is_x_axis")]
    pub direction: DVec3,
    /// The reference camera where it differs from the master's (absent in a file: the same).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reference_camera: Option<Camera>,
}

fn x_axis() -> DVec3 {
    DVec3::X
}

fn is_x_axis(d: &DVec3) -> bool {
    *d == DVec3::X
}

impl StereoRig {
    /// A rectified rig: `camera` twice, `baseline` metres apart, optical axes parallel.
    pub fn new(camera: Camera, baseline: f64) -> Self {
        Self {
            camera,
            baseline,
            rotation: RigRotation::NONE,
            direction: DVec3::X,
            reference_camera: None,
        }
    }

    /// This rig with `camera` as the reference camera (none of its own when it is the master's).
    pub fn with_reference_camera(self, camera: Camera) -> Self {
        Self {
            reference_camera: (camera != self.camera).then_some(camera),
            ..self
        }
    }

    /// The camera of `view`.
    pub fn camera_of(&self, view: View) -> &Camera {
        match (view, &self.reference_camera) {
            (View::Reference, Some(reference)) => reference,
            _ => &self.camera,
        }
    }

    /// Whether both views are one camera model (lens, intrinsics and image size).
    pub fn has_like_cameras(&self) -> bool {
        self.reference_camera.is_none_or(|c| c == self.camera)
    }

    /// This rig with the reference camera turned by `rotation`.
    pub fn with_rotation(self, rotation: RigRotation) -> Self {
        Self { rotation, ..self }
    }

    /// This rig with the reference's centre along `direction` (normalised) from the master's.
    pub fn with_direction(self, direction: DVec3) -> Self {
        Self {
            direction: direction.normalize(),
            ..self
        }
    }

    /// The reference's optical centre in the master's camera frame, metres.
    pub fn reference_centre(&self) -> DVec3 {
        self.direction * self.baseline
    }

    /// Whether the optical axes are parallel, the image rows aligned and the reference on the
    /// master's +x axis: then a pinhole rig of like cameras has epipolar lines along the rows and
    /// a disparity of `f B / z` ([`Self::has_disparity`]).
    pub fn is_rectified(&self) -> bool {
        self.rotation.is_none() && self.direction == DVec3::X
    }

    /// Whether the pair has a disparity map: a rectified ([`Self::is_rectified`]) pinhole rig of
    /// like cameras, whose match of master pixel x is reference pixel `x - f B / z` on the same
    /// row.
    pub fn has_disparity(&self) -> bool {
        self.camera.projection == crate::Projection::Pinhole
            && self.is_rectified()
            && self.has_like_cameras()
    }

    /// Pose of a view's camera in the rig frame (the master's OpenCV camera frame).
    pub fn view_to_rig(&self, view: View) -> DMat4 {
        match view {
            View::Master => DMat4::IDENTITY,
            View::Reference => {
                DMat4::from_mat3_translation(self.rotation.matrix(), self.reference_centre())
            }
        }
    }

    /// Camera-to-world matrix of a view for a rig whose master camera-to-world pose is `rig_to_world`.
    pub fn view_to_world(&self, rig_to_world: DMat4, view: View) -> DMat4 {
        rig_to_world * self.view_to_rig(view)
    }

    /// OpenCV `stereoCalibrate` extrinsics (R, T) mapping master camera coordinates to reference
    /// camera coordinates: X_ref = R X_master + T. For a rectified rig R = I and T =
    /// (-baseline, 0, 0); with a rotation Q of the reference centred at c, R = Q^T and T = -Q^T c.
    pub fn master_to_reference(&self) -> (DMat3, DVec3) {
        let r = self.rotation.matrix().transpose();
        (r, -(r * self.reference_centre()))
    }

    /// `f B` in pixel-metres (the master's `fx`): a rectified pinhole rig of like cameras
    /// ([`Self::has_disparity`]) sees a point at depth `z` with a disparity of `f B / z` pixels
    /// (for a fisheye, the same near its optical axis). The sweeps' inverse-depth unit.
    pub fn focal_baseline(&self) -> f64 {
        self.camera.intrinsics.fx * self.baseline
    }

    /// Where the master pixel `px` (continuous, pixel-centre convention) sees the point at
    /// inverse depth `inverse_depth` along its ray in the reference image: the depth is the
    /// camera's [`crate::DepthKind`] (z-depth for pinhole, range for fisheye), 0 is the point at
    /// infinity. `None` where the master pixel has no ray or the point leaves the reference
    /// lens. A rectified pinhole rig of like cameras gives `px - (f B inverse_depth, 0)`: the
    /// plane sweep of a cost volume along any rig's epipolar curves.
    pub fn reference_pixel(&self, px: DVec2, inverse_depth: f64) -> Option<DVec2> {
        let ray = self.camera.unproject(px)?;
        let ray = match self.camera.projection.depth_kind() {
            crate::DepthKind::ZDepth => ray / ray.z,
            crate::DepthKind::Range => ray.normalize(),
        };
        // the point ray / inverse_depth, scaled by inverse_depth > 0 (projection ignores scale)
        let (r, t) = self.master_to_reference();
        self.camera_of(View::Reference)
            .project(r * ray + t * inverse_depth)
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
        let rig = StereoRig::new(Camera::pinhole_hfov(64, 32, 90.0).unwrap(), 0.12);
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

    #[test]
    fn a_turned_reference_agrees_between_its_pose_and_its_extrinsics_and_leaves_the_rows() {
        let rotation = RigRotation {
            toe_in_deg: 4.0,
            pitch_deg: 0.0,
            roll_deg: 3.0,
        };
        let rig = StereoRig::new(Camera::pinhole_hfov(160, 96, 80.0).unwrap(), 0.3)
            .with_rotation(rotation);
        assert!(!rig.is_rectified());
        // toe-in turns the reference's optical axis towards the master (-x), roll turns its x
        // axis towards its y axis
        let axes = rig.view_to_rig(View::Reference);
        let z = axes.transform_vector3(DVec3::Z);
        assert!(
            (z - DVec3::new(-(4f64.to_radians().sin()), 0.0, 4f64.to_radians().cos())).length()
                < 1e-12
        );
        let x = DMat3::from_rotation_y(4f64.to_radians()) * axes.transform_vector3(DVec3::X);
        assert!(
            (x - DVec3::new(3f64.to_radians().cos(), 3f64.to_radians().sin(), 0.0)).length()
                < 1e-12
        );
        // the extrinsics map master coordinates as the inverse pose does
        let inverse = rig.view_to_rig(View::Reference).inverse();
        for p in [DVec3::new(0.3, -0.2, 2.0), DVec3::new(-1.0, 0.5, 7.5)] {
            assert!((rig.to_reference(p) - inverse.transform_point3(p)).length() < 1e-12);
        }
        // a master pixel's epipolar line is no longer its row: a near and a far point of its
        // ray land on different rows of the reference (4 degrees of toe-in and 3 of roll are
        // several pixels at f = 95 px)
        let ray = rig.camera.unproject(glam::DVec2::new(120.0, 20.0)).unwrap();
        let near = rig.camera.project(rig.to_reference(ray * 1.0)).unwrap();
        let far = rig.camera.project(rig.to_reference(ray * 100.0)).unwrap();
        assert!((near.y - far.y).abs() > 2.0, "{near} {far}");
        let rectified = StereoRig::new(rig.camera, 0.3);
        let near = rectified
            .camera
            .project(rectified.to_reference(ray * 1.0))
            .unwrap();
        let far = rectified
            .camera
            .project(rectified.to_reference(ray * 100.0))
            .unwrap();
        assert!((near.y - far.y).abs() < 1e-9 && (near.y - 20.0).abs() < 1e-9);
    }

    #[test]
    fn the_reference_pixel_of_an_inverse_depth_is_the_projection_of_that_point() {
        use crate::Camera;
        // rectified pinhole: a shift along the row by f B / z
        let pinhole = StereoRig::new(Camera::pinhole_hfov(192, 64, 90.0).unwrap(), 0.4);
        let px = DVec2::new(120.0, 30.0);
        let q = pinhole.reference_pixel(px, 0.5).unwrap();
        assert!(
            (q - DVec2::new(120.0 - 96.0 * 0.4 * 0.5, 30.0)).length() < 1e-9,
            "{q}"
        );
        assert_eq!(pinhole.reference_pixel(px, 0.0).unwrap(), px);
        // fisheye (range) and a turned pinhole (z-depth): against the point placed by hand
        let fisheye = StereoRig::new(Camera::equidistant_fov(112, 112, 190.0).unwrap(), 0.4);
        let turned = pinhole.with_rotation(RigRotation {
            toe_in_deg: 4.0,
            pitch_deg: 0.0,
            roll_deg: 6.0,
        });
        for (rig, range) in [(fisheye, true), (turned, false)] {
            for (px, depth) in [(DVec2::new(20.0, 40.0), 1.7), (DVec2::new(60.0, 50.0), 4.0)] {
                let ray = rig.camera.unproject(px).unwrap();
                let scale = if range { ray.length() } else { ray.z };
                let point = ray * (depth / scale);
                let expected = rig.camera.project(rig.to_reference(point)).unwrap();
                let q = rig.reference_pixel(px, 1.0 / depth).unwrap();
                assert!((q - expected).length() < 1e-9, "{q} vs {expected}");
            }
        }
    }
}
