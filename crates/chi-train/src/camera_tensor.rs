//! chi-geometry's camera models applied to tensors: the rays of every pixel, and a
//! differentiable projection of 3D points, for every model of `chi_geometry::Projection`.
//! Tests compare both against `chi_geometry::Camera` (the one truth for geometry).

use candle_core::{DType, Device, Result, Tensor};
use chi_geometry::{Camera, Projection};
use chi_nn::atan2::atan2;
use glam::DVec2;

/// Unit rays `(1, 3, H, W)` of every pixel centre (camera frame, OpenCV axes) and the validity
/// mask `(1, 1, H, W)` (1 inside the lens's image circle; rays outside are set to +z).
pub fn pixel_rays(camera: &Camera, device: &Device) -> Result<(Tensor, Tensor)> {
    let (w, h) = (camera.width as usize, camera.height as usize);
    let mut rays = vec![0f32; 3 * w * h];
    let mut valid = vec![0f32; w * h];
    for j in 0..h {
        for i in 0..w {
            let k = j * w + i;
            let d = camera.unproject(DVec2::new(i as f64, j as f64));
            valid[k] = d.is_some() as u8 as f32;
            let d = d.unwrap_or(glam::DVec3::Z);
            rays[k] = d.x as f32;
            rays[w * h + k] = d.y as f32;
            rays[2 * w * h + k] = d.z as f32;
        }
    }
    Ok((
        Tensor::from_vec(rays, (1, 3, h, w), device)?,
        Tensor::from_vec(valid, (1, 1, h, w), device)?,
    ))
}

/// Normalised radius r(theta) of the model, on tensors.
fn radius(projection: &Projection, theta: &Tensor) -> Result<Tensor> {
    match *projection {
        Projection::Pinhole => unreachable!("pinhole projection does not go through theta"),
        Projection::Equidistant => Ok(theta.clone()),
        Projection::KannalaBrandt { k } => {
            let t2 = theta.sqr()?;
            let mut poly = Tensor::ones_like(theta)?.affine(k[3], 0.0)?;
            for &c in [k[2], k[1], k[0]].iter() {
                poly = (poly.mul(&t2)? + c)?;
            }
            theta.mul(&(poly.mul(&t2)? + 1.0)?)
        }
        Projection::Equisolid => theta.affine(0.5, 0.0)?.sin()?.affine(2.0, 0.0),
        Projection::Stereographic => {
            let half = theta.affine(0.5, 0.0)?;
            half.sin()?.div(&half.cos()?)?.affine(2.0, 0.0)
        }
        Projection::Orthographic => theta.sin(),
        Projection::DoubleSphere { xi, alpha } => {
            let (s, c) = (theta.sin()?, theta.cos()?);
            let lifted = (c + xi)?;
            let d2 = (s.sqr()? + lifted.sqr()?)?.sqrt()?;
            let den = (d2.affine(alpha, 0.0)? + lifted.affine(1.0 - alpha, 0.0)?)?;
            s.div(&den.clamp(1e-9, f64::INFINITY)?)
        }
        Projection::Unified { xi, .. } => {
            let (s, c) = (theta.sin()?, theta.cos()?);
            s.div(&(c + xi)?.clamp(1e-9, f64::INFINITY)?)
        }
        Projection::ExtendedUnified { alpha, beta } => {
            let (s, c) = (theta.sin()?, theta.cos()?);
            let d = (s.sqr()?.affine(beta, 0.0)? + c.sqr()?)?.sqrt()?;
            let den = (d.affine(alpha, 0.0)? + c.affine(1.0 - alpha, 0.0)?)?;
            s.div(&den.clamp(1e-9, f64::INFINITY)?)
        }
    }
}

/// The unified model's radial-tangential distortion of normalised coordinates (identity for
/// every other model), as [`Projection::distort`].
fn distort(projection: &Projection, mx: Tensor, my: Tensor) -> Result<(Tensor, Tensor)> {
    let Projection::Unified { k, p, .. } = *projection else {
        return Ok((mx, my));
    };
    let (x2, y2, xy) = (mx.sqr()?, my.sqr()?, mx.mul(&my)?);
    let r2 = (&x2 + &y2)?;
    let radial = ((r2.affine(k[1], k[0])?.mul(&r2))? + 1.0)?;
    let dx = ((mx.mul(&radial)? + xy.affine(2.0 * p[0], 0.0)?)?
        + (&r2 + x2.affine(2.0, 0.0)?)?.affine(p[1], 0.0)?)?;
    let dy = ((my.mul(&radial)? + (&r2 + y2.affine(2.0, 0.0)?)?.affine(p[0], 0.0)?)?
        + xy.affine(2.0 * p[1], 0.0)?)?;
    Ok((dx, dy))
}

/// Projects points `(B, 3, H, W)` (camera frame) to pixel coordinates. Returns `(x, y, valid)`,
/// each `(B, 1, H, W)`; `valid` is 1 where the point is in front of a pinhole camera or within
/// `max_theta` of a fisheye, and its projection lies inside the image.
pub fn project(camera: &Camera, points: &Tensor) -> Result<(Tensor, Tensor, Tensor)> {
    let k = camera.intrinsics;
    let px = points.narrow(1, 0, 1)?;
    let py = points.narrow(1, 1, 1)?;
    let pz = points.narrow(1, 2, 1)?;
    let (mx, my, in_fov) = match camera.projection {
        Projection::Pinhole => {
            let z = pz.clamp(1e-6, f64::INFINITY)?;
            (px.div(&z)?, py.div(&z)?, pz.gt(1e-6)?)
        }
        ref model => {
            let rho = (px.sqr()? + py.sqr()?)?.affine(1.0, 1e-18)?.sqrt()?;
            // the angle from the optical axis
            let th = atan2(&rho, &pz)?;
            let scale = radius(model, &th)?.div(&rho)?;
            let (mx, my) = distort(model, px.mul(&scale)?, py.mul(&scale)?)?;
            (mx, my, th.le(camera.max_theta)?)
        }
    };
    let x = mx.affine(k.fx, k.cx)?;
    let y = my.affine(k.fy, k.cy)?;
    let (w, h) = (camera.width as f64, camera.height as f64);
    let inside = x
        .ge(-0.5)?
        .mul(&x.lt(w - 0.5)?)?
        .mul(&y.ge(-0.5)?)?
        .mul(&y.lt(h - 0.5)?)?;
    let valid = in_fov.mul(&inside)?.to_dtype(DType::F32)?.detach();
    Ok((x, y, valid))
}

#[cfg(test)]
mod tests {
    use super::*;
    use chi_geometry::Intrinsics;
    use glam::DVec3;

    fn points(ps: &[DVec3]) -> Tensor {
        let n = ps.len();
        let mut v = vec![0f32; 3 * n];
        for (i, p) in ps.iter().enumerate() {
            v[i] = p.x as f32;
            v[n + i] = p.y as f32;
            v[2 * n + i] = p.z as f32;
        }
        Tensor::from_vec(v, (1, 3, 1, n), &Device::Cpu).unwrap()
    }

    fn check(camera: &Camera) {
        let ps: Vec<DVec3> = (0..200)
            .map(|i| {
                let t = i as f64 / 200.0;
                let theta = t * camera.max_theta * 1.1;
                let phi = 2.4 * i as f64;
                DVec3::new(
                    theta.sin() * phi.cos(),
                    theta.sin() * phi.sin(),
                    theta.cos(),
                ) * (0.5 + 3.0 * t)
            })
            .collect();
        let (x, y, valid) = project(camera, &points(&ps)).unwrap();
        let x: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let y: Vec<f32> = y.flatten_all().unwrap().to_vec1().unwrap();
        let valid: Vec<f32> = valid.flatten_all().unwrap().to_vec1().unwrap();
        for (i, p) in ps.iter().enumerate() {
            let truth = camera.project(*p).filter(|q| camera.in_image(*q));
            assert_eq!(
                truth.is_some(),
                valid[i] == 1.0,
                "{:?} point {i} {p}",
                camera.projection
            );
            if let Some(q) = truth {
                assert!(
                    (q.x - x[i] as f64).abs() < 2e-3 && (q.y - y[i] as f64).abs() < 2e-3,
                    "{:?} {p}: {q} vs ({}, {})",
                    camera.projection,
                    x[i],
                    y[i]
                );
            }
        }
    }

    #[test]
    fn projection_matches_chi_geometry_for_every_model() {
        check(&Camera::pinhole_hfov(64, 48, 100.0).unwrap());
        check(&Camera::equidistant_fov(64, 64, 220.0).unwrap());
        let k = Intrinsics {
            fx: 20.0,
            fy: 21.0,
            cx: 31.5,
            cy: 30.0,
        };
        check(&Camera::kannala_brandt(64, 64, k, [0.05, -0.01, 0.002, -0.0003], 200.0).unwrap());
        for projection in [Projection::Equisolid, Projection::Stereographic] {
            check(&Camera::fisheye_fov(64, 64, projection, 200.0).unwrap());
        }
        check(&Camera::fisheye_fov(64, 64, Projection::Orthographic, 176.0).unwrap());
        let small = Intrinsics {
            fx: 12.0,
            fy: 12.5,
            cx: 31.5,
            cy: 30.0,
        };
        for projection in [
            Projection::DoubleSphere {
                xi: -0.18,
                alpha: 0.59,
            },
            Projection::Unified {
                xi: 1.3,
                k: [-0.12, 0.03],
                p: [2e-3, -1e-3],
            },
            Projection::ExtendedUnified {
                alpha: 0.63,
                beta: 1.04,
            },
        ] {
            check(&Camera::fisheye(64, 64, small, projection, 195.0).unwrap());
        }
    }

    #[test]
    fn rays_are_the_unit_unprojections() {
        let cam = Camera::equidistant_fov(16, 12, 190.0).unwrap();
        let (rays, valid) = pixel_rays(&cam, &Device::Cpu).unwrap();
        let r: Vec<f32> = rays.flatten_all().unwrap().to_vec1().unwrap();
        let v: Vec<f32> = valid.flatten_all().unwrap().to_vec1().unwrap();
        for j in 0..12 {
            for i in 0..16 {
                let k = j * 16 + i;
                match cam.unproject(DVec2::new(i as f64, j as f64)) {
                    Some(d) => {
                        assert_eq!(v[k], 1.0);
                        assert!(
                            (d.x as f32 - r[k]).abs() < 1e-6
                                && (d.z as f32 - r[2 * 192 + k]).abs() < 1e-6
                        );
                    }
                    None => assert_eq!(v[k], 0.0),
                }
            }
        }
    }
}
