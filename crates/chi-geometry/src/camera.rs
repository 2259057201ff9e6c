//! Central camera models with exact `project` / `unproject` inverses.
//!
//! Every model here is radially symmetric about the principal point: a ray at angle `theta`
//! from the optical axis lands at normalised radius `r = d(theta)` (in units of the focal
//! length), with `d(theta) = tan(theta)` (pinhole), `theta` (equidistant) or
//! `theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)` (Kannala-Brandt, OpenCV's
//! `cv2.fisheye`). Pixel = (fx * r * cos(phi) + cx, fy * r * sin(phi) + cy).

use glam::{DVec2, DVec3};
use serde::{Deserialize, Serialize};

/// Errors from building a camera with impossible parameters.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CameraError {
    /// A field of view outside the range the model supports.
    #[error("field of view {fov_deg} deg is outside (0, {max_deg}) for the {model} model")]
    FieldOfView {
        /// Requested field of view in degrees.
        fov_deg: f64,
        /// Largest supported field of view in degrees.
        max_deg: f64,
        /// The model's name.
        model: &'static str,
    },
    /// An image size with a zero side.
    #[error("image size {width}x{height} must be at least 1x1")]
    Size {
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
    /// A non-finite or non-positive focal length, or non-finite principal point.
    #[error("intrinsics fx={fx} fy={fy} cx={cx} cy={cy} must be finite with fx, fy > 0")]
    Intrinsics {
        /// Focal length x.
        fx: f64,
        /// Focal length y.
        fy: f64,
        /// Principal point x.
        cx: f64,
        /// Principal point y.
        cy: f64,
    },
    /// Kannala-Brandt coefficients whose radius is not increasing up to the maximum angle.
    #[error("Kannala-Brandt coefficients {k:?} are not monotonic up to theta = {theta_max} rad")]
    NotMonotonic {
        /// The distortion coefficients.
        k: [f64; 4],
        /// The largest angle that must be covered.
        theta_max: f64,
    },
}

/// Largest field of view of a fisheye camera (degrees).
pub const MAX_FISHEYE_FOV_DEG: f64 = 220.0;
/// Largest horizontal field of view of a pinhole camera (degrees).
pub const MAX_PINHOLE_FOV_DEG: f64 = 170.0;

/// Focal lengths and principal point in pixels (OpenCV's K matrix).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point x, pixels (pixel-centre convention: centred is (W - 1) / 2).
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
}

impl Intrinsics {
    /// The 3x3 matrix K, row-major.
    pub fn k_matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// The radial projection function of a camera model.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case")]
pub enum Projection {
    /// Rectilinear: r = tan(theta).
    Pinhole,
    /// Equidistant fisheye: r = theta.
    Equidistant,
    /// Kannala-Brandt / OpenCV fisheye: r = theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8).
    KannalaBrandt {
        /// Coefficients k1..k4 (OpenCV's D).
        k: [f64; 4],
    },
}

impl Projection {
    /// Normalised image radius for a ray at `theta` radians from the optical axis.
    pub fn radius(&self, theta: f64) -> f64 {
        match self {
            Projection::Pinhole => theta.tan(),
            Projection::Equidistant => theta,
            Projection::KannalaBrandt { k } => {
                let t2 = theta * theta;
                theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
            }
        }
    }

    /// Derivative of [`Projection::radius`] with respect to theta.
    pub fn radius_derivative(&self, theta: f64) -> f64 {
        match self {
            Projection::Pinhole => 1.0 / theta.cos().powi(2),
            Projection::Equidistant => 1.0,
            Projection::KannalaBrandt { k } => {
                let t2 = theta * theta;
                1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))
            }
        }
    }

    /// Angle from the optical axis for normalised radius `r` (inverse of [`Projection::radius`]).
    /// For Kannala-Brandt this is solved by Newton's method to machine precision.
    pub fn theta(&self, r: f64) -> f64 {
        match self {
            Projection::Pinhole => r.atan(),
            Projection::Equidistant => r,
            Projection::KannalaBrandt { .. } => {
                let mut theta = r;
                for _ in 0..50 {
                    let step = (self.radius(theta) - r) / self.radius_derivative(theta);
                    theta -= step;
                    if step.abs() < 1e-15 {
                        break;
                    }
                }
                theta
            }
        }
    }

    /// The depth quantity chi's ground truth, training and evaluation use for this model:
    /// z-depth for pinhole, range otherwise (z-depth is undefined beyond 90 degrees).
    pub fn depth_kind(&self) -> DepthKind {
        match self {
            Projection::Pinhole => DepthKind::ZDepth,
            _ => DepthKind::Range,
        }
    }

    /// Short name used in manifests and messages.
    pub fn name(&self) -> &'static str {
        match self {
            Projection::Pinhole => "pinhole",
            Projection::Equidistant => "equidistant",
            Projection::KannalaBrandt { .. } => "kannala_brandt",
        }
    }
}

/// Which distance a depth value measures.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DepthKind {
    /// Distance along the optical axis (`depth.exr`).
    ZDepth,
    /// Euclidean distance from the centre of projection (`range.exr`).
    Range,
}

impl DepthKind {
    /// The name used in reports: `z-depth` or `range`.
    pub fn name(&self) -> &'static str {
        match self {
            DepthKind::ZDepth => "z-depth",
            DepthKind::Range => "range",
        }
    }

    /// The point at depth `depth` of this kind along the unit ray `ray`.
    pub fn point_on_ray(&self, ray: DVec3, depth: f64) -> DVec3 {
        match self {
            DepthKind::ZDepth => ray * (depth / ray.z),
            DepthKind::Range => ray * depth,
        }
    }
}

/// A fisheye lens's image circle: the pixels whose ray angle is at most `max_theta`, an
/// ellipse (a circle when `fx == fy`) around the principal point in the pixel-centre
/// convention of `docs/conventions.md`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ImageCircle {
    /// Centre in continuous pixel coordinates: the principal point `(cx, cy)`.
    pub centre: DVec2,
    /// Semi-axes in pixels, `(fx, fy) * r(max_theta)`.
    pub radii: DVec2,
}

impl ImageCircle {
    /// Whether continuous pixel coordinates `px` lie inside (or on) the circle.
    pub fn contains(&self, px: DVec2) -> bool {
        ((px - self.centre) / self.radii).length_squared() <= 1.0
    }

    /// For a grid of `patch`-pixel tokens (`rows x cols`, row-major), whether each patch's
    /// centre, `((j + 0.5) patch - 0.5, (i + 0.5) patch - 0.5)`, lies inside the circle: the
    /// key mask of the fisheye attention.
    pub fn patch_mask(&self, (rows, cols): (usize, usize), patch: usize) -> Vec<bool> {
        let p = patch as f64;
        (0..rows * cols)
            .map(|k| {
                let centre = DVec2::new(
                    ((k % cols) as f64 + 0.5) * p - 0.5,
                    ((k / cols) as f64 + 0.5) * p - 0.5,
                );
                self.contains(centre)
            })
            .collect()
    }
}

/// A central camera: projection model, intrinsics, image size and the largest valid angle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Camera {
    /// Radial projection model.
    pub projection: Projection,
    /// Focal lengths and principal point in pixels.
    pub intrinsics: Intrinsics,
    /// Image width in pixels.
    pub width: u32,
    /// Image height in pixels.
    pub height: u32,
    /// Largest angle from the optical axis that the lens sees (half the FOV), radians. Pixels whose
    /// ray lies beyond it are outside the validity mask (the fisheye image circle).
    pub max_theta: f64,
}

impl Camera {
    /// A pinhole camera with square pixels, centred principal point and the given horizontal FOV.
    pub fn pinhole_hfov(width: u32, height: u32, hfov_deg: f64) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_fov(hfov_deg, MAX_PINHOLE_FOV_DEG, "pinhole")?;
        let f = 0.5 * width as f64 / (0.5 * hfov_deg.to_radians()).tan();
        Self::pinhole(width, height, centred(width, height, f, f))
    }

    /// A pinhole camera from explicit intrinsics.
    pub fn pinhole(width: u32, height: u32, intrinsics: Intrinsics) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_intrinsics(&intrinsics)?;
        Ok(Self {
            projection: Projection::Pinhole,
            intrinsics,
            width,
            height,
            max_theta: 0.5 * std::f64::consts::PI,
        })
    }

    /// An equidistant fisheye (r = f theta) whose image circle of the given FOV is inscribed in the
    /// image: radius min(W, H) / 2 pixels around the image centre, f = radius / (FOV / 2).
    pub fn equidistant_fov(width: u32, height: u32, fov_deg: f64) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_fov(fov_deg, MAX_FISHEYE_FOV_DEG, "equidistant")?;
        let max_theta = 0.5 * fov_deg.to_radians();
        let f = 0.5 * width.min(height) as f64 / max_theta;
        Ok(Self {
            projection: Projection::Equidistant,
            intrinsics: centred(width, height, f, f),
            width,
            height,
            max_theta,
        })
    }

    /// A Kannala-Brandt (OpenCV `cv2.fisheye`) camera from a calibration: K, D = k1..k4 and the FOV
    /// the lens covers. Fails when the radius is not increasing up to FOV / 2.
    pub fn kannala_brandt(
        width: u32,
        height: u32,
        intrinsics: Intrinsics,
        k: [f64; 4],
        fov_deg: f64,
    ) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_intrinsics(&intrinsics)?;
        check_fov(fov_deg, MAX_FISHEYE_FOV_DEG, "kannala_brandt")?;
        let max_theta = 0.5 * fov_deg.to_radians();
        let projection = Projection::KannalaBrandt { k };
        let monotonic =
            (0..=1000).all(|i| projection.radius_derivative(max_theta * i as f64 / 1000.0) > 0.0);
        if !monotonic {
            return Err(CameraError::NotMonotonic {
                k,
                theta_max: max_theta,
            });
        }
        Ok(Self {
            projection,
            intrinsics,
            width,
            height,
            max_theta,
        })
    }

    /// Full field of view in degrees (horizontal for pinhole, the image circle for fisheye).
    pub fn fov_deg(&self) -> f64 {
        match self.projection {
            Projection::Pinhole => {
                2.0 * (0.5 * self.width as f64 / self.intrinsics.fx)
                    .atan()
                    .to_degrees()
            }
            _ => 2.0 * self.max_theta.to_degrees(),
        }
    }

    /// Projects a point in the camera frame to continuous pixel coordinates. Returns `None` for
    /// the centre of projection and for points beyond `max_theta` (behind a pinhole camera, or
    /// outside a fisheye's FOV). The result may lie outside the image; see [`Camera::in_image`].
    pub fn project(&self, p: DVec3) -> Option<DVec2> {
        let rho = p.x.hypot(p.y);
        let theta = rho.atan2(p.z);
        if !(theta <= self.max_theta) || p.length_squared() == 0.0 {
            return None;
        }
        let (mx, my) = match self.projection {
            Projection::Pinhole => {
                if p.z <= 0.0 {
                    return None;
                }
                (p.x / p.z, p.y / p.z)
            }
            _ if rho == 0.0 => (0.0, 0.0),
            _ => {
                let r = self.projection.radius(theta);
                (r * p.x / rho, r * p.y / rho)
            }
        };
        let k = &self.intrinsics;
        Some(DVec2::new(k.fx * mx + k.cx, k.fy * my + k.cy))
    }

    /// Unit ray direction in the camera frame for continuous pixel coordinates, or `None` when the
    /// pixel lies outside the lens's image circle (angle beyond `max_theta`).
    pub fn unproject(&self, px: DVec2) -> Option<DVec3> {
        let k = &self.intrinsics;
        let m = DVec2::new((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy);
        let dir = match self.projection {
            Projection::Pinhole => DVec3::new(m.x, m.y, 1.0).normalize(),
            _ => {
                if !self.image_circle().is_some_and(|c| c.contains(px)) {
                    return None;
                }
                let r = m.length();
                let theta = self.projection.theta(r);
                if r == 0.0 {
                    DVec3::Z
                } else {
                    let s = theta.sin() / r;
                    DVec3::new(s * m.x, s * m.y, theta.cos())
                }
            }
        };
        Some(dir)
    }

    /// The image circle of a fisheye model (the rays up to `max_theta`); `None` for a pinhole,
    /// whose valid region is the image rectangle. The one definition of the fisheye mask:
    /// the renderer's `mask.png`, the attention key mask of training, evaluation, inference
    /// and inspection all come from it.
    pub fn image_circle(&self) -> Option<ImageCircle> {
        if self.projection == Projection::Pinhole {
            return None;
        }
        let r = self.projection.radius(self.max_theta);
        let k = &self.intrinsics;
        Some(ImageCircle {
            centre: DVec2::new(k.cx, k.cy),
            radii: DVec2::new(k.fx * r, k.fy * r),
        })
    }

    /// Whether continuous pixel coordinates lie inside the image rectangle.
    pub fn in_image(&self, px: DVec2) -> bool {
        px.x >= -0.5
            && px.y >= -0.5
            && px.x < self.width as f64 - 0.5
            && px.y < self.height as f64 - 0.5
    }

    /// Whether the pixel centre (column, row) is inside the validity mask: inside the image and,
    /// for fisheye models, inside the image circle.
    pub fn pixel_valid(&self, column: u32, row: u32) -> bool {
        self.unproject(DVec2::new(column as f64, row as f64))
            .is_some()
    }

    /// The same camera for an image scaled by `factor` (e.g. 0.5 for half resolution), keeping
    /// the pixel-centre convention exact: c' = (c + 0.5) * factor - 0.5.
    pub fn scaled(&self, factor: f64) -> Self {
        let k = &self.intrinsics;
        Self {
            intrinsics: Intrinsics {
                fx: k.fx * factor,
                fy: k.fy * factor,
                cx: (k.cx + 0.5) * factor - 0.5,
                cy: (k.cy + 0.5) * factor - 0.5,
            },
            width: (self.width as f64 * factor).round() as u32,
            height: (self.height as f64 * factor).round() as u32,
            ..*self
        }
    }
}

fn centred(width: u32, height: u32, fx: f64, fy: f64) -> Intrinsics {
    Intrinsics {
        fx,
        fy,
        cx: 0.5 * (width as f64 - 1.0),
        cy: 0.5 * (height as f64 - 1.0),
    }
}

fn check_size(width: u32, height: u32) -> Result<(), CameraError> {
    if width == 0 || height == 0 {
        return Err(CameraError::Size { width, height });
    }
    Ok(())
}

fn check_fov(fov_deg: f64, max_deg: f64, model: &'static str) -> Result<(), CameraError> {
    if !(fov_deg > 0.0 && fov_deg <= max_deg) {
        return Err(CameraError::FieldOfView {
            fov_deg,
            max_deg,
            model,
        });
    }
    Ok(())
}

fn check_intrinsics(k: &Intrinsics) -> Result<(), CameraError> {
    let ok = k.fx.is_finite()
        && k.fy.is_finite()
        && k.fx > 0.0
        && k.fy > 0.0
        && k.cx.is_finite()
        && k.cy.is_finite();
    if !ok {
        return Err(CameraError::Intrinsics {
            fx: k.fx,
            fy: k.fy,
            cx: k.cx,
            cy: k.cy,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn all_pixels(cam: &Camera, step: u32) -> impl Iterator<Item = DVec2> + '_ {
        (0..cam.height).step_by(step as usize).flat_map(move |j| {
            (0..cam.width)
                .step_by(step as usize)
                .map(move |i| DVec2::new(i as f64 + 0.25, j as f64 - 0.25))
        })
    }

    #[test]
    fn pinhole_hfov_gives_hand_computed_focal_length() {
        let cam = Camera::pinhole_hfov(416, 128, 90.0).unwrap();
        assert!((cam.intrinsics.fx - 208.0).abs() < 1e-12);
        assert_eq!(cam.intrinsics.cx, 207.5);
        assert_eq!(cam.intrinsics.cy, 63.5);
        assert!((cam.fov_deg() - 90.0).abs() < 1e-12);
        // The right edge of the image (x = W - 0.5) is at 45 degrees.
        let d = cam.unproject(DVec2::new(415.5, 63.5)).unwrap();
        assert!((d.x.atan2(d.z).to_degrees() - 45.0).abs() < 1e-12);
    }

    #[test]
    fn fisheye_round_trip_over_whole_circle_and_theta_is_r_over_f() {
        for fov in [120.0, 190.0, 220.0] {
            let cam = Camera::equidistant_fov(320, 320, fov).unwrap();
            let k = cam.intrinsics;
            let mut inside = 0;
            for px in all_pixels(&cam, 3) {
                let Some(d) = cam.unproject(px) else { continue };
                inside += 1;
                assert!((d.length() - 1.0).abs() < 1e-12);
                let r_px = (px - DVec2::new(k.cx, k.cy)).length();
                let theta = d.z.clamp(-1.0, 1.0).acos();
                assert!((theta - r_px / k.fx).abs() < 1e-9, "theta = r / f at {px}");
                let back = cam.project(d * 3.7).unwrap();
                assert!((back - px).length() < 1e-4, "round trip {px} -> {back}");
            }
            // The image circle is inscribed: about pi/4 of the image is valid.
            let expected = std::f64::consts::FRAC_PI_4 * (320.0 * 320.0) / 9.0;
            assert!(
                (inside as f64 / expected - 1.0).abs() < 0.03,
                "fov {fov}: {inside} valid vs {expected}"
            );
        }
    }

    #[test]
    fn fisheye_rejects_rays_beyond_the_fov() {
        let cam = Camera::equidistant_fov(100, 100, 190.0).unwrap();
        let behind = DVec3::new(0.0, 0.0, -1.0);
        assert!(cam.project(behind).is_none());
        let at_94 = DVec3::new(94f64.to_radians().sin(), 0.0, 94f64.to_radians().cos());
        let px = cam.project(at_94).unwrap();
        assert!(cam.in_image(px));
        let at_96 = DVec3::new(96f64.to_radians().sin(), 0.0, 96f64.to_radians().cos());
        assert!(cam.project(at_96).is_none());
        assert!(!cam.pixel_valid(0, 0), "image corner is outside the circle");
        assert!(cam.pixel_valid(50, 50));
    }

    #[test]
    fn pinhole_round_trip() {
        let cam = Camera::pinhole(
            64,
            48,
            Intrinsics {
                fx: 50.0,
                fy: 55.0,
                cx: 30.2,
                cy: 25.1,
            },
        )
        .unwrap();
        for px in all_pixels(&cam, 1) {
            let d = cam.unproject(px).unwrap();
            assert!((cam.project(d * 2.0).unwrap() - px).length() < 1e-9);
        }
        assert!(cam.project(DVec3::new(0.0, 0.0, -1.0)).is_none());
    }

    #[test]
    fn kannala_brandt_with_zero_coefficients_is_equidistant() {
        let eq = Camera::equidistant_fov(200, 160, 200.0).unwrap();
        let kb = Camera::kannala_brandt(200, 160, eq.intrinsics, [0.0; 4], 200.0).unwrap();
        for px in all_pixels(&eq, 7) {
            assert_eq!(
                eq.unproject(px).map(|d| (d * 1e9).round()),
                kb.unproject(px).map(|d| (d * 1e9).round())
            );
        }
    }

    #[test]
    fn kannala_brandt_matches_opencv_formula_and_round_trips() {
        // cv2.fisheye.projectPoints: theta_d = theta (1 + k1 t^2 + k2 t^4 + k3 t^6 + k4 t^8),
        // x' = theta_d / r * x / z ... with K applied. Hand-evaluated for one point:
        let k = [0.1, -0.02, 0.003, -0.0004];
        let intr = Intrinsics {
            fx: 300.0,
            fy: 310.0,
            cx: 320.0,
            cy: 240.0,
        };
        let cam = Camera::kannala_brandt(640, 480, intr, k, 180.0).unwrap();
        let p = DVec3::new(0.3, -0.4, 1.0);
        let theta = (0.5f64).atan(); // |xy| / z = 0.5
        let t2 = theta * theta;
        let theta_d =
            theta * (1.0 + 0.1 * t2 - 0.02 * t2 * t2 + 0.003 * t2.powi(3) - 0.0004 * t2.powi(4));
        let expected = DVec2::new(
            300.0 * theta_d * 0.3 / 0.5 + 320.0,
            310.0 * theta_d * -0.4 / 0.5 + 240.0,
        );
        let got = cam.project(p).unwrap();
        assert!((got - expected).length() < 1e-9, "{got} vs {expected}");
        for px in all_pixels(&cam, 11) {
            if let Some(d) = cam.unproject(px) {
                assert!((cam.project(d).unwrap() - px).length() < 1e-6);
            }
        }
    }

    #[test]
    fn bad_parameters_are_errors() {
        assert!(matches!(
            Camera::equidistant_fov(10, 10, 230.0),
            Err(CameraError::FieldOfView { .. })
        ));
        assert!(matches!(
            Camera::pinhole_hfov(10, 10, 180.0),
            Err(CameraError::FieldOfView { .. })
        ));
        assert!(matches!(
            Camera::pinhole_hfov(0, 10, 90.0),
            Err(CameraError::Size { .. })
        ));
        let bad = Intrinsics {
            fx: f64::NAN,
            fy: 1.0,
            cx: 0.0,
            cy: 0.0,
        };
        assert!(matches!(
            Camera::pinhole(10, 10, bad),
            Err(CameraError::Intrinsics { .. })
        ));
        let intr = Intrinsics {
            fx: 100.0,
            fy: 100.0,
            cx: 50.0,
            cy: 50.0,
        };
        assert!(matches!(
            Camera::kannala_brandt(100, 100, intr, [-0.5, 0.0, 0.0, 0.0], 200.0),
            Err(CameraError::NotMonotonic { .. })
        ));
    }

    #[test]
    fn scaling_keeps_rays_of_corresponding_points() {
        let cam = Camera::equidistant_fov(320, 320, 190.0).unwrap();
        let half = cam.scaled(0.5);
        // Pixel (1, 1) centre in the full image is the top-left corner region of half-res pixel 0.
        let full = cam.unproject(DVec2::new(100.0, 60.0)).unwrap();
        let h = half
            .unproject(DVec2::new(
                (100.0 + 0.5) * 0.5 - 0.5,
                (60.0 + 0.5) * 0.5 - 0.5,
            ))
            .unwrap();
        assert!((full - h).length() < 1e-12);
    }

    #[test]
    fn equidistant_image_circle_is_the_inscribed_disc_around_the_principal_point() {
        // 180 deg on 100 x 100: f = 50 / (pi / 2), r(max) = pi / 2, so a 50 px radius around
        // (49.5, 49.5)
        let cam = Camera::equidistant_fov(100, 100, 180.0).unwrap();
        let c = cam.image_circle().unwrap();
        assert_eq!(c.centre, DVec2::new(49.5, 49.5));
        assert!((c.radii - DVec2::splat(50.0)).abs().max_element() < 1e-12);
        assert!(c.contains(DVec2::new(49.5 + 49.99, 49.5)));
        assert!(!c.contains(DVec2::new(49.5 + 50.01, 49.5)));
        assert!(!c.contains(DVec2::new(49.5 + 35.5, 49.5 + 35.5))); // 50.2 px away
        assert!(Camera::pinhole_hfov(64, 48, 90.0)
            .unwrap()
            .image_circle()
            .is_none());
        // 2 x 2 tokens of 50 px: every patch centre ((24.5, 24.5) ...) is 35.4 px from the
        // centre, inside; with 4 x 4 tokens of 25 px the corner centres (12, 12) are 53 px away
        assert_eq!(c.patch_mask((2, 2), 50), vec![true; 4]);
        let m = c.patch_mask((4, 4), 25);
        assert_eq!((m[0], m[3], m[12], m[15]), (false, false, false, false));
        assert!(m[5] && m[6] && m[9] && m[10] && m[1] && m[4]);
    }

    #[test]
    fn kannala_brandt_image_circle_is_the_ellipse_of_rays_at_max_theta() {
        // fx != fy: the valid region is an ellipse, and it agrees with the ray angle
        let k = Intrinsics {
            fx: 90.0,
            fy: 70.0,
            cx: 99.5,
            cy: 79.5,
        };
        let cam = Camera::kannala_brandt(200, 160, k, [0.05, -0.01, 0.002, 0.0], 200.0).unwrap();
        let c = cam.image_circle().unwrap();
        let r = cam.projection.radius(cam.max_theta);
        assert!(
            (c.radii - DVec2::new(90.0 * r, 70.0 * r))
                .abs()
                .max_element()
                < 1e-12
        );
        for phi in (0..16).map(|i| i as f64 * std::f64::consts::TAU / 16.0) {
            let ray = |theta: f64| {
                DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                )
            };
            let inside = cam.project(ray(cam.max_theta - 1e-6)).unwrap();
            assert!(c.contains(inside), "phi {phi}");
            // just beyond max_theta, extrapolated along the same azimuth
            let edge = cam.project(ray(cam.max_theta)).unwrap();
            let beyond = c.centre + (edge - c.centre) * 1.0001;
            assert!(!c.contains(beyond), "phi {phi}");
            assert!(cam.unproject(beyond).is_none());
        }
        for px in all_pixels(&cam, 3) {
            let theta_ok = cam
                .projection
                .theta(DVec2::new((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy).length())
                <= cam.max_theta;
            assert_eq!(c.contains(px), theta_ok, "{px}");
        }
    }

    #[test]
    fn depth_kind_is_z_depth_for_pinhole_and_range_for_fisheye() {
        assert_eq!(Projection::Pinhole.depth_kind(), DepthKind::ZDepth);
        assert_eq!(Projection::Equidistant.depth_kind(), DepthKind::Range);
        assert_eq!(
            Projection::KannalaBrandt { k: [0.0; 4] }.depth_kind(),
            DepthKind::Range
        );
        // a ray at 60 deg: z-depth 1 is range 2; range 1 is itself
        let ray = DVec3::new(60f64.to_radians().sin(), 0.0, 0.5);
        assert!((DepthKind::ZDepth.point_on_ray(ray, 1.0).length() - 2.0).abs() < 1e-12);
        assert!((DepthKind::Range.point_on_ray(ray, 1.0).length() - 1.0).abs() < 1e-12);
        assert_eq!(DepthKind::ZDepth.name(), "z-depth");
    }
}
