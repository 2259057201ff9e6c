//! `chi demo`: the README's main job on the bundled default scenes: render a small fisheye
//! training set and a test set of another scene, train the `small` preset for a few minutes
//! (`experiments/demo-fisheye.toml`), evaluate it against the ground truth, and say where
//! everything is. Next to it, each shipped checkpoint is evaluated on the same two scenes
//! rendered with the camera it was trained for (its `render-args`), every test set beside the
//! constant-median reference row, and the attention maps are written for the Rerun viewer.

use std::path::{Path, PathBuf};

use anyhow::Context;
use chi_rerun::{QueryToken, RerunTarget};
use chi_scenegen::{SceneKind, SceneParams};
use chi_train::data::StereoData;
use chi_train::eval::{evaluate, evaluate_constant, median_depth, EvalConfig, EvalReport};
use clap::{Args, Parser};

use crate::device_args::DeviceArgs;
use crate::render_cmd::{self, defaults, CameraKind, PoseKind, RenderArgs, RigArgs, Size};
use crate::train_cmd;

/// Arguments of `chi demo`.
#[derive(Args)]
pub struct DemoArgs {
    /// Shipped scene for the training set.
    #[arg(long, default_value = "scenes/room-1.glb")]
    scene: PathBuf,
    /// Training configuration (its data paths must match the folders the demo renders).
    #[arg(long, default_value = "experiments/demo-fisheye.toml")]
    config: PathBuf,
    /// Output folder for the datasets and the generated test scene.
    #[arg(long, default_value = "data/demo")]
    out: PathBuf,
    /// Training frames (the test set has a quarter of them).
    #[arg(long, default_value_t = 32)]
    frames: usize,
    /// Also render a small pinhole dataset of the shipped scene.
    #[arg(long)]
    with_pinhole: bool,
    /// Shipped checkpoints to compare with: every sub-folder holding a checkpoint and its
    /// `render-args` (the `chi render` camera options of its training data).
    #[arg(long, default_value = "experiments/stereo/checkpoints")]
    shipped: PathBuf,
    #[command(flatten)]
    device: DeviceArgs,
}

fn render(
    scene: PathBuf,
    out: PathBuf,
    camera: CameraKind,
    size: Size,
    frames: usize,
    seed: u64,
) -> anyhow::Result<()> {
    render_cmd::run(RenderArgs {
        scene,
        rig: RigArgs {
            camera,
            size,
            fov: defaults::FOV_DEG,
            hfov: defaults::HFOV_DEG,
            intrinsics: None,
            distortion: None,
            xi: None,
            alpha: None,
            beta: None,
            baseline: defaults::BASELINE_M,
            toe_in: 0.0,
            roll: 0.0,
        },
        rig_file: None,
        frames,
        spp: defaults::SPP,
        seed,
        pose: PoseKind::Random,
        camera_node: None,
        look_at: None,
        waypoints: None,
        clearance: defaults::CLEARANCE_M,
        max_pitch: defaults::MAX_PITCH_DEG,
        max_roll: defaults::MAX_ROLL_DEG,
        sun_direction: None,
        look: Default::default(),
        shard: chi_render::job::Shard::ALL,
        flow: false,
        fps: None,
        out,
    })
}

/// Renders, trains, evaluates.
pub fn run(args: DemoArgs) -> anyhow::Result<()> {
    let test_scene = args.out.join("room-2.glb");
    if !test_scene.exists() {
        std::fs::create_dir_all(&args.out)?;
        chi_scenegen::write_glb(&SceneParams::new(SceneKind::Room, 2), &test_scene)?;
    }
    let fisheye = Size(128, 128);
    render(
        args.scene.clone(),
        args.out.join("fisheye-train"),
        CameraKind::Fisheye,
        fisheye,
        args.frames,
        7,
    )?;
    render(
        test_scene.clone(),
        args.out.join("fisheye-test"),
        CameraKind::Fisheye,
        fisheye,
        args.frames.div_ceil(4),
        8,
    )?;
    if args.with_pinhole {
        render(
            args.scene.clone(),
            args.out.join("pinhole"),
            CameraKind::Pinhole,
            Size(416, 128),
            args.frames,
            7,
        )?;
    }
    let cfg = chi_train::config::TrainConfig::load(&args.config)?;
    let resume = cfg.run_dir().join("last").is_dir();
    train_cmd::run(train_cmd::TrainArgs {
        config: Some(args.config.clone()),
        resume: resume.then(|| cfg.run_dir()),
        seed: None,
        rerun: RerunTarget::Save(None),
        device: args.device,
    })?;
    let checkpoint = cfg.run_dir().join("best");
    let eval_cfg = EvalConfig {
        device: args.device.open()?,
        ..EvalConfig::default()
    };
    let demo_test = args.out.join("fisheye-test");
    let mut rows = scored_set(
        &[("demo (just trained)".into(), checkpoint.clone())],
        &args.out.join("fisheye-train"),
        &demo_test,
        &eval_cfg,
    )?;
    let mut inspections = vec![inspect(&checkpoint, &demo_test)?];
    for (render_args, shipped) in shipped_checkpoints(&args.shipped)? {
        let dir = args.out.join("shipped").join(slug(&render_args));
        let train = dir.join("train");
        let test = dir.join("test");
        render_with(&args.scene, &train, &render_args, args.frames, 7)?;
        render_with(&test_scene, &test, &render_args, args.frames.div_ceil(4), 8)?;
        rows.extend(scored_set(&shipped, &train, &test, &eval_cfg)?);
        for (_, dir) in &shipped {
            let (cfg, _, _) = chi_model::checkpoint::load(dir, &candle_core::Device::Cpu)?;
            if cfg.stereo {
                inspections.push(inspect(dir, &test)?);
            }
        }
    }
    println!("\n{}", comparison_table(&rows));
    println!(
        "datasets in {}; checkpoint {}; metrics in <test set>/eval-<model>/eval.md; training curves in {}/recording.rrd",
        args.out.display(),
        checkpoint.display(),
        cfg.run_dir().display()
    );
    for rrd in inspections {
        println!(
            "attention maps and epipolar curves: rerun {}",
            rrd.display()
        );
    }
    Ok(())
}

/// One row of the comparison: a model (or the constant) on a test set.
struct Row {
    model: String,
    report: EvalReport,
}

/// Scores `checkpoints` and the constant-median row (the median depth of `train`) on `test`,
/// writing each checkpoint's report to `<test>/eval-<model>/`.
fn scored_set(
    checkpoints: &[(String, PathBuf)],
    train: &Path,
    test: &Path,
    cfg: &EvalConfig,
) -> anyhow::Result<Vec<Row>> {
    let test_data = StereoData::open(&[test.to_path_buf()])?;
    let mut rows = Vec::new();
    for (name, dir) in checkpoints {
        let (_, model, _) = chi_model::checkpoint::load(dir, &cfg.device)
            .with_context(|| format!("loading checkpoint {}", dir.display()))?;
        let bar = crate::progress::bar(&format!("eval {name}"));
        let report = evaluate(&model, &test_data, cfg, None, &bar)?;
        bar.finish_and_clear();
        report.write(&test.join(format!("eval-{}", slug(name))))?;
        rows.push(Row {
            model: name.clone(),
            report,
        });
    }
    let constant = median_depth(&StereoData::open(&[train.to_path_buf()])?, &cfg.device)?;
    let bar = crate::progress::bar("eval constant");
    let report = evaluate_constant(constant, &test_data, cfg, &bar)?;
    bar.finish_and_clear();
    rows.push(Row {
        model: format!("constant {constant:.2} m (training median)"),
        report,
    });
    Ok(rows)
}

/// The shipped checkpoints under `root`, grouped by their `render-args` (sorted by name);
/// none when `root` does not exist.
fn shipped_checkpoints(root: &Path) -> anyhow::Result<Vec<(String, Vec<(String, PathBuf)>)>> {
    if !root.is_dir() {
        println!(
            "no shipped checkpoints in {} (--shipped): comparing with none",
            root.display()
        );
        return Ok(Vec::new());
    }
    let mut dirs: Vec<PathBuf> = std::fs::read_dir(root)
        .with_context(|| format!("listing shipped checkpoints in {}", root.display()))?
        .map(|e| e.map(|e| e.path()))
        .collect::<Result<_, _>>()?;
    dirs.sort();
    let mut groups: Vec<(String, Vec<(String, PathBuf)>)> = Vec::new();
    for dir in dirs.into_iter().filter(|d| d.join("render-args").is_file()) {
        let args = std::fs::read_to_string(dir.join("render-args"))
            .with_context(|| format!("reading {}", dir.join("render-args").display()))?;
        let args = args.split_whitespace().collect::<Vec<_>>().join(" ");
        let name = format!(
            "shipped {}",
            dir.file_name().unwrap_or_default().to_string_lossy()
        );
        match groups.iter_mut().find(|(a, _)| *a == args) {
            Some((_, members)) => members.push((name, dir)),
            None => groups.push((args, vec![(name, dir)])),
        }
    }
    Ok(groups)
}

/// `chi render` parsed from a shipped checkpoint's camera options plus the demo's scene,
/// frames, seed and output folder.
#[derive(Parser)]
struct RenderLine {
    #[command(flatten)]
    args: RenderArgs,
}

fn render_with(
    scene: &Path,
    out: &Path,
    render_args: &str,
    frames: usize,
    seed: u64,
) -> anyhow::Result<()> {
    let fixed = [
        "render".to_string(),
        "--scene".into(),
        scene.display().to_string(),
        "--out".into(),
        out.display().to_string(),
        "--frames".into(),
        frames.to_string(),
        "--seed".into(),
        seed.to_string(),
    ];
    let words = fixed
        .into_iter()
        .chain(render_args.split_whitespace().map(String::from));
    let line = RenderLine::try_parse_from(words)
        .with_context(|| format!("the shipped render-args `{render_args}`"))?;
    render_cmd::run(line.args)
}

/// A folder name for `text`: letters, digits, `.` and `-` kept, runs of others as one `_`.
fn slug(text: &str) -> String {
    let mut out = String::new();
    for c in text.trim_start_matches("--").chars() {
        if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
            out.push(c);
        } else if !out.ends_with('_') {
            out.push('_');
        }
    }
    out.replace("_--", "_").trim_matches('_').to_string()
}

/// Writes `checkpoint`'s attention maps and curves for three queries across the middle token
/// row of frame 0 of `data` (`chi inspect`); returns the recording's path.
fn inspect(checkpoint: &Path, data: &Path) -> anyhow::Result<PathBuf> {
    let (cfg, _, _) = chi_model::checkpoint::load(checkpoint, &candle_core::Device::Cpu)
        .with_context(|| format!("loading checkpoint {}", checkpoint.display()))?;
    let (rows, cols) = cfg.train_grid();
    let rrd = data.join("inspect-0.rrd");
    crate::inspect_cmd::run(crate::inspect_cmd::InspectArgs {
        checkpoint: Some(checkpoint.to_path_buf()),
        preset: None,
        data: data.to_path_buf(),
        pair: Default::default(),
        frame: 0,
        queries: [1, 2, 3]
            .map(|i| QueryToken {
                row: rows / 2,
                col: i * cols / 4,
            })
            .to_vec(),
        rerun: RerunTarget::Save(Some(rrd.clone())),
    })?;
    Ok(rrd)
}

/// The comparison as a markdown table: depth metrics and, for stereo models, the last DCR
/// block's attention at the ground-truth match against its own position.
fn comparison_table(rows: &[Row]) -> String {
    let mut md = String::from(
        "| model | test set | camera | AbsRel | median-scaled AbsRel | δ < 1.25 | attention at match / own position |\n|---|---|---|---|---|---|---|\n",
    );
    for row in rows {
        let r = &row.report;
        let attention = r
            .correspondence
            .as_ref()
            .and_then(|c| c.blocks.last())
            .and_then(|b| b.matching.as_ref())
            .map_or_else(
                || "n/a".into(),
                |m| format!("{:.3} / {:.3}", m.at_match, m.at_own_position),
            );
        md += &format!(
            "| {} | {} | {} | {:.4} | {:.4} | {:.4} | {attention} |\n",
            row.model,
            r.datasets
                .iter()
                .map(|d| d.display().to_string())
                .collect::<Vec<_>>()
                .join(", "),
            r.camera,
            r.raw.abs_rel,
            r.median_scaled.abs_rel,
            r.raw.a1
        );
    }
    md
}
