//! The checkpoints shipped under `experiments/*/checkpoints/`: each renders matching held-out
//! data from its `render-args` and runs `chi infer` and `chi eval` on it; shifting only the
//! reference image of a shipped stereo checkpoint (a larger disparity) moves its prediction
//! nearer.

use std::path::{Path, PathBuf};
use std::process::Command;

fn chi(args: &[&str]) -> String {
    chi_in(Path::new("."), args)
}

/// Runs `chi args` with `dir` as the working folder; its stdout.
fn chi_in(dir: &Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_chi"))
        .current_dir(dir)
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
        // the untrained reference row: the same architecture with a seeded run's initial
        // weights, the same for the same seed, other than the trained weights' numbers
        let untrained = |seed: &str, out: &Path| {
            let (d, o) = (data.to_str().unwrap(), out.to_str().unwrap());
            chi(&[
                "eval",
                "--checkpoint",
                c,
                "--untrained",
                seed,
                "--data",
                d,
                "--out",
                o,
            ]);
            let json: serde_json::Value =
                serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
            json["raw"].clone()
        };
        let trained: serde_json::Value =
            serde_json::from_slice(&std::fs::read(eval.join("eval.json")).unwrap()).unwrap();
        let first = untrained("3", &dir.path().join("untrained-a"));
        assert_eq!(
            first,
            untrained("3", &dir.path().join("untrained-b")),
            "{name}"
        );
        assert_ne!(first, trained["raw"], "{name}: --untrained ignored");
    }
}

/// `chi demo` ends with its model next to every shipped checkpoint and the constant-median
/// row, each on its own camera's render of the demo's test scene, and names the recordings
/// that show the attention maps (a 2-step micro model stands in for the demo's training).
#[test]
fn demo_compares_with_the_shipped_checkpoints() {
    let repo = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("demo.toml");
    std::fs::write(
        &config,
        r#"name = "demo-test"
[model]
preset = "micro"
[model.overrides]
image_size = [128, 128]
[data]
train = ["data/demo/fisheye-train"]
val = []
test = ["data/demo/fisheye-test"]
flip = false
color_jitter = 0.0
batch_size = 1
[optim]
lr_embed = 1e-4
lr_rest = 1e-4
[run]
steps = 2
checkpoint_every = 1
"#,
    )
    .unwrap();
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let out = chi_in(
        dir.path(),
        &[
            "--threads",
            "2",
            "demo",
            "--frames",
            "2",
            "--scene",
            &s(&repo.join("scenes/room-1.glb")),
            "--config",
            &s(&config),
            "--shipped",
            &s(&repo.join("experiments/stereo/checkpoints")),
        ],
    );
    let table: Vec<&str> = out.lines().filter(|l| l.starts_with("| ")).collect();
    let row = |model: &str| {
        table
            .iter()
            .find(|l| l.starts_with(&format!("| {model}")))
            .unwrap_or_else(|| panic!("no `{model}` row in\n{out}"))
            .to_string()
    };
    assert!(row("demo (just trained)").contains("data/demo/fisheye-test"));
    for name in ["p-leg-correlation", "mono-supervised"] {
        assert!(row(&format!("shipped {name}")).contains("pinhole"), "{out}");
    }
    assert!(
        row("shipped fisheye-p-leg-correlation").contains("equidistant"),
        "{out}"
    );
    // one constant row per test set: the demo's fisheye one and one per shipped camera
    let cameras: std::collections::BTreeSet<String> = shipped()
        .iter()
        .map(|c| std::fs::read_to_string(c.join("render-args")).unwrap())
        .collect();
    assert_eq!(
        table.iter().filter(|l| l.starts_with("| constant")).count(),
        1 + cameras.len(),
        "{out}"
    );
    // the stereo rows report their attention at the matches, the monocular one cannot
    assert!(
        !row("shipped p-leg-correlation").ends_with("| n/a |"),
        "{out}"
    );
    assert!(row("shipped mono-supervised").ends_with("| n/a |"), "{out}");
    let recordings: Vec<&str> = out
        .lines()
        .filter_map(|l| l.strip_prefix("attention maps and epipolar curves: rerun "))
        .collect();
    // the demo model's and every shipped stereo checkpoint's
    let stereo = shipped().iter().filter(|c| is_stereo(c)).count();
    assert_eq!(recordings.len(), 1 + stereo, "{out}");
    for rrd in recordings {
        assert!(dir.path().join(rrd).is_file(), "{rrd}");
    }
}

/// The median of a depth EXR written by `chi infer`.
fn median_depth(path: &Path) -> f32 {
    let (mut depth, _, _) = chi_dataset::read_exr(path).unwrap();
    depth.sort_by(f32::total_cmp);
    depth[depth.len() / 2]
}

/// Only the reference image changes: shifted left by `s` pixels (`right'(x) = right(x + s)`,
/// the last column repeated), so every match is `s` pixels further away and a model that reads
/// depth from the second view predicts nearer depth (`experiments/stereo/shift_check.py`).
#[test]
fn shifting_only_the_reference_image_moves_the_shipped_stereo_prediction_nearer() {
    let stereo: Vec<PathBuf> = shipped().into_iter().filter(|c| is_stereo(c)).collect();
    assert!(!stereo.is_empty());
    for checkpoint in stereo {
        let dir = tempfile::tempdir().unwrap();
        let data = held_out(&checkpoint, dir.path());
        let frame = data.join("frames/000000");
        let (right, w, h) = chi_dataset::read_png_rgb(&frame.join("right/rgb.png")).unwrap();
        let mut medians = Vec::new();
        for s in [0usize, 8, 16] {
            let shifted: Vec<u8> = (0..(w * h) as usize)
                .flat_map(|k| {
                    let (x, y) = (k % w as usize, k / w as usize);
                    let from = y * w as usize + (x + s).min(w as usize - 1);
                    right[3 * from..3 * from + 3].to_vec()
                })
                .collect();
            let png = dir.path().join(format!("right-{s}.png"));
            chi_dataset::write_png_rgb(&png, &shifted, w, h).unwrap();
            let depth = dir.path().join(format!("depth-{s}.exr"));
            let p = |p: &Path| p.to_str().unwrap().to_string();
            chi(&[
                "infer",
                "--checkpoint",
                &p(&checkpoint),
                "--left",
                &p(&frame.join("left/rgb.png")),
                "--right",
                &p(&png),
                "--rig",
                &p(&data),
                "--out",
                &p(&depth),
            ]);
            medians.push(median_depth(&depth));
        }
        let name = checkpoint.display();
        // the shipped correlation checkpoint on room-31 frame 0: 26 % nearer at 8 px, 41 % at
        // 16 px (docs/results.md); checkpoints without the match offset moved less than 0.2 %
        assert!(
            medians[1] < 0.97 * medians[0] && medians[2] < medians[1],
            "{name}: median depth at shifts 0, 8, 16 px: {medians:?}"
        );
    }
}

/// A correlation checkpoint sweeps the pair's rig: `chi infer` on a bare pair is refused,
/// naming `--rig`, and writes nothing.
#[test]
fn a_correlation_checkpoint_needs_the_pairs_rig() {
    let correlated: Vec<PathBuf> = shipped()
        .into_iter()
        .filter(|c| {
            let config: serde_json::Value =
                serde_json::from_slice(&std::fs::read(c.join("config.json")).unwrap()).unwrap();
            !config["correlation"].is_null()
        })
        .collect();
    assert!(
        !correlated.is_empty(),
        "a correlation checkpoint is shipped"
    );
    let dir = tempfile::tempdir().unwrap();
    let data = held_out(&correlated[0], dir.path());
    let frame = data.join("frames/000000");
    let depth = dir.path().join("depth.exr");
    let p = |p: &Path| p.to_str().unwrap().to_string();
    let out = Command::new(env!("CARGO_BIN_EXE_chi"))
        .args([
            "infer",
            "--checkpoint",
            &p(&correlated[0]),
            "--left",
            &p(&frame.join("left/rgb.png")),
            "--right",
            &p(&frame.join("right/rgb.png")),
            "--out",
            &p(&depth),
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success() && stderr.contains("--rig"),
        "{stderr}"
    );
    assert!(!depth.exists());
}
