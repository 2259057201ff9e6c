//! What the kernel benches share: one forward + backward of `sum(w * f(inputs))`.

use candle_core::{Result, Tensor, Var};

/// Forward + backward of `sum(w * f(inputs))`.
pub fn step(f: &dyn Fn(&[Tensor]) -> Result<Tensor>, inputs: &[Var], w: &Tensor) {
    let args: Vec<Tensor> = inputs.iter().map(|v| v.as_tensor().clone()).collect();
    let loss = (f(&args).expect("forward") * w)
        .and_then(|l| l.sum_all())
        .expect("loss");
    loss.backward().expect("backward");
}
