//! The renderer benchmark without the `chi` binary (whose release build pulls in rerun):
//! `cargo run --release -p chi-render --example bench_tracer -- [EMBREE_PROGRAM]`, the same as
//! `chi bench render --no-memory [--embree EMBREE_PROGRAM]`.

fn main() -> Result<(), chi_render::bench::BenchError> {
    let config = chi_render::bench::BenchConfig {
        memory_triangles: None,
        embree: std::env::args().nth(1).map(Into::into),
        ..Default::default()
    };
    let report = chi_render::bench::run(&config, |step| eprintln!("bench: {step}"))?;
    println!("{report}");
    Ok(())
}
