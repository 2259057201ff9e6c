//! 3x3 SSIM (Wang et al. 2004) as used by Monodepth2 and the paper: local means, variances and
//! covariance over 3x3 windows (replicate padding), C1 = 0.01^2, C2 = 0.03^2.

use candle_core::{Result, Tensor};

/// Mean over each 3x3 window of every channel, same size as the input (edges replicated).
fn box3(x: &Tensor) -> Result<Tensor> {
    let (_, c, _, _) = x.dims4()?;
    let padded = x.pad_with_same(2, 1, 1)?.pad_with_same(3, 1, 1)?;
    let kernel = Tensor::ones((c, 1, 3, 3), x.dtype(), x.device())?.affine(1.0 / 9.0, 0.0)?;
    padded.conv2d(&kernel, 0, 1, 1, c)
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
        let same: Vec<f32> = ssim(&a, &a).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert!(same.iter().all(|v| (v - 1.0).abs() < 1e-4), "{:?}", &same[..4]);
        let b = Tensor::rand(0f32, 1.0, (2, 3, 8, 9), &dev).unwrap();
        let mean: f32 = ssim(&a, &b).unwrap().mean_all().unwrap().to_scalar().unwrap();
        assert!(mean < 0.5, "unrelated noise has low SSIM: {mean}");
    }

    #[test]
    fn ssim_matches_a_hand_computed_window() {
        // Constant images c and d: means c, d, zero variances: SSIM = (2cd + C1) / (c^2 + d^2 + C1).
        let dev = Device::Cpu;
        let (c, d) = (0.2f64, 0.6f64);
        let a = Tensor::full(c as f32, (1, 1, 4, 4), &dev).unwrap();
        let b = Tensor::full(d as f32, (1, 1, 4, 4), &dev).unwrap();
        let expected = (2.0 * c * d + 1e-4) / (c * c + d * d + 1e-4);
        let got: Vec<f32> = ssim(&a, &b).unwrap().flatten_all().unwrap().to_vec1().unwrap();
        assert!(got.iter().all(|v| (*v as f64 - expected).abs() < 1e-5), "{} vs {expected}", got[0]);
    }
}
