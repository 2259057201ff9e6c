//! `chi dataset check|merge`.

use std::path::PathBuf;

use anyhow::bail;
use chi_dataset::Dataset;
use clap::{Args, Subcommand};

/// Dataset subcommands.
#[derive(Subcommand)]
pub enum DatasetCommand {
    /// Check that every frame of a dataset is present and readable: every file of
    /// `view_files`, sizes, and label ids against the manifest's tables.
    Check(CheckArgs),
    /// Merge shard folders rendered with `--shard i/n` into one dataset.
    Merge(MergeArgs),
}

/// Arguments of `chi dataset check`.
#[derive(Args)]
pub struct CheckArgs {
    /// Dataset folder.
    dir: PathBuf,
}

/// Arguments of `chi dataset merge`.
#[derive(Args)]
pub struct MergeArgs {
    /// Shard folders (same manifest).
    #[arg(required = true)]
    inputs: Vec<PathBuf>,
    /// Output folder (created, or resumed if it holds the same manifest).
    #[arg(long)]
    out: PathBuf,
}

/// Runs a dataset subcommand.
pub fn run(cmd: DatasetCommand) -> anyhow::Result<()> {
    match cmd {
        DatasetCommand::Check(args) => {
            let data = Dataset::open(&args.dir)?;
            data.check_complete()?;
            for frame in &data.manifest.frames {
                for view in chi_geometry::View::BOTH {
                    data.read_view(frame, view)?;
                    data.read_labels(frame, view)?;
                }
            }
            println!(
                "{}: {} frames, all present and readable",
                args.dir.display(),
                data.manifest.frames.len()
            );
            Ok(())
        }
        DatasetCommand::Merge(args) => {
            let report = chi_dataset::merge(&args.inputs, &args.out)?;
            println!(
                "{}: copied {} frames, {} already present",
                args.out.display(),
                report.copied,
                report.already_present
            );
            if !report.missing.is_empty() {
                bail!(
                    "{} frames are in no input (first: {}); render the missing shards",
                    report.missing.len(),
                    report.missing[0]
                );
            }
            Ok(())
        }
    }
}
