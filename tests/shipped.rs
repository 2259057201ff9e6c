//! The checkpoints shipped under `experiments/*/checkpoints/`: each renders matching held-out
//! data from its `render-args`, runs `chi infer` and `chi eval` on it, and a stereo one moves
//! its prediction nearer when only the reference image is shifted (a larger disparity).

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

/// Median of the finite values of an EXR.
fn median_depth(path: &Path) -> f32 {
    let (mut v, _, _) = chi_dataset::read_exr(path).unwrap();
    v.retain(|x| x.is_finite() && *x > 0.0);
    v.sort_by(f32::total_cmp);
    v[v.len() / 2]
}

#[test]
fn a_larger_disparity_in_the_reference_brings_the_stereo_prediction_nearer() {
    let stereo: Vec<PathBuf> = shipped().into_iter().filter(|c| is_stereo(c)).collect();
    assert!(!stereo.is_empty(), "no stereo checkpoint is shipped");
    for checkpoint in stereo {
        let dir = tempfile::tempdir().unwrap();
        let data = held_out(&checkpoint, dir.path());
        let frame = data.join("frames/000000");
        let (rgb, w, h) = chi_dataset::read_png_rgb(&frame.join("right/rgb.png")).unwrap();
        // right'(x) = right(x + 8): every match moves 8 px further left, disparity + 8 px
        let shift = 8usize;
        let (w_, h_) = (w as usize, h as usize);
        let mut shifted = vec![0u8; rgb.len()];
        for y in 0..h_ {
            for x in 0..w_ {
                let from = (x + shift).min(w_ - 1);
                shifted[(y * w_ + x) * 3..(y * w_ + x) * 3 + 3]
                    .copy_from_slice(&rgb[(y * w_ + from) * 3..(y * w_ + from) * 3 + 3]);
            }
        }
        let right_shifted = dir.path().join("right-shifted.png");
        chi_dataset::write_png_rgb(&right_shifted, &shifted, w, h).unwrap();
        let s = |p: &Path| p.to_str().unwrap().to_string();
        let left = s(&frame.join("left/rgb.png"));
        let c = s(&checkpoint);
        let (plain, moved) = (dir.path().join("plain.exr"), dir.path().join("moved.exr"));
        chi(&[
            "infer",
            "--checkpoint",
            &c,
            "--left",
            &left,
            "--right",
            &s(&frame.join("right/rgb.png")),
            "--out",
            &s(&plain),
        ]);
        chi(&[
            "infer",
            "--checkpoint",
            &c,
            "--left",
            &left,
            "--right",
            &s(&right_shifted),
            "--out",
            &s(&moved),
        ]);
        let (before, after) = (median_depth(&plain), median_depth(&moved));
        assert!(
            after < 0.97 * before,
            "{}: median depth {before} m with the reference shifted by {shift} px: {after} m",
            checkpoint.display()
        );
    }
}
