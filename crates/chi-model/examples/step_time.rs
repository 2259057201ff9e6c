//! Times training steps (forward of both views + backward, no optimiser update) or, with
//! `--inference`, master-only forwards, and prints the model summary:
//! `cargo run --example step_time -- <preset> <batch> <H> <W> [steps] [--inference]
//! [--default-malloc]`; without `--default-malloc` it calls
//! [`chi_model::runtime::tune_allocator`] first.

use std::time::Instant;

use candle_core::{Device, Tensor};
use chi_model::{presets, regularization, ChiTransformer, ModelInfo, RegularizerForm};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    if !std::env::args().any(|a| a == "--default-malloc") {
        println!("allocator tuned: {}", chi_model::runtime::tune_allocator());
    }
    let inference = std::env::args().any(|a| a == "--inference");
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.to_string());
    let cfg = presets::preset(&arg(0, "small"))?;
    let batch: usize = arg(1, "4").parse()?;
    let h: usize = arg(2, "256").parse()?;
    let w: usize = arg(3, "256").parse()?;
    let steps: usize = arg(4, "3").parse()?;
    let info = ModelInfo::new(&cfg, Some([h, w]))?;
    println!("{info}");
    let dev = Device::Cpu;
    let (model, varmap) = ChiTransformer::fresh(&cfg, &dev)?;
    let model = if inference {
        ChiTransformer::frozen(&cfg, &varmap, &dev)?
    } else {
        model
    };
    let a = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    let b = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    for step in 0..steps {
        let t0 = Instant::now();
        if inference {
            model.forward_master_only(&a, &b)?;
            let s = t0.elapsed().as_secs_f64();
            let gflops = batch as f64 * info.flops_inference / s / 1e9;
            println!("step {step}: inference forward {s:.3} s ({gflops:.1} GFLOP/s)");
            continue;
        }
        let out = model.forward(&a, &b)?;
        let reg = regularization(&model, RegularizerForm::Paper)?;
        let reference = out.reference_depth.as_ref().ok_or("no reference depth")?;
        let loss = (out.master_depth.mean_all()?
            + reference.mean_all()?
            + reg.orthogonality
            + reg.lambda)?;
        let t1 = Instant::now();
        let _grads = loss.backward()?;
        let t2 = Instant::now();
        println!(
            "step {step}: forward {:.3} s, backward {:.3} s, total {:.3} s",
            (t1 - t0).as_secs_f64(),
            (t2 - t1).as_secs_f64(),
            (t2 - t0).as_secs_f64()
        );
    }
    Ok(())
}
