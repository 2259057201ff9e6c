//! `chi focus`: is a checkpoint's attention focused on textured tokens and dispersed on
//! texture-less ones (the paper's Figure 4)? Entropy of every query's attention against its
//! patch's texture, per DCR block, over dataset frames.

use std::path::PathBuf;

use anyhow::Context;
use chi_train::focus::{attention_focus, to_markdown, BlockFocus};
use clap::Args;

use crate::device_args::DeviceArgs;
use crate::pair_args::PairArgs;

/// Arguments of `chi focus`.
#[derive(Args)]
pub struct FocusArgs {
    /// Checkpoint folder (config.json and model.safetensors).
    #[arg(long)]
    pub checkpoint: PathBuf,
    /// Dataset folder whose frames are measured.
    #[arg(long)]
    pub data: PathBuf,
    /// Number of frames (from the first).
    #[arg(long, default_value_t = 16)]
    pub frames: usize,
    /// Measure the checkpoint's architecture with the initial weights of a run seeded SEED
    /// instead of the trained weights (the untrained control).
    #[arg(long, value_name = "SEED")]
    pub untrained: Option<u64>,
    /// Write the summaries and every token's (texture, entropy) as JSON here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[command(flatten)]
    pub pair: PairArgs,
    #[command(flatten)]
    pub device: DeviceArgs,
}

/// Runs `chi focus`: prints the markdown table, optionally writes the JSON atomically.
pub fn run(args: FocusArgs) -> anyhow::Result<()> {
    anyhow::ensure!(args.frames > 0, "--frames must be at least 1");
    let device = args.device.open()?;
    // a missing checkpoint is named before the data (which the untrained row needs first)
    chi_model::checkpoint::load_config(&args.checkpoint)
        .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
    let data = args.pair.open_split(std::slice::from_ref(&args.data))?;
    let model =
        crate::load_model::load_model(&args.checkpoint, args.untrained, data.rig(), &device)?;
    let bar = crate::progress::bar("focus");
    let blocks = attention_focus(&model, &data, args.frames, &device, &bar)?;
    bar.finish_and_clear();
    anyhow::ensure!(
        !blocks.is_empty(),
        "{}: the model has no cross-attention (monocular), so no attention to measure",
        args.checkpoint.display()
    );
    let summaries: Vec<BlockFocus> = blocks.iter().map(|(s, _)| s.clone()).collect();
    println!("{}", to_markdown(&summaries));
    if let Some(out) = &args.out {
        let json = serde_json::json!({
            "checkpoint": args.checkpoint,
            "data": args.data,
            "untrained_seed": args.untrained,
            "blocks": blocks.iter().map(|(s, t)| serde_json::json!({"summary": s, "tokens": t})).collect::<Vec<_>>(),
        });
        chi_dataset::write_atomic(out, serde_json::to_string_pretty(&json)?.as_bytes())
            .with_context(|| format!("writing {}", out.display()))?;
        println!("wrote {}", out.display());
    }
    Ok(())
}
