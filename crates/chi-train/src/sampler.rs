//! Differentiable bilinear sampling (the equivalent of PyTorch's `grid_sample` with
//! `align_corners=True` and zero padding), built from candle ops so that gradients reach both
//! the image and the sampling coordinates.
//!
//! Coordinates are in pixels with chi's convention: the centre of pixel (column i, row j) is at
//! (i, j). Taps outside the image contribute zero; [`bilinear`] also returns where the sample
//! point lies inside `[0, W-1] x [0, H-1]`, so losses can ignore the border.

use candle_core::{DType, Result, Tensor, D};

/// Samples `image` `(B, C, H, W)` at pixel coordinates `x`, `y` `(B, 1, Ho, Wo)`.
/// Returns the sampled `(B, C, Ho, Wo)` and the inside-the-image mask `(B, 1, Ho, Wo)` in {0, 1}.
pub fn bilinear(image: &Tensor, x: &Tensor, y: &Tensor) -> Result<(Tensor, Tensor)> {
    let (b, c, h, w) = image.dims4()?;
    let (_, _, ho, wo) = x.dims4()?;
    let n = ho * wo;
    let flat = image.reshape((b, c, h * w))?;
    let x0 = x.floor()?.detach();
    let y0 = y.floor()?.detach();
    let fx = (x - &x0)?;
    let fy = (y - &y0)?;
    let mut out: Option<Tensor> = None;
    for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
        let xi = (&x0 + dx)?;
        let yi = (&y0 + dy)?;
        let inside = xi
            .ge(0.0)?
            .mul(&xi.le((w - 1) as f64)?)?
            .mul(&yi.ge(0.0)?)?
            .mul(&yi.le((h - 1) as f64)?)?
            .to_dtype(DType::F32)?;
        let index =
            (yi.clamp(0.0, (h - 1) as f64)? * w as f64)?.add(&xi.clamp(0.0, (w - 1) as f64)?)?;
        let index = index
            .to_dtype(DType::U32)?
            .reshape((b, 1, n))?
            .broadcast_as((b, c, n))?
            .contiguous()?;
        let taps = flat.gather(&index, 2)?.reshape((b, c, ho, wo))?;
        let wx = if dx == 0.0 { (1.0 - &fx)? } else { fx.clone() };
        let wy = if dy == 0.0 { (1.0 - &fy)? } else { fy.clone() };
        let weight = (wx * wy)?.mul(&inside)?;
        let term = taps.broadcast_mul(&weight)?;
        out = Some(match out {
            Some(acc) => (acc + term)?,
            None => term,
        });
    }
    let inside = x
        .ge(0.0)?
        .mul(&x.le((w - 1) as f64)?)?
        .mul(&y.ge(0.0)?)?
        .mul(&y.le((h - 1) as f64)?)?
        .to_dtype(DType::F32)?;
    Ok((out.expect("four taps"), inside.detach()))
}

/// Mean over the last three dimensions `(C, H, W)` of each batch item, as `(B,)`.
pub fn mean_chw(x: &Tensor) -> Result<Tensor> {
    x.flatten_from(1)?.mean(D::Minus1)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{Device, Var};

    fn image() -> Tensor {
        // 1 x 1 x 3 x 4 image with value 10 * row + column.
        let v: Vec<f32> = (0..12).map(|k| (10 * (k / 4) + k % 4) as f32).collect();
        Tensor::from_vec(v, (1, 1, 3, 4), &Device::Cpu).unwrap()
    }

    fn at(xs: &[f32], ys: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let n = xs.len();
        let x = Tensor::from_vec(xs.to_vec(), (1, 1, 1, n), &Device::Cpu).unwrap();
        let y = Tensor::from_vec(ys.to_vec(), (1, 1, 1, n), &Device::Cpu).unwrap();
        let (s, inside) = bilinear(&image(), &x, &y).unwrap();
        (
            s.flatten_all().unwrap().to_vec1().unwrap(),
            inside.flatten_all().unwrap().to_vec1().unwrap(),
        )
    }

    #[test]
    fn integer_and_half_integer_coordinates_give_known_values() {
        let (v, inside) = at(
            &[0.0, 3.0, 1.0, 1.5, 2.5, 0.5],
            &[0.0, 2.0, 1.0, 0.5, 1.5, 2.0],
        );
        // Pixel centres exactly; half-integers average their 2 or 4 neighbours.
        assert_eq!(v, vec![0.0, 23.0, 11.0, 6.5, 17.5, 20.5]);
        assert_eq!(inside, vec![1.0; 6]);
    }

    #[test]
    fn outside_taps_are_zero_and_flagged() {
        let (v, inside) = at(&[-0.5, 3.5, 1.0, -3.0], &[0.0, 0.0, 2.5, 1.0]);
        // Half of each edge sample comes from the zero padding.
        assert_eq!(v, vec![0.0, 1.5, 10.5, 0.0]);
        assert_eq!(inside, vec![0.0, 0.0, 0.0, 0.0]);
    }

    #[test]
    fn gradients_match_finite_differences() {
        let dev = Device::Cpu;
        let img_v: Vec<f32> = (0..20).map(|k| ((k * 7) % 11) as f32 * 0.3).collect();
        let img = Var::from_tensor(&Tensor::from_vec(img_v, (1, 1, 4, 5), &dev).unwrap()).unwrap();
        let xs = Var::from_tensor(&Tensor::new(&[[[[0.3f32, 2.7, 1.2]]]], &dev).unwrap()).unwrap();
        let ys = Var::from_tensor(&Tensor::new(&[[[[1.4f32, 0.6, 2.2]]]], &dev).unwrap()).unwrap();
        let wts = Tensor::new(&[[[[1.0f32, -2.0, 0.5]]]], &dev).unwrap();
        let loss = |i: &Tensor, x: &Tensor, y: &Tensor| -> f32 {
            bilinear(i, x, y)
                .unwrap()
                .0
                .mul(&wts)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar()
                .unwrap()
        };
        let l = bilinear(img.as_tensor(), xs.as_tensor(), ys.as_tensor())
            .unwrap()
            .0
            .mul(&wts)
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = l.backward().unwrap();
        let gx: Vec<f32> = grads
            .get(xs.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let gi: Vec<f32> = grads
            .get(img.as_tensor())
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let eps = 1e-2f32;
        for k in 0..3 {
            let mut plus = xs
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mut minus = plus.clone();
            plus[k] += eps;
            minus[k] -= eps;
            let t = |v: Vec<f32>| Tensor::from_vec(v, (1, 1, 1, 3), &dev).unwrap();
            let fd = (loss(img.as_tensor(), &t(plus), ys.as_tensor())
                - loss(img.as_tensor(), &t(minus), ys.as_tensor()))
                / (2.0 * eps);
            assert!((fd - gx[k]).abs() < 1e-3, "d/dx[{k}]: {} vs fd {fd}", gx[k]);
        }
        for k in [5usize, 8, 13] {
            let mut plus = img
                .as_tensor()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let mut minus = plus.clone();
            plus[k] += eps;
            minus[k] -= eps;
            let t = |v: Vec<f32>| Tensor::from_vec(v, (1, 1, 4, 5), &dev).unwrap();
            let fd = (loss(&t(plus), xs.as_tensor(), ys.as_tensor())
                - loss(&t(minus), xs.as_tensor(), ys.as_tensor()))
                / (2.0 * eps);
            assert!(
                (fd - gi[k]).abs() < 1e-3,
                "d/dimage[{k}]: {} vs fd {fd}",
                gi[k]
            );
        }
    }
}
