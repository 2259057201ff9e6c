//! Inputs that track no gradient (the images a loss compares, the network's input) get none
//! from chi's ops, which skip that work, and the other inputs get the same gradients.

use candle_core::{DType, Device, Tensor};
use candle_nn::{Module, VarBuilder};
use chi_nn::testing::check_constant_inputs;

fn rand(shape: &[usize], lo: f64, hi: f64) -> Tensor {
    Tensor::rand(lo, hi, shape, &Device::Cpu).unwrap()
}

#[test]
fn the_sampled_image_of_a_warp_and_fixed_coordinates_get_no_gradient() {
    let image = rand(&[2, 3, 5, 6], 0.0, 1.0);
    // coordinates inside and beyond the image
    let (x, y) = (
        rand(&[2, 1, 4, 5], -1.0, 6.5),
        rand(&[2, 1, 4, 5], -1.0, 5.5),
    );
    let w = Tensor::randn(0f64, 1.0, (2, 3, 4, 5), &Device::Cpu).unwrap();
    let f = |t: &[Tensor]| Ok(chi_nn::grid_sample::bilinear(&t[0], &t[1], &t[2])?.0);
    check_constant_inputs(&f, &[image.clone(), x.clone(), y.clone()], &w, &[0]);
    // the correlation sweep's case: sampled features, fixed coordinates
    check_constant_inputs(&f, &[image, x, y], &w, &[1, 2]);
}

#[test]
fn a_convolutions_input_image_gets_no_gradient() {
    let x = rand(&[2, 3, 7, 8], -1.0, 1.0);
    let k = rand(&[4, 3, 3, 3], -1.0, 1.0);
    let b = rand(&[4], -1.0, 1.0);
    let w = Tensor::randn(0f64, 1.0, (2, 4, 4, 4), &Device::Cpu).unwrap();
    let f = |t: &[Tensor]| chi_nn::conv::conv2d(&t[0], &t[1], Some(&t[2]), 2, 1);
    check_constant_inputs(&f, &[x, k, b], &w, &[0]);
}

#[test]
fn a_linear_layers_input_gets_no_gradient() {
    let x = rand(&[2, 4, 5], -1.0, 1.0);
    let (weight, bias) = (rand(&[3, 5], -1.0, 1.0), rand(&[3], -1.0, 1.0));
    let w = Tensor::randn(0f64, 1.0, (2, 4, 3), &Device::Cpu).unwrap();
    let f = |t: &[Tensor]| {
        let params = [("weight", t[1].clone()), ("bias", t[2].clone())];
        let vb = VarBuilder::from_tensors(
            params.into_iter().map(|(k, v)| (k.into(), v)).collect(),
            DType::F64,
            &Device::Cpu,
        );
        chi_nn::channel_ops::linear(5, 3, vb)?.forward(&t[0])
    };
    check_constant_inputs(&f, &[x, weight, bias], &w, &[0]);
}

#[test]
fn an_image_of_the_photometric_error_and_ssim_that_is_data_gets_no_gradient() {
    // the target image (the loss's case), the other image, and both
    let (x, y) = (rand(&[2, 3, 5, 6], 0.0, 1.0), rand(&[2, 3, 5, 6], 0.0, 1.0));
    for constant in [&[0][..], &[1], &[0, 1]] {
        let w = Tensor::randn(0f64, 1.0, (2, 1, 5, 6), &Device::Cpu).unwrap();
        let f = |t: &[Tensor]| chi_nn::photometric::photometric_error(&t[0], &t[1], 0.85, 0.15);
        check_constant_inputs(&f, &[x.clone(), y.clone()], &w, constant);
        let w = Tensor::randn(0f64, 1.0, (2, 3, 5, 6), &Device::Cpu).unwrap();
        let f = |t: &[Tensor]| chi_nn::ssim::ssim(&t[0], &t[1]);
        check_constant_inputs(&f, &[x.clone(), y.clone()], &w, constant);
    }
}
