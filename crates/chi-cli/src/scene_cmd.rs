//! `chi scene gen`: seeded procedural .glb scenes.

use std::path::PathBuf;

use anyhow::Context;
use chi_scenegen::{Detail, SceneKind, SceneParams};
use clap::{Args, Subcommand};

/// Scene subcommands.
#[derive(Subcommand)]
pub enum SceneCommand {
    /// Generate a textured procedural scene as .glb (same seed, same bytes).
    Gen(GenArgs),
}

/// Arguments of `chi scene gen`.
#[derive(Args)]
pub struct GenArgs {
    /// Kind of scene: room, street or clutter.
    #[arg(long)]
    kind: SceneKind,
    /// Seed of the layout and textures.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Target triangle count (tessellation and object count grow to reach it).
    #[arg(long)]
    triangles: Option<u64>,
    /// Output .glb file.
    #[arg(long)]
    out: PathBuf,
}

/// Runs a scene subcommand.
pub fn run(cmd: SceneCommand) -> anyhow::Result<()> {
    let SceneCommand::Gen(args) = cmd;
    let params = SceneParams {
        kind: args.kind,
        seed: args.seed,
        detail: args.triangles.map_or(Detail::Standard, Detail::Triangles),
    };
    chi_scenegen::write_glb(&params, &args.out)
        .with_context(|| format!("generating {} scene {}", args.kind, args.out.display()))?;
    let scene = chi_scene::load(&args.out)?;
    println!(
        "wrote {} ({} triangles, {} textures)",
        args.out.display(),
        scene.triangles.len(),
        scene.textures.len()
    );
    Ok(())
}
