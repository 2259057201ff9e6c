//! `chi view`: a dataset in the Rerun viewer (images, ground-truth depth, masks, rig, scene).

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use chi_dataset::Dataset;
use chi_rerun::{log_dataset, DatasetLogOptions, RerunTarget};
use clap::Args;

/// Arguments of `chi view`.
#[derive(Args)]
pub struct ViewArgs {
    /// Dataset folder (written by `chi render`).
    #[arg(long)]
    data: PathBuf,
    /// Where the recording goes: off, save[=PATH] (default DATA/dataset.rrd), connect[=URL]
    /// (a running viewer, default rerun+http://127.0.0.1:9876/proxy) or spawn (starts `rerun`
    /// from PATH).
    #[arg(long, default_value = "save")]
    rerun: RerunTarget,
    /// Frames to log, e.g. 0,1,5 (default: every frame present).
    #[arg(long, value_delimiter = ',')]
    frames: Option<Vec<usize>>,
    /// Fisheye views: back-project every N-th pixel (both directions) to a coloured 3D point; 0: none.
    #[arg(long, default_value_t = 4)]
    point_stride: u32,
    /// Scene file whose mesh is logged (default: the manifest's scene path, when it exists).
    #[arg(long, conflicts_with = "no_scene")]
    scene: Option<PathBuf>,
    /// Do not log the scene mesh.
    #[arg(long)]
    no_scene: bool,
}

/// Runs `chi view`.
pub fn run(args: ViewArgs) -> anyhow::Result<()> {
    let dataset = Dataset::open(&args.data)?;
    let scene = match (args.no_scene, args.scene) {
        (true, _) => None,
        (false, Some(path)) => Some(path),
        (false, None) => {
            let path = PathBuf::from(&dataset.manifest.scene.path);
            if path.is_file() {
                Some(path)
            } else {
                eprintln!(
                    "note: scene {} not found, logging no mesh (pass --scene)",
                    path.display()
                );
                None
            }
        }
    };
    let opts = DatasetLogOptions {
        frames: args.frames,
        point_stride: args.point_stride,
        scene,
        blueprint: true,
    };
    let recording = args
        .rerun
        .open("chi-view", &args.data.join("dataset.rrd"))?;
    let start = Instant::now();
    let frames = log_dataset(&recording.stream, &dataset, &opts)
        .with_context(|| format!("logging {}", args.data.display()))?;
    let saved = recording.finish()?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "logged {frames} frames in {secs:.2} s ({:.1} ms per frame)",
        1e3 * secs / frames.max(1) as f64
    );
    crate::recording::report_saved(saved);
    Ok(())
}
