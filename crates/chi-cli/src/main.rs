//! `chi`: synthetic stereo datasets, ChiTransformer training and evaluation, Rerun views.

mod bench_cmd;
mod dataset_cmd;
mod demo_cmd;
mod device;
mod device_args;
mod error_report;
mod eval_cmd;
mod focus_cmd;
mod infer_cmd;
mod inspect_cmd;
mod load_model;
mod model_cmd;
mod pair_args;
mod progress;
mod recording;
mod render_bench;
mod render_cmd;
mod scene_cmd;
mod train_cmd;
mod view_cmd;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Synthetic fisheye and pinhole stereo data with exact ground truth, and depth experiments.
#[derive(Parser)]
#[command(name = "chi", version, about, long_about = None)]
struct Cli {
    /// Worker threads for rendering and training (default: all cores).
    #[arg(long, global = true)]
    threads: Option<usize>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Render a stereo dataset (pinhole or fisheye) with ground-truth depth from a glTF scene.
    Render(render_cmd::RenderArgs),
    /// Procedural scenes.
    #[command(subcommand)]
    Scene(scene_cmd::SceneCommand),
    /// Dataset tools: check completeness, merge shards.
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// The model: parameter counts and FLOPs of presets.
    #[command(subcommand)]
    Model(model_cmd::ModelCommand),
    /// Benchmarks (renderer).
    #[command(subcommand)]
    Bench(bench_cmd::BenchCommand),
    /// The bundled default job: a small fisheye and a small pinhole dataset of a shipped scene.
    Demo(demo_cmd::DemoArgs),
    /// Show a dataset in the Rerun viewer: images, ground-truth depth, masks, the rig and the scene in 3D.
    View(view_cmd::ViewArgs),
    /// Attention maps and learned vs analytic epipolar curves of chosen query tokens, in the Rerun viewer.
    Inspect(inspect_cmd::InspectArgs),
    /// Train ChiTransformer self-supervised from a TOML config (resumable with --resume).
    Train(train_cmd::TrainArgs),
    /// Evaluate a checkpoint on a dataset: depth metrics (raw and median-scaled), D1, error maps.
    Eval(eval_cmd::EvalArgs),
    /// Is attention focused on textured tokens and dispersed on texture-less ones? Entropy vs texture per DCR block.
    Focus(focus_cmd::FocusArgs),
    /// Depth of a stereo pair or of every frame of a dataset, as EXR and colourised PNG.
    Infer(infer_cmd::InferArgs),
}

fn run(cli: Cli) -> anyhow::Result<()> {
    if cli.threads == Some(0) {
        anyhow::bail!("--threads must be at least 1");
    }
    // Candle's kernels and rayon's global pool (rendering) both take this count.
    chi_nn::runtime::pin_threads(cli.threads);
    match cli.command {
        Command::Render(args) => render_cmd::run(args),
        Command::Scene(cmd) => scene_cmd::run(cmd),
        Command::Dataset(cmd) => dataset_cmd::run(cmd),
        Command::Model(cmd) => model_cmd::run(cmd),
        Command::Bench(cmd) => bench_cmd::run(cmd),
        Command::Demo(args) => demo_cmd::run(args),
        Command::View(args) => view_cmd::run(args),
        Command::Inspect(args) => inspect_cmd::run(args),
        Command::Train(args) => train_cmd::run(args),
        Command::Eval(args) => eval_cmd::run(args),
        Command::Focus(args) => focus_cmd::run(args),
        Command::Infer(args) => infer_cmd::run(args),
    }
}

fn main() -> ExitCode {
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("warn")).init();
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", error_report::message(&e));
            ExitCode::FAILURE
        }
    }
}
