//! chi-geometry's camera models applied to tensors: the rays of every pixel, and a
//! differentiable projection of 3D points, for every model of `chi_geometry::Projection`.
//! Tests compare both against `chi_geometry::Camera` (the one truth for geometry).
//!
//! [`project_depth`] projects the points of a depth map: on the CPU one fused op (a candle
//! `CustomOp1`: per point `Camera::project_along` in f64, which gives the pixel and its
//! derivative by the depth at once, so the backward is a multiply per coordinate); elsewhere
//! [`project`] of the points, from candle's ops, which the tests compare it against.

use std::sync::Arc;

use candle_core::{CpuStorage, CustomOp1, DType, Device, Layout, Result, Shape, Tensor, WithDType};
use chi_geometry::{Camera, Projection};
use chi_nn::atan2::atan2;
use chi_nn::grid_sample::inside_mask;
use glam::{DMat3, DVec2, DVec3};
use rayon::prelude::*;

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

/// The points of a depth map in a camera's frame, `depth * factor + translation` per pixel:
/// the per-pixel factors (a view's rays, scaled to its depth kind and turned into the camera's
/// frame) and the translation.
#[derive(Clone)]
pub struct DepthPoints {
    /// `(1, 3, H, W)`.
    pub factors: Tensor,
    /// Per pixel, the same factors in f64 (for the fused op).
    factors_f64: Arc<Vec<DVec3>>,
    /// `(1, 3, 1, 1)`.
    pub translation: Tensor,
    translation_f64: DVec3,
}

impl DepthPoints {
    /// The points `depth * (rotation factor) + translation` of the per-pixel `factors`
    /// `(1, 3, H, W)` (the rotation applied in f32, the same bits as turning every point).
    pub fn new(factors: &Tensor, rotation: DMat3, translation: DVec3) -> Result<Self> {
        let (_, _, h, w) = factors.dims4()?;
        let rows: Vec<f32> = rotation
            .transpose()
            .to_cols_array()
            .iter()
            .map(|&v| v as f32)
            .collect();
        let factors = Tensor::from_vec(rows, (3, 3), factors.device())?
            .matmul(&factors.reshape((3, h * w))?)?
            .reshape((1, 3, h, w))?;
        let planes: Vec<f32> = factors.flatten_all()?.to_vec1()?;
        let n = h * w;
        let factors_f64 = (0..n)
            .map(|k| {
                DVec3::new(
                    planes[k] as f64,
                    planes[n + k] as f64,
                    planes[2 * n + k] as f64,
                )
            })
            .collect();
        let t = [
            translation.x as f32,
            translation.y as f32,
            translation.z as f32,
        ];
        Ok(Self {
            translation: Tensor::from_vec(t.to_vec(), (1, 3, 1, 1), factors.device())?,
            factors,
            factors_f64: Arc::new(factors_f64),
            translation_f64: translation,
        })
    }

    /// The points of `depth` `(B, 1, H, W)`, `(B, 3, H, W)`.
    pub fn of(&self, depth: &Tensor) -> Result<Tensor> {
        self.factors
            .broadcast_mul(depth)?
            .broadcast_add(&self.translation)
    }
}

/// Projects the points of `depth` `(B, 1, H, W)` in `camera` for bilinear sampling: [`project`]
/// of `points.of(depth)` (`(x, y, valid)`, each `(B, 1, H, W)`), with `valid` also 0 where the
/// pixel lies outside `[0, W - 1] x [0, H - 1]`, the sampler's inside; fused on the CPU. Where
/// a point has no projection (behind a pinhole, beyond a fisheye's field of view) its pixel is
/// (-2, -2), outside the image, and its derivative zero; a non-finite depth gives NaN
/// coordinates, so that a diverging depth reaches the training loop's NaN check.
pub fn project_depth(
    camera: &Camera,
    points: &DepthPoints,
    depth: &Tensor,
) -> Result<(Tensor, Tensor, Tensor)> {
    if !depth.device().is_cpu() {
        let (x, y, valid) = project(camera, &points.of(depth)?)?;
        let (h, w) = (camera.height as usize, camera.width as usize);
        let inside = inside_mask(&x, &y, h, w)?;
        return Ok((x, y, valid.mul(&inside)?));
    }
    let op = DepthProjection {
        camera: *camera,
        points: points.clone(),
    };
    // the five planes without a gradient, then x and y each a differentiable op of the depth
    // that passes its plane on (so that the backward does not scatter x's and y's gradients
    // into five-plane buffers, as the planes' narrowing would)
    let planes = depth.contiguous()?.apply_op1_no_bwd(&op)?;
    let along = |k: usize| -> Result<Tensor> {
        let plane = PlaneOfDepth {
            value: planes.get(k)?,
            slope: planes.get(k + 3)?,
        };
        depth.apply_op1(plane)
    };
    Ok((along(0)?, along(1)?, planes.get(2)?))
}

/// The fused projection of a depth map's points: `(5, B, 1, H, W)` planes x, y, valid and the
/// derivatives of x and y by the depth.
struct DepthProjection {
    camera: Camera,
    points: DepthPoints,
}

impl DepthProjection {
    /// x, y, valid, dx/dd, dy/dd of one pixel `k` at depth `d`.
    #[inline]
    fn pixel(&self, k: usize, d: f64) -> [f64; 5] {
        if !d.is_finite() {
            return [f64::NAN, f64::NAN, 0.0, f64::NAN, f64::NAN];
        }
        let factor = self.points.factors_f64[k];
        let p = factor * d + self.points.translation_f64;
        match self.camera.project_along(p, factor) {
            Some((q, slope)) => {
                let (w, h) = (
                    self.camera.width as f64 - 1.0,
                    self.camera.height as f64 - 1.0,
                );
                let inside = q.x >= 0.0 && q.x <= w && q.y >= 0.0 && q.y <= h;
                [q.x, q.y, inside as u8 as f64, slope.x, slope.y]
            }
            None => [-2.0, -2.0, 0.0, 0.0, 0.0],
        }
    }

    /// The five planes `(5, B, 1, H, W)` of `depth` `(B, 1, H, W)` (`n` pixels an image),
    /// written in place, the images in parallel.
    fn planes<T: WithDType>(&self, depth: &[T], n: usize) -> Vec<T> {
        let size = depth.len();
        let mut out = vec![T::zero(); 5 * size];
        let (x, rest) = out.split_at_mut(size);
        let (y, rest) = rest.split_at_mut(size);
        let (valid, rest) = rest.split_at_mut(size);
        let (dx, dy) = rest.split_at_mut(size);
        x.par_chunks_mut(n)
            .zip(y.par_chunks_mut(n))
            .zip(valid.par_chunks_mut(n))
            .zip(dx.par_chunks_mut(n).zip(dy.par_chunks_mut(n)))
            .zip(depth.par_chunks(n))
            .for_each(|((((x, y), valid), (dx, dy)), depth)| {
                for (k, d) in depth.iter().enumerate() {
                    let [a, b, c, e, f] = self.pixel(k, d.to_f64()).map(T::from_f64);
                    (x[k], y[k], valid[k], dx[k], dy[k]) = (a, b, c, e, f);
                }
            });
        out
    }
}

impl CustomOp1 for DepthProjection {
    fn name(&self) -> &'static str {
        "depth-projection"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        let n = self.points.factors_f64.len();
        let dims = l.dims();
        match dims {
            &[b, 1, h, w] if h * w == n => {
                let out = chi_nn::unary!(self.name(), s, l, |depth| self.planes(depth, n));
                Ok((out, Shape::from((5, b, 1, h, w))))
            }
            _ => candle_core::bail!(
                "{}: depth {dims:?} must be (B, 1, H, W) with H * W = {n}, the points' pixels",
                self.name()
            ),
        }
    }
}

/// One plane of a function of the depth, computed beforehand with its derivative by the depth
/// (pixel by pixel): the forward passes `value` on, the backward multiplies by `slope`.
struct PlaneOfDepth {
    value: Tensor,
    slope: Tensor,
}

impl CustomOp1 for PlaneOfDepth {
    fn name(&self) -> &'static str {
        "plane-of-depth"
    }

    fn cpu_fwd(&self, _s: &CpuStorage, l: &Layout) -> Result<(CpuStorage, Shape)> {
        if l.shape() != self.value.shape() {
            candle_core::bail!(
                "{}: depth {:?} and plane {:?} differ",
                self.name(),
                l.dims(),
                self.value.dims()
            );
        }
        let (storage, layout) = self.value.storage_and_layout();
        let candle_core::Storage::Cpu(plane) = &*storage else {
            candle_core::bail!("{}: the plane must be on the CPU", self.name())
        };
        let out = chi_nn::unary!(self.name(), plane, layout, |v| v.to_vec());
        Ok((out, layout.shape().clone()))
    }

    fn bwd(&self, _depth: &Tensor, _res: &Tensor, grad: &Tensor) -> Result<Option<Tensor>> {
        Ok(Some(grad.mul(&self.slope)?))
    }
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

    /// The fused projection of a depth map against candle's composed ops on its points, value
    /// and gradient by the depth, for unlike cameras and a turned source frame; NaN for a
    /// non-finite depth; nothing for a point it cannot project.
    #[test]
    fn fused_depth_projection_matches_the_composed_ops_in_value_and_gradient() {
        let (w, h) = (40usize, 30usize);
        let target = Camera::equidistant_fov(w as u32, h as u32, 200.0).unwrap();
        let (rays, _) = pixel_rays(&target, &Device::Cpu).unwrap();
        let turn = DMat3::from_euler(glam::EulerRot::YXZ, 0.05, -0.03, 0.02);
        let points = DepthPoints::new(&rays, turn, DVec3::new(-0.3, 0.02, 0.01)).unwrap();
        let k = Intrinsics {
            fx: 14.0,
            fy: 14.5,
            cx: 19.5,
            cy: 14.2,
        };
        let cameras = [
            Camera::pinhole_hfov(w as u32, h as u32, 100.0).unwrap(),
            Camera::equidistant_fov(w as u32, h as u32, 190.0).unwrap(),
            Camera::kannala_brandt(w as u32, h as u32, k, [0.05, -0.01, 0.002, 0.0], 200.0)
                .unwrap(),
            Camera::fisheye(
                w as u32,
                h as u32,
                k,
                Projection::Unified {
                    xi: 1.3,
                    k: [-0.12, 0.03],
                    p: [2e-3, -1e-3],
                },
                190.0,
            )
            .unwrap(),
        ];
        let depth = Tensor::rand(0.5f32, 4.0, (2, 1, h, w), &Device::Cpu).unwrap();
        let depth = candle_core::Var::from_tensor(&depth).unwrap();
        let weights = Tensor::randn(0f32, 1.0, (2, 1, h, w), &Device::Cpu).unwrap();
        for camera in &cameras {
            let run = |fused: bool| {
                let (x, y, valid) = if fused {
                    project_depth(camera, &points, depth.as_tensor()).unwrap()
                } else {
                    // the composed form, as other devices run it
                    let (x, y, valid) =
                        project(camera, &points.of(depth.as_tensor()).unwrap()).unwrap();
                    let (h, w) = (camera.height as usize, camera.width as usize);
                    let valid = valid.mul(&inside_mask(&x, &y, h, w).unwrap()).unwrap();
                    (x, y, valid)
                };
                let loss = ((&x + &y).unwrap() * &weights)
                    .unwrap()
                    .mul(&valid)
                    .unwrap();
                let grads = loss.sum_all().unwrap().backward().unwrap();
                let flat = |t: &Tensor| -> Vec<f32> { t.flatten_all().unwrap().to_vec1().unwrap() };
                let g = flat(grads.get(depth.as_tensor()).unwrap());
                (flat(&x), flat(&y), flat(&valid), g)
            };
            let (fused, composed) = (run(true), run(false));
            let (mut checked, mut differ) = (0, 0);
            for k in 0..fused.0.len() {
                if fused.2[k] != composed.2[k] {
                    differ += 1;
                    continue;
                }
                if fused.2[k] == 0.0 {
                    continue;
                }
                checked += 1;
                let name = camera.projection.name();
                assert!(
                    (fused.0[k] - composed.0[k]).abs() < 2e-3
                        && (fused.1[k] - composed.1[k]).abs() < 2e-3,
                    "{name} pixel {k}: ({}, {}) vs ({}, {})",
                    fused.0[k],
                    fused.1[k],
                    composed.0[k],
                    composed.1[k]
                );
                let scale = 1.0 + composed.3[k].abs();
                assert!(
                    (fused.3[k] - composed.3[k]).abs() < 2e-3 * scale,
                    "{name} pixel {k}: gradient {} vs {}",
                    fused.3[k],
                    composed.3[k]
                );
            }
            // validity may differ only where a projection rounds across an edge of the image
            assert!(checked > fused.0.len() / 4, "{checked} checked");
            assert!(differ * 100 < fused.0.len(), "{differ} validities differ");
        }
        // non-finite depths stay non-finite
        let bad = Tensor::from_vec(vec![f32::NAN; h * w], (1, 1, h, w), &Device::Cpu).unwrap();
        let (x, _, valid) = project_depth(&cameras[1], &points, &bad).unwrap();
        let x: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        assert!(x.iter().all(|v| v.is_nan()));
        assert_eq!(valid.sum_all().unwrap().to_scalar::<f32>().unwrap(), 0.0);
        // a point behind the pinhole has no pixel in the image
        let behind = Tensor::full(-1f32, (1, 1, h, w), &Device::Cpu).unwrap();
        let flat = |t: Tensor| -> Vec<f32> { t.flatten_all().unwrap().to_vec1().unwrap() };
        let z = flat(points.of(&behind).unwrap().narrow(1, 2, 1).unwrap());
        let (x, _, valid) = project_depth(&cameras[0], &points, &behind).unwrap();
        let (x, valid) = (flat(x), flat(valid));
        let behind: Vec<usize> = (0..h * w).filter(|&k| z[k] < 0.0).collect();
        assert!(behind.len() > h * w / 2, "{} points behind", behind.len());
        assert!(behind.iter().all(|&k| x[k] == -2.0 && valid[k] == 0.0));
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
