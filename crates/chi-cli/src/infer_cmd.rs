//! `chi infer`: depth of a stereo pair or of every frame of a dataset, as EXR and PNG.

use std::path::PathBuf;

use anyhow::Context;
use chi_train::infer::{infer_dataset, infer_pair, ColorRange};
use clap::Args;

use crate::device_args::DeviceArgs;
use crate::pair_args::PairArgs;

/// Arguments of `chi infer`.
#[derive(Args)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["left", "data"])))]
pub struct InferArgs {
    /// Checkpoint folder (config.json and model.safetensors).
    #[arg(long)]
    checkpoint: PathBuf,
    /// Left (master) image, PNG; its size must be divisible by the model's input multiple.
    #[arg(long, requires = "right")]
    left: Option<PathBuf>,
    /// Right (reference) image, PNG, same size.
    #[arg(long, requires = "left")]
    right: Option<PathBuf>,
    /// A dataset folder: depth of every frame instead of one pair.
    #[arg(long, conflicts_with_all = ["left", "right"])]
    data: Option<PathBuf>,
    /// With --left/--right: the dataset folder whose rig (dataset.json) took the pair, for a
    /// correlation checkpoint (its plane sweep follows the rig's epipolar curves) and a
    /// fisheye's key mask.
    #[arg(long, requires = "left")]
    rig: Option<PathBuf>,
    /// Output: the depth EXR of a pair (the PNG goes beside it), or a folder with --data.
    #[arg(long)]
    out: PathBuf,
    /// Depth (metres) drawn dark red in the PNG, which colours inverse depth (turbo).
    #[arg(long, default_value_t = 0.5)]
    near: f32,
    /// Depth (metres) drawn in the colormap's dark end in the PNG.
    #[arg(long, default_value_t = 80.0)]
    far: f32,
    #[command(flatten)]
    pair: PairArgs,
    #[command(flatten)]
    device: DeviceArgs,
}

/// Runs `chi infer`.
pub fn run(args: InferArgs) -> anyhow::Result<()> {
    let device = args.device.open()?;
    let (_, model, _) = chi_model::checkpoint::load(&args.checkpoint, &device)
        .with_context(|| format!("loading checkpoint {}", args.checkpoint.display()))?;
    let range = ColorRange {
        near: args.near,
        far: args.far,
    };
    match (args.left, args.right, args.data) {
        (_, _, Some(data)) => {
            let data = args.pair.open_split(&[data])?;
            let bar = crate::progress::bar("infer");
            let frames = infer_dataset(&model, &data, &args.out, range, &device, &bar)?;
            bar.finish_and_clear();
            println!(
                "wrote depth EXR and PNG of {frames} frames into {}",
                args.out.display()
            );
        }
        (Some(left), Some(right), None) => {
            let rig = args
                .rig
                .map(|dir| {
                    args.pair
                        .open_dataset(&dir)
                        .map(|d| d.rig)
                        .with_context(|| format!("reading the rig of --rig {}", dir.display()))
                })
                .transpose()?;
            if model.config().correlation.is_some() && rig.is_none() {
                anyhow::bail!(
                    "{}: this checkpoint's correlation readout sweeps the rig's epipolar curves; \
                     give --rig DATASET (the dataset folder of the rig that took the pair)",
                    args.checkpoint.display()
                );
            }
            let png = infer_pair(
                &model,
                &left,
                &right,
                rig.as_ref(),
                &args.out,
                range,
                &device,
            )?;
            println!("wrote {} and {}", args.out.display(), png.display());
        }
        _ => anyhow::bail!("give --left and --right, or --data"),
    }
    Ok(())
}
