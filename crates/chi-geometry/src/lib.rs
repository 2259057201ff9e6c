//! Camera models (pinhole and the fisheye lenses), multi-camera rigs, the stereo pair and epipolar
//! curves: the one truth for geometry in chi.
//!
//! Conventions (see `docs/conventions.md`):
//! - Camera frame: OpenCV, x right, y down, z forward (optical axis).
//! - Pixel coordinates: continuous, the centre of pixel (column i, row j) is at (i, j), as in
//!   OpenCV; the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5].
//! - glTF cameras look down -z with +y up; [`frames::GLTF_TO_OPENCV`] converts.

pub mod axis_angle;
pub mod camera;
pub mod camera_rig;
pub mod curve_fit;
pub mod epipolar;
pub mod frames;
pub mod rig;

pub use camera::{Camera, CameraError, DepthKind, ImageCircle, Intrinsics, Projection};
pub use camera_rig::{
    CameraSpec, Orientation, Rig, RigCamera, RigCameraSpec, RigError, RigPair, RigSpec,
};
pub use epipolar::{epipolar_curve, epipole_in_master, inverse_depth_samples};
pub use frames::{look_at, GLTF_TO_OPENCV};
pub use rig::{RigRotation, StereoRig, View};
