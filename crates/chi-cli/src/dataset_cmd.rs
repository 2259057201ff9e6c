//! `chi dataset check|merge|upgrade`.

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
    /// Rewrite a version-1 dataset's dataset.json and calibration.json as version 2 (the
    /// N-camera format; docs/dataset-format.md, "Migration"), keeping the old files as
    /// dataset.v1.json and calibration.v1.json. chi reads version 1 as it is: this is for
    /// other tools that read version 2.
    Upgrade(CheckArgs),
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
                for camera in &data.manifest.rig.cameras {
                    data.read_camera_view(frame, &camera.name)?;
                    data.read_camera_labels(frame, &camera.name)?;
                }
            }
            println!(
                "{}: {} frames, all present and readable",
                args.dir.display(),
                data.manifest.frames.len()
            );
            Ok(())
        }
        DatasetCommand::Upgrade(args) => {
            if chi_dataset::upgrade(&args.dir)? {
                println!(
                    "{}: dataset.json and calibration.json are version 2 now (the old ones: dataset.v1.json, calibration.v1.json)",
                    args.dir.display()
                );
            } else {
                println!("{}: already version 2, nothing changed", args.dir.display());
            }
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
