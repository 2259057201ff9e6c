//! Times training steps (forward of both views + backward, no optimiser update) and
//! prints the model summary: `cargo run --example step_time -- <preset> <batch> <H> <W> [steps]`.

use std::time::Instant;

use candle_core::{Device, Tensor};
use chi_model::{presets, regularization, ChiTransformer, ModelInfo, RegularizerForm};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, default: &str| args.get(i).cloned().unwrap_or_else(|| default.to_string());
    let cfg = presets::preset(&arg(0, "small"))?;
    let batch: usize = arg(1, "4").parse()?;
    let h: usize = arg(2, "256").parse()?;
    let w: usize = arg(3, "256").parse()?;
    let steps: usize = arg(4, "3").parse()?;
    let info = ModelInfo::new(&cfg, Some([h, w]))?;
    println!("{info}");
    let dev = Device::Cpu;
    let (model, _varmap) = ChiTransformer::fresh(&cfg, &dev)?;
    let a = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    let b = Tensor::rand(0f32, 1.0, (batch, 3, h, w), &dev)?;
    for step in 0..steps {
        let t0 = Instant::now();
        let out = model.forward(&a, &b)?;
        let reg = regularization(&model, RegularizerForm::Paper)?;
        let loss = (out.master_depth.mean_all()?
            + out
                .reference_depth
                .as_ref()
                .map_or(Ok(out.master_depth.mean_all()?), |r| r.mean_all())?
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
