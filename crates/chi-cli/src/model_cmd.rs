//! `chi model info`: parameter counts per block and FLOPs per pair of a preset.

use clap::{Args, Subcommand};

use crate::render_cmd::Size;

/// Model subcommands.
#[derive(Subcommand)]
pub enum ModelCommand {
    /// Parameter counts per block and an estimate of FLOPs per stereo pair.
    Info(InfoArgs),
}

/// Arguments of `chi model info`.
#[derive(Args)]
pub struct InfoArgs {
    /// Preset (one of `chi_model::presets::PRESET_NAMES`; an unknown name is refused with
    /// the list).
    #[arg(long)]
    preset: String,
    /// Input size WIDTHxHEIGHT for the FLOPs estimate (default: the preset's training size).
    #[arg(long)]
    size: Option<Size>,
}

/// Runs a model subcommand.
pub fn run(cmd: ModelCommand) -> anyhow::Result<()> {
    let ModelCommand::Info(args) = cmd;
    let config = chi_model::presets::preset(&args.preset)?;
    let size = args.size.map(|Size(w, h)| [h as usize, w as usize]);
    println!(
        "preset {}\n{}",
        args.preset,
        chi_model::info::ModelInfo::new(&config, size)?
    );
    Ok(())
}
