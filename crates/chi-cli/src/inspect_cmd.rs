//! `chi inspect`: attention maps and learned versus analytic epipolar curves of chosen query
//! tokens for one dataset frame, in the Rerun viewer.

use std::path::PathBuf;

use crate::pair_args::PairArgs;
use chi_rerun::{log_inspection, QueryToken, RerunTarget};
use chi_train::inspect::{inspect_frame, load_model, ModelSource};
use clap::Args;

/// Arguments of `chi inspect`.
#[derive(Args)]
pub struct InspectArgs {
    /// Checkpoint folder (config.json and model.safetensors).
    #[arg(long, required_unless_present = "preset", conflicts_with = "preset")]
    pub(crate) checkpoint: Option<PathBuf>,
    /// Use a randomly initialised model of this preset instead (one of
    /// `chi_model::presets::PRESET_NAMES`): for testing the plumbing only, its attention is
    /// meaningless.
    #[arg(long)]
    pub(crate) preset: Option<String>,
    /// Dataset folder; its size must be a multiple of the model's input multiple.
    #[arg(long)]
    pub(crate) data: PathBuf,
    /// Frame index.
    #[arg(long, default_value_t = 0)]
    pub(crate) frame: usize,
    /// Master-view query tokens as ROW,COL on the token grid, e.g. --queries 12,45 13,11.
    #[arg(long, num_args = 1.., required = true)]
    pub(crate) queries: Vec<QueryToken>,
    /// Where the recording goes: off, save[=PATH] (default DATA/inspect-FRAME.rrd),
    /// connect[=URL] or spawn.
    #[arg(long, default_value = "save")]
    pub(crate) rerun: RerunTarget,
    #[command(flatten)]
    pub(crate) pair: PairArgs,
}

/// Runs `chi inspect`.
pub fn run(args: InspectArgs) -> anyhow::Result<()> {
    let source = match (args.checkpoint, args.preset) {
        (Some(dir), _) => ModelSource::Checkpoint(dir),
        (None, Some(name)) => {
            eprintln!(
                "note: a randomly initialised {name} model: its attention and curves mean nothing"
            );
            ModelSource::Preset(name)
        }
        (None, None) => anyhow::bail!("pass --checkpoint DIR or --preset NAME"),
    };
    let (cfg, model) = load_model(&source)?;
    let dataset = args.pair.open_dataset(&args.data)?;
    let queries: Vec<(usize, usize)> = args.queries.iter().map(|q| (q.row, q.col)).collect();
    let inspection = inspect_frame(&model, &dataset, args.frame, &queries)?;
    let recording = args.rerun.open(
        "chi-inspect",
        &args.data.join(format!("inspect-{}.rrd", args.frame)),
    )?;
    let intro = &inspection.intro;
    log_inspection(&recording.stream, &cfg, &dataset, &inspection)?;
    let saved = recording.finish()?;
    println!(
        "logged {} queries x {} DCR blocks on a {}x{} token grid",
        args.queries.len(),
        intro.blocks.len(),
        intro.grid.0,
        intro.grid.1
    );
    crate::recording::report_saved(saved);
    Ok(())
}
