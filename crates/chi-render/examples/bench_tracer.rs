//! The renderer benchmark without the `chi` binary (whose release build pulls in rerun):
//! `cargo run --release -p chi-render --example bench_tracer -- [--memory] [EMBREE_PROGRAM]`,
//! the same as `chi bench render [--embree EMBREE_PROGRAM]` (with `--no-memory` unless
//! `--memory` is given).

fn main() -> Result<(), chi_render::bench::BenchError> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let memory = args.iter().any(|a| a == "--memory");
    let defaults = chi_render::bench::BenchConfig::default();
    let config = chi_render::bench::BenchConfig {
        memory_triangles: defaults.memory_triangles.filter(|_| memory),
        embree: args.iter().find(|a| *a != "--memory").map(Into::into),
        ..defaults
    };
    let report = chi_render::bench::run(&config, |step| eprintln!("bench: {step}"))?;
    println!("{report}");
    Ok(())
}
