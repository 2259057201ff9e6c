//! `chi eval`: depth metrics of a checkpoint (or of prediction files made elsewhere) on a
//! dataset, as a markdown table and JSON.

use std::path::PathBuf;

use anyhow::Context;
use chi_train::eval::{evaluate, evaluate_predictions, EvalConfig};
use clap::Args;

use crate::device_args::DeviceArgs;
use crate::pair_args::PairArgs;

/// Arguments of `chi eval`.
#[derive(Args)]
pub struct EvalArgs {
    /// Checkpoint folder (config.json and model.safetensors).
    #[arg(
        long,
        required_unless_present = "predictions",
        conflicts_with = "predictions"
    )]
    pub checkpoint: Option<PathBuf>,
    /// Evaluate depth predictions made elsewhere instead of a checkpoint: a folder with one
    /// float32 EXR per frame, <frame id>.exr (channel Y, metres, the dataset's depth kind and
    /// size; fill holes first: a pixel without a prediction counts as 0.001 m).
    #[arg(long)]
    pub predictions: Option<PathBuf>,
    /// Dataset folder to evaluate on (a test split).
    #[arg(long)]
    pub data: PathBuf,
    /// Depth cap in metres: ground truth and predictions are clamped to [0.001, cap].
    #[arg(long, default_value_t = 80.0)]
    pub cap: f32,
    /// Output folder for eval.json, eval.md and errors/ (default: <checkpoint or predictions>/eval-<dataset folder name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Frames per forward pass.
    #[arg(long, default_value_t = 1)]
    pub batch: usize,
    /// Frames on which a stereo model's cross-attention is measured at the ground-truth
    /// matches (attention at match / own position / uniform per DCR block; 0: skip).
    #[arg(long, default_value_t = 64)]
    pub correspondence_frames: usize,
    /// Evaluate the checkpoint's architecture with the initial weights of a run seeded SEED
    /// instead of its trained weights (the untrained reference row).
    #[arg(long, value_name = "SEED", requires = "checkpoint")]
    pub untrained: Option<u64>,
    #[command(flatten)]
    pub pair: PairArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
}

/// Runs `chi eval`: prints the markdown table and writes eval.json and eval.md atomically.
pub fn run(args: EvalArgs) -> anyhow::Result<()> {
    let cfg = EvalConfig {
        cap: args.cap,
        batch_size: args.batch,
        device: args.device.open()?,
        correspondence_frames: args.correspondence_frames,
        ..EvalConfig::default()
    };
    let data = args.pair.open_split(std::slice::from_ref(&args.data))?;
    let source = match (&args.checkpoint, &args.predictions) {
        (Some(dir), _) | (None, Some(dir)) => dir.clone(),
        (None, None) => anyhow::bail!("pass --checkpoint DIR or --predictions DIR"),
    };
    let out = match args.out {
        Some(out) => out,
        None => {
            let full = args
                .data
                .canonicalize()
                .with_context(|| format!("dataset folder {}", args.data.display()))?;
            let name = full
                .file_name()
                .map_or_else(|| "dataset".into(), |n| n.to_string_lossy().into_owned());
            source.join(format!("eval-{name}"))
        }
    };
    let bar = crate::progress::bar("eval");
    let report = match &args.checkpoint {
        Some(dir) => {
            let model =
                crate::load_model::load_model(dir, args.untrained, data.rig(), &cfg.device)?;
            evaluate(&model, &data, &cfg, Some(&out), &bar)?
        }
        None => evaluate_predictions(&source, &data, &cfg, Some(&out), &bar)?,
    };
    bar.finish_and_clear();
    report.write(&out)?;
    println!("{}", report.to_markdown());
    println!(
        "wrote {} and {} (error maps in {})",
        out.join("eval.json").display(),
        out.join("eval.md").display(),
        out.join("errors").display()
    );
    Ok(())
}
