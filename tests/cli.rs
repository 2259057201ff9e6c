//! End-to-end tests of the `chi` binary: help, errors, determinism, resume, shards and merge.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn chi(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_chi"))
        .args(args)
        .output()
        .expect("chi runs")
}

fn ok(args: &[&str]) -> String {
    let out = chi(args);
    assert!(
        out.status.success(),
        "chi {args:?} failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn fails(args: &[&str]) -> String {
    let out = chi(args);
    assert!(!out.status.success(), "chi {args:?} should fail");
    assert_ne!(
        out.status.code(),
        Some(101),
        "chi {args:?} panicked: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// All files under `dir` (relative path -> bytes), sorted.
fn tree(dir: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
            } else {
                out.push((
                    p.strip_prefix(dir).unwrap().to_path_buf(),
                    std::fs::read(&p).unwrap(),
                ));
            }
        }
    }
    out.sort();
    out
}

/// Asserts two trees are byte-identical, naming the first differing file.
fn assert_same_tree(a: &Path, b: &Path) {
    let (ta, tb) = (tree(a), tree(b));
    let names = |t: &[(PathBuf, Vec<u8>)]| t.iter().map(|(p, _)| p.clone()).collect::<Vec<_>>();
    assert_eq!(names(&ta), names(&tb), "file lists differ");
    for ((p, x), (_, y)) in ta.iter().zip(&tb) {
        assert!(
            x == y,
            "{} differs between {} and {}",
            p.display(),
            a.display(),
            b.display()
        );
    }
}

fn scene(dir: &Path) -> String {
    let path = dir.join("room.glb");
    ok(&[
        "scene",
        "gen",
        "--kind",
        "room",
        "--seed",
        "1",
        "--out",
        path.to_str().unwrap(),
    ]);
    path.to_str().unwrap().to_string()
}

/// `chi render` arguments: small fisheye defaults, each overridden by a flag in `extra` (the
/// camera's by `--rig`).
fn render(scene: &str, out: &Path, extra: &[&str]) -> Vec<String> {
    let defaults = [
        ("--camera", "fisheye"),
        ("--size", "48x48"),
        ("--frames", "4"),
        ("--spp", "2"),
        ("--seed", "3"),
    ];
    let mut args: Vec<String> = vec![
        "render".into(),
        "--scene".into(),
        scene.into(),
        "--out".into(),
        out.to_str().unwrap().into(),
    ];
    // a rig file gives the cameras
    let rig = extra.contains(&"--rig");
    for (flag, value) in defaults {
        if !extra.contains(&flag) && !(rig && ["--camera", "--size"].contains(&flag)) {
            args.extend([flag.to_string(), value.to_string()]);
        }
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    args
}

fn run_render(scene: &str, out: &Path, extra: &[&str]) -> String {
    let args = render(scene, out, extra);
    ok(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

/// A `chi render` that must fail (see [`fails`]): its stderr.
fn render_fails(scene: &str, out: &Path, extra: &[&str]) -> String {
    let args = render(scene, out, extra);
    fails(&args.iter().map(String::as_str).collect::<Vec<_>>())
}

#[test]
fn every_command_has_help() {
    for cmd in [
        &["--help"][..],
        &["render", "--help"],
        &["scene", "gen", "--help"],
        &["dataset", "merge", "--help"],
        &["dataset", "check", "--help"],
        &["dataset", "upgrade", "--help"],
        &["demo", "--help"],
        &["view", "--help"],
        &["inspect", "--help"],
        &["train", "--help"],
        &["eval", "--help"],
        &["focus", "--help"],
        &["infer", "--help"],
        &["model", "info", "--help"],
        &["bench", "render", "--help"],
    ] {
        let text = ok(cmd);
        assert!(text.contains("Usage"), "{cmd:?}: {text}");
    }
}

#[test]
fn model_info_lists_every_preset_for_an_unknown_one() {
    let err = fails(&["model", "info", "--preset", "small9"]);
    for name in chi_model::presets::PRESET_NAMES {
        assert!(err.contains(name), "{name} missing from: {err}");
    }
    let out = ok(&["model", "info", "--preset", "small8"]);
    assert!(out.contains("preset small8"), "{out}");
}

#[test]
fn focus_names_a_missing_checkpoint_and_a_zero_frame_count() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no-such-run");
    let err = fails(&[
        "focus",
        "--checkpoint",
        missing.to_str().unwrap(),
        "--data",
        "x",
    ]);
    assert!(err.contains("no-such-run"), "{err}");
    let err = fails(&["focus", "--checkpoint", "c", "--data", "d", "--frames", "0"]);
    assert!(err.contains("--frames"), "{err}");
}

#[test]
fn device_flag_names_an_unknown_device_and_a_cuda_device_this_build_lacks() {
    let err = fails(&[
        "eval",
        "--checkpoint",
        "c",
        "--data",
        "d",
        "--device",
        "tpu",
    ]);
    assert!(err.contains("unknown device `tpu`"), "{err}");
    if cfg!(feature = "cuda") {
        return;
    }
    let config = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../experiments/demo-fisheye.toml"
    );
    for cmd in [
        vec!["train", "--config", config, "--rerun", "off"],
        vec!["infer", "--checkpoint", "c", "--data", "d", "--out", "o"],
    ] {
        let mut args = cmd.clone();
        args.extend(["--device", "cuda:1"]);
        let err = fails(&args);
        assert!(
            err.contains("cuda:1") && err.contains("--features cuda"),
            "{cmd:?}: {err}"
        );
    }
}

#[test]
fn bad_input_gives_a_clear_error_and_no_panic() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let o = out.to_str().unwrap();
    let err = fails(&["render", "--scene", "nope.glb", "--out", o]);
    assert!(err.contains("nope.glb"), "{err}");
    let err = fails(&["render", "--scene", "x.glb", "--out", o, "--frobnicate"]);
    assert!(err.contains("--frobnicate"), "{err}");
    let err = fails(&["render", "--scene", "x.glb", "--out", o, "--size", "12by3"]);
    assert!(err.contains("WIDTHxHEIGHT"), "{err}");
    for (flag, value, says) in [
        ("--clearance", "-1", "at least 0 metres"),
        ("--max-pitch", "95", "[0, 90] degrees"),
        ("--max-roll", "-3", "[0, 180] degrees"),
        ("--sun-direction", "0,0,0", "non-zero"),
        ("--size", "100000x100000", "megapixels"),
    ] {
        let arg = format!("{flag}={value}");
        let err = fails(&["render", "--scene", "x.glb", "--out", o, &arg]);
        assert!(
            err.contains(flag) && err.contains(says),
            "{flag} {value}: {err}"
        );
    }
    let err = fails(&["render", "--scene", "x.glb", "--out", o, "--fov", "250"]);
    assert!(
        err.contains("250") && err.contains("field of view"),
        "{err}"
    );
    let assets = std::env::var_os("CHI_GLTF_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets/gltf")
        })
        .join("bad/IndexOutOfRange.gltf");
    if !assets.exists() {
        eprintln!(
            "SKIPPED the broken-glTF check: {} not found (set CHI_GLTF_ASSETS)",
            assets.display()
        );
    } else {
        let err = fails(&["render", "--scene", assets.to_str().unwrap(), "--out", o]);
        assert!(
            err.contains("IndexOutOfRange.gltf") && err.contains("out of range"),
            "{err}"
        );
    }
}

#[test]
fn same_seed_gives_the_same_bytes_and_a_rerun_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    run_render(&scene, &a, &[]);
    run_render(&scene, &b, &[]);
    assert_same_tree(&a, &b);
    let reference = tree(&a);
    assert!(reference
        .iter()
        .any(|(p, _)| p.ends_with("frames/000003/right/range.exr")));
    // A rerun renders nothing and changes nothing.
    let msg = run_render(&scene, &a, &[]);
    assert!(
        msg.contains("rendered 0 frames") && msg.contains("4 already done"),
        "{msg}"
    );
    assert_same_tree(&a, &b);
    // Other settings into the same folder are refused, naming the field.
    let err = render_fails(&scene, &a, &["--spp", "3"]);
    assert!(err.contains("render.spp"), "{err}");
    // A different seed gives different images.
    let c = dir.path().join("c");
    run_render(&scene, &c, &["--seed", "4"]);
    assert_ne!(tree(&c), reference);
}

#[test]
fn a_killed_run_leaves_no_partial_frame_and_resumes_to_the_same_bytes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let (full, killed) = (dir.path().join("full"), dir.path().join("killed"));
    let big = ["--frames", "24", "--size", "128x128", "--spp", "8"];
    run_render(&scene, &full, &big);
    let args = render(&scene, &killed, &big);
    let mut child = Command::new(env!("CARGO_BIN_EXE_chi"))
        .args(&args)
        .spawn()
        .unwrap();
    let first = killed.join("frames/000000");
    let start = std::time::Instant::now();
    while !first.exists() && start.elapsed().as_secs() < 120 {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    let published = std::fs::read_dir(killed.join("frames"))
        .unwrap()
        .filter(|e| {
            !e.as_ref()
                .unwrap()
                .file_name()
                .to_string_lossy()
                .starts_with('.')
        })
        .count();
    assert!(
        (1..24).contains(&published),
        "the kill must land mid-run ({published} of 24 frames published)"
    );
    // Every published frame folder is complete; unfinished work is only in hidden .partial folders.
    for entry in std::fs::read_dir(killed.join("frames")).unwrap() {
        let p = entry.unwrap().path();
        let name = p.file_name().unwrap().to_string_lossy().to_string();
        if name.starts_with('.') {
            continue;
        }
        for view in ["left", "right"] {
            for f in ["rgb.png", "range.exr", "mask.png"] {
                assert!(
                    p.join(view).join(f).is_file(),
                    "{} lacks {view}/{f}",
                    p.display()
                );
            }
        }
    }
    let resumed = run_render(&scene, &killed, &big);
    assert!(
        resumed.contains(&format!("{published} already done")),
        "{resumed}"
    );
    assert_same_tree(&full, &killed);
}

#[test]
fn shards_merge_into_the_unsharded_dataset() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let whole = dir.path().join("whole");
    run_render(&scene, &whole, &[]);
    let (s0, s1, merged) = (
        dir.path().join("s0"),
        dir.path().join("s1"),
        dir.path().join("merged"),
    );
    run_render(&scene, &s0, &["--shard", "0/2"]);
    let m = |p: &Path| p.to_str().unwrap().to_string();
    let err = fails(&["dataset", "merge", &m(&s0), "--out", &m(&merged)]);
    assert!(err.contains("frames are in no input"), "{err}");
    let err = fails(&["dataset", "check", &m(&s0)]);
    assert!(err.contains("000001") && err.contains("missing"), "{err}");
    let other = dir.path().join("other");
    run_render(&scene, &other, &["--shard", "1/2", "--seed", "9"]);
    let err = fails(&[
        "dataset",
        "merge",
        &m(&s0),
        &m(&other),
        "--out",
        &m(&merged),
    ]);
    assert!(
        err.contains("merge only the shards of one render") && !err.contains("delete"),
        "{err}"
    );
    run_render(&scene, &s1, &["--shard", "1/2"]);
    ok(&["dataset", "merge", &m(&s0), &m(&s1), "--out", &m(&merged)]);
    assert_same_tree(&whole, &merged);
    ok(&["dataset", "check", &m(&merged)]);
}

#[test]
fn a_second_render_into_the_same_folder_is_refused_and_the_dataset_stays_whole() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let out = dir.path().join("shared");
    let big = ["--frames", "24", "--size", "128x128", "--spp", "8"];
    let args = render(&scene, &out, &big);
    let mut first = Command::new(env!("CARGO_BIN_EXE_chi"))
        .args(&args)
        .spawn()
        .unwrap();
    let lock = out.join(".chi-writer.lock");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&lock).map_or(true, |s| s.is_empty())
        && start.elapsed().as_secs() < 120
    {
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    let second = chi(&args.iter().map(String::as_str).collect::<Vec<_>>());
    let still_running = first.try_wait().unwrap().is_none();
    let status = first.wait().unwrap();
    assert!(status.success(), "the first render must finish");
    assert!(
        still_running,
        "the second render must start while the first runs"
    );
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(
        !second.status.success(),
        "the second render must be refused"
    );
    assert!(
        err.contains(&format!("process {}", first.id())) && err.contains("another --out"),
        "{err}"
    );
    assert!(!lock.exists(), "the lock file goes with its writer");
    ok(&["dataset", "check", out.to_str().unwrap()]);
}

#[test]
fn resume_re_renders_a_frame_that_lost_a_file() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let (full, damaged) = (dir.path().join("full"), dir.path().join("damaged"));
    run_render(&scene, &full, &[]);
    run_render(&scene, &damaged, &[]);
    std::fs::remove_file(damaged.join("frames/000002/right/range.exr")).unwrap();
    let resumed = run_render(&scene, &damaged, &[]);
    assert!(
        resumed.contains("rendered 1 frames") && resumed.contains("3 already done"),
        "{resumed}"
    );
    assert_same_tree(&full, &damaged);
}

#[test]
fn resume_accepts_any_spelling_of_the_run_folder() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let data = dir.path().join("data");
    run_render(&scene, &data, &["--camera", "pinhole", "--size", "32x32"]);
    let config = dir.path().join("micro.toml");
    std::fs::write(
        &config,
        format!(
            "name = \"x\"\nseed = 1\n[model]\npreset = \"micro\"\n[data]\ntrain = [\"{}\"]\n\
             val = []\ntest = []\nflip = false\ncolor_jitter = 0.0\nbatch_size = 2\n[loss]\nsupervised = 1.0\n\
             [run]\nsteps = 2\ncheckpoint_every = 1\nruns_dir = \"runs\"\n",
            data.display()
        ),
    )
    .unwrap();
    let train = |extra: &[&str]| {
        let mut args = vec![
            "train",
            "--config",
            config.to_str().unwrap(),
            "--rerun",
            "off",
        ];
        args.extend(extra);
        Command::new(env!("CARGO_BIN_EXE_chi"))
            .args(&args)
            .current_dir(dir.path())
            .output()
            .unwrap()
    };
    assert!(train(&[]).status.success());
    let absolute = dir.path().join("runs/x");
    for spelling in ["./runs/x", "runs/x/", absolute.to_str().unwrap()] {
        let out = train(&["--resume", spelling]);
        assert!(
            out.status.success(),
            "--resume {spelling}: {}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let out = train(&["--resume", "runs/y"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("runs/y"), "{err}");
    // --seed trains a second seed into its own folder, which then resumes from its config
    assert!(train(&["--seed", "7"]).status.success());
    let copy = std::fs::read_to_string(dir.path().join("runs/x-seed7/config.toml")).unwrap();
    assert!(
        copy.contains("seed = 7") && copy.contains("name = \"x-seed7\""),
        "{copy}"
    );
    assert_ne!(
        std::fs::read(dir.path().join("runs/x-seed7/last/model.safetensors")).unwrap(),
        std::fs::read(dir.path().join("runs/x/last/model.safetensors")).unwrap()
    );
    let out = train(&["--seed", "7", "--resume", "runs/x-seed7"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    // A config error says its cause once.
    std::fs::write(&config, "name = \"x\"\n[data]\n").unwrap();
    let out = train(&[]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(err.matches("missing field").count(), 1, "{err}");
}

#[test]
fn fps_gives_every_frame_its_timestamp_and_must_be_positive() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let out = dir.path().join("seq");
    run_render(&scene, &out, &["--fps", "20"]);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(manifest["render"]["fps"], serde_json::json!(20.0));
    let times: Vec<f64> = manifest["frames"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| f["time"].as_f64().unwrap())
        .collect();
    assert_eq!(times, [0.0, 0.05, 0.1, 0.15]);
    for bad in ["0", "-5", "inf"] {
        let err = render_fails(&scene, &dir.path().join("bad"), &["--fps", bad]);
        assert!(
            err.contains("--fps") && err.contains("positive"),
            "{bad}: {err}"
        );
    }
}

#[test]
fn the_look_flags_change_the_colour_images_only_and_are_recorded() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    // a warm equirectangular sky, brighter above the horizon
    let env = dir.path().join("sky.exr");
    let (w, h) = (16u32, 8u32);
    let sky: Vec<f32> = (0..w * h)
        .flat_map(|k| {
            let up = if k / w < h / 2 { 1.5 } else { 0.3 };
            [up, 0.9 * up, 0.7 * up]
        })
        .collect();
    chi_dataset::write_exr_vectors(&env, &sky, &["R", "G", "B"], w, h).unwrap();
    let plain = dir.path().join("plain");
    run_render(&scene, &plain, &[]);
    let looked = dir.path().join("looked");
    let look = [
        "--materials",
        "pbr",
        "--environment",
        env.to_str().unwrap(),
        "--environment-strength",
        "0.8",
        "--sun-angle",
        "0.53",
        "--exposure",
        "0.5",
        "--vignetting",
        "1",
        "--read-noise",
        "0.01",
        "--shot-noise",
        "0.001",
    ];
    run_render(&scene, &looked, &look);
    // every ground-truth file is byte-identical; the colour images differ
    let (a, b) = (tree(&plain), tree(&looked));
    assert_eq!(a.len(), b.len());
    let mut colour = 0;
    for ((p, x), (_, y)) in a.iter().zip(&b) {
        let name = p.file_name().unwrap().to_str().unwrap();
        match name {
            "rgb.png" => {
                assert_ne!(x, y, "{} is unchanged", p.display());
                colour += 1;
            }
            "dataset.json" => {}
            _ => assert_eq!(x, y, "{} differs", p.display()),
        }
    }
    assert_eq!(colour, 8);
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(looked.join("dataset.json")).unwrap()).unwrap();
    let lighting = &manifest["render"]["lighting"];
    assert_eq!(lighting["materials"], "pbr");
    assert_eq!(lighting["sun_angle_deg"], 0.53);
    assert_eq!(lighting["environment"]["strength"], 0.8);
    assert_eq!(
        lighting["environment"]["sha256"].as_str().unwrap().len(),
        64
    );
    assert_eq!(manifest["render"]["sensor"]["vignetting"], 1.0);
    // the same look gives the same bytes in a fresh folder, and resumes the finished one
    let again = dir.path().join("again");
    run_render(&scene, &again, &look);
    assert_same_tree(&looked, &again);
    run_render(&scene, &looked, &look);
    assert_same_tree(&looked, &again);
    // --environment-strength scales a map: without one it is refused
    let err = render_fails(
        &scene,
        &dir.path().join("strength"),
        &["--environment-strength", "2"],
    );
    assert!(
        err.contains("--environment-strength needs --environment"),
        "{err}"
    );
    // a changed environment file is a different dataset: resume refuses, naming the field
    let mut brighter = sky.clone();
    brighter[0] = 9.0;
    chi_dataset::write_exr_vectors(&env, &brighter, &["R", "G", "B"], w, h).unwrap();
    let err = render_fails(&scene, &looked, &look);
    assert!(err.contains("lighting"), "{err}");
    // bad values and files are named
    for (flag, value, says) in [
        ("--sun-angle", "45", "--sun-angle"),
        ("--vignetting", "1.5", "--vignetting"),
        ("--read-noise", "-1", "--read-noise"),
        ("--environment", "/nonexistent/sky.exr", "sky.exr"),
    ] {
        let err = render_fails(&scene, &dir.path().join("bad"), &[flag, value]);
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
}

/// The repository's root (the bundled scenes and rig files are relative to it).
fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `chi render` of `scene` through the bundled rig file `rig` (`scenes/rigs/`), with
/// [`render`]'s defaults but the camera's; its stdout.
fn render_rig(scene: &str, rig: &str, out: &Path, extra: &[&str]) -> String {
    let file = repo().join("scenes/rigs").join(rig);
    let mut args = vec!["--rig", file.to_str().unwrap()];
    args.extend(extra);
    run_render(scene, out, &args)
}

#[test]
fn a_rig_file_renders_every_camera_with_its_calibration_checks_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    for (rig, cameras, pairs) in [
        ("trinocular.toml", vec!["left", "middle", "right"], 3),
        (
            "surround-view.toml",
            vec!["front", "right", "rear", "left"],
            4,
        ),
    ] {
        let out = dir.path().join(rig);
        render_rig(&scene, rig, &out, &[]);
        let ds = chi_dataset::Dataset::open(&out).unwrap();
        assert_eq!(ds.manifest.format_version, 2);
        for frame in &ds.manifest.frames {
            let mut views: Vec<_> = frame.views.keys().cloned().collect();
            let mut want: Vec<_> = cameras.iter().map(|c| c.to_string()).collect();
            views.sort();
            want.sort();
            assert_eq!(views, want, "{rig}");
            for c in &cameras {
                let data = ds.read_camera_view(frame, c).unwrap();
                assert!(
                    data.mask.iter().any(|&m| m > 0),
                    "{rig} {c}: nothing visible"
                );
            }
        }
        let cal: chi_dataset::Calibration =
            serde_json::from_slice(&std::fs::read(out.join("calibration.json")).unwrap()).unwrap();
        assert_eq!((cal.cameras.len(), cal.pairs.len()), (cameras.len(), pairs));
        // a listed pair's R, T are its cameras' relative pose (camera_to_rig of each)
        for p in &cal.pairs {
            let pose = |name: &str| {
                let c = cal.cameras.iter().find(|c| c.name == name).unwrap();
                chi_dataset::from_rows(&c.camera_to_rig)
            };
            let rel = pose(&p.reference).inverse() * pose(&p.master);
            for k in 0..3 {
                for j in 0..3 {
                    assert!((rel.col(j)[k] - p.r[k][j]).abs() < 1e-9, "{rig} {p:?}");
                }
                assert!((rel.w_axis[k] - p.t[k]).abs() < 1e-9, "{rig} {p:?}");
            }
        }
        ok(&["dataset", "check", out.to_str().unwrap()]);
        let again = render_rig(&scene, rig, &out, &[]);
        assert!(
            again.contains("rendered 0 frames") && again.contains("4 already done"),
            "{again}"
        );
    }
    // a file lost from a camera other than the default pair's is found and rendered again
    let out = dir.path().join("trinocular.toml");
    let lost = out.join("frames/000001/middle/rgb.png");
    std::fs::remove_file(&lost).unwrap();
    let err = fails(&["dataset", "check", out.to_str().unwrap()]);
    assert!(err.contains("000001") && err.contains("middle"), "{err}");
    let again = render_rig(&scene, "trinocular.toml", &out, &[]);
    assert!(
        again.contains("rendered 1 frames") && lost.is_file(),
        "{again}"
    );
}

#[test]
fn bad_rig_files_are_refused_naming_the_file_and_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o");
    let o = out.to_str().unwrap();
    let cam = r#"camera = { lens = { model = "pinhole" }, size = [64, 48], fov_deg = 90 }"#;
    for (name, text, says) in [
        ("typo.toml", format!("[[cameras]]\nname = \"a\"\n{cam}\npositon = [0, 0, 0]\n"), "positon"),
        (
            "unknown-pair.toml",
            format!(
                "[[cameras]]\nname = \"a\"\n{cam}\n[[cameras]]\nname = \"b\"\n{cam}\nposition = [0.1, 0, 0]\n\
                 [[pairs]]\nmaster = \"a\"\nreference = \"c\"\n"
            ),
            "\"c\"",
        ),
        (
            "no-pairs.toml",
            format!("[[cameras]]\nname = \"a\"\n{cam}\n[[cameras]]\nname = \"b\"\n{cam}\nposition = [0.1, 0, 0]\n"),
            "no pairs",
        ),
        (
            "no-fov.json",
            r#"{"cameras": [{"name": "a", "camera": {"lens": {"model": "equidistant"}, "size": [64, 64]}}]}"#
                .to_string(),
            "fov_deg",
        ),
        ("rig.yaml", "cameras: []".to_string(), ".toml or .json"),
        (
            "huge.toml",
            (0..3)
                .map(|k| {
                    format!(
                        "[[cameras]]\nname = \"c{k}\"\ncamera = {{ lens = {{ model = \"pinhole\" }}, \
                         size = [8192, 8192], fov_deg = 90 }}\nposition = [{k}, 0, 0]\n"
                    )
                })
                .chain(["[[pairs]]\nmaster = \"c0\"\nreference = \"c1\"\n".to_string()])
                .collect(),
            "3 views are 201 megapixels per frame",
        ),
    ] {
        let path = dir.path().join(name);
        std::fs::write(&path, text).unwrap();
        let p = path.to_str().unwrap();
        let err = fails(&["render", "--scene", "x.glb", "--rig", p, "--out", o]);
        assert!(err.contains(name) && err.contains(says), "{name}: {err}");
    }
    let missing = dir.path().join("missing.toml");
    let err = fails(&[
        "render",
        "--scene",
        "x.glb",
        "--rig",
        missing.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert!(err.contains("missing.toml"), "{err}");
    let file = repo().join("scenes/rigs/vertical.toml");
    let err = fails(&[
        "render",
        "--scene",
        "x.glb",
        "--rig",
        file.to_str().unwrap(),
        "--baseline",
        "0.3",
        "--out",
        o,
    ]);
    assert!(err.contains("--rig") && err.contains("--baseline"), "{err}");
}

#[test]
fn a_version_1_dataset_still_checks_and_its_render_command_resumes_it() {
    let dir = tempfile::tempdir().unwrap();
    let copy = dir.path().join("v1");
    std::fs::create_dir_all(copy.join("frames")).unwrap();
    let fixture = repo().join("tests/fixtures/v1-rotated-pinhole");
    for (path, bytes) in tree(&fixture) {
        let to = copy.join(path);
        std::fs::create_dir_all(to.parent().unwrap()).unwrap();
        std::fs::write(to, bytes).unwrap();
    }
    ok(&["dataset", "check", copy.to_str().unwrap()]);
    // the command that wrote it (run from the repository root, as the manifest's scene path
    // says) finds every frame done and leaves the files as they were
    let out = Command::new(env!("CARGO_BIN_EXE_chi"))
        .current_dir(repo())
        .args([
            "render",
            "--scene",
            "scenes/room-1.glb",
            "--camera",
            "pinhole",
            "--hfov",
            "80",
            "--size",
            "40x24",
            "--toe-in",
            "3",
            "--roll",
            "-2",
            "--baseline",
            "0.2",
            "--frames",
            "2",
            "--spp",
            "1",
            "--seed",
            "4",
            "--out",
            copy.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("rendered 0 frames") && stdout.contains("2 already done"),
        "{stdout}"
    );
    assert_same_tree(&fixture, &copy);
    // `chi dataset upgrade` rewrites the manifest and calibration as version 2, keeping the
    // old files; the dataset reads as before, and a second upgrade changes nothing
    let before = chi_dataset::Dataset::open(&copy).unwrap();
    let c = copy.to_str().unwrap();
    assert!(ok(&["dataset", "upgrade", c]).contains("version 2 now"));
    for name in ["dataset", "calibration"] {
        assert_eq!(
            std::fs::read(copy.join(format!("{name}.v1.json"))).unwrap(),
            std::fs::read(fixture.join(format!("{name}.json"))).unwrap()
        );
    }
    let manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(copy.join("dataset.json")).unwrap()).unwrap();
    assert_eq!(manifest["format_version"], 2);
    let after = chi_dataset::Dataset::open(&copy).unwrap();
    assert_eq!(after.manifest, before.manifest);
    assert_eq!(after.rig, before.rig);
    let cal: chi_dataset::Calibration =
        serde_json::from_slice(&std::fs::read(copy.join("calibration.json")).unwrap()).unwrap();
    assert_eq!(cal.cameras.len(), 2);
    ok(&["dataset", "check", c]);
    assert!(ok(&["dataset", "upgrade", c]).contains("already version 2"));
}

#[test]
fn eval_and_inspect_take_any_pair_of_a_rig_by_camera_name() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let data = dir.path().join("trinocular");
    let d = data.to_str().unwrap();
    render_rig(&scene, "trinocular.toml", &data, &[]);
    // the middle camera's own depth as predictions: exact for the pair middle/right, not for
    // the default pair left/right (whose master is the left camera)
    let predictions = dir.path().join("middle-depth");
    std::fs::create_dir_all(&predictions).unwrap();
    for id in ["000000", "000001", "000002", "000003"] {
        let depth = data.join("frames").join(id).join("middle/depth.exr");
        std::fs::copy(depth, predictions.join(format!("{id}.exr"))).unwrap();
    }
    let p = predictions.to_str().unwrap();
    let abs_rel = |out: &str, pair: &[&str]| {
        let out = dir.path().join(out);
        let mut args = vec![
            "eval",
            "--data",
            d,
            "--predictions",
            p,
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend(pair);
        let md = ok(&args);
        let report: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
        (
            report["raw"]["abs_rel"].as_f64().unwrap(),
            report["pair"].clone(),
            md,
        )
    };
    let (exact, pair, md) = abs_rel("e1", &["--master", "middle", "--reference", "right"]);
    assert_eq!(exact, 0.0);
    assert_eq!(
        pair,
        serde_json::json!({"master": "middle", "reference": "right"})
    );
    assert!(md.contains("pair middle/right"), "{md}");
    let (default, pair, _) = abs_rel("e2", &[]);
    assert!(default > 0.005, "{default}");
    assert_eq!(pair["master"], "left");
    // a camera the rig lacks, and a half-given pair, are refused
    let err = fails(&[
        "eval",
        "--data",
        d,
        "--predictions",
        p,
        "--master",
        "middle",
        "--reference",
        "top",
    ]);
    assert!(
        err.contains("\"top\"") && err.contains("left, middle, right"),
        "{err}"
    );
    let err = fails(&[
        "eval",
        "--data",
        d,
        "--predictions",
        p,
        "--master",
        "middle",
    ]);
    assert!(err.contains("--reference"), "{err}");
    let out = ok(&[
        "inspect",
        "--preset",
        "micro",
        "--data",
        d,
        "--master",
        "middle",
        "--reference",
        "left",
        "--queries",
        "2,3",
        "--rerun",
        "off",
    ]);
    assert!(out.contains("1 queries"), "{out}");
}

#[test]
fn a_pair_of_unlike_cameras_evaluates_and_a_pair_of_two_sizes_is_inspected_on_the_masters_grid() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let rig = dir.path().join("unlike.toml");
    std::fs::write(
        &rig,
        r#"
[[cameras]]
name = "left"
camera = { lens = { model = "pinhole" }, size = [64, 48], fov_deg = 90 }
position = [0.0, 0.0, 0.0]

[[cameras]]
name = "fisheye"
camera = { lens = { model = "equidistant" }, size = [64, 48], fov_deg = 190 }
position = [0.2, 0.0, 0.0]

[[cameras]]
name = "small"
camera = { lens = { model = "pinhole" }, size = [32, 24], fov_deg = 90 }
position = [0.0, -0.2, 0.0]

[[pairs]]
master = "left"
reference = "fisheye"
"#,
    )
    .unwrap();
    let data = dir.path().join("unlike");
    let d = data.to_str().unwrap();
    render_rig(&scene, rig.to_str().unwrap(), &data, &["--frames", "2"]);
    // the master's own depth as predictions: exact on the unlike pair
    let predictions = dir.path().join("left-depth");
    std::fs::create_dir_all(&predictions).unwrap();
    for id in ["000000", "000001"] {
        let depth = data.join("frames").join(id).join("left/depth.exr");
        std::fs::copy(depth, predictions.join(format!("{id}.exr"))).unwrap();
    }
    let out = dir.path().join("eval");
    ok(&[
        "eval",
        "--data",
        d,
        "--predictions",
        predictions.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let report: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
    assert_eq!(report["raw"]["abs_rel"].as_f64().unwrap(), 0.0);
    assert_eq!(report["pair"]["reference"], "fisheye");
    let inspect = |reference: &str| {
        vec![
            "inspect",
            "--preset",
            "micro",
            "--data",
            d,
            "--master",
            "left",
            "--reference",
            reference,
            "--queries",
            "1,2",
            "--rerun",
            "off",
        ]
        .into_iter()
        .map(String::from)
        .collect::<Vec<_>>()
    };
    let args = inspect("fisheye");
    let out = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("1 queries"), "{out}");
    // a 32x24 reference of a 64x48 master: resampled onto the master's grid
    let args = inspect("small");
    let out = ok(&args.iter().map(String::as_str).collect::<Vec<_>>());
    assert!(out.contains("1 queries"), "{out}");
}

#[test]
fn a_rig_render_is_deterministic_and_its_shards_merge_into_it() {
    let dir = tempfile::tempdir().unwrap();
    let scene = scene(dir.path());
    let render = |out: &Path, extra: &[&str]| {
        let mut args = vec!["--frames", "3"];
        args.extend(extra);
        render_rig(&scene, "dual-fisheye.toml", out, &args);
    };
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    render(&a, &[]);
    render(&b, &[]);
    assert_same_tree(&a, &b);
    let (s0, s1, merged) = (
        dir.path().join("s0"),
        dir.path().join("s1"),
        dir.path().join("merged"),
    );
    render(&s0, &["--shard", "0/2"]);
    render(&s1, &["--shard", "1/2"]);
    let m = |p: &Path| p.to_str().unwrap().to_string();
    ok(&["dataset", "merge", &m(&s0), &m(&s1), "--out", &m(&merged)]);
    assert_same_tree(&a, &merged);
    ok(&["dataset", "check", &m(&merged)]);
}
