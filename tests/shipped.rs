//! The checkpoints shipped under `experiments/*/checkpoints/`: each renders matching held-out
//! data from its `render-args` and runs `chi infer` and `chi eval` on it.
//!
//! Issue 13 also asks for a test that shifting only the reference image moves a shipped stereo
//! checkpoint's prediction nearer. No checkpoint of the regime does that yet (the measurement:
//! `experiments/stereo/shift_check.py`, docs/results.md), so that test is not here: it would
//! fail, and it goes in with the first checkpoint that passes it.

use std::path::{Path, PathBuf};
use std::process::Command;

fn chi(args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_chi"))
        .args(args)
        .output()
        .expect("chi runs");
    assert!(
        out.status.success(),
        "chi {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// Every shipped checkpoint folder (holding `model.safetensors`), sorted.
fn shipped() -> Vec<PathBuf> {
    let experiments = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../experiments");
    let mut out = vec![];
    for family in std::fs::read_dir(&experiments).unwrap() {
        let dir = family.unwrap().path().join("checkpoints");
        if let Ok(entries) = std::fs::read_dir(&dir) {
            for e in entries {
                let p = e.unwrap().path();
                if p.join("model.safetensors").is_file() {
                    out.push(p);
                }
            }
        }
    }
    out.sort();
    out
}

fn is_stereo(checkpoint: &Path) -> bool {
    let config: serde_json::Value =
        serde_json::from_slice(&std::fs::read(checkpoint.join("config.json")).unwrap()).unwrap();
    config["stereo"].as_bool().unwrap()
}

/// Renders 2 frames of a generated room (a seed no experiment trains on) with the
/// checkpoint's `render-args`.
fn held_out(checkpoint: &Path, dir: &Path) -> PathBuf {
    let args = std::fs::read_to_string(checkpoint.join("render-args")).unwrap();
    let scene = dir.join("room-97.glb");
    let s = |p: &Path| p.to_str().unwrap().to_string();
    chi(&[
        "scene",
        "gen",
        "--kind",
        "room",
        "--seed",
        "97",
        "--out",
        &s(&scene),
    ]);
    let data = dir.join("data");
    let mut render: Vec<String> = ["render", "--scene", &s(&scene), "--frames", "2"]
        .map(String::from)
        .to_vec();
    render.extend(["--seed", "97", "--out", &s(&data)].map(String::from));
    render.extend(args.split_whitespace().map(String::from));
    chi(&render.iter().map(String::as_str).collect::<Vec<_>>());
    data
}

#[test]
fn shipped_checkpoints_render_their_data_infer_and_evaluate() {
    let all = shipped();
    assert!(
        all.iter().any(|c| is_stereo(c)) && all.iter().any(|c| !is_stereo(c)),
        "a stereo and a monocular checkpoint are shipped: {all:?}"
    );
    for checkpoint in all {
        let dir = tempfile::tempdir().unwrap();
        let data = held_out(&checkpoint, dir.path());
        let c = checkpoint.to_str().unwrap();
        let (depth, eval) = (dir.path().join("depth"), dir.path().join("eval"));
        for (command, out) in [("infer", &depth), ("eval", &eval)] {
            let (d, o) = (data.to_str().unwrap(), out.to_str().unwrap());
            chi(&[command, "--checkpoint", c, "--data", d, "--out", o]);
        }
        let name = checkpoint.display();
        assert!(depth.join("data/000001.exr").is_file(), "{name}");
        assert!(eval.join("eval.json").is_file());
    }
}
