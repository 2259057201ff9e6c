//! Central camera models with exact `project` / `unproject` inverses.
//!
//! A ray at angle `theta` from the optical axis and azimuth `phi` lands at normalised radius
//! `r = d(theta)` (in units of the focal length) along `phi`, with `d(theta)`:
//!
//! | model | `d(theta)` | as written by |
//! |---|---|---|
//! | pinhole | `tan(theta)` | OpenCV `cv2.projectPoints` without distortion |
//! | equidistant | `theta` | |
//! | Kannala-Brandt | `theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8)` | OpenCV `cv2.fisheye` (`D = k1..k4`) |
//! | equisolid | `2 sin(theta / 2)` | |
//! | stereographic | `2 tan(theta / 2)` | |
//! | orthographic | `sin(theta)` (up to 90 degrees) | |
//! | double sphere | `sin / (alpha sqrt(sin^2 + (xi + cos)^2) + (1 - alpha) (xi + cos))` | Usenko et al. 2018, Basalt / Kalibr `ds` (`fx fy cx cy xi alpha`) |
//! | unified (Mei) | `sin / (xi + cos)`, then radial-tangential distortion `k1 k2 p1 p2` | OpenCV `cv2.omnidir` (`K`, `xi`, `D = k1 k2 p1 p2`) |
//! | extended unified | `sin / (alpha sqrt(beta sin^2 + cos^2) + (1 - alpha) cos)` | Khomutenko et al. 2016, Basalt / Kalibr `eucm` (`fx fy cx cy alpha beta`) |
//!
//! (`sin`, `cos` of `theta`.) Pixel = `(fx * m.x + cx, fy * m.y + cy)` with
//! `m = r (cos(phi), sin(phi))`, distorted first for the unified model. Every model but the
//! unified one with tangential terms is radially symmetric, so its valid region (the rays up to
//! `max_theta`) is an ellipse, [`ImageCircle`].

use crate::axis_angle;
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
    /// Parameters whose image radius is not finite and increasing up to the maximum angle, so
    /// that two rays would land on one pixel or a ray on none.
    #[error("{model} parameters {parameters} do not give an image radius increasing up to theta = {theta_max:.4} rad (half the field of view): lower the field of view or fix the parameters")]
    NotMonotonic {
        /// The model's name.
        model: &'static str,
        /// The parameters, as written.
        parameters: String,
        /// The largest angle that must be covered.
        theta_max: f64,
    },
    /// Model parameters outside their range.
    #[error("{model} camera: {problem}")]
    Parameters {
        /// The model's name.
        model: &'static str,
        /// What is wrong.
        problem: String,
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
    /// The pixel `(fx * m.x + cx, fy * m.y + cy)` of normalised (distorted) coordinates `m`.
    pub fn pixel(&self, m: DVec2) -> DVec2 {
        DVec2::new(self.fx * m.x + self.cx, self.fy * m.y + self.cy)
    }

    /// The 3x3 matrix K, row-major.
    pub fn k_matrix(&self) -> [[f64; 3]; 3] {
        [
            [self.fx, 0.0, self.cx],
            [0.0, self.fy, self.cy],
            [0.0, 0.0, 1.0],
        ]
    }
}

/// The projection function of a camera model (see the module doc for each formula).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "model", rename_all = "snake_case", deny_unknown_fields)]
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
    /// Equisolid-angle fisheye: r = 2 sin(theta / 2).
    Equisolid,
    /// Stereographic fisheye: r = 2 tan(theta / 2).
    Stereographic,
    /// Orthographic fisheye: r = sin(theta), at most 90 degrees from the axis.
    Orthographic,
    /// Double sphere (Usenko, Demmel and Cremers 2018), as Basalt and Kalibr write it.
    DoubleSphere {
        /// Offset between the two unit spheres, in [-1, 1].
        xi: f64,
        /// Weight of the second sphere, in [0, 1].
        alpha: f64,
    },
    /// Unified camera model (Mei and Rives 2007) with OpenCV's radial-tangential distortion, as
    /// `cv2.omnidir` reads it: the unit-sphere point lifted by `xi`, then `k1 k2 p1 p2`.
    Unified {
        /// Sphere offset, at least 0 (0: pinhole, 1: stereographic at half the focal length).
        xi: f64,
        /// Radial coefficients k1, k2.
        k: [f64; 2],
        /// Tangential coefficients p1, p2.
        p: [f64; 2],
    },
    /// Extended unified camera model (Khomutenko, Garcia and Martinet 2016), as Basalt and
    /// Kalibr write it (`beta = 1` is the unified model).
    ExtendedUnified {
        /// In [0, 1].
        alpha: f64,
        /// Above 0.
        beta: f64,
    },
}

impl Projection {
    /// Normalised image radius for a ray at `theta` radians from the optical axis (for the
    /// unified model, before its distortion). Not finite where the model cannot project.
    pub fn radius(&self, theta: f64) -> f64 {
        // only the models that need them take the sine and cosine (a libm call)
        let sin_cos = || theta.sin_cos();
        match *self {
            Projection::Pinhole => theta.tan(),
            Projection::Equidistant => theta,
            Projection::KannalaBrandt { k } => {
                let t2 = theta * theta;
                theta * (1.0 + t2 * (k[0] + t2 * (k[1] + t2 * (k[2] + t2 * k[3]))))
            }
            Projection::Equisolid => 2.0 * (0.5 * theta).sin(),
            Projection::Stereographic => 2.0 * (0.5 * theta).tan(),
            Projection::Orthographic => sin_cos().0,
            Projection::DoubleSphere { xi, alpha } => {
                let (s, c) = sin_cos();
                let lifted = xi + c;
                positive_ratio(s, alpha * s.hypot(lifted) + (1.0 - alpha) * lifted)
            }
            Projection::Unified { xi, .. } => {
                let (s, c) = sin_cos();
                positive_ratio(s, xi + c)
            }
            Projection::ExtendedUnified { alpha, beta } => {
                let (s, c) = sin_cos();
                let d = (beta * s * s + c * c).sqrt();
                positive_ratio(s, alpha * d + (1.0 - alpha) * c)
            }
        }
    }

    /// The derivative of [`Projection::radius`] by theta. Not finite where the radius is not.
    pub fn radius_slope(&self, theta: f64) -> f64 {
        let (s, c) = match self {
            // these need neither (a libm call)
            Projection::Equidistant
            | Projection::KannalaBrandt { .. }
            | Projection::Equisolid
            | Projection::Stereographic => (f64::NAN, f64::NAN),
            _ => theta.sin_cos(),
        };
        // d/dtheta of s / den, den' the denominator's derivative
        let ratio_slope = |den: f64, den_slope: f64| {
            if den > 0.0 {
                (c * den - s * den_slope) / (den * den)
            } else {
                f64::NAN
            }
        };
        match *self {
            Projection::Pinhole => 1.0 / (c * c),
            Projection::Equidistant => 1.0,
            Projection::KannalaBrandt { k } => Self::kannala_brandt_derivative(&k, theta),
            Projection::Equisolid => (0.5 * theta).cos(),
            Projection::Stereographic => 1.0 / (0.5 * theta).cos().powi(2),
            Projection::Orthographic => c,
            Projection::DoubleSphere { xi, alpha } => {
                let lifted = xi + c;
                let d2 = s.hypot(lifted);
                ratio_slope(
                    alpha * d2 + (1.0 - alpha) * lifted,
                    -alpha * s * xi / d2 - (1.0 - alpha) * s,
                )
            }
            Projection::Unified { xi, .. } => ratio_slope(xi + c, -s),
            Projection::ExtendedUnified { alpha, beta } => {
                let d = (beta * s * s + c * c).sqrt();
                ratio_slope(
                    alpha * d + (1.0 - alpha) * c,
                    alpha * s * c * (beta - 1.0) / d - (1.0 - alpha) * s,
                )
            }
        }
    }

    /// Derivative of the Kannala-Brandt radius with respect to theta.
    fn kannala_brandt_derivative(k: &[f64; 4], theta: f64) -> f64 {
        let t2 = theta * theta;
        1.0 + t2 * (3.0 * k[0] + t2 * (5.0 * k[1] + t2 * (7.0 * k[2] + t2 * 9.0 * k[3])))
    }

    /// Angle from the optical axis for normalised radius `r` (inverse of [`Projection::radius`]),
    /// in closed form except for Kannala-Brandt (Newton's method to machine precision); `NaN`
    /// where no ray maps to `r`.
    pub fn theta(&self, r: f64) -> f64 {
        match *self {
            Projection::Pinhole => r.atan(),
            Projection::Equidistant => r,
            Projection::KannalaBrandt { k } => {
                let mut theta = r;
                for _ in 0..50 {
                    let step =
                        (self.radius(theta) - r) / Self::kannala_brandt_derivative(&k, theta);
                    theta -= step;
                    if step.abs() < 1e-15 {
                        break;
                    }
                }
                theta
            }
            Projection::Equisolid => 2.0 * (0.5 * r).asin(),
            Projection::Stereographic => 2.0 * (0.5 * r).atan(),
            Projection::Orthographic => r.asin(),
            Projection::DoubleSphere { xi, alpha } => {
                // Usenko et al. (2018), eq. 47-50, in the plane of the ray (m = (r, 0)).
                let r2 = r * r;
                let mz = (1.0 - alpha * alpha * r2)
                    / (alpha * (1.0 - (2.0 * alpha - 1.0) * r2).sqrt() + 1.0 - alpha);
                let factor = (mz * xi + (mz * mz + (1.0 - xi * xi) * r2).sqrt()) / (mz * mz + r2);
                (factor * r).atan2(factor * mz - xi)
            }
            Projection::Unified { xi, .. } => {
                // Mei and Rives (2007): lift (r, 0) back to the unit sphere.
                let r2 = r * r;
                let factor = (xi + (1.0 + (1.0 - xi * xi) * r2).sqrt()) / (1.0 + r2);
                (factor * r).atan2(factor - xi)
            }
            Projection::ExtendedUnified { alpha, beta } => {
                // Khomutenko et al. (2016), eq. 7-9.
                let r2 = r * r;
                let mz = (1.0 - beta * alpha * alpha * r2)
                    / (alpha * (1.0 - (2.0 * alpha - 1.0) * beta * r2).sqrt() + 1.0 - alpha);
                r.atan2(mz)
            }
        }
    }

    /// The unified model's distortion of undistorted normalised coordinates `m` (identity for
    /// every other model): OpenCV's `m (1 + k1 r^2 + k2 r^4) + (2 p1 x y + p2 (r^2 + 2 x^2),
    /// p1 (r^2 + 2 y^2) + 2 p2 x y)`.
    pub fn distort(&self, m: DVec2) -> DVec2 {
        let Projection::Unified { k, p, .. } = *self else {
            return m;
        };
        let (x, y) = (m.x, m.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k[0] + r2 * k[1]);
        DVec2::new(
            x * radial + 2.0 * p[0] * x * y + p[1] * (r2 + 2.0 * x * x),
            y * radial + p[0] * (r2 + 2.0 * y * y) + 2.0 * p[1] * x * y,
        )
    }

    /// The radial part of [`Projection::distort`] on a radius: `r (1 + k1 r^2 + k2 r^4)` for the
    /// unified model, `r` for every other.
    pub fn distort_radius(&self, r: f64) -> f64 {
        match *self {
            Projection::Unified { k, .. } => {
                let r2 = r * r;
                r * (1.0 + r2 * (k[0] + r2 * k[1]))
            }
            _ => r,
        }
    }

    /// The Jacobian `[[dx/dmx, dx/dmy], [dy/dmx, dy/dmy]]` of [`Projection::distort`] at `m`
    /// (the identity for every model but the unified one).
    pub fn distort_jacobian(&self, m: DVec2) -> [[f64; 2]; 2] {
        let Projection::Unified { k, p, .. } = *self else {
            return [[1.0, 0.0], [0.0, 1.0]];
        };
        let (x, y) = (m.x, m.y);
        let r2 = x * x + y * y;
        let radial = 1.0 + r2 * (k[0] + r2 * k[1]);
        // d radial / dx = (2 k1 + 4 k2 r^2) x
        let dr = 2.0 * k[0] + 4.0 * k[1] * r2;
        let jxx = radial + x * dr * x + 2.0 * p[0] * y + 6.0 * p[1] * x;
        let jxy = x * dr * y + 2.0 * p[0] * x + 2.0 * p[1] * y;
        let jyx = y * dr * x + 2.0 * p[0] * x + 2.0 * p[1] * y;
        let jyy = radial + y * dr * y + 6.0 * p[0] * y + 2.0 * p[1] * x;
        [[jxx, jxy], [jyx, jyy]]
    }

    /// Inverse of [`Projection::distort`] by Newton's method on the 2x2 Jacobian (to 1e-14),
    /// `None` when it does not converge.
    pub fn undistort(&self, md: DVec2) -> Option<DVec2> {
        if !matches!(self, Projection::Unified { .. }) {
            return Some(md);
        }
        let mut m = md;
        for _ in 0..100 {
            let [[jxx, jxy], [jyx, jyy]] = self.distort_jacobian(m);
            let e = self.distort(m) - md;
            let det = jxx * jyy - jxy * jyx;
            if !(det.abs() > 1e-300) {
                return None;
            }
            let step = DVec2::new((jyy * e.x - jxy * e.y) / det, (jxx * e.y - jyx * e.x) / det);
            m -= step;
            if step.length() < 1e-14 {
                return m.is_finite().then_some(m);
            }
        }
        None
    }

    /// Whether the model is radially symmetric (its valid region an ellipse): all but the
    /// unified model with a tangential term.
    pub fn is_radial(&self) -> bool {
        !matches!(self, Projection::Unified { p, .. } if *p != [0.0; 2])
    }

    /// Largest field of view the model supports, degrees.
    pub fn max_fov_deg(&self) -> f64 {
        match self {
            Projection::Pinhole => MAX_PINHOLE_FOV_DEG,
            Projection::Orthographic => 180.0,
            _ => MAX_FISHEYE_FOV_DEG,
        }
    }

    /// Checks that the parameters are finite and in the model's range.
    fn check_parameters(&self) -> Result<(), CameraError> {
        let bad = |problem: &str| {
            Err(CameraError::Parameters {
                model: self.name(),
                problem: problem.into(),
            })
        };
        match *self {
            Projection::KannalaBrandt { k } if !k.iter().all(|v| v.is_finite()) => {
                bad("k1..k4 must be finite")
            }
            Projection::DoubleSphere { xi, alpha }
                if !((-1.0..=1.0).contains(&xi) && (0.0..=1.0).contains(&alpha)) =>
            {
                bad(&format!(
                    "xi = {xi} must lie in [-1, 1] and alpha = {alpha} in [0, 1]"
                ))
            }
            Projection::Unified { xi, k, p }
                if !(xi >= 0.0 && xi.is_finite() && k.iter().chain(&p).all(|v| v.is_finite())) =>
            {
                bad(&format!(
                    "xi = {xi} must be finite and at least 0, and k1 k2 p1 p2 = {k:?} {p:?} finite"
                ))
            }
            Projection::ExtendedUnified { alpha, beta }
                if !((0.0..=1.0).contains(&alpha) && beta > 0.0 && beta.is_finite()) =>
            {
                bad(&format!(
                    "alpha = {alpha} must lie in [0, 1] and beta = {beta} be finite and above 0"
                ))
            }
            _ => Ok(()),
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
            Projection::Equisolid => "equisolid",
            Projection::Stereographic => "stereographic",
            Projection::Orthographic => "orthographic",
            Projection::DoubleSphere { .. } => "double_sphere",
            Projection::Unified { .. } => "unified",
            Projection::ExtendedUnified { .. } => "extended_unified",
        }
    }
}

/// The undistorted normalised point of a radial model: `p`'s direction off the optical axis
/// (at distance `rho > 0` from it) scaled to the model's radius `r` (the one rounding of
/// [`Camera::project`] and [`Camera::project_along`]).
fn radial_point(p: DVec3, rho: f64, r: f64) -> DVec2 {
    DVec2::new(r * p.x / rho, r * p.y / rho)
}

/// `num / den` where the denominator is positive (the model projects the ray), `NaN` otherwise.
fn positive_ratio(num: f64, den: f64) -> f64 {
    if den > 0.0 {
        num / den
    } else {
        f64::NAN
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
        check_fov(hfov_deg, &Projection::Pinhole)?;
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
        Self::fisheye_fov(width, height, Projection::Equidistant, fov_deg)
    }

    /// A fisheye of any model whose image circle of the given FOV is inscribed in the image:
    /// square pixels, principal point at the image centre, f = (min(W, H) / 2) / r(FOV / 2).
    pub fn fisheye_fov(
        width: u32,
        height: u32,
        projection: Projection,
        fov_deg: f64,
    ) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_fov(fov_deg, &projection)?;
        projection.check_parameters()?;
        let max_theta = 0.5 * fov_deg.to_radians();
        check_monotonic(&projection, max_theta)?;
        let f = 0.5 * width.min(height) as f64 / projection.radius(max_theta);
        Self::fisheye(
            width,
            height,
            centred(width, height, f, f),
            projection,
            fov_deg,
        )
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
        Self::fisheye(
            width,
            height,
            intrinsics,
            Projection::KannalaBrandt { k },
            fov_deg,
        )
    }

    /// A fisheye (any model but pinhole) from a calibration: K, the model with its parameters
    /// and the FOV the lens covers. Fails when the parameters are out of range or the image
    /// radius (after the unified model's distortion) is not increasing up to FOV / 2.
    pub fn fisheye(
        width: u32,
        height: u32,
        intrinsics: Intrinsics,
        projection: Projection,
        fov_deg: f64,
    ) -> Result<Self, CameraError> {
        check_size(width, height)?;
        check_intrinsics(&intrinsics)?;
        if projection == Projection::Pinhole {
            return Err(CameraError::Parameters {
                model: "pinhole",
                problem: "a pinhole is built with Camera::pinhole, not as a fisheye".into(),
            });
        }
        check_fov(fov_deg, &projection)?;
        projection.check_parameters()?;
        let max_theta = 0.5 * fov_deg.to_radians();
        check_monotonic(&projection, max_theta)?;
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
        let (rho, theta) = self.polar_in_view(p)?;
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
                let m = self.projection.distort(radial_point(p, rho, r));
                (m.x, m.y)
            }
        };
        Some(self.intrinsics.pixel(DVec2::new(mx, my)))
    }

    /// `p`'s distance from the optical axis and angle from it, `(rho, theta)`; `None` for the
    /// centre of projection and beyond `max_theta` (what [`Camera::project`] rejects before
    /// any model's own test).
    fn polar_in_view(&self, p: DVec3) -> Option<(f64, f64)> {
        let rho = axis_angle::off_axis(p.x, p.y);
        let theta = axis_angle::from_axis(rho, p.z);
        if !(theta <= self.max_theta) || p.length_squared() == 0.0 {
            return None;
        }
        Some((rho, theta))
    }

    /// [`Camera::project`] of `p` and the derivative of the pixel along `v`, `d/dt
    /// project(p + t v)` at `t = 0` (the chain rule through the model's radius, distortion and
    /// intrinsics); `None` where `project` gives none. On the optical axis of a fisheye the
    /// derivative is the limit from beside it.
    pub fn project_along(&self, p: DVec3, v: DVec3) -> Option<(DVec2, DVec2)> {
        let (m, dm) = match self.projection {
            Projection::Pinhole => {
                // in front is inside a pinhole's half-turn field of view: only a narrower one
                // needs the angle
                let narrow = self.max_theta < std::f64::consts::FRAC_PI_2;
                if !(p.z > 0.0) || narrow && self.polar_in_view(p).is_none() {
                    return None;
                }
                let m = DVec2::new(p.x / p.z, p.y / p.z);
                let dm = DVec2::new(v.x - m.x * v.z, v.y - m.y * v.z) / p.z;
                (m, dm)
            }
            _ => {
                let (rho, theta) = self.polar_in_view(p)?;
                if rho == 0.0 {
                    // r(theta) ~ r'(0) theta and theta ~ rho / z beside the axis:
                    // m = r'(0) (x, y) / z
                    let slope = self.projection.radius_slope(0.0);
                    (DVec2::ZERO, slope * DVec2::new(v.x, v.y) / p.z)
                } else {
                    let (r, slope) = (
                        self.projection.radius(theta),
                        self.projection.radius_slope(theta),
                    );
                    let d_rho = (p.x * v.x + p.y * v.y) / rho;
                    let d_theta = (p.z * d_rho - rho * v.z) / (rho * rho + p.z * p.z);
                    let scale = r / rho;
                    let d_scale = (slope * d_theta * rho - r * d_rho) / (rho * rho);
                    let u = radial_point(p, rho, r);
                    let du = DVec2::new(d_scale * p.x + scale * v.x, d_scale * p.y + scale * v.y);
                    let [[jxx, jxy], [jyx, jyy]] = self.projection.distort_jacobian(u);
                    let dm = DVec2::new(jxx * du.x + jxy * du.y, jyx * du.x + jyy * du.y);
                    (self.projection.distort(u), dm)
                }
            }
        };
        let k = &self.intrinsics;
        Some((k.pixel(m), DVec2::new(k.fx * dm.x, k.fy * dm.y)))
    }

    /// Unit ray direction in the camera frame for continuous pixel coordinates, or `None` when the
    /// pixel lies outside the lens's image circle (angle beyond `max_theta`).
    pub fn unproject(&self, px: DVec2) -> Option<DVec3> {
        let k = &self.intrinsics;
        let m = DVec2::new((px.x - k.cx) / k.fx, (px.y - k.cy) / k.fy);
        let dir = match self.projection {
            Projection::Pinhole => DVec3::new(m.x, m.y, 1.0).normalize(),
            _ => {
                let radial = self.projection.is_radial();
                if radial && !self.image_circle().is_some_and(|c| c.contains(px)) {
                    return None;
                }
                let m = self.projection.undistort(m)?;
                let r = m.length();
                let theta = self.projection.theta(r);
                // the radially symmetric models were decided by the circle (the same test
                // without the angle's rounding at its edge); the others by the angle itself
                if !radial && !(theta <= self.max_theta) {
                    return None;
                }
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
    /// whose valid region is the image rectangle. For a radially symmetric model this is the
    /// valid region exactly ([`Camera::unproject`] decides by it); for the unified model with
    /// tangential distortion the region is the image of the `max_theta` cone, and this
    /// ellipse (its radial part) only draws it.
    pub fn image_circle(&self) -> Option<ImageCircle> {
        if self.projection == Projection::Pinhole {
            return None;
        }
        let r = self
            .projection
            .distort_radius(self.projection.radius(self.max_theta));
        let k = &self.intrinsics;
        Some(ImageCircle {
            centre: DVec2::new(k.cx, k.cy),
            radii: DVec2::new(k.fx * r, k.fy * r),
        })
    }

    /// For a grid of `patch`-pixel tokens (`rows x cols`, row-major), whether each patch's
    /// centre, `((j + 0.5) patch - 0.5, (i + 0.5) patch - 0.5)`, sees a ray of the lens
    /// ([`Camera::unproject`]): the key mask of the fisheye attention, `None` for a pinhole
    /// (every patch valid). The one definition of the fisheye mask: the renderer's `mask.png`,
    /// the attention key mask of training, evaluation, inference and inspection all come from
    /// `unproject`.
    pub fn patch_mask(&self, (rows, cols): (usize, usize), patch: usize) -> Option<Vec<bool>> {
        if self.projection == Projection::Pinhole {
            return None;
        }
        let p = patch as f64;
        Some(
            (0..rows * cols)
                .map(|k| {
                    let centre = DVec2::new(
                        ((k % cols) as f64 + 0.5) * p - 0.5,
                        ((k / cols) as f64 + 0.5) * p - 0.5,
                    );
                    self.unproject(centre).is_some()
                })
                .collect(),
        )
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
        let size = |n: u32| (n as f64 * factor).round() as u32;
        self.with_scale(factor, factor, size(self.width), size(self.height))
    }

    /// The same camera for its image resampled to `width x height`, each axis by its own factor
    /// (`width / self.width`, `height / self.height`), keeping the pixel-centre convention
    /// exact: a pixel centre `u` becomes `(u + 0.5) * s - 0.5`. The lens and its field of view
    /// are unchanged, so a point projects to the resampled position of its old pixel.
    pub fn resampled(&self, width: u32, height: u32) -> Self {
        let s = |to: u32, from: u32| to as f64 / from as f64;
        self.with_scale(s(width, self.width), s(height, self.height), width, height)
    }

    fn with_scale(&self, sx: f64, sy: f64, width: u32, height: u32) -> Self {
        let k = &self.intrinsics;
        Self {
            intrinsics: Intrinsics {
                fx: k.fx * sx,
                fy: k.fy * sy,
                cx: (k.cx + 0.5) * sx - 0.5,
                cy: (k.cy + 0.5) * sy - 0.5,
            },
            width,
            height,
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

fn check_fov(fov_deg: f64, projection: &Projection) -> Result<(), CameraError> {
    let max_deg = projection.max_fov_deg();
    if !(fov_deg > 0.0 && fov_deg <= max_deg) {
        return Err(CameraError::FieldOfView {
            fov_deg,
            max_deg,
            model: projection.name(),
        });
    }
    Ok(())
}

/// Errors unless the image radius (after radial distortion) is finite and increasing on
/// [0, `max_theta`], checked at 1,000 steps.
fn check_monotonic(projection: &Projection, max_theta: f64) -> Result<(), CameraError> {
    let radius = |theta: f64| projection.distort_radius(projection.radius(theta));
    let mut previous = 0.0;
    for i in 1..=1000 {
        let r = radius(max_theta * i as f64 / 1000.0);
        if !(r.is_finite() && r > previous) {
            return Err(CameraError::NotMonotonic {
                model: projection.name(),
                parameters: format!("{projection:?}"),
                theta_max: max_theta,
            });
        }
        previous = r;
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

    /// A point projects through the resampled camera to its old pixel's resampled position
    /// (each axis on its own), for a pinhole and a fisheye.
    #[test]
    fn resampling_moves_projections_to_the_resampled_pixel() {
        for cam in [
            Camera::pinhole_hfov(128, 64, 90.0).unwrap(),
            Camera::equidistant_fov(96, 80, 190.0).unwrap(),
        ] {
            let small = cam.resampled(64, 48);
            assert_eq!((small.width, small.height), (64, 48));
            let (sx, sy) = (64.0 / cam.width as f64, 48.0 / cam.height as f64);
            for p in [DVec3::new(0.3, -0.2, 1.0), DVec3::new(-1.0, 0.5, 0.4)] {
                let (a, b) = (cam.project(p).unwrap(), small.project(p).unwrap());
                let expected = DVec2::new((a.x + 0.5) * sx - 0.5, (a.y + 0.5) * sy - 0.5);
                assert!((b - expected).length() < 1e-9, "{b} vs {expected}");
            }
        }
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
        assert_eq!(cam.patch_mask((2, 2), 50), Some(vec![true; 4]));
        let m = cam.patch_mask((4, 4), 25).unwrap();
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

    /// One camera of every fisheye model, with parameters like real calibrations'.
    fn every_fisheye() -> Vec<Camera> {
        let k = Intrinsics {
            fx: 70.0,
            fy: 72.0,
            cx: 80.3,
            cy: 59.6,
        };
        vec![
            Camera::equidistant_fov(160, 120, 200.0).unwrap(),
            Camera::kannala_brandt(160, 120, k, [0.05, -0.01, 0.002, 0.0], 200.0).unwrap(),
            Camera::fisheye_fov(160, 120, Projection::Equisolid, 190.0).unwrap(),
            Camera::fisheye_fov(160, 120, Projection::Stereographic, 210.0).unwrap(),
            Camera::fisheye_fov(160, 120, Projection::Orthographic, 178.0).unwrap(),
            lens(
                ds_k(),
                Projection::DoubleSphere {
                    xi: -0.18,
                    alpha: 0.59,
                },
                195.0,
            )
            .unwrap(),
            lens(
                k,
                Projection::Unified {
                    xi: 1.3,
                    k: [-0.12, 0.03],
                    p: [2e-3, -1e-3],
                },
                190.0,
            )
            .unwrap(),
            lens(
                ds_k(),
                Projection::ExtendedUnified {
                    alpha: 0.63,
                    beta: 1.04,
                },
                195.0,
            )
            .unwrap(),
        ]
    }

    /// A 160x120 fisheye camera: `Camera::fisheye` at the tests' image size.
    fn lens(k: Intrinsics, projection: Projection, fov_deg: f64) -> Result<Camera, CameraError> {
        Camera::fisheye(160, 120, k, projection, fov_deg)
    }

    fn ds_k() -> Intrinsics {
        Intrinsics {
            fx: 38.0,
            fy: 38.5,
            cx: 79.5,
            cy: 60.2,
        }
    }

    /// `project_along` gives `project`'s pixel and, along several directions at points all over
    /// every model's field of view (the optical axis too), central finite differences of
    /// `project`; `radius_slope` those of `radius`.
    #[test]
    fn project_along_is_project_and_its_derivative_for_every_model() {
        let mut cameras = every_fisheye();
        cameras.push(Camera::pinhole_hfov(160, 120, 100.0).unwrap());
        let directions = [
            DVec3::new(1.0, 0.0, 0.0),
            DVec3::new(0.0, -1.0, 0.0),
            DVec3::new(0.3, 0.2, 1.0),
            DVec3::new(-0.5, 0.7, -0.4),
        ];
        for cam in &cameras {
            let mut checked = 0;
            for px in all_pixels(cam, 7).chain([DVec2::new(cam.intrinsics.cx, cam.intrinsics.cy)]) {
                let Some(ray) = cam.unproject(px) else {
                    continue;
                };
                let theta = ray.z.acos();
                // stay clear of the edge of the field of view, where a step leaves it
                if theta > cam.max_theta - 0.02 {
                    continue;
                }
                let p = ray * 2.5;
                for v in directions {
                    let (pixel, slope) = cam.project_along(p, v).unwrap();
                    assert_eq!(
                        pixel,
                        cam.project(p).unwrap(),
                        "{:?} at {p}",
                        cam.projection
                    );
                    let h = 1e-6;
                    let numeric = (cam.project(p + h * v).unwrap()
                        - cam.project(p - h * v).unwrap())
                        / (2.0 * h);
                    let error = (slope - numeric).length();
                    assert!(
                        error < 1e-4 * (1.0 + numeric.length()),
                        "{:?} at {p} along {v}: {slope} vs {numeric}",
                        cam.projection
                    );
                    checked += 1;
                }
                if cam.projection != Projection::Pinhole {
                    let (a, b) = (
                        cam.projection.radius(theta + 1e-6),
                        cam.projection.radius(theta - 1e-6),
                    );
                    let numeric = (a - b) / 2e-6;
                    let slope = cam.projection.radius_slope(theta);
                    assert!(
                        (slope - numeric).abs() < 1e-6 * (1.0 + numeric.abs()),
                        "{:?}",
                        cam.projection
                    );
                }
            }
            assert!(checked > 200, "{:?}: only {checked}", cam.projection);
            // nothing behind a pinhole or beyond a fisheye's field of view
            assert!(cam
                .project_along(DVec3::new(0.0, 0.0, -1.0), DVec3::X)
                .is_none());
        }
    }

    #[test]
    fn every_fisheye_model_round_trips_over_its_valid_region() {
        for cam in every_fisheye() {
            let name = cam.projection.name();
            let mut inside = 0;
            for px in all_pixels(&cam, 2) {
                let Some(d) = cam.unproject(px) else { continue };
                inside += 1;
                assert!((d.length() - 1.0).abs() < 1e-12, "{name} {px}");
                assert!(
                    d.z.clamp(-1.0, 1.0).acos() <= cam.max_theta + 1e-9,
                    "{name} {px}"
                );
                let back = cam.project(d * 2.5).unwrap();
                assert!((back - px).length() < 1e-6, "{name}: {px} -> {back}");
            }
            assert!(inside > 1000, "{name}: {inside} valid pixels");
            // rays up to max_theta at every azimuth come back
            for i in 0..=40 {
                let theta = cam.max_theta * i as f64 / 40.0 * (1.0 - 1e-9);
                for phi in (0..12).map(|j| j as f64 * 0.5236) {
                    let ray = DVec3::new(
                        theta.sin() * phi.cos(),
                        theta.sin() * phi.sin(),
                        theta.cos(),
                    );
                    let px = cam.project(ray).unwrap();
                    let back = cam
                        .unproject(px)
                        .unwrap_or_else(|| panic!("{name} theta {theta} phi {phi}"));
                    assert!((back - ray).length() < 1e-7, "{name}: {ray} -> {back}");
                }
            }
            let beyond = cam.max_theta + 1e-6;
            assert!(cam
                .project(DVec3::new(beyond.sin(), 0.0, beyond.cos()))
                .is_none());
        }
    }

    #[test]
    fn new_models_match_their_papers_formulas_at_a_hand_computed_point() {
        // The formulas on the 3D point itself, as the papers and Basalt write them.
        let (x, y, z) = (0.7_f64, -0.4_f64, -0.1_f64); // 97 degrees from the axis
        let d1 = (x * x + y * y + z * z).sqrt();
        let k = ds_k();
        let pixel = |mx: f64, my: f64| DVec2::new(k.fx * mx + k.cx, k.fy * my + k.cy);
        let check = |projection: Projection, expected: DVec2| {
            let cam = Camera::fisheye(160, 120, k, projection, 200.0).unwrap();
            let got = cam.project(DVec3::new(x, y, z)).unwrap();
            assert!(
                (got - expected).length() < 1e-9,
                "{projection:?}: {got} vs {expected}"
            );
        };
        // double sphere (Usenko et al. 2018, eq. 40-45)
        let (xi, alpha) = (-0.18, 0.59);
        let d2 = (x * x + y * y + (xi * d1 + z).powi(2)).sqrt();
        let den = alpha * d2 + (1.0 - alpha) * (xi * d1 + z);
        check(
            Projection::DoubleSphere { xi, alpha },
            pixel(x / den, y / den),
        );
        // extended unified (Khomutenko et al. 2016, eq. 2-3)
        let (alpha, beta) = (0.63, 1.04);
        let d = (beta * (x * x + y * y) + z * z).sqrt();
        let den = alpha * d + (1.0 - alpha) * z;
        check(
            Projection::ExtendedUnified { alpha, beta },
            pixel(x / den, y / den),
        );
        // unified / cv2.omnidir: unit sphere, lift by xi, then radial-tangential distortion
        let (xi, k1, k2, p1, p2) = (1.3, -0.12, 0.03, 2e-3, -1e-3);
        let (xs, ys, zs) = (x / d1, y / d1, z / d1);
        let (mx, my) = (xs / (zs + xi), ys / (zs + xi));
        let r2 = mx * mx + my * my;
        let radial = 1.0 + k1 * r2 + k2 * r2 * r2;
        let dx = mx * radial + 2.0 * p1 * mx * my + p2 * (r2 + 2.0 * mx * mx);
        let dy = my * radial + p1 * (r2 + 2.0 * my * my) + 2.0 * p2 * mx * my;
        check(
            Projection::Unified {
                xi,
                k: [k1, k2],
                p: [p1, p2],
            },
            pixel(dx, dy),
        );
        // the three classical mappings
        let theta = (x.hypot(y)).atan2(z);
        let along = |r: f64| pixel(r * x / x.hypot(y), r * y / x.hypot(y));
        check(Projection::Equisolid, along(2.0 * (theta / 2.0).sin()));
        check(Projection::Stereographic, along(2.0 * (theta / 2.0).tan()));
    }

    #[test]
    fn unified_models_reduce_to_each_other_and_to_the_stereographic() {
        // unified xi = 1 at focal f is the stereographic mapping at f / 2; extended unified
        // with beta = 1 is unified with xi = alpha / (1 - alpha) at f / (1 - alpha); double
        // sphere with xi = 0 is extended unified with beta = 1
        let at = |f: f64| Intrinsics {
            fx: f,
            fy: f,
            cx: 79.5,
            cy: 59.5,
        };
        let alpha = 0.6;
        let pairs = [
            (
                lens(
                    at(60.0),
                    Projection::Unified {
                        xi: 1.0,
                        k: [0.0; 2],
                        p: [0.0; 2],
                    },
                    200.0,
                ),
                Camera::fisheye(160, 120, at(30.0), Projection::Stereographic, 200.0),
            ),
            (
                lens(
                    at(30.0),
                    Projection::ExtendedUnified { alpha, beta: 1.0 },
                    200.0,
                ),
                lens(
                    at(30.0 / (1.0 - alpha)),
                    Projection::Unified {
                        xi: alpha / (1.0 - alpha),
                        k: [0.0; 2],
                        p: [0.0; 2],
                    },
                    200.0,
                ),
            ),
            (
                lens(at(30.0), Projection::DoubleSphere { xi: 0.0, alpha }, 200.0),
                lens(
                    at(30.0),
                    Projection::ExtendedUnified { alpha, beta: 1.0 },
                    200.0,
                ),
            ),
        ];
        for (a, b) in pairs {
            let (a, b) = (a.unwrap(), b.unwrap());
            for i in 0..=20 {
                let theta = a.max_theta * i as f64 / 20.0 * (1.0 - 1e-9);
                let ray = DVec3::new(theta.sin() * 0.6, theta.sin() * -0.8, theta.cos());
                let (pa, pb) = (a.project(ray).unwrap(), b.project(ray).unwrap());
                assert!(
                    (pa - pb).length() < 1e-9,
                    "{:?} vs {:?}: {pa} {pb}",
                    a.projection,
                    b.projection
                );
            }
        }
    }

    #[test]
    fn tangential_distortion_bounds_the_valid_region_by_the_ray_angle() {
        let cam = every_fisheye()
            .into_iter()
            .find(|c| !c.projection.is_radial())
            .unwrap();
        for phi in (0..24).map(|i| i as f64 * std::f64::consts::TAU / 24.0) {
            let ray = |theta: f64| {
                DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                )
            };
            let edge = cam.project(ray(cam.max_theta)).unwrap();
            let centre = DVec2::new(cam.intrinsics.cx, cam.intrinsics.cy);
            assert!(
                cam.unproject(centre + (edge - centre) * 0.999).is_some(),
                "phi {phi}"
            );
            assert!(
                cam.unproject(centre + (edge - centre) * 1.001).is_none(),
                "phi {phi}"
            );
        }
        let mask = cam.patch_mask((12, 16), 10).unwrap();
        assert!(mask.iter().any(|&v| v) && mask.iter().any(|&v| !v));
    }

    #[test]
    fn out_of_range_parameters_are_errors_that_name_the_model() {
        let k = ds_k();
        let cases = [
            lens(
                k,
                Projection::DoubleSphere {
                    xi: 0.1,
                    alpha: 1.5,
                },
                190.0,
            ),
            lens(
                k,
                Projection::Unified {
                    xi: -0.5,
                    k: [0.0; 2],
                    p: [0.0; 2],
                },
                190.0,
            ),
            lens(
                k,
                Projection::ExtendedUnified {
                    alpha: 0.5,
                    beta: 0.0,
                },
                190.0,
            ),
            lens(
                k,
                Projection::Unified {
                    xi: f64::NAN,
                    k: [0.0; 2],
                    p: [0.0; 2],
                },
                190.0,
            ),
        ];
        for case in cases {
            let err = case.unwrap_err();
            assert!(matches!(err, CameraError::Parameters { .. }), "{err}");
        }
        // orthographic sees at most a hemisphere; a unified lens with xi = 0.2 cannot see
        // 210 degrees (its denominator xi + cos(theta) vanishes at 101.5 deg); a strong
        // negative k1 folds the image back
        assert!(matches!(
            Camera::fisheye_fov(100, 100, Projection::Orthographic, 190.0),
            Err(CameraError::FieldOfView { .. })
        ));
        let unified = |xi: f64| Projection::Unified {
            xi,
            k: [0.0; 2],
            p: [0.0; 2],
        };
        assert!(Camera::fisheye(160, 120, k, unified(0.2), 200.0).is_ok());
        let err = Camera::fisheye(160, 120, k, unified(0.2), 210.0).unwrap_err();
        assert!(
            matches!(err, CameraError::NotMonotonic { .. }) && err.to_string().contains("unified"),
            "{err}"
        );
        let err = lens(
            k,
            Projection::Unified {
                xi: 1.0,
                k: [-0.5, 0.0],
                p: [0.0; 2],
            },
            190.0,
        )
        .unwrap_err();
        assert!(matches!(err, CameraError::NotMonotonic { .. }), "{err}");
        assert!(Camera::fisheye(160, 120, k, Projection::Pinhole, 90.0).is_err());
    }
}
