//! Multi-camera rigs: N named cameras, each with its own lens, image size and pose in the rig
//! frame, and the pairs of them a stereo trainer may use. A pair is a [`StereoRig`]
//! ([`Rig::stereo_pair`]); a two-camera rig is what a [`StereoRig`] always was
//! ([`Rig::from_stereo`]).
//!
//! The rig frame uses OpenCV's axes (x right, y down, z forward); a rig file ([`RigSpec`])
//! writes each camera as a person would: lens model, size, field of view, position and yaw,
//! pitch and roll.

use glam::{DMat3, DMat4, DQuat, DVec3, EulerRot};
use serde::{Deserialize, Serialize};

use crate::{Camera, CameraError, Intrinsics, Projection, RigRotation, StereoRig, View};

/// How a camera is turned in the rig frame: rolled about its optical axis, then pitched about
/// the rig's x axis, then yawed about its y axis (angles in degrees, all 0: looking along +z).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Orientation {
    /// Positive turns the optical axis to the right (towards +x): 90 looks along +x.
    #[serde(default)]
    pub yaw_deg: f64,
    /// Positive turns the optical axis up (towards -y).
    #[serde(default)]
    pub pitch_deg: f64,
    /// Positive turns the camera's x axis towards its y axis (clockwise seen from behind).
    #[serde(default)]
    pub roll_deg: f64,
}

impl Orientation {
    /// The camera's axes in the rig frame, as columns: `Ry(yaw) Rx(pitch) Rz(roll)`.
    pub fn matrix(&self) -> DMat3 {
        DMat3::from_rotation_y(self.yaw_deg.to_radians())
            * DMat3::from_rotation_x(self.pitch_deg.to_radians())
            * DMat3::from_rotation_z(self.roll_deg.to_radians())
    }

    /// The yaw, pitch and roll of a rotation matrix (pitch within +-90 degrees).
    pub fn from_matrix(m: DMat3) -> Self {
        let (yaw, pitch, roll) = DQuat::from_mat3(&m).to_euler(EulerRot::YXZ);
        Self {
            yaw_deg: yaw.to_degrees(),
            pitch_deg: pitch.to_degrees(),
            roll_deg: roll.to_degrees(),
        }
    }

    /// Whether all three angles are 0.
    pub fn is_zero(&self) -> bool {
        *self == Self::default()
    }
}

/// A camera as a person writes it in a rig file: the lens, the image size and the field of
/// view (or explicit intrinsics), built like `chi render`'s flags.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraSpec {
    /// The lens model and its parameters, e.g. `{ model = "double_sphere", xi = -0.2,
    /// alpha = 0.6 }` (the `model` names of [`Projection`]).
    pub lens: Projection,
    /// Image width and height, pixels.
    pub size: [u32; 2],
    /// Field of view, degrees: horizontal for a pinhole (unless `intrinsics` are given), the
    /// image circle for a fisheye model (inscribed in the image unless `intrinsics` are given).
    #[serde(default)]
    pub fov_deg: Option<f64>,
    /// Explicit fx, fy, cx, cy in pixels.
    #[serde(default)]
    pub intrinsics: Option<[f64; 4]>,
}

impl CameraSpec {
    /// The camera, or why the parameters are impossible ("needs fov_deg" included).
    pub fn camera(&self) -> Result<Camera, CameraError> {
        let [w, h] = self.size;
        let k = self
            .intrinsics
            .map(|[fx, fy, cx, cy]| Intrinsics { fx, fy, cx, cy });
        let fov = || {
            self.fov_deg.ok_or(CameraError::Parameters {
                model: self.lens.name(),
                problem: "needs fov_deg (the field of view in degrees)".into(),
            })
        };
        match (self.lens, k) {
            (Projection::Pinhole, Some(k)) => Camera::pinhole(w, h, k),
            (Projection::Pinhole, None) => Camera::pinhole_hfov(w, h, fov()?),
            (projection, Some(k)) => Camera::fisheye(w, h, k, projection, fov()?),
            (projection, None) => Camera::fisheye_fov(w, h, projection, fov()?),
        }
    }
}

/// One camera of a rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCamera {
    /// Its name: the folder of its views (letters, digits, `-`, `_`).
    pub name: String,
    /// Lens, intrinsics and image size.
    pub camera: Camera,
    /// Optical centre in the rig frame, metres.
    pub position: DVec3,
    /// How it is turned in the rig frame.
    pub orientation: Orientation,
}

impl RigCamera {
    /// Camera-to-rig matrix (OpenCV camera frame to rig frame).
    pub fn camera_to_rig(&self) -> DMat4 {
        DMat4::from_mat3_translation(self.orientation.matrix(), self.position)
    }
}

/// Two cameras of a rig used as a stereo pair: depth is predicted for `master`.
#[derive(Debug, Clone, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigPair {
    /// The camera whose depth the network predicts.
    pub master: String,
    /// The second view.
    pub reference: String,
}

/// Why a rig is unusable.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RigError {
    /// A camera's lens parameters are impossible.
    #[error("camera {name:?}: {source}")]
    Camera {
        /// The camera.
        name: String,
        /// Why.
        source: CameraError,
    },
    /// Fewer than two cameras.
    #[error("a rig needs at least two cameras, this one has {0}")]
    TooFewCameras(usize),
    /// No pair listed.
    #[error("the rig lists no pairs: add one (`[[pairs]]` with master and reference camera names) so that a stereo trainer knows which views go together")]
    NoPairs,
    /// A name that cannot name a folder.
    #[error("camera name {0:?} must be non-empty letters, digits, '-' or '_' (it names the folder of the camera's views)")]
    BadName(String),
    /// Two cameras of one name.
    #[error("two cameras are named {0:?}: give each camera its own name")]
    DuplicateName(String),
    /// A pair names a camera the rig lacks.
    #[error("no camera named {name:?} in the rig (it has {known})")]
    UnknownCamera {
        /// The name asked for.
        name: String,
        /// The rig's cameras, comma-separated.
        known: String,
    },
    /// A pair of one camera or of coinciding centres.
    #[error("pair {master}/{reference}: {problem}")]
    Pair {
        /// Master camera.
        master: String,
        /// Reference camera.
        reference: String,
        /// What is wrong.
        problem: String,
    },
    /// A position or angle that is not a finite number.
    #[error("camera {0:?}: position and orientation must be finite numbers")]
    NotFinite(String),
}

/// N cameras on one rig and the pairs a stereo trainer may use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Rig {
    /// The cameras, in the order their views are rendered.
    pub cameras: Vec<RigCamera>,
    /// Stereo pairs; the first is the default one.
    pub pairs: Vec<RigPair>,
}

impl Rig {
    /// A checked rig (see [`Self::validate`]).
    pub fn new(cameras: Vec<RigCamera>, pairs: Vec<RigPair>) -> Result<Self, RigError> {
        let rig = Self { cameras, pairs };
        rig.validate()?;
        Ok(rig)
    }

    /// The two-camera rig of a stereo pair: "left" (the master) at the rig origin and "right"
    /// (the reference) where the pair puts it, one pair left/right.
    pub fn from_stereo(stereo: &StereoRig) -> Self {
        let camera = |view: View, position, orientation| RigCamera {
            name: view.name().into(),
            camera: *stereo.camera_of(view),
            position,
            orientation,
        };
        Self {
            cameras: vec![
                camera(View::Master, DVec3::ZERO, Orientation::default()),
                camera(
                    View::Reference,
                    stereo.reference_centre(),
                    stereo.rotation.orientation(),
                ),
            ],
            pairs: vec![RigPair {
                master: "left".into(),
                reference: "right".into(),
            }],
        }
    }

    /// Fails naming the first problem: fewer than two cameras, no pair, a bad or repeated
    /// name, a non-finite pose, a pair that is not two cameras at distinct centres.
    pub fn validate(&self) -> Result<(), RigError> {
        if self.cameras.len() < 2 {
            return Err(RigError::TooFewCameras(self.cameras.len()));
        }
        for (k, c) in self.cameras.iter().enumerate() {
            let good_char = |ch: char| ch.is_ascii_alphanumeric() || ch == '-' || ch == '_';
            if c.name.is_empty() || !c.name.chars().all(good_char) {
                return Err(RigError::BadName(c.name.clone()));
            }
            if self.cameras[..k].iter().any(|o| o.name == c.name) {
                return Err(RigError::DuplicateName(c.name.clone()));
            }
            let o = c.orientation;
            if !(c.position.is_finite()
                && [o.yaw_deg, o.pitch_deg, o.roll_deg]
                    .iter()
                    .all(|v| v.is_finite()))
            {
                return Err(RigError::NotFinite(c.name.clone()));
            }
        }
        if self.pairs.is_empty() {
            return Err(RigError::NoPairs);
        }
        for p in &self.pairs {
            self.stereo_pair(&p.master, &p.reference)?;
        }
        Ok(())
    }

    /// The camera named `name`.
    pub fn camera(&self, name: &str) -> Result<&RigCamera, RigError> {
        self.cameras
            .iter()
            .find(|c| c.name == name)
            .ok_or_else(|| RigError::UnknownCamera {
                name: name.into(),
                known: self
                    .cameras
                    .iter()
                    .map(|c| c.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", "),
            })
    }

    /// The pair whose `f B / z` the views' disparity maps hold: `Some` when the rig is one
    /// rectified pinhole pair ([`StereoRig::has_disparity`]), two cameras, so that each view's
    /// disparity map means one thing.
    pub fn disparity_pair(&self) -> Option<StereoRig> {
        let pair = self.default_pair();
        let stereo = self.stereo_pair(&pair.master, &pair.reference).ok()?;
        (self.cameras.len() == 2 && stereo.has_disparity()).then_some(stereo)
    }

    /// Whether the views get disparity maps ([`Self::disparity_pair`]).
    pub fn has_disparity(&self) -> bool {
        self.disparity_pair().is_some()
    }

    /// The default pair (the first listed).
    pub fn default_pair(&self) -> &RigPair {
        &self.pairs[0]
    }

    /// The stereo pair of cameras `master` and `reference` (any two cameras of the rig,
    /// listed as a pair or not): the reference's centre and turn in the master's frame.
    pub fn stereo_pair(&self, master: &str, reference: &str) -> Result<StereoRig, RigError> {
        let (m, r) = (self.camera(master)?, self.camera(reference)?);
        let fail = |problem: &str| RigError::Pair {
            master: master.into(),
            reference: reference.into(),
            problem: problem.into(),
        };
        if m.name == r.name {
            return Err(fail("a pair needs two different cameras"));
        }
        let to_master = m.orientation.matrix().transpose();
        // rounding of a turned master's axes (cos 90 deg is 6e-17) must not make a rectified
        // pair look unrectified: components and angles within 1e-12 of 0 are 0
        let t = snap(to_master * (r.position - m.position));
        // exact for a pair along x (every two-camera rig of chi's flags): |t| = |t.x|
        let baseline = if t.y == 0.0 && t.z == 0.0 {
            t.x.abs()
        } else {
            t.length()
        };
        if !(baseline > 0.0) {
            return Err(fail(
                "the two optical centres coincide; move one so that the pair has a baseline",
            ));
        }
        let rotation = if m.orientation.is_zero() {
            RigRotation::from_orientation(r.orientation)
        } else {
            let o = Orientation::from_matrix(to_master * r.orientation.matrix());
            let [yaw_deg, pitch_deg, roll_deg] =
                snap(DVec3::new(o.yaw_deg, o.pitch_deg, o.roll_deg)).to_array();
            RigRotation::from_orientation(Orientation {
                yaw_deg,
                pitch_deg,
                roll_deg,
            })
        };
        Ok(StereoRig {
            camera: m.camera,
            baseline,
            rotation,
            direction: t / baseline,
            reference_camera: None,
        }
        .with_reference_camera(r.camera))
    }
}

/// `v` with the components within 1e-12 of 0 set to 0.
fn snap(v: DVec3) -> DVec3 {
    DVec3::from_array(v.to_array().map(|c| if c.abs() < 1e-12 { 0.0 } else { c }))
}

/// One camera of a rig file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigCameraSpec {
    /// Its name (the folder of its views).
    pub name: String,
    /// Lens, size and field of view.
    pub camera: CameraSpec,
    /// Optical centre in the rig frame, metres (default: the origin).
    #[serde(default)]
    pub position: [f64; 3],
    /// How it is turned (default: looking along the rig's +z).
    #[serde(default)]
    pub orientation: Orientation,
}

/// A rig file's contents (TOML or JSON): cameras as people write them, and pairs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigSpec {
    /// The cameras.
    pub cameras: Vec<RigCameraSpec>,
    /// The stereo pairs; the first is the default one.
    #[serde(default)]
    pub pairs: Vec<RigPair>,
}

impl RigSpec {
    /// The rig, or the first problem naming the camera or pair.
    pub fn build(&self) -> Result<Rig, RigError> {
        let cameras = self
            .cameras
            .iter()
            .map(|c| {
                Ok(RigCamera {
                    name: c.name.clone(),
                    camera: c.camera.camera().map_err(|source| RigError::Camera {
                        name: c.name.clone(),
                        source,
                    })?,
                    position: DVec3::from_array(c.position),
                    orientation: c.orientation,
                })
            })
            .collect::<Result<_, RigError>>()?;
        Rig::new(cameras, self.pairs.clone())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::DVec2;

    fn pinhole() -> Camera {
        Camera::pinhole_hfov(64, 48, 80.0).unwrap()
    }

    fn camera(name: &str, position: DVec3, orientation: Orientation) -> RigCamera {
        RigCamera {
            name: name.into(),
            camera: pinhole(),
            position,
            orientation,
        }
    }

    fn pair(m: &str, r: &str) -> RigPair {
        RigPair {
            master: m.into(),
            reference: r.into(),
        }
    }

    #[test]
    fn orientation_matrix_turns_the_axis_as_documented_and_round_trips() {
        let z = |o: Orientation| o.matrix() * DVec3::Z;
        let yaw = Orientation {
            yaw_deg: 90.0,
            ..Default::default()
        };
        assert!((z(yaw) - DVec3::X).length() < 1e-12);
        let up = Orientation {
            pitch_deg: 90.0,
            ..Default::default()
        };
        assert!((z(up) + DVec3::Y).length() < 1e-12);
        let roll = Orientation {
            roll_deg: 90.0,
            ..Default::default()
        };
        assert!((roll.matrix() * DVec3::X - DVec3::Y).length() < 1e-12);
        let o = Orientation {
            yaw_deg: 130.0,
            pitch_deg: -35.0,
            roll_deg: 12.0,
        };
        let back = Orientation::from_matrix(o.matrix());
        for (a, b) in [
            (o.yaw_deg, back.yaw_deg),
            (o.pitch_deg, back.pitch_deg),
            (o.roll_deg, back.roll_deg),
        ] {
            assert!((a - b).abs() < 1e-9, "{o:?} {back:?}");
        }
    }

    #[test]
    fn a_two_camera_rig_gives_back_its_stereo_pair_exactly() {
        let stereo = StereoRig::new(pinhole(), 0.12).with_rotation(RigRotation {
            toe_in_deg: 3.0,
            pitch_deg: 1.0,
            roll_deg: -2.0,
        });
        let rig = Rig::from_stereo(&stereo);
        rig.validate().unwrap();
        assert_eq!(rig.stereo_pair("left", "right").unwrap(), stereo);
        let rectified = StereoRig::new(pinhole(), 0.12);
        let again = Rig::from_stereo(&rectified)
            .stereo_pair("left", "right")
            .unwrap();
        assert_eq!(again, rectified);
        assert!(again.is_rectified());
    }

    /// A world point seen by two cameras of a rig lands, in the pair's reference camera, where
    /// that camera's own pose (rig pose times camera-to-rig) projects it.
    #[test]
    fn a_pair_of_turned_offset_cameras_maps_points_like_their_poses() {
        let a = camera(
            "a",
            DVec3::new(0.3, -0.1, 0.5),
            Orientation {
                yaw_deg: 40.0,
                pitch_deg: 10.0,
                roll_deg: 5.0,
            },
        );
        let b = camera(
            "b",
            DVec3::new(-0.2, 0.4, 0.1),
            Orientation {
                yaw_deg: 70.0,
                pitch_deg: -5.0,
                roll_deg: 0.0,
            },
        );
        let rig = Rig::new(vec![a.clone(), b.clone()], vec![pair("a", "b")]).unwrap();
        let stereo = rig.stereo_pair("a", "b").unwrap();
        let rig_to_world =
            crate::look_at(DVec3::new(1.0, 2.0, 3.0), DVec3::ZERO, DVec3::Y).unwrap();
        let wa = rig_to_world * a.camera_to_rig();
        let wb = rig_to_world * b.camera_to_rig();
        // the pair's own poses, placed at camera a, are the rig's
        let pair_b = stereo.view_to_world(wa, View::Reference);
        assert!(
            (pair_b - wb)
                .to_cols_array()
                .iter()
                .map(|v| v.abs())
                .fold(0.0, f64::max)
                < 1e-12
        );
        for p_world in [DVec3::new(3.0, 1.0, 2.0), DVec3::new(2.0, 3.5, 4.0)] {
            let in_a = wa.inverse().transform_point3(p_world);
            let in_b = wb.inverse().transform_point3(p_world);
            assert!((stereo.to_reference(in_a) - in_b).length() < 1e-12);
        }
        assert!((stereo.baseline - (b.position - a.position).length()).abs() < 1e-12);
        assert!(!stereo.is_rectified());
    }

    /// A pair of unlike cameras (a pinhole master, a fisheye reference of another size)
    /// projects through each camera's own model: a master pixel's point at a known depth lands
    /// where the reference camera projects the point's reference-frame coordinates, and the
    /// two-camera rig of the pair gives the pair back.
    #[test]
    fn a_pair_of_unlike_cameras_projects_through_each_cameras_own_model() {
        let master = camera("a", DVec3::ZERO, Orientation::default());
        let mut reference = camera("b", DVec3::new(0.2, 0.0, 0.0), Orientation::default());
        reference.camera = Camera::equidistant_fov(80, 60, 190.0).unwrap();
        let rig = Rig::new(
            vec![master.clone(), reference.clone()],
            vec![pair("a", "b")],
        )
        .unwrap();
        let stereo = rig.stereo_pair("a", "b").unwrap();
        assert_eq!(*stereo.camera_of(View::Master), master.camera);
        assert_eq!(*stereo.camera_of(View::Reference), reference.camera);
        assert!(!stereo.has_like_cameras());
        // rectified poses, yet no disparity map: the two images do not share a pixel grid
        assert!(stereo.is_rectified() && !stereo.has_disparity() && !rig.has_disparity());
        let px = DVec2::new(30.0, 20.0);
        let ray = master.camera.unproject(px).unwrap();
        let z = 2.5;
        let point = ray / ray.z * z; // pinhole depth is z
        let expected = reference
            .camera
            .project(point - DVec3::new(0.2, 0.0, 0.0))
            .unwrap();
        let q = stereo.reference_pixel(px, 1.0 / z).unwrap();
        assert!((q - expected).length() < 1e-9, "{q} against {expected}");
        // the reference camera's own model, not the master's, placed it
        let as_master = master.camera.project(point - DVec3::new(0.2, 0.0, 0.0));
        assert!(as_master.is_none_or(|m| (m - q).length() > 1.0));
        assert_eq!(
            Rig::from_stereo(&stereo)
                .stereo_pair("left", "right")
                .unwrap(),
            stereo
        );
        // like cameras name no reference camera of their own
        assert!(StereoRig::new(master.camera, 0.2)
            .with_reference_camera(master.camera)
            .has_like_cameras());
    }

    #[test]
    fn a_rectified_pair_on_a_turned_rig_stays_rectified_despite_rounding() {
        // both cameras look along the rig's +x; the second sits on their common x axis (rig -z)
        let side = Orientation {
            yaw_deg: 90.0,
            ..Default::default()
        };
        let rig = Rig::new(
            vec![
                camera("a", DVec3::new(0.5, 0.0, 0.3), side),
                camera("b", DVec3::new(0.5, 0.0, 0.18), side),
            ],
            vec![pair("a", "b")],
        )
        .unwrap();
        let stereo = rig.stereo_pair("a", "b").unwrap();
        assert!(stereo.is_rectified() && rig.has_disparity(), "{stereo:?}");
        assert!((stereo.baseline - 0.12).abs() < 1e-12);
    }

    #[test]
    fn a_vertical_pair_is_not_rectified_and_its_curves_are_columns() {
        let rig = Rig::new(
            vec![
                camera("top", DVec3::ZERO, Orientation::default()),
                camera("bottom", DVec3::new(0.0, 0.2, 0.0), Orientation::default()),
            ],
            vec![pair("top", "bottom")],
        )
        .unwrap();
        let stereo = rig.stereo_pair("top", "bottom").unwrap();
        assert_eq!(stereo.direction, DVec3::Y);
        assert!(!stereo.is_rectified() && !stereo.has_disparity());
        // a point at inverse depth 0.5 moves up the column by f B / z
        let px = DVec2::new(20.0, 30.0);
        let q = stereo.reference_pixel(px, 0.5).unwrap();
        let f = stereo.camera.intrinsics.fy;
        assert!(
            (q - DVec2::new(20.0, 30.0 - f * 0.2 * 0.5)).length() < 1e-9,
            "{q}"
        );
    }

    #[test]
    fn bad_rigs_are_refused_naming_the_camera_or_pair() {
        let c = |n: &str, x: f64| camera(n, DVec3::new(x, 0.0, 0.0), Orientation::default());
        let err = |cams, pairs| Rig::new(cams, pairs).unwrap_err().to_string();
        assert!(err(vec![c("a", 0.0)], vec![]).contains("at least two"));
        assert!(err(vec![c("a", 0.0), c("b", 1.0)], vec![]).contains("no pairs"));
        assert!(err(vec![c("a", 0.0), c("a", 1.0)], vec![pair("a", "a")]).contains("\"a\""));
        assert!(err(vec![c("a/b", 0.0), c("b", 1.0)], vec![pair("b", "b")]).contains("a/b"));
        let e = err(vec![c("a", 0.0), c("b", 1.0)], vec![pair("a", "c")]);
        assert!(e.contains("\"c\"") && e.contains("a, b"), "{e}");
        assert!(err(vec![c("a", 0.0), c("b", 0.0)], vec![pair("a", "b")]).contains("coincide"));
        let spec = RigSpec {
            cameras: vec![RigCameraSpec {
                name: "front".into(),
                camera: CameraSpec {
                    lens: Projection::Equidistant,
                    size: [64, 64],
                    fov_deg: None,
                    intrinsics: None,
                },
                position: [0.0; 3],
                orientation: Orientation::default(),
            }],
            pairs: vec![],
        };
        let e = spec.build().unwrap_err().to_string();
        assert!(e.contains("front") && e.contains("fov_deg"), "{e}");
        // a parameter the lens model does not have is an error, not ignored
        let stray: Result<CameraSpec, _> = serde_json::from_str(
            r#"{"lens": {"model": "double_sphere", "xi": -0.2, "alpha": 0.6, "beta": 1.0},
                "size": [64, 64], "fov_deg": 180}"#,
        );
        assert!(stray.unwrap_err().to_string().contains("beta"));
    }
}
