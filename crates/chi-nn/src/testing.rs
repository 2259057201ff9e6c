//! Test support for custom ops, used by the tests of every chi crate: gradients of
//! `sum(w * f(inputs))` from candle's backward pass, checked against central finite
//! differences ([`check_finite_differences`], [`check_grad`]) or compared between a fused op
//! and its composed reference ([`check_same`], [`max_differences`]), or with some inputs held
//! constant ([`check_constant_inputs`]). The checks panic with a
//! message naming the input and element that disagree.

use candle_core::{DType, Device, Result, Tensor, Var};

/// A differentiable function of several tensors.
pub type Function<'a> = &'a dyn Fn(&[Tensor]) -> Result<Tensor>;

/// `sum(w * f(inputs))` and its gradient by every input (as f64 vectors).
pub fn value_and_grads(f: Function, inputs: &[Tensor], w: &Tensor) -> (f64, Vec<Vec<f64>>) {
    let (value, grads) = value_and_grads_with_constants(f, inputs, w, &[]);
    let grads = grads
        .into_iter()
        .map(|g| g.expect("every input gets a gradient"))
        .collect();
    (value, grads)
}

/// `sum(w * f(inputs))` and its gradient by every input (as f64 vectors; `None` where the
/// backward pass gives none), the inputs `constant` passed as plain tensors, the others as
/// variables.
fn value_and_grads_with_constants(
    f: Function,
    inputs: &[Tensor],
    w: &Tensor,
    constant: &[usize],
) -> (f64, Vec<Option<Vec<f64>>>) {
    let args: Vec<Tensor> = inputs
        .iter()
        .enumerate()
        .map(|(k, t)| match constant.contains(&k) {
            true => t.clone(),
            false => Var::from_tensor(t).unwrap().as_tensor().clone(),
        })
        .collect();
    let loss = (f(&args).unwrap() * w).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let flat = |t: &Tensor| -> Option<Vec<f64>> {
        let g = grads.get(t)?;
        Some(
            g.to_dtype(DType::F64)
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1()
                .unwrap(),
        )
    };
    let value = loss.to_dtype(DType::F64).unwrap().to_scalar().unwrap();
    (value, args.iter().map(flat).collect())
}

/// Asserts that the backward gradients of `sum(w * f(inputs))` (f64 inputs) match central
/// finite differences within `tol * (1 + |numeric|)`.
pub fn check_finite_differences(f: Function, inputs: &[Tensor], w: &Tensor, tol: f64) {
    let (_, analytic) = value_and_grads(f, inputs, w);
    let h = 1e-6;
    for (which, grad) in analytic.iter().enumerate() {
        let base: Vec<f64> = inputs[which].flatten_all().unwrap().to_vec1().unwrap();
        for (k, &g) in grad.iter().enumerate() {
            let shifted = |delta: f64| {
                let mut v = base.clone();
                v[k] += delta;
                let mut args = inputs.to_vec();
                args[which] =
                    Tensor::from_vec(v, inputs[which].dims(), inputs[which].device()).unwrap();
                (f(&args).unwrap() * w)
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .to_scalar::<f64>()
                    .unwrap()
            };
            let numeric = (shifted(h) - shifted(-h)) / (2.0 * h);
            assert!(
                (numeric - g).abs() < tol * (1.0 + numeric.abs()),
                "input {which} element {k}: numeric {numeric} analytic {g}"
            );
        }
    }
}

/// Asserts that two implementations agree in value and in every gradient (max abs
/// difference below `tol`), and that the gradients are not all zero.
pub fn check_same(a: Function, b: Function, inputs: &[Tensor], w: &Tensor, tol: f64) {
    let (va, ga) = value_and_grads(a, inputs, w);
    let (vb, gb) = value_and_grads(b, inputs, w);
    assert!(
        (va - vb).abs() < tol * (1.0 + vb.abs()),
        "values {va} vs {vb}"
    );
    for (which, (x, y)) in ga.iter().zip(&gb).enumerate() {
        let diff = x
            .iter()
            .zip(y)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f64::max);
        assert!(diff < tol, "gradient of input {which} differs by {diff}");
        assert!(y.iter().any(|&g| g != 0.0), "input {which} gets a gradient");
    }
}

/// Asserts that the inputs `constant`, passed as plain tensors (data, which tracks no
/// gradient), get no gradient from the backward pass, and that every other input gets the
/// same gradient, bit for bit, as when all inputs are variables.
pub fn check_constant_inputs(f: Function, inputs: &[Tensor], w: &Tensor, constant: &[usize]) {
    let (_, all) = value_and_grads(f, inputs, w);
    let (_, grads) = value_and_grads_with_constants(f, inputs, w, constant);
    for (k, (grad, all)) in grads.into_iter().zip(all).enumerate() {
        if constant.contains(&k) {
            assert!(grad.is_none(), "the constant input {k} got a gradient");
            continue;
        }
        let grad = grad.expect("the other inputs get gradients");
        assert_eq!(
            grad, all,
            "gradient of input {k} with inputs {constant:?} constant"
        );
    }
}

/// Checks the backward gradient of `sum(w * f(x))` against central finite differences (f64).
pub fn check_grad(shape: &[usize], f: impl Fn(&Tensor) -> candle_core::Result<Tensor>) {
    let x0 = Tensor::randn(0f64, 1.0, shape, &Device::Cpu).unwrap();
    let out_shape = f(&x0).unwrap().dims().to_vec();
    let w = Tensor::randn(0f64, 1.0, out_shape, &Device::Cpu).unwrap();
    let loss = |x: &Tensor| -> f64 {
        (f(x).unwrap() * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f64>()
            .unwrap()
    };
    let var = Var::from_tensor(&x0).unwrap();
    let l = (f(var.as_tensor()).unwrap() * &w)
        .unwrap()
        .sum_all()
        .unwrap();
    let grads = l.backward().unwrap();
    let analytic: Vec<f64> = grads
        .get(&var)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1()
        .unwrap();
    let base: Vec<f64> = x0.flatten_all().unwrap().to_vec1().unwrap();
    let h = 1e-6;
    for i in 0..base.len() {
        let mut plus = base.clone();
        plus[i] += h;
        let mut minus = base.clone();
        minus[i] -= h;
        let fp = loss(&Tensor::from_vec(plus, shape, &Device::Cpu).unwrap());
        let fm = loss(&Tensor::from_vec(minus, shape, &Device::Cpu).unwrap());
        let numeric = (fp - fm) / (2.0 * h);
        assert!(
            (numeric - analytic[i]).abs() < 1e-5 * (1.0 + numeric.abs()),
            "element {i}: numeric {numeric} analytic {}",
            analytic[i]
        );
    }
}

/// Max abs difference of two f32 tensors of the same size.
pub fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    let a: Vec<f32> = a.flatten_all().unwrap().to_vec1().unwrap();
    let b: Vec<f32> = b.flatten_all().unwrap().to_vec1().unwrap();
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(&b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Max abs difference of the values and of the gradients by every input of `sum(w * f)`,
/// between `a` and `b` (f32 inputs).
pub fn max_differences(
    a: &dyn Fn(&[Tensor]) -> candle_core::Result<Tensor>,
    b: &dyn Fn(&[Tensor]) -> candle_core::Result<Tensor>,
    inputs: &[Tensor],
) -> Vec<f32> {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(t).unwrap())
        .collect();
    let args: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let w = Tensor::randn(0f32, 1.0, a(&args).unwrap().dims(), &Device::Cpu).unwrap();
    let run = |f: &dyn Fn(&[Tensor]) -> candle_core::Result<Tensor>| {
        let y = f(&args).unwrap();
        let g = (&y * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let grads: Vec<Tensor> = args.iter().map(|t| g.get(t).unwrap().clone()).collect();
        (y, grads)
    };
    let ((ya, ga), (yb, gb)) = (run(a), run(b));
    std::iter::once(max_diff(&ya, &yb))
        .chain(ga.iter().zip(&gb).map(|(x, y)| max_diff(x, y)))
        .collect()
}
