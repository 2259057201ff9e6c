//! Test support: gradients of `sum(w * f(inputs))` from candle's backward pass, checked
//! against central finite differences or compared between two implementations.

use candle_core::{DType, Result, Tensor, Var};

/// A differentiable function of several tensors.
pub type Function<'a> = &'a dyn Fn(&[Tensor]) -> Result<Tensor>;

/// `sum(w * f(inputs))` and its gradient by every input (as f64 vectors).
pub fn value_and_grads(f: Function, inputs: &[Tensor], w: &Tensor) -> (f64, Vec<Vec<f64>>) {
    let vars: Vec<Var> = inputs
        .iter()
        .map(|t| Var::from_tensor(t).unwrap())
        .collect();
    let args: Vec<Tensor> = vars.iter().map(|v| v.as_tensor().clone()).collect();
    let loss = (f(&args).unwrap() * w).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let flat = |t: &Tensor| -> Vec<f64> {
        let g = grads.get(t).expect("every input gets a gradient");
        g.to_dtype(DType::F64)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap()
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
