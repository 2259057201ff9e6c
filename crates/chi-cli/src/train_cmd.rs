//! `chi train`: self-supervised training from a TOML config, resumable, logged to Rerun.

use std::path::PathBuf;

use anyhow::{bail, Context};
use chi_rerun::RerunTarget;
use chi_train::config::TrainConfig;
use clap::Args;

use crate::device_args::DeviceArgs;
use crate::progress;
use chi_rerun::RerunTrainLog;

/// Arguments of `chi train`.
#[derive(Args)]
pub struct TrainArgs {
    /// Training configuration (TOML; see experiments/). Optional with --resume.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue the run in this folder from its last checkpoint, with identical optimiser state
    /// and data order (its config.toml is used when --config is not given).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Train with this seed instead of the config's (initial weights, data order,
    /// augmentation); the run is named `<name>-seed<N>` so that seeds never share a folder
    /// (the config's own seed keeps `<name>`: it is the config's run).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Where the recording goes: off, save[=PATH] (default RUN/recording.rrd), connect[=URL] or spawn.
    #[arg(long, default_value = "save")]
    pub rerun: RerunTarget,
    #[command(flatten)]
    pub device: DeviceArgs,
}

/// Runs `chi train`, printing where the run and its checkpoints are.
pub fn run(args: TrainArgs) -> anyhow::Result<()> {
    let path = match (&args.config, &args.resume) {
        (Some(c), _) => c.clone(),
        (None, Some(run)) => run.join("config.toml"),
        (None, None) => bail!("give --config FILE (or --resume RUN_DIR)"),
    };
    let mut cfg = TrainConfig::load(&path)?;
    if let Some(seed) = args.seed.filter(|&s| s != cfg.seed) {
        cfg.name = format!("{}-seed{seed}", cfg.name);
        cfg.seed = seed;
    }
    let device = args.device.open()?;
    // Keep freed tensor buffers in the process (measured 0.84x step time, docs/performance.md).
    chi_nn::runtime::tune_allocator();
    if let Some(run) = &args.resume {
        // `./runs/x`, `runs/x/` and an absolute path name the same folder.
        let Ok(given) = run.canonicalize() else {
            bail!("--resume {}: no such run folder", run.display());
        };
        if cfg.run_dir().canonicalize().ok().as_ref() != Some(&given) {
            bail!(
                "--resume {} is not the run folder of {} ({})",
                run.display(),
                path.display(),
                cfg.run_dir().display()
            );
        }
    }
    let suffix = if args.resume.is_some() {
        "-resumed"
    } else {
        ""
    };
    let recording = args
        .rerun
        .open(
            "chi-train",
            &cfg.run_dir().join(format!("recording{suffix}.rrd")),
        )
        .context("opening the Rerun recording")?;
    let mut observer = RerunTrainLog::new(recording.stream.clone());
    let bar = progress::bar("train");
    let report =
        chi_train::train::train(&cfg, args.resume.is_some(), &device, &bar, &mut observer)?;
    bar.finish_and_clear();
    let saved = recording.finish()?;
    println!(
        "{}: {} steps ({} this run, {:.2} pairs/s); checkpoints {}/last and {}/best",
        report.run_dir.display(),
        report.steps,
        report.steps_this_run,
        report.pairs_per_second,
        report.run_dir.display(),
        report.run_dir.display()
    );
    if report.steps_this_run > 0 {
        println!(
            "median step {:.3} s: {}",
            report.step_times.total(),
            report.step_times
        );
    }
    if let Some(v) = report.val_abs_rel {
        println!("validation AbsRel {v:.4}");
    }
    crate::recording::report_saved(saved);
    Ok(())
}
