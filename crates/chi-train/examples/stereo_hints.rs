//! How good are the proxy depths of `loss.mono_hints` / `loss.hint_confidence` on a dataset:
//! the share of pixels with ground truth that get a hint, the share of those within 1.25 of the
//! renderer's depth, and their mean |log| error (docs/results.md, "Stereo hints").
//!
//! `cargo run -p chi-train --example stereo_hints -- LEVELS STEP EVERY DATASET...`: the sweep of
//! a correlation of `LEVELS` steps of `STEP` px, every `EVERY`-th frame of each dataset.

use candle_core::Device;
use chi_train::data::StereoData;
use chi_train::losses::{sweep_errors, LossConfig};
use chi_train::reprojection::Reprojector;
use chi_train::stereo_hints::stereo_hints;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    if args.len() < 4 {
        return Err("usage: stereo_hints LEVELS STEP EVERY DATASET...".into());
    }
    let (levels, step, every): (usize, usize, usize) =
        (args[0].parse()?, args[1].parse()?, args[2].parse()?);
    println!(
        "| dataset | frames | pixels with a hint | within 1.25 of the truth | mean abs log error |"
    );
    println!("|---|---|---|---|---|");
    let cfg = LossConfig::default();
    for dir in &args[3..] {
        let data = StereoData::open(&[dir.into()])?;
        let rep = Reprojector::new(data.rig(), &Device::Cpu)?;
        let (mut truth, mut hinted, mut right, mut log_error, mut frames) =
            (0f64, 0f64, 0f64, 0f64, 0);
        for k in (0..data.len()).step_by(every.max(1)) {
            let batch = data.eval_batch(k, 1, &Device::Cpu)?;
            let master = sweep_errors(&batch, &rep, levels, step, &cfg)?;
            let hints = stereo_hints(&batch, &rep, &master, &cfg)?;
            let values = |t: &candle_core::Tensor| -> candle_core::Result<Vec<f32>> {
                t.flatten_all()?.to_vec1()
            };
            let (gt, valid) = (values(&batch.gt_depth)?, values(&batch.gt_valid)?);
            let (depth, has) = (values(&hints.depth)?, values(&hints.valid)?);
            for i in 0..gt.len() {
                if valid[i] < 0.5 {
                    continue;
                }
                truth += 1.0;
                if has[i] > 0.5 {
                    let e = (depth[i] / gt[i]).ln().abs() as f64;
                    hinted += 1.0;
                    right += (e < 1.25f64.ln()) as u8 as f64;
                    log_error += e;
                }
            }
            frames += 1;
        }
        println!(
            "| {dir} | {frames} | {:.3} | {:.3} | {:.3} |",
            hinted / truth.max(1.0),
            right / hinted.max(1.0),
            log_error / hinted.max(1.0)
        );
    }
    Ok(())
}
