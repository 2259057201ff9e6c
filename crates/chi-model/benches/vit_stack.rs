//! Side-by-side benchmark with PyTorch (`benches/vit_stack.py` is the same program): a stack
//! of 8 pre-norm ViT blocks ([`chi_model::vit_layer::SaBlock`]: width 192, 3 heads, GELU
//! MLP ratio 4, 257 tokens, batch 4) timed for the forward and for forward + backward +
//! Adam step (loss `mean(y^2)`), plus the op kinds the stack is made of, each forward +
//! backward. Prints the median of `REPS` (default 7) timed runs after one warm-up.
//!
//! ```sh
//! RAYON_NUM_THREADS=1 cargo bench -p chi-model --bench vit_stack
//! RAYON_NUM_THREADS=1 python crates/chi-model/benches/vit_stack.py
//! ```
//!
//! The candle side calls [`chi_nn::runtime::tune_allocator`] first unless given
//! `--default-malloc` (`cargo bench -p chi-model --bench vit_stack -- --default-malloc`).
//!
//! Candle's CPU matmul (gemm) uses `RAYON_NUM_THREADS` threads (default: the physical
//! cores); the Python script takes the same variable for `torch.set_num_threads`.

use std::time::Instant;

use candle_core::{DType, Device, Module, Result, Tensor, Var, D};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use chi_model::vit_layer::SaBlock;
use chi_nn::{gelu::gelu, layer_norm::layer_norm, softmax::softmax};

/// Median seconds of `reps` runs of `f` after one warm-up run.
fn median(reps: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    f()?;
    let mut t: Vec<f64> = (0..reps)
        .map(|_| {
            let t0 = Instant::now();
            f().map(|_| t0.elapsed().as_secs_f64())
        })
        .collect::<Result<_>>()?;
    t.sort_by(f64::total_cmp);
    Ok(t[reps / 2])
}

/// Median of forward + backward of `sum(f(x) * w)` for a random `x` of `shape`.
fn op_time(reps: usize, shape: &[usize], f: impl Fn(&Tensor) -> Result<Tensor>) -> Result<f64> {
    let dev = Device::Cpu;
    let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape, &dev)?)?;
    let w = Tensor::randn(0f32, 1.0, f(x.as_tensor())?.dims(), &dev)?;
    median(reps, || {
        (f(x.as_tensor())? * &w)?.sum_all()?.backward().map(|_| ())
    })
}

/// The softmax composed of candle ops (what [`softmax`] replaces).
fn composed_softmax(x: &Tensor) -> Result<Tensor> {
    let e = x
        .broadcast_sub(&x.max_keepdim(D::Minus1)?.detach())?
        .exp()?;
    e.broadcast_div(&e.sum_keepdim(D::Minus1)?)
}

/// The layer norm composed of candle ops (what [`layer_norm`] replaces).
fn composed_layer_norm(x: &Tensor, w: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = x.broadcast_sub(&x.mean_keepdim(D::Minus1)?)?;
    let var = c.sqr()?.mean_keepdim(D::Minus1)?;
    c.broadcast_div(&(var + 1e-6)?.sqrt()?)?
        .broadcast_mul(w)?
        .broadcast_add(b)
}

fn main() -> Result<()> {
    let reps: usize = std::env::var("REPS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(7);
    let tuned =
        !std::env::args().any(|a| a == "--default-malloc") && chi_nn::runtime::tune_allocator();
    let threads = candle_core::utils::get_num_threads();
    let dev = Device::Cpu;
    let varmap = VarMap::new();
    let vb = VarBuilder::from_varmap(&varmap, DType::F32, &dev);
    let blocks = (0..8)
        .map(|i| SaBlock::new(192, 3, 4, 1e-6, vb.pp(i)))
        .collect::<Result<Vec<_>>>()?;
    let forward =
        |x: &Tensor| -> Result<Tensor> { blocks.iter().try_fold(x.clone(), |x, b| b.forward(&x)) };
    let x = Tensor::randn(0f32, 1.0, (4, 257, 192), &dev)?;
    let params = ParamsAdamW {
        lr: 1e-4,
        weight_decay: 0.0,
        ..Default::default()
    };
    let mut opt = AdamW::new(varmap.all_vars(), params)?;
    println!("candle {threads} thread(s), median of {reps}, allocator tuned: {tuned}");
    let fwd = median(reps, || forward(&x).map(|_| ()))?;
    println!("vit8 forward                      {fwd:.4} s");
    let step = median(reps, || {
        let loss = forward(&x)?.sqr()?.mean_all()?;
        opt.backward_step(&loss)
    })?;
    println!("vit8 forward+backward+adam        {step:.4} s");

    let attn = [12, 257, 257];
    let fused_sm = op_time(reps, &attn, softmax)?;
    let composed_sm = op_time(reps, &attn, composed_softmax)?;
    println!("softmax 12x257x257 fused  f+b     {fused_sm:.5} s");
    println!("softmax 12x257x257 composed f+b   {composed_sm:.5} s");
    let (w, b) = (
        Tensor::ones(192, DType::F32, &dev)?,
        Tensor::zeros(192, DType::F32, &dev)?,
    );
    let rows = [4, 257, 192];
    let fused_ln = op_time(reps, &rows, |x| layer_norm(x, &w, &b, 1e-6))?;
    let composed_ln = op_time(reps, &rows, |x| composed_layer_norm(x, &w, &b))?;
    println!("layer norm 4x257x192 fused f+b    {fused_ln:.5} s");
    println!("layer norm 4x257x192 composed f+b {composed_ln:.5} s");
    let hidden = [4, 257, 768];
    let fused_gelu = op_time(reps, &hidden, gelu)?;
    let candle_gelu = op_time(reps, &hidden, Tensor::gelu_erf)?;
    println!("gelu 4x257x768 fused f+b          {fused_gelu:.5} s");
    println!("gelu 4x257x768 candle f+b         {candle_gelu:.5} s");
    let a = Tensor::randn(0f32, 1.0, (1024, 1024), &dev)?;
    let mm = median(reps, || a.matmul(&a).map(|_| ()))?;
    println!(
        "matmul 1024^3 fwd                 {mm:.5} s ({:.1} GFLOP/s)",
        2.0 * 1024f64.powi(3) / mm / 1e9
    );
    let q = Tensor::randn(0f32, 1.0, (12, 257, 64), &dev)?;
    let kt = Tensor::randn(0f32, 1.0, (12, 64, 257), &dev)?;
    let sc = median(reps, || q.matmul(&kt).map(|_| ()))?;
    println!(
        "scores 12x257x64@64x257 fwd       {sc:.5} s ({:.1} GFLOP/s)",
        2.0 * 12.0 * 257.0 * 257.0 * 64.0 / sc / 1e9
    );
    let lin = chi_nn::channel_ops::linear(192, 768, vb.pp("bench_linear"))?;
    let fused_lin = op_time(reps, &[4, 257, 192], |x| lin.forward(x))?;
    let candle_lin = op_time(reps, &[4, 257, 192], |x| lin.composed().forward(x))?;
    println!("linear 192->768 on 4x257 fused f+b  {fused_lin:.5} s");
    println!("linear 192->768 on 4x257 candle f+b {candle_lin:.5} s");
    Ok(())
}
