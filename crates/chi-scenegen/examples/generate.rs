//! Writes one procedural scene and prints its size and generation time.
//!
//! `cargo run --release -p chi-scenegen --example generate -- <room|street|clutter> <seed> <out.glb> [triangles]`

use std::path::PathBuf;
use std::time::Instant;

use chi_scenegen::{write_glb, Detail, SceneKind, SceneParams};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let [kind, seed, out, rest @ ..] = args.as_slice() else {
        return Err("usage: generate <room|street|clutter> <seed> <out.glb> [triangles]".into());
    };
    let detail = match rest {
        [] => Detail::Standard,
        [triangles, ..] => Detail::Triangles(triangles.parse()?),
    };
    let params = SceneParams {
        kind: kind.parse::<SceneKind>()?,
        seed: seed.parse()?,
        detail,
    };
    let out = PathBuf::from(out);
    let start = Instant::now();
    write_glb(&params, &out)?;
    let bytes = std::fs::metadata(&out)?.len();
    println!(
        "{}: {bytes} bytes in {:.2} s",
        out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
