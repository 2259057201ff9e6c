//! `chi bench render`: renderer throughput, render time and peak memory.

use std::path::PathBuf;

use crate::render_bench::{self as bench, BenchConfig};
use clap::{Args, Subcommand};

/// Benchmarks.
#[derive(Subcommand)]
pub enum BenchCommand {
    /// BVH build time, closest-hit Mrays/s (1 thread and all), a 320x320 fisheye pair at 4 spp,
    /// and peak memory on a generated 1M-triangle scene; optionally against Embree.
    Render(RenderBenchArgs),
}

/// Arguments of `chi bench render`.
#[derive(Args)]
pub struct RenderBenchArgs {
    /// Repetitions of every measurement (medians and ranges are reported).
    #[arg(long, default_value_t = 5)]
    repetitions: usize,
    /// Skip the peak-memory measurement on the generated million-triangle scene.
    #[arg(long)]
    no_memory: bool,
    /// Write the throughput scene's triangles and pinhole camera rays to this file (for external
    /// tracers).
    #[arg(long)]
    dump_rays: Option<PathBuf>,
    /// The compiled `crates/chi-render/benches/embree_rays.cpp`; Embree then traces the same rays
    /// (pinhole and fisheye camera rays, shadow rays).
    #[arg(long)]
    embree: Option<PathBuf>,
}

/// Runs a benchmark, printing progress to stderr and the report to stdout.
pub fn run(cmd: BenchCommand) -> anyhow::Result<()> {
    let BenchCommand::Render(args) = cmd;
    let defaults = BenchConfig::default();
    let config = BenchConfig {
        repetitions: args.repetitions,
        threads: rayon::current_num_threads(),
        memory_triangles: if args.no_memory {
            None
        } else {
            defaults.memory_triangles
        },
        dump_rays: args.dump_rays,
        embree: args.embree,
        ..defaults
    };
    let report = bench::run(&config, |step| eprintln!("bench: {step}"))?;
    println!("{report}");
    Ok(())
}
