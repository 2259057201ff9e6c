//! `calibration.json`: the rig in OpenCV's terms, usable with `cv2.fisheye`, `cv2.omnidir` or
//! `cv2.stereoRectify`, and each lens in the parameterisation of the tools that calibrate it
//! (Basalt's and Kalibr's camera models), next to chi's own description.

use std::collections::BTreeMap;

use chi_geometry::{Camera, Projection, Rig, RigCamera};
use serde::{Deserialize, Serialize};

/// OpenCV calibration of the rig: at the top, the stereo calibration of its default pair
/// (camera 1 = master, camera 2 = reference, as `cv2.stereoCalibrate` returns it); then every
/// camera and every pair.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Calibration {
    /// "fisheye" (use `cv2.fisheye` with D), "omnidir" (`cv2.omnidir` with D and `xi`),
    /// "pinhole" (standard model, zero distortion) or "none" (a model OpenCV lacks: see `lens`).
    pub opencv_model: String,
    /// (width, height) in pixels.
    pub image_size: [u32; 2],
    /// The default pair's master camera matrix K, rows.
    pub k1: [[f64; 3]; 3],
    /// The master's distortion: k1..k4 for fisheye, k1 k2 p1 p2 for omnidir, (k1, k2, p1, p2, k3) = 0
    /// for pinhole, empty for "none".
    pub d1: Vec<f64>,
    /// The reference's camera matrix (equal to K1 for a pair of like cameras).
    pub k2: [[f64; 3]; 3],
    /// The reference's distortion (equal to D1 for a pair of like cameras; of the reference's
    /// own model, `cameras[]`, when the two lenses differ).
    pub d2: Vec<f64>,
    /// Rotation from master to reference camera coordinates (X2 = R X1 + T), rows.
    pub r: [[f64; 3]; 3],
    /// Translation from master to reference camera coordinates, metres.
    pub t: [f64; 3],
    /// Largest ray angle from the optical axis the lens sees, degrees (the fisheye circle).
    pub max_theta_deg: f64,
    /// `cv2.omnidir`'s xi (the unified model only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xi: Option<f64>,
    /// The lens as chi describes it (`model` and its parameters, `chi_geometry::Projection`);
    /// absent in files written before these models existed (then `opencv_model` says it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lens: Option<Projection>,
    /// The lens as Basalt's calibration writes it, for the models Basalt has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub basalt: Option<BasaltCamera>,
    /// The lens as Kalibr's camchain writes it, for the models Kalibr has.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kalibr: Option<KalibrCamera>,
    /// Every camera of the rig (absent in files of version-1 datasets: the two above).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub cameras: Vec<CameraCalibration>,
    /// Every pair of the rig, the default first (absent in version-1 files).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pairs: Vec<PairCalibration>,
}

/// One camera in OpenCV's and the calibration tools' terms, and its pose on the rig.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CameraCalibration {
    /// The camera's name (its views' folder).
    pub name: String,
    /// "fisheye", "omnidir", "pinhole" or "none", as [`Calibration::opencv_model`].
    pub opencv_model: String,
    /// (width, height) in pixels.
    pub image_size: [u32; 2],
    /// Camera matrix K, rows.
    pub k: [[f64; 3]; 3],
    /// Distortion, as [`Calibration::d1`].
    pub d: Vec<f64>,
    /// `cv2.omnidir`'s xi (the unified model only).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub xi: Option<f64>,
    /// Largest ray angle from the optical axis the lens sees, degrees.
    pub max_theta_deg: f64,
    /// The lens as chi describes it.
    pub lens: Projection,
    /// The lens as Basalt writes it, where Basalt has the model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub basalt: Option<BasaltCamera>,
    /// The lens as Kalibr writes it, where Kalibr has the model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub kalibr: Option<KalibrCamera>,
    /// Camera-to-rig 4x4 matrix, rows (OpenCV camera frame to rig frame, metres).
    pub camera_to_rig: [[f64; 4]; 4],
}

/// One stereo pair as `cv2.stereoCalibrate` returns it: X_reference = R X_master + T.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairCalibration {
    /// The master camera's name.
    pub master: String,
    /// The reference camera's name.
    pub reference: String,
    /// Rotation from master to reference camera coordinates, rows.
    pub r: [[f64; 3]; 3],
    /// Translation from master to reference camera coordinates, metres.
    pub t: [f64; 3],
    /// Distance between the optical centres, metres.
    pub baseline: f64,
}

/// One camera of Basalt's `calibration.json` (`value0.intrinsics[i]`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BasaltCamera {
    /// "pinhole", "kb4", "ds", "eucm" or "ucm".
    pub camera_type: String,
    /// fx, fy, cx, cy and the model's parameters by Basalt's names.
    pub intrinsics: BTreeMap<String, f64>,
}

/// One camera of a Kalibr camchain (`cam0`), as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct KalibrCamera {
    /// "pinhole", "ds", "eucm" or "omni".
    pub camera_model: String,
    /// The model's parameters then fu, fv, pu, pv, in Kalibr's order.
    pub intrinsics: Vec<f64>,
    /// "none", "equidistant" (Kannala-Brandt) or "radtan".
    pub distortion_model: String,
    /// The distortion coefficients of `distortion_model`.
    pub distortion_coeffs: Vec<f64>,
    /// (width, height) in pixels.
    pub resolution: [u32; 2],
}

/// Basalt's description of `camera`, `None` for the models Basalt does not have.
fn basalt(camera: &Camera) -> Option<BasaltCamera> {
    let k = camera.intrinsics;
    let (camera_type, fx, fy, extra): (&str, f64, f64, Vec<(&str, f64)>) = match camera.projection {
        Projection::Pinhole => ("pinhole", k.fx, k.fy, vec![]),
        Projection::Equidistant => (
            "kb4",
            k.fx,
            k.fy,
            vec![("k1", 0.0), ("k2", 0.0), ("k3", 0.0), ("k4", 0.0)],
        ),
        Projection::KannalaBrandt { k: d } => (
            "kb4",
            k.fx,
            k.fy,
            vec![("k1", d[0]), ("k2", d[1]), ("k3", d[2]), ("k4", d[3])],
        ),
        Projection::DoubleSphere { xi, alpha } => {
            ("ds", k.fx, k.fy, vec![("xi", xi), ("alpha", alpha)])
        }
        Projection::ExtendedUnified { alpha, beta } => {
            ("eucm", k.fx, k.fy, vec![("alpha", alpha), ("beta", beta)])
        }
        // Basalt's ucm divides by alpha d + (1 - alpha) z: alpha = xi / (1 + xi), f / (1 + xi)
        Projection::Unified { xi, k: d, p } if d == [0.0; 2] && p == [0.0; 2] => (
            "ucm",
            k.fx / (1.0 + xi),
            k.fy / (1.0 + xi),
            vec![("alpha", xi / (1.0 + xi))],
        ),
        _ => return None,
    };
    let mut intrinsics: BTreeMap<String, f64> =
        [("fx", fx), ("fy", fy), ("cx", k.cx), ("cy", k.cy)]
            .map(|(n, v)| (n.to_string(), v))
            .into();
    intrinsics.extend(extra.into_iter().map(|(n, v)| (n.to_string(), v)));
    Some(BasaltCamera {
        camera_type: camera_type.into(),
        intrinsics,
    })
}

/// Kalibr's description of `camera`, `None` for the models Kalibr does not have.
fn kalibr(camera: &Camera) -> Option<KalibrCamera> {
    let k = camera.intrinsics;
    let focal = [k.fx, k.fy, k.cx, k.cy];
    let (camera_model, params, distortion_model, coeffs) = match camera.projection {
        Projection::Pinhole => ("pinhole", vec![], "none", vec![]),
        Projection::Equidistant => ("pinhole", vec![], "equidistant", vec![0.0; 4]),
        Projection::KannalaBrandt { k: d } => ("pinhole", vec![], "equidistant", d.to_vec()),
        Projection::DoubleSphere { xi, alpha } => ("ds", vec![xi, alpha], "none", vec![]),
        Projection::ExtendedUnified { alpha, beta } => ("eucm", vec![alpha, beta], "none", vec![]),
        Projection::Unified { xi, k: d, p } => {
            ("omni", vec![xi], "radtan", vec![d[0], d[1], p[0], p[1]])
        }
        _ => return None,
    };
    Some(KalibrCamera {
        camera_model: camera_model.into(),
        intrinsics: params.into_iter().chain(focal).collect(),
        distortion_model: distortion_model.into(),
        distortion_coeffs: coeffs,
        resolution: [camera.width, camera.height],
    })
}

/// OpenCV's name, distortion vector and xi of a lens.
fn opencv(camera: &Camera) -> (&'static str, Vec<f64>, Option<f64>) {
    match camera.projection {
        Projection::Pinhole => ("pinhole", vec![0.0; 5], None),
        Projection::Equidistant => ("fisheye", vec![0.0; 4], None),
        Projection::KannalaBrandt { k } => ("fisheye", k.to_vec(), None),
        Projection::Unified { xi, k, p } => ("omnidir", vec![k[0], k[1], p[0], p[1]], Some(xi)),
        _ => ("none", vec![], None),
    }
}

impl CameraCalibration {
    /// The calibration of one camera of a rig.
    pub fn of(rig_camera: &RigCamera) -> Self {
        let camera = &rig_camera.camera;
        let (opencv_model, d, xi) = opencv(camera);
        Self {
            name: rig_camera.name.clone(),
            opencv_model: opencv_model.into(),
            image_size: [camera.width, camera.height],
            k: camera.intrinsics.k_matrix(),
            d,
            xi,
            max_theta_deg: camera.max_theta.to_degrees(),
            lens: camera.projection,
            basalt: basalt(camera),
            kalibr: kalibr(camera),
            camera_to_rig: crate::to_rows(rig_camera.camera_to_rig()),
        }
    }
}

impl Calibration {
    /// The calibration of a rig.
    pub fn of(rig: &Rig) -> Self {
        let pairs: Vec<PairCalibration> = rig
            .pairs
            .iter()
            .map(|p| {
                let stereo = rig
                    .stereo_pair(&p.master, &p.reference)
                    .expect("a rig's listed pairs are valid");
                let (r, t) = stereo.master_to_reference();
                PairCalibration {
                    master: p.master.clone(),
                    reference: p.reference.clone(),
                    r: r.transpose().to_cols_array_2d(),
                    t: t.to_array(),
                    baseline: stereo.baseline,
                }
            })
            .collect();
        let cameras: Vec<CameraCalibration> =
            rig.cameras.iter().map(CameraCalibration::of).collect();
        let first = &pairs[0];
        let find = |name: &str| {
            cameras
                .iter()
                .find(|c| c.name == name)
                .expect("a pair's cameras are the rig's")
        };
        let (master, reference) = (find(&first.master).clone(), find(&first.reference));
        Self {
            opencv_model: master.opencv_model,
            image_size: master.image_size,
            k1: master.k,
            d1: master.d,
            k2: reference.k,
            d2: reference.d.clone(),
            r: first.r,
            t: first.t,
            max_theta_deg: master.max_theta_deg,
            xi: master.xi,
            lens: Some(master.lens),
            basalt: master.basalt,
            kalibr: master.kalibr,
            cameras: cameras.clone(),
            pairs,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::{Camera, StereoRig};

    #[test]
    fn fisheye_rig_has_zero_distortion_and_negative_baseline_translation() {
        let rig = StereoRig::new(Camera::equidistant_fov(320, 320, 190.0).unwrap(), 0.12);
        let c = Calibration::of(&Rig::from_stereo(&rig));
        assert_eq!(c.opencv_model, "fisheye");
        assert_eq!(c.d1, vec![0.0; 4]);
        assert_eq!(c.t, [-0.12, 0.0, 0.0]);
        assert_eq!(c.r, [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(c.k1[0][2], 159.5);
        assert!((c.k1[0][0] - 160.0 / 95f64.to_radians()).abs() < 1e-9);
        assert_eq!(c.lens, Some(Projection::Equidistant));
        assert_eq!(c.basalt.unwrap().camera_type, "kb4");
        assert_eq!(c.kalibr.unwrap().distortion_model, "equidistant");
    }

    #[test]
    fn each_lens_is_written_in_the_parameters_its_tools_read() {
        let k = chi_geometry::Intrinsics {
            fx: 40.0,
            fy: 41.0,
            cx: 63.5,
            cy: 63.5,
        };
        let cal = |projection| {
            Calibration::of(&Rig::from_stereo(&StereoRig::new(
                Camera::fisheye(128, 128, k, projection, 190.0).unwrap(),
                0.1,
            )))
        };
        let ds = cal(Projection::DoubleSphere {
            xi: -0.2,
            alpha: 0.6,
        });
        assert_eq!(ds.opencv_model, "none");
        let b = ds.basalt.unwrap();
        assert_eq!(
            (
                b.camera_type.as_str(),
                b.intrinsics["xi"],
                b.intrinsics["alpha"]
            ),
            ("ds", -0.2, 0.6)
        );
        assert_eq!(
            ds.kalibr.unwrap().intrinsics,
            vec![-0.2, 0.6, 40.0, 41.0, 63.5, 63.5]
        );
        let mei = cal(Projection::Unified {
            xi: 1.5,
            k: [-0.1, 0.01],
            p: [1e-3, 2e-3],
        });
        assert_eq!((mei.opencv_model.as_str(), mei.xi), ("omnidir", Some(1.5)));
        assert_eq!(mei.d1, vec![-0.1, 0.01, 1e-3, 2e-3]);
        assert!(mei.basalt.is_none(), "Basalt's ucm has no distortion");
        let k2 = mei.kalibr.unwrap();
        assert_eq!(
            (k2.camera_model.as_str(), k2.distortion_model.as_str()),
            ("omni", "radtan")
        );
        // without distortion, Basalt's ucm: alpha = xi / (1 + xi), f / (1 + xi)
        let ucm = cal(Projection::Unified {
            xi: 1.5,
            k: [0.0; 2],
            p: [0.0; 2],
        })
        .basalt
        .unwrap();
        assert_eq!((ucm.intrinsics["alpha"], ucm.intrinsics["fx"]), (0.6, 16.0));
        let es = cal(Projection::Equisolid);
        assert!(es.basalt.is_none() && es.kalibr.is_none() && es.d1.is_empty());
        assert_eq!(es.lens, Some(Projection::Equisolid));
        // a file written before the lens fields existed still reads
        let mut json = serde_json::to_value(&es).unwrap();
        json.as_object_mut().unwrap().remove("lens");
        let old: Calibration = serde_json::from_value(json).unwrap();
        assert_eq!(old.lens, None);
    }
}
