//! Coordinate frames: glTF's camera frame versus OpenCV's, and look-at poses.

use glam::{DMat4, DVec3, DVec4};

/// Converts OpenCV camera coordinates (x right, y down, z forward) to glTF camera coordinates
/// (x right, y up, looking down -z), and back (it is its own inverse): diag(1, -1, -1).
/// A glTF camera node's world matrix `M` gives the OpenCV camera-to-world `M * GLTF_TO_OPENCV`.
pub const GLTF_TO_OPENCV: DMat4 = DMat4::from_cols(
    DVec4::new(1.0, 0.0, 0.0, 0.0),
    DVec4::new(0.0, -1.0, 0.0, 0.0),
    DVec4::new(0.0, 0.0, -1.0, 0.0),
    DVec4::new(0.0, 0.0, 0.0, 1.0),
);

/// OpenCV-convention camera-to-world pose at `eye` looking at `target`, with image "up" (-y)
/// as close to world `up` as possible. Returns `None` when eye == target or the view direction is
/// parallel to `up`.
pub fn look_at(eye: DVec3, target: DVec3, up: DVec3) -> Option<DMat4> {
    let z = (target - eye).try_normalize()?;
    let x = z.cross(up).try_normalize()?;
    let y = z.cross(x);
    Some(DMat4::from_cols(
        x.extend(0.0),
        y.extend(0.0),
        z.extend(0.0),
        eye.extend(1.0),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn look_at_points_z_at_target_and_y_down() {
        let pose = look_at(
            DVec3::new(1.0, 2.0, 3.0),
            DVec3::new(1.0, 2.0, -7.0),
            DVec3::Y,
        )
        .unwrap();
        // Forward (+z camera) maps to world -z; camera +y (down) to world -y; +x to world +x.
        assert!((pose.transform_vector3(DVec3::Z) - DVec3::NEG_Z).length() < 1e-12);
        assert!((pose.transform_vector3(DVec3::Y) - DVec3::NEG_Y).length() < 1e-12);
        assert!((pose.transform_vector3(DVec3::X) - DVec3::X).length() < 1e-12);
        assert!(look_at(DVec3::ZERO, DVec3::Y, DVec3::Y).is_none());
    }

    #[test]
    fn gltf_identity_camera_looks_down_negative_z() {
        // An untransformed glTF camera looks down world -z with world +y up.
        let cv = DMat4::IDENTITY * GLTF_TO_OPENCV;
        assert_eq!(cv.transform_vector3(DVec3::Z), DVec3::NEG_Z);
        assert_eq!(cv.transform_vector3(DVec3::Y), DVec3::NEG_Y);
        let expected = look_at(DVec3::ZERO, DVec3::NEG_Z, DVec3::Y).unwrap();
        assert!(cv.abs_diff_eq(expected, 1e-12));
    }
}
