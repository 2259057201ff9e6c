//! `chi demo`: the README's main job on the bundled default scenes: render a small fisheye
//! training set and a test set of another scene, train the `small` preset for a few minutes
//! (`experiments/demo-fisheye.toml`), evaluate it against the ground truth, and say where
//! everything is.

use std::path::PathBuf;

use chi_rerun::RerunTarget;
use chi_scenegen::{SceneKind, SceneParams};
use clap::Args;

use crate::device_args::DeviceArgs;
use crate::render_cmd::{self, defaults, CameraKind, PoseKind, RenderArgs, RigArgs, Size};
use crate::{eval_cmd, train_cmd};

/// Arguments of `chi demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Shipped scene for the training set.
    #[arg(long, default_value = "scenes/room-1.glb")]
    scene: PathBuf,
    /// Training configuration (its data paths must match the folders the demo renders).
    #[arg(long, default_value = "experiments/demo-fisheye.toml")]
    config: PathBuf,
    /// Output folder for the datasets and the generated test scene.
    #[arg(long, default_value = "data/demo")]
    out: PathBuf,
    /// Training frames (the test set has a quarter of them).
    #[arg(long, default_value_t = 32)]
    frames: usize,
    /// Also render a small pinhole dataset of the shipped scene.
    #[arg(long)]
    with_pinhole: bool,
    #[command(flatten)]
    device: DeviceArgs,
}

fn render(
    scene: PathBuf,
    out: PathBuf,
    camera: CameraKind,
    size: Size,
    frames: usize,
    seed: u64,
) -> anyhow::Result<()> {
    render_cmd::run(RenderArgs {
        scene,
        rig: RigArgs {
            camera,
            size,
            fov: defaults::FOV_DEG,
            hfov: defaults::HFOV_DEG,
            intrinsics: None,
            distortion: None,
            baseline: defaults::BASELINE_M,
        },
        frames,
        spp: defaults::SPP,
        seed,
        pose: PoseKind::Random,
        camera_node: None,
        look_at: None,
        clearance: defaults::CLEARANCE_M,
        max_pitch: defaults::MAX_PITCH_DEG,
        max_roll: defaults::MAX_ROLL_DEG,
        sun_direction: None,
        shard: chi_render::job::Shard::ALL,
        out,
    })
}

/// Renders, trains, evaluates.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let test_scene = args.out.join("room-2.glb");
    if !test_scene.exists() {
        std::fs::create_dir_all(&args.out)?;
        chi_scenegen::write_glb(&SceneParams::new(SceneKind::Room, 2), &test_scene)?;
    }
    let fisheye = Size(128, 128);
    render(
        args.scene.clone(),
        args.out.join("fisheye-train"),
        CameraKind::Fisheye,
        fisheye,
        args.frames,
        7,
    )?;
    render(
        test_scene,
        args.out.join("fisheye-test"),
        CameraKind::Fisheye,
        fisheye,
        args.frames.div_ceil(4),
        8,
    )?;
    if args.with_pinhole {
        render(
            args.scene.clone(),
            args.out.join("pinhole"),
            CameraKind::Pinhole,
            Size(416, 128),
            args.frames,
            7,
        )?;
    }
    let cfg = chi_train::config::TrainConfig::load(&args.config)?;
    let resume = cfg.run_dir().join("last").is_dir();
    train_cmd::run(train_cmd::TrainArgs {
        config: Some(args.config.clone()),
        resume: resume.then(|| cfg.run_dir()),
        rerun: RerunTarget::Save(None),
        device: args.device,
    })?;
    let checkpoint = cfg.run_dir().join("best");
    eval_cmd::run(eval_cmd::EvalArgs {
        checkpoint: Some(checkpoint.clone()),
        predictions: None,
        data: args.out.join("fisheye-test"),
        cap: 80.0,
        out: None,
        batch: 1,
        correspondence_frames: 64,
        device: args.device,
    })?;
    println!(
        "datasets in {}; checkpoint {}; metrics in {}/eval-fisheye-test/eval.md; training curves in {}/recording.rrd (`rerun` opens it)",
        args.out.display(),
        checkpoint.display(),
        checkpoint.display(),
        cfg.run_dir().display()
    );
    Ok(())
}
