//! 3x3 SSIM (Wang et al. 2004) as used by Monodepth2 and the paper: local means, variances and
//! covariance over 3x3 windows (replicate padding), C1 = 0.01^2, C2 = 0.03^2.

use candle_core::{Result, Tensor};

/// Mean over each 3x3 window of every channel, same size as the input (edges replicated).
/// Separable sums of shifted views: unlike a grouped `conv2d`, whose backward is candle's
/// direct `conv_transpose2d`, every op here (narrow, add) has a cheap gradient.
fn box3(x: &Tensor) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    let padded = x.pad_with_same(2, 1, 1)?.pad_with_same(3, 1, 1)?;
    let rows = ((padded.narrow(2, 0, h)? + padded.narrow(2, 1, h)?)? + padded.narrow(2, 2, h)?)?;
    let sums = ((rows.narrow(3, 0, w)? + rows.narrow(3, 1, w)?)? + rows.narrow(3, 2, w)?)?;
    sums.affine(1.0 / 9.0, 0.0)
}

/// Per-pixel SSIM map `(B, C, H, W)` of two images in [0, 1].
pub fn ssim(x: &Tensor, y: &Tensor) -> Result<Tensor> {
    const C1: f64 = 0.01 * 0.01;
    const C2: f64 = 0.03 * 0.03;
    let (mx, my) = (box3(x)?, box3(y)?);
    let sx = (box3(&x.sqr()?)? - mx.sqr()?)?;
    let sy = (box3(&y.sqr()?)? - my.sqr()?)?;
    let sxy = (box3(&(x * y)?)? - (&mx * &my)?)?;
    let num = ((&mx * &my)?.affine(2.0, C1)? * sxy.affine(2.0, C2)?)?;
    let den = ((mx.sqr()? + my.sqr()?)?.affine(1.0, C1)? * (sx + sy)?.affine(1.0, C2)?)?;
    num / den
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    #[test]
    fn ssim_of_an_image_with_itself_is_one_and_lower_otherwise() {
        let dev = Device::Cpu;
        let a = Tensor::rand(0f32, 1.0, (2, 3, 8, 9), &dev).unwrap();
        let same: Vec<f32> = ssim(&a, &a)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        assert!(
            same.iter().all(|v| (v - 1.0).abs() < 1e-4),
            "{:?}",
            &same[..4]
        );
        let b = Tensor::rand(0f32, 1.0, (2, 3, 8, 9), &dev).unwrap();
        let mean: f32 = ssim(&a, &b)
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(mean < 0.5, "unrelated noise has low SSIM: {mean}");
    }

    #[test]
    fn box3_equals_a_grouped_box_convolution_of_the_replicate_padded_image() {
        let dev = Device::Cpu;
        let x = Tensor::rand(0f32, 1.0, (2, 3, 5, 7), &dev).unwrap();
        let padded = x
            .pad_with_same(2, 1, 1)
            .unwrap()
            .pad_with_same(3, 1, 1)
            .unwrap();
        let kernel = Tensor::full(1f32 / 9.0, (3, 1, 3, 3), &dev).unwrap();
        let reference = padded.conv2d(&kernel, 0, 1, 1, 3).unwrap();
        let diff: f32 = (box3(&x).unwrap() - reference)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(diff < 1e-6, "box3 differs from the convolution by {diff}");
        // Corner pixel by hand: replicate padding repeats x[0,0] four times, x[0,1] and x[1,0] twice.
        let v: Vec<Vec<f32>> = x.get(0).unwrap().get(0).unwrap().to_vec2().unwrap();
        let corner = (4.0 * v[0][0] + 2.0 * v[0][1] + 2.0 * v[1][0] + v[1][1]) / 9.0;
        let got: f32 = box3(&x)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!((got - corner).abs() < 1e-6, "{got} vs {corner}");
    }

    #[test]
    fn ssim_matches_a_hand_computed_window() {
        // Constant images c and d: means c, d, zero variances: SSIM = (2cd + C1) / (c^2 + d^2 + C1).
        let dev = Device::Cpu;
        let (c, d) = (0.2f64, 0.6f64);
        let a = Tensor::full(c as f32, (1, 1, 4, 4), &dev).unwrap();
        let b = Tensor::full(d as f32, (1, 1, 4, 4), &dev).unwrap();
        let expected = (2.0 * c * d + 1e-4) / (c * c + d * d + 1e-4);
        let got: Vec<f32> = ssim(&a, &b)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // f32: E[x^2] - E[x]^2 of a constant leaves a variance of a few 1e-8 (vs C2 = 9e-4).
        assert!(
            got.iter().all(|v| (*v as f64 - expected).abs() < 1e-4),
            "{} vs {expected}",
            got[0]
        );
    }
}
