//! Differentiable ops against hand-computed values, candle's forward-only ops and finite
//! differences.

use candle_core::{DType, Device, Tensor};
use chi_nn::conv::{conv2d, standardize_weight};
use chi_nn::gelu::{gelu, gelu_composed};
use chi_nn::gpca::{curve_scores, curve_scores_composed, gated_mix, gated_mix_composed};
use chi_nn::layer_norm::{layer_norm, layer_norm_composed};
use chi_nn::reduce::max_pool3x3_s2;
use chi_nn::resize::{resize_bilinear, upsample2x};
use chi_nn::softmax::{softmax, softmax_composed};
use chi_nn::testing::{check_grad, max_diff, max_differences};

const DEV: Device = Device::Cpu;

#[test]
fn upsample2x_matches_hand_computed_values() {
    // align_corners: 2 -> 4 samples at source positions 0, 1/3, 2/3, 1.
    let x = Tensor::new(&[[[[0f32, 3.0], [6.0, 9.0]]]], &DEV).unwrap();
    let y: Vec<Vec<f32>> = upsample2x(&x, true)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec2()
        .unwrap();
    let expect = [
        [0.0, 1.0, 2.0, 3.0],
        [2.0, 3.0, 4.0, 5.0],
        [4.0, 5.0, 6.0, 7.0],
        [6.0, 7.0, 8.0, 9.0],
    ];
    for (r, e) in y.iter().zip(expect) {
        for (a, b) in r.iter().zip(e) {
            assert!((a - b).abs() < 1e-5, "{y:?}");
        }
    }
}

#[test]
fn resize_matches_candle_forward_only_bilinear() {
    let y = Tensor::randn(0f32, 1.0, (2, 3, 5, 7), &DEV).unwrap();
    for ac in [true, false] {
        let ours = upsample2x(&y, ac).unwrap();
        let theirs = y.upsample_bilinear2d(10, 14, ac).unwrap();
        let diff = (ours - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-5, "upsample2x align_corners={ac}: diff {diff}");
    }
    let x = Tensor::randn(0f32, 1.0, (2, 3, 5, 7), &DEV).unwrap();
    for (h, w, ac) in [
        (10, 14, true),
        (10, 14, false),
        (3, 4, false),
        (8, 11, true),
    ] {
        let ours = resize_bilinear(&x, h, w, ac).unwrap();
        let theirs = x.upsample_bilinear2d(h, w, ac).unwrap();
        let diff = (ours - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-5, "{h}x{w} align_corners={ac}: diff {diff}");
    }
}

#[test]
fn fused_half_pixel_upsample_matches_hand_values_resize_and_the_composed_stencil() {
    use chi_nn::resize::upsample2x_composed;
    // 1 x 2 -> 2 x 4: columns (0, 4) -> (0, 1, 3, 4); the single row is repeated
    let x = Tensor::new(&[[[[0f32, 4.0]]]], &DEV).unwrap();
    let y: Vec<Vec<f32>> = upsample2x(&x, false)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec2()
        .unwrap();
    assert_eq!(y, vec![vec![0.0, 1.0, 3.0, 4.0]; 2]);
    // the same as the general half-pixel resize (interpolation tables, independent code),
    // and values and gradients equal to the composed stencil
    let x = Tensor::randn(0f32, 1.0, (2, 3, 5, 7), &DEV).unwrap();
    let resized = resize_bilinear(&x, 10, 14, false).unwrap();
    assert!(max_diff(&upsample2x(&x, false).unwrap(), &resized) < 1e-5);
    let diffs = max_differences(
        &|t| upsample2x(&t[0], false),
        &|t| upsample2x_composed(&t[0]),
        &[x],
    );
    assert!(diffs.iter().all(|&d| d < 1e-5), "{diffs:?}");
}

#[test]
fn upsample_and_resize_gradients_match_finite_differences() {
    check_grad(&[1, 2, 3, 4], |x| upsample2x(x, true));
    check_grad(&[1, 2, 3, 4], |x| upsample2x(x, false));
    check_grad(&[1, 1, 1, 3], |x| upsample2x(x, false));
    check_grad(&[1, 1, 4, 3], |x| resize_bilinear(x, 3, 7, false));
}

#[test]
fn layer_norm_matches_hand_computed_values() {
    let x = Tensor::new(&[[1f32, 2.0, 3.0, 4.0]], &DEV).unwrap();
    let w = Tensor::new(&[1f32, 1.0, 2.0, 1.0], &DEV).unwrap();
    let b = Tensor::new(&[0f32, 0.0, 0.0, 1.0], &DEV).unwrap();
    let y: Vec<f32> = layer_norm(&x, &w, &b, 0.0)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    // mean 2.5, variance 1.25.
    let s = 1.25f32.sqrt();
    let expect = [-1.5 / s, -0.5 / s, 2.0 * 0.5 / s, 1.5 / s + 1.0];
    for (a, e) in y.iter().zip(expect) {
        assert!((a - e).abs() < 1e-5, "{y:?}");
    }
}

#[test]
fn layer_norm_gradients_match_finite_differences() {
    let w = Tensor::new(&[0.5f64, -1.0, 2.0, 1.5, 0.3], &DEV).unwrap();
    let b = Tensor::new(&[0.1f64, 0.2, -0.3, 0.0, 1.0], &DEV).unwrap();
    check_grad(&[3, 5], |x| layer_norm(x, &w, &b, 1e-5));
    // Gradient with respect to the affine parameters too.
    let x = Tensor::randn(0f64, 1.0, (4, 5), &DEV).unwrap();
    check_grad(&[5], |w| layer_norm(&x, w, &b, 1e-5));
    check_grad(&[5], |b| layer_norm(&x, &w, b, 1e-5));
}

#[test]
fn softmax_rows_sum_to_one_and_gradients_match_finite_differences() {
    let x = Tensor::new(&[[1f64, 2.0, 3.0]], &DEV).unwrap();
    let y: Vec<f64> = softmax(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let z: f64 = [1f64, 2.0, 3.0].iter().map(|v| v.exp()).sum();
    for (a, v) in y.iter().zip([1f64, 2.0, 3.0]) {
        assert!((a - v.exp() / z).abs() < 1e-12);
    }
    check_grad(&[2, 3, 6], softmax);
}

#[test]
fn max_pool_matches_hand_computed_values_and_gradients() {
    let x = Tensor::arange(0f32, 16.0, &DEV)
        .unwrap()
        .reshape((1, 1, 4, 4))
        .unwrap();
    let y: Vec<f32> = max_pool3x3_s2(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    // windows centred on (0,0), (0,2), (2,0), (2,2) with padding 1.
    assert_eq!(y, vec![5.0, 7.0, 13.0, 15.0]);
    // distinct positive values keep the max unique, so finite differences are valid.
    check_grad(&[1, 2, 5, 6], |x| max_pool3x3_s2(&(x.abs()? + 0.1)?));
}

#[test]
fn weight_standardisation_normalises_and_has_gradients() {
    let w = Tensor::randn(0f32, 3.0, (4, 2, 3, 3), &DEV).unwrap();
    let s = standardize_weight(&w, 0.0)
        .unwrap()
        .reshape((4, 18))
        .unwrap();
    let mean: Vec<f32> = s.mean(1).unwrap().to_vec1().unwrap();
    let var: Vec<f32> = s.sqr().unwrap().mean(1).unwrap().to_vec1().unwrap();
    for (m, v) in mean.iter().zip(var) {
        assert!(m.abs() < 1e-5 && (v - 1.0).abs() < 1e-4);
    }
    check_grad(&[2, 1, 2, 2], |w| standardize_weight(w, 1e-8));
    assert_eq!(s.dtype(), DType::F32);
}

#[test]
fn im2col_conv_matches_candle_conv_and_finite_differences() {
    let x = Tensor::randn(0f32, 1.0, (2, 3, 9, 8), &DEV).unwrap();
    for (k, stride) in [(1, 1), (1, 2), (3, 1), (3, 2), (7, 2)] {
        let w = Tensor::randn(0f32, 1.0, (4, 3, k, k), &DEV).unwrap();
        let ours = conv2d(&x, &w, None, stride, k / 2).unwrap();
        let theirs = x.conv2d(&w, k / 2, stride, 1, 1).unwrap();
        assert_eq!(ours.dims(), theirs.dims());
        let diff = (ours - theirs)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(diff < 1e-4, "k {k} stride {stride}: {diff}");
    }
    let w = Tensor::randn(0f64, 1.0, (2, 2, 3, 3), &DEV).unwrap();
    check_grad(&[1, 2, 5, 4], |x| conv2d(x, &w, None, 2, 1));
    let x = Tensor::randn(0f64, 1.0, (1, 2, 4, 5), &DEV).unwrap();
    check_grad(&[3, 2, 3, 3], |w| conv2d(&x, w, None, 1, 1));
}

#[test]
fn fused_conv_matches_finite_differences_and_the_composed_conv() {
    use chi_nn::conv::{conv2d_composed, Im2Col};
    for (k, stride, padding) in [
        (3, 1, 1),
        (3, 2, 1),
        (1, 2, 0),
        (7, 2, 3),
        (2, 1, 0),
        (3, 1, 3),
    ] {
        let u = Im2Col {
            kh: k,
            kw: k,
            stride,
            padding,
        };
        let conv = |x: &Tensor, w: &Tensor, b: Option<&Tensor>| conv2d(x, w, b, stride, padding);
        // f64 finite differences by input, kernel and bias (two images, so the kernel and
        // bias gradients sum over the batch)
        let w = Tensor::randn(0f64, 1.0, (3, 2, k, k), &DEV).unwrap();
        let b = Tensor::randn(0f64, 1.0, 3, &DEV).unwrap();
        let x = Tensor::randn(0f64, 1.0, (2, 2, 5, 6), &DEV).unwrap();
        check_grad(&[2, 2, 5, 6], |x| conv(x, &w, Some(&b)));
        check_grad(&[3, 2, k, k], |w| conv(&x, w, Some(&b)));
        check_grad(&[3], |b| conv(&x, &w, Some(b)));
        check_grad(&[3, 2, k, k], |w| conv(&x, w, None));
        // f32 against im2col_composed + matmul + broadcast bias, values and every gradient
        let inputs = [
            Tensor::randn(0f32, 1.0, (2, 3, 9, 8), &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, (4, 3, k, k), &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, 4, &DEV).unwrap(),
        ];
        let diffs = max_differences(
            &|t| conv(&t[0], &t[1], Some(&t[2])),
            &|t| conv2d_composed(&t[0], &t[1], Some(&t[2]), u),
            &inputs,
        );
        assert!(
            diffs.iter().all(|&d| d < 1e-4),
            "k {k} stride {stride} padding {padding}: {diffs:?}"
        );
    }
    // an image of many blocks of output rows (chi_nn::conv::BLOCK_ELEMS), strides 1 and 2
    for stride in [1, 2] {
        let u = Im2Col {
            kh: 3,
            kw: 3,
            stride,
            padding: 1,
        };
        let inputs = [
            Tensor::randn(0f32, 1.0, (2, 4, 70, 300), &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, (5, 4, 3, 3), &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, 5, &DEV).unwrap(),
        ];
        let (ho, wo) = (70 / stride, 300 / stride);
        let blocks = ho.div_ceil(chi_nn::conv::BLOCK_ELEMS / (36 * wo));
        assert!(blocks >= 3, "{blocks} blocks");
        let diffs = max_differences(
            &|t| conv2d(&t[0], &t[1], Some(&t[2]), stride, 1),
            &|t| conv2d_composed(&t[0], &t[1], Some(&t[2]), u),
            &inputs,
        );
        // values and input gradient to 1e-4; kernel and bias gradients are sums of 42,000 f32
        // terms of size ~1 (the bias gradient ~200), summed in another order
        let ok = diffs[0] < 1e-4 && diffs[1] < 1e-4 && diffs[2] < 1e-3 && diffs[3] < 1e-2;
        assert!(ok, "stride {stride}: {diffs:?}");
    }
    // a kernel that does not fit the input is an error, not a panic
    let x = Tensor::zeros((1, 2, 5, 5), DType::F32, &DEV).unwrap();
    let w = Tensor::zeros((3, 4, 3, 3), DType::F32, &DEV).unwrap();
    assert!(conv2d(&x, &w, None, 1, 1).is_err());
}

#[test]
fn gelu_gradients_match_finite_differences() {
    check_grad(&[4, 7], gelu);
}

/// Values and gradients (to the input and to `params`) of `sum(w * f(x))` for the fused
/// and the composed `f`, f32, on a non-contiguous input of ViT-like rows.
fn check_against_composed(
    fused_f: impl Fn(&Tensor, &[Tensor]) -> candle_core::Result<Tensor>,
    composed_f: impl Fn(&Tensor, &[Tensor]) -> candle_core::Result<Tensor>,
    params: &[Tensor],
    scale: f64,
    tol: f32,
) {
    let x = candle_core::Var::from_tensor(
        &(Tensor::randn(0f32, 1.0, (2, 65, 3, 24), &DEV).unwrap() * scale).unwrap(),
    )
    .unwrap();
    let vars: Vec<candle_core::Var> = params
        .iter()
        .map(|p| candle_core::Var::from_tensor(p).unwrap())
        .collect();
    let ps: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    // (2, 3, 65, 24): not contiguous
    let input = x.as_tensor().transpose(1, 2).unwrap();
    let out_shape = fused_f(&input, &ps).unwrap().dims().to_vec();
    let w = Tensor::randn(0f32, 1.0, out_shape, &DEV).unwrap();
    let run = |f: &dyn Fn(&Tensor, &[Tensor]) -> candle_core::Result<Tensor>| {
        let y = f(&input, &ps).unwrap();
        let g = (&y * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let mut grads = vec![g.get(x.as_tensor()).unwrap().clone()];
        grads.extend(vars.iter().map(|v| g.get(v.as_tensor()).unwrap().clone()));
        (y, grads)
    };
    let (yf, gf) = run(&fused_f);
    let (yc, gc) = run(&composed_f);
    assert!(
        max_diff(&yf, &yc) < tol,
        "values differ by {}",
        max_diff(&yf, &yc)
    );
    for (i, (a, b)) in gf.iter().zip(&gc).enumerate() {
        assert!(
            max_diff(a, b) < tol,
            "gradient {i} differs by {}",
            max_diff(a, b)
        );
    }
}

#[test]
fn fused_kernels_match_the_composed_ops_in_value_and_gradient() {
    check_against_composed(
        |x, _| softmax(x),
        |x, _| softmax_composed(x),
        &[],
        4.0,
        1e-5,
    );
    let w = Tensor::randn(1f32, 0.5, 24, &DEV).unwrap();
    let b = Tensor::randn(0f32, 0.5, 24, &DEV).unwrap();
    check_against_composed(
        |x, p| layer_norm(x, &p[0], &p[1], 1e-6),
        |x, p| layer_norm_composed(x, &p[0], &p[1], 1e-6),
        &[w, b],
        3.0,
        1e-4,
    );
    check_against_composed(|x, _| gelu(x), |x, _| gelu_composed(x), &[], 2.0, 1e-5);
}

#[test]
fn fused_kernels_reject_unsupported_inputs() {
    let x = Tensor::zeros((2, 3), DType::U32, &DEV).unwrap();
    let err = softmax(&x).unwrap_err().to_string();
    assert!(err.contains("fused-softmax"), "{err}");
    let x = Tensor::zeros((2, 3), DType::F32, &DEV).unwrap();
    let w = Tensor::ones(4, DType::F32, &DEV).unwrap();
    let err = layer_norm(&x, &w, &w, 1e-5).unwrap_err().to_string();
    assert!(
        err.contains("fused-layer-norm") && err.contains("weight"),
        "{err}"
    );
}

#[test]
fn packed_attention_matches_finite_differences_hand_values_and_the_composed_core() {
    use chi_nn::attention::{self_attention, self_attention_composed};
    // f64 finite differences: 2 images, 5 tokens, 2 heads of 3 channels
    check_grad(&[2, 5, 18], |qkv| self_attention(qkv, 2));
    // by hand: one head of width 1, two tokens; q = (1, 2), k = (0, 1), v = (10, 20):
    // scores q_i k_j: (0, 1) and (0, 2), softmax weights on v
    let qkv = Tensor::new(&[[[1f64, 0.0, 10.0], [2.0, 1.0, 20.0]]], &DEV).unwrap();
    let out: Vec<f64> = self_attention(&qkv, 1)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let mix = |s: f64| (10.0 + 20.0 * s.exp()) / (1.0 + s.exp());
    assert!((out[0] - mix(1.0)).abs() < 1e-12 && (out[1] - mix(2.0)).abs() < 1e-12);
    // f32 against split heads + composed softmax(q k^T / sqrt(d)) v + merged heads, at a ViT
    // shape with a token count that is not a multiple of the SIMD width
    let qkv = Tensor::randn(0f32, 1.0, (2, 65, 3 * 48), &DEV).unwrap();
    let diffs = max_differences(
        &|t| self_attention(&t[0], 3),
        &|t| self_attention_composed(&t[0], 3),
        &[qkv],
    );
    assert!(diffs.iter().all(|&d| d < 1e-4), "{diffs:?}");
    // a width that is not 3 x heads is an error
    let bad = Tensor::zeros((1, 4, 10), DType::F32, &DEV).unwrap();
    assert!(self_attention(&bad, 2).is_err());
}

#[test]
fn fused_curve_scores_match_finite_differences_and_the_composed_basis_product() {
    let grid = (3, 4);
    check_grad(&[12, 6], |v| curve_scores(v, grid));
    let v = (Tensor::randn(0f32, 1.0, (12, 6), &DEV).unwrap() * 0.3).unwrap();
    let diffs = max_differences(
        &|t| curve_scores(&t[0], grid),
        &|t| curve_scores_composed(&t[0], grid),
        &[v],
    );
    assert!(diffs.iter().all(|&d| d < 1e-4), "{diffs:?}");
    // By hand: query 0 at (0, 0), key 6 at column 2, row 1: (1, 2, 1, 2, 4, 1).
    let v = Tensor::new(&[[1f32, 10.0, 100.0, 1e3, 1e4, 1e5]], &DEV)
        .unwrap()
        .repeat((12, 1))
        .unwrap();
    let q: Vec<Vec<f32>> = curve_scores(&v, grid).unwrap().to_vec2().unwrap();
    assert_eq!(q[0][6], 1.0 + 20.0 + 100.0 + 2e3 + 4e4 + 1e5);
}

#[test]
fn fused_gated_mix_matches_finite_differences_and_the_composed_ops() {
    for p in [1, 2] {
        let content = Tensor::rand(0f64, 1.0, (2, 3, 4, 5), &DEV).unwrap();
        let pos = Tensor::rand(0f64, 1.0, (p, 4, 5), &DEV).unwrap();
        let gate = Tensor::new(&[0.3f64], &DEV).unwrap();
        check_grad(&[2, 3, 4, 5], |c| gated_mix(c, &pos, &gate));
        check_grad(&[p, 4, 5], |q| gated_mix(&content, q, &gate));
        check_grad(&[1], |g| gated_mix(&content, &pos, g));
        let f32s = [&content, &pos, &gate].map(|t| t.to_dtype(DType::F32).unwrap());
        let diffs = max_differences(
            &|t| gated_mix(&t[0], &t[1], &t[2]),
            &|t| gated_mix_composed(&t[0], &t[1], &t[2]),
            &f32s,
        );
        assert!(diffs.iter().all(|&d| d < 1e-4), "P = {p}: {diffs:?}");
    }
}

#[test]
fn fused_group_norm_matches_hand_values_finite_differences_and_candle() {
    use candle_core::Module;
    use chi_nn::channel_ops::GroupNorm;
    // one group of two channels (1, 2) and (3, 5): mean 2.75, variance 2.1875.
    let x = Tensor::new(&[1f64, 2.0, 3.0, 5.0], &DEV)
        .unwrap()
        .reshape((1, 2, 2))
        .unwrap();
    let (w, b) = (
        Tensor::new(&[2f64, 1.0], &DEV).unwrap(),
        Tensor::new(&[0f64, -1.0], &DEV).unwrap(),
    );
    let y: Vec<f64> = GroupNorm::new(w, b, 1, 0.0)
        .unwrap()
        .forward(&x)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let s = 2.1875f64.sqrt();
    let expect = [
        2.0 * -1.75 / s,
        2.0 * -0.75 / s,
        0.25 / s - 1.0,
        2.25 / s - 1.0,
    ];
    for (a, e) in y.iter().zip(expect) {
        assert!((a - e).abs() < 1e-12, "{y:?}");
    }
    // gradients by x, weight and bias (f64 central differences), 2 groups of 2 channels
    let w = Tensor::new(&[0.5f64, -1.0, 2.0, 1.5], &DEV).unwrap();
    let b = Tensor::new(&[0.1f64, 0.2, -0.3, 0.0], &DEV).unwrap();
    let norm = |x: &Tensor, w: &Tensor, b: &Tensor| {
        GroupNorm::new(w.clone(), b.clone(), 2, 1e-5)?.forward(x)
    };
    check_grad(&[2, 4, 3, 2], |x| norm(x, &w, &b));
    let x = Tensor::randn(0f64, 1.0, (2, 4, 3, 2), &DEV).unwrap();
    check_grad(&[4], |w| norm(&x, w, &b));
    check_grad(&[4], |b| norm(&x, &w, b));
    // against candle_nn's composed group norm, f32, non-contiguous input
    let x = Tensor::randn(0f32, 2.0, (2, 6, 7, 5), &DEV).unwrap();
    let w = Tensor::randn(1f32, 0.5, 6, &DEV).unwrap();
    let b = Tensor::randn(0f32, 0.5, 6, &DEV).unwrap();
    let diffs = max_differences(
        &|t| GroupNorm::new(t[1].clone(), t[2].clone(), 3, 1e-5)?.forward(&t[0].transpose(2, 3)?),
        &|t| {
            let gn = GroupNorm::new(t[1].clone(), t[2].clone(), 3, 1e-5)?;
            gn.composed().forward(&t[0].transpose(2, 3)?)
        },
        &[x, w, b],
    );
    assert!(diffs.iter().all(|&d| d < 1e-4), "{diffs:?}");
}

#[test]
fn fused_bias_add_and_linear_match_finite_differences_and_candle() {
    use candle_core::Module;
    use chi_nn::channel_ops::{add_bias, Linear};
    // by hand: channel axis 1 of (1, 2, 2)
    let x = Tensor::new(&[[[1f32, 2.0], [3.0, 4.0]]], &DEV).unwrap();
    let b = Tensor::new(&[10f32, 20.0], &DEV).unwrap();
    let y: Vec<Vec<f32>> = add_bias(&x, &b, 1)
        .unwrap()
        .squeeze(0)
        .unwrap()
        .to_vec2()
        .unwrap();
    assert_eq!(y, vec![vec![11.0, 12.0], vec![23.0, 24.0]]);
    for (shape, axis) in [([2, 3, 4, 2], 1), ([2, 3, 4, 2], 3), ([2, 3, 4, 2], 0)] {
        let c = shape[axis];
        let b = Tensor::randn(0f64, 1.0, c, &DEV).unwrap();
        check_grad(&shape, |x| add_bias(x, &b, axis));
        let x = Tensor::randn(0f64, 1.0, &shape, &DEV).unwrap();
        check_grad(&[c], |b| add_bias(&x, b, axis));
        let mut dims = [1; 4];
        dims[axis] = c;
        let diffs = max_differences(
            &|t| add_bias(&t[0], &t[1], axis),
            &|t| t[0].broadcast_add(&t[1].reshape(&dims[..])?),
            &[
                Tensor::randn(0f32, 1.0, &shape, &DEV).unwrap(),
                Tensor::randn(0f32, 1.0, c, &DEV).unwrap(),
            ],
        );
        assert!(diffs.iter().all(|&d| d < 1e-5), "axis {axis}: {diffs:?}");
    }
    assert!(add_bias(&x, &Tensor::zeros(3, DType::F32, &DEV).unwrap(), 1).is_err());
    assert!(add_bias(&x, &b, 3).is_err());
    // Linear: f64 finite differences by input, weight and bias, with and without a bias
    let linear = |x: &Tensor, w: &Tensor, b: Option<&Tensor>| {
        Linear::from_candle(candle_nn::Linear::new(w.clone(), b.cloned())).forward(x)
    };
    let (w, b) = (
        Tensor::randn(0f64, 1.0, (5, 4), &DEV).unwrap(),
        Tensor::randn(0f64, 1.0, 5, &DEV).unwrap(),
    );
    let x = Tensor::randn(0f64, 1.0, (2, 3, 4), &DEV).unwrap();
    check_grad(&[2, 3, 4], |x| linear(x, &w, Some(&b)));
    check_grad(&[5, 4], |w| linear(&x, w, Some(&b)));
    check_grad(&[5], |b| linear(&x, &w, Some(b)));
    check_grad(&[3, 4], |x| linear(x, &w, None));
    // against candle_nn::Linear on the same variables, 2-D to 4-D inputs, values and gradients
    for shape in [vec![3, 4], vec![2, 3, 4], vec![2, 2, 3, 4]] {
        let inputs = [
            Tensor::randn(0f32, 1.0, &shape[..], &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, (5, 4), &DEV).unwrap(),
            Tensor::randn(0f32, 1.0, 5, &DEV).unwrap(),
        ];
        let diffs = max_differences(
            &|t| linear(&t[0], &t[1], Some(&t[2])),
            &|t| candle_nn::Linear::new(t[1].clone(), Some(t[2].clone())).forward(&t[0]),
            &inputs,
        );
        assert!(diffs.iter().all(|&d| d < 1e-5), "{shape:?}: {diffs:?}");
    }
    // a weight that does not fit is an error
    let w = Tensor::zeros((5, 3), DType::F64, &DEV).unwrap();
    assert!(linear(&x, &w, None).is_err());
}
