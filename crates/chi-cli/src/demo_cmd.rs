//! `chi demo`: the README's main job on the bundled default scene.

use std::path::PathBuf;

use clap::Args;

use crate::render_cmd::{self, CameraKind, PoseKind, RenderArgs, RigArgs, Size};

/// Arguments of `chi demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Shipped scene to render.
    #[arg(long, default_value = "scenes/room-1.glb")]
    scene: PathBuf,
    /// Output folder for the datasets.
    #[arg(long, default_value = "data/demo")]
    out: PathBuf,
    /// Frames per dataset.
    #[arg(long, default_value_t = 8)]
    frames: usize,
}

/// Renders a small fisheye and a small pinhole dataset of the scene.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let rig = |camera, size| RigArgs { camera, size, fov: 190.0, hfov: 90.0, intrinsics: None, distortion: None, baseline: 0.12 };
    let render = |name: &str, rig: RigArgs| RenderArgs {
        scene: args.scene.clone(),
        rig,
        frames: args.frames,
        spp: 4,
        seed: 7,
        pose: PoseKind::Random,
        camera_node: None,
        look_at: None,
        clearance: 0.3,
        max_pitch: 15.0,
        max_roll: 5.0,
        sun_direction: None,
        shard: chi_render::job::Shard::ALL,
        out: args.out.join(name),
    };
    render_cmd::run(render("room-fisheye", rig(CameraKind::Fisheye, Size(256, 256))))?;
    render_cmd::run(render("room-pinhole", rig(CameraKind::Pinhole, Size(416, 128))))?;
    println!("datasets in {}: each holds dataset.json, calibration.json and frames/<id>/<left|right>/", args.out.display());
    Ok(())
}
