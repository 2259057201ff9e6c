//! Records into memory and checks the entity paths, archetypes, shapes and value ranges that
//! `log_dataset`, `log_inspection` and the save target promise, on tiny rendered datasets.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use chi_dataset::Dataset;
use chi_geometry::{Camera, Orientation, Rig, RigCamera, RigPair, StereoRig};
use chi_render::job::{RenderJob, Shard};
use chi_render::poses::PoseSource;
use chi_render::{Lighting, Sampling};
use chi_rerun::rerun::components::{
    Colormap, DepthMeter, DrawOrder, ImageBuffer, ImageFormat, LineStrip2D, LineStrip3D,
    Position2D, Position3D, Resolution, Translation3D, TriangleIndices, ViewCoordinates,
};
use chi_rerun::rerun::log::{Chunk, LogMsg};
use chi_rerun::rerun::{
    self, Component, ComponentDescriptor, RecordingStream, RecordingStreamBuilder, StoreKind,
};
use chi_rerun::{log_dataset, log_inspection, DatasetLogOptions, QueryToken, RerunTarget};
use chi_train::inspect::{inspect_frame, load_model, ModelSource};

fn scene() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scenes/room-1.glb")
}

/// Renders a 2-frame stereo dataset of the shipped room scene.
fn render(dir: &Path, camera: Camera) -> Dataset {
    render_rig(dir, Rig::from_stereo(&StereoRig::new(camera, 0.12)))
}

/// Renders a 2-frame dataset of the shipped room scene through `rig`.
fn render_rig(dir: &Path, rig: Rig) -> Dataset {
    let job = RenderJob {
        scene: scene(),
        rig,
        frames: 2,
        sampling: Sampling { spp: 1, seed: 3 },
        lighting: Lighting::default(),
        sensor: Default::default(),
        poses: PoseSource::Random {
            clearance: 0.3,
            max_pitch_deg: 10.0,
            max_roll_deg: 0.0,
        },
        out: dir.to_path_buf(),
        shard: Shard::ALL,
        flow: true,
        fps: None,
    };
    chi_render::job::run(&job, &indicatif::ProgressBar::hidden()).expect("render");
    Dataset::open(dir).expect("open")
}

/// Everything `f` logs to the recording store (blueprint messages left out), as chunks.
fn record(f: impl FnOnce(&RecordingStream)) -> Logged {
    let (rec, storage) = RecordingStreamBuilder::new("chi-test")
        .memory()
        .expect("memory sink");
    f(&rec);
    rec.flush_blocking().expect("flush");
    let msgs = storage.take();
    let blueprint = msgs
        .iter()
        .any(|m| matches!(m, LogMsg::ArrowMsg(id, _) if id.kind() == StoreKind::Blueprint));
    let chunks = msgs
        .iter()
        .filter_map(|m| match m {
            LogMsg::ArrowMsg(id, msg) if id.kind() == StoreKind::Recording => {
                Some(Chunk::from_arrow_msg(msg).expect("chunk"))
            }
            _ => None,
        })
        .collect();
    Logged { chunks, blueprint }
}

struct Logged {
    chunks: Vec<Chunk>,
    blueprint: bool,
}

impl Logged {
    fn at<'a>(&'a self, path: &'a str) -> impl Iterator<Item = &'a Chunk> + 'a {
        self.chunks
            .iter()
            .filter(move |c| c.entity_path().to_string() == format!("/{path}"))
    }

    fn paths(&self) -> BTreeSet<String> {
        self.chunks
            .iter()
            .map(|c| c.entity_path().to_string())
            .collect()
    }

    /// Archetype names logged at `path`.
    fn archetypes(&self, path: &str) -> BTreeSet<String> {
        self.at(path)
            .flat_map(|c| {
                c.components()
                    .component_descriptors()
                    .filter_map(|d| d.archetype.as_ref().map(|a| a.short_name().to_string()))
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// Every logged batch of component `d` at `path`, in log order.
    fn batches<C: Component>(&self, path: &str, d: ComponentDescriptor) -> Vec<Vec<C>> {
        self.at(path)
            .flat_map(|c| {
                c.iter_component::<C>(d.component)
                    .map(|b| b.to_vec())
                    .collect::<Vec<_>>()
            })
            .collect()
    }

    /// Whether the chunks at `path` are static and/or on the frame timeline.
    fn timed(&self, path: &str) -> (bool, bool) {
        let chunks: Vec<&Chunk> = self.at(path).collect();
        (
            chunks.iter().any(|c| c.is_static()),
            chunks
                .iter()
                .any(|c| c.timelines().keys().any(|t| t.as_str() == "frame")),
        )
    }
}

fn format_of(logged: &Logged, path: &str, d: ComponentDescriptor) -> rerun::datatypes::ImageFormat {
    let formats = logged.batches::<ImageFormat>(path, d);
    assert_eq!(formats.len(), 2, "{path}: one image per frame");
    formats[0][0].0
}

#[test]
fn fisheye_dataset_logs_images_depth_points_lens_and_scene() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = render(
        &tmp.path().join("fe"),
        Camera::equidistant_fov(32, 32, 190.0).unwrap(),
    );
    let opts = DatasetLogOptions {
        point_stride: 2,
        scene: Some(scene()),
        ..Default::default()
    };
    let logged = record(|rec| assert_eq!(log_dataset(rec, &ds, &opts).unwrap(), 2));
    assert!(logged.blueprint, "a blueprint is sent");
    assert_eq!(
        logged.batches::<ViewCoordinates>("world", rerun::ViewCoordinates::descriptor_xyz()),
        vec![vec![rerun::components::ViewCoordinates::RIGHT_HAND_Y_UP]]
    );
    for v in chi_geometry::View::BOTH {
        let view = v.name();
        let cam = format!("world/{view}");
        assert!(logged.archetypes(&cam).contains("Transform3D"));
        assert_eq!(logged.timed(&cam), (false, true));
        let translations =
            logged.batches::<Translation3D>(&cam, rerun::Transform3D::descriptor_translation());
        for (frame, t) in ds.manifest.frames.iter().zip(&translations) {
            let m = frame.views[view].camera_to_world;
            let want = [m[0][3], m[1][3], m[2][3]];
            assert!(
                (0..3).all(|k| (t[0].0 .0[k] as f64 - want[k]).abs() < 1e-5),
                "{cam}: {:?} vs {want:?}",
                t[0]
            );
        }
        let rgb = format!("{cam}/image/rgb");
        let f = format_of(&logged, &rgb, rerun::Image::descriptor_format());
        assert_eq!(
            (f.width, f.height, f.color_model),
            (32, 32, Some(rerun::datatypes::ColorModel::RGB))
        );
        let depth = format!("{cam}/image/depth");
        let f = format_of(&logged, &depth, rerun::DepthImage::descriptor_format());
        assert_eq!(
            (f.width, f.height, f.channel_datatype),
            (32, 32, Some(rerun::datatypes::ChannelDatatype::F32))
        );
        assert_eq!(
            logged.batches::<DepthMeter>(&depth, rerun::DepthImage::descriptor_meter())[0][0]
                .0
                 .0,
            1.0
        );
        assert_eq!(
            logged.batches::<Colormap>(&depth, rerun::DepthImage::descriptor_colormap())[0][0],
            Colormap::Turbo
        );
        // The depth buffer is the range file, bit for bit (fisheye: range, not z-depth).
        let data = ds.read_view(&ds.manifest.frames[0], v).unwrap();
        let buffer =
            &logged.batches::<ImageBuffer>(&depth, rerun::DepthImage::descriptor_buffer())[0][0];
        let range: Vec<u8> = data.range.iter().flat_map(|v| v.to_le_bytes()).collect();
        let bytes: &[u8] = &buffer.0;
        assert_eq!(bytes, range.as_slice());
        let f = format_of(
            &logged,
            &format!("{cam}/image/mask"),
            rerun::Image::descriptor_format(),
        );
        assert_eq!(
            (f.width, f.height, f.color_model),
            (32, 32, Some(rerun::datatypes::ColorModel::L))
        );
        // The room marks its furniture: the foreground mask is foreground.png, bit for bit.
        let fg = format!("{cam}/image/foreground");
        let buffer = &logged.batches::<ImageBuffer>(&fg, rerun::Image::descriptor_buffer())[0][0];
        let bytes: &[u8] = &buffer.0;
        assert_eq!(bytes, data.foreground.as_deref().expect("foreground.png"));
        // Labels: the instance image is instance.png (16-bit, little-endian) with its legend,
        // one box per visible instance, the class image class.png, and the normals as a colour
        // image.
        let labels = ds
            .read_labels(&ds.manifest.frames[0], v)
            .unwrap()
            .expect("labels");
        let inst = format!("{cam}/image/instance");
        let archetypes = logged.archetypes(&inst);
        assert!(
            archetypes.contains("SegmentationImage") && archetypes.contains("AnnotationContext"),
            "{archetypes:?}"
        );
        let buffer = &logged
            .batches::<ImageBuffer>(&inst, rerun::SegmentationImage::descriptor_buffer())[0][0];
        let ids: Vec<u8> = labels
            .instance
            .as_ref()
            .unwrap()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bytes: &[u8] = &buffer.0;
        assert_eq!(bytes, ids.as_slice());
        let boxes = logged.batches::<rerun::components::HalfSize2D>(
            &format!("{inst}/boxes"),
            rerun::Boxes2D::descriptor_half_sizes(),
        );
        assert_eq!(boxes[0].len(), labels.boxes.len());
        assert!(logged
            .archetypes(&format!("{cam}/image/normal"))
            .contains("Image"));
        let class = format!("{cam}/image/class");
        let buffer = &logged
            .batches::<ImageBuffer>(&class, rerun::SegmentationImage::descriptor_buffer())[0][0];
        let ids: Vec<u8> = labels
            .class
            .as_ref()
            .expect("the room labels its classes")
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bytes: &[u8] = &buffer.0;
        assert_eq!(bytes, ids.as_slice());
        // flow.exr as the colour-wheel picture, black where flow_valid.png is 0
        let flow = labels.flow.as_ref().expect("rendered with flow");
        let picture = &logged.batches::<ImageBuffer>(
            &format!("{cam}/image/flow"),
            rerun::Image::descriptor_buffer(),
        )[0][0];
        let bytes: &[u8] = &picture.0;
        assert_eq!(bytes.len(), 3 * flow.visible.len());
        assert!(flow
            .visible
            .iter()
            .enumerate()
            .all(|(k, &v)| v == 255 || bytes[3 * k..3 * k + 3] == [0, 0, 0]));
        // Back-projected points: camera frame, at most the largest range away, some behind the
        // image plane (FOV 190 deg sees beyond 90 deg only at the rim, so just check they exist).
        let points = logged.batches::<Position3D>(
            &format!("{cam}/points"),
            rerun::Points3D::descriptor_positions(),
        );
        let max_range = data.range.iter().copied().fold(0.0f32, f32::max);
        assert_eq!(points.len(), 2);
        assert!(
            points[0].len() > 20 && points[0].len() <= 256,
            "{} points",
            points[0].len()
        );
        for p in &points[0] {
            let r = (p.0 .0[0].powi(2) + p.0 .0[1].powi(2) + p.0 .0[2].powi(2)).sqrt();
            assert!(r > 0.0 && r <= max_range * 1.0001, "{r}");
        }
        let lens = format!("{cam}/lens");
        assert_eq!(logged.timed(&lens), (true, false));
        let strips = logged.batches::<LineStrip3D>(&lens, rerun::LineStrips3D::descriptor_strips());
        assert_eq!(
            strips[0].len(),
            1 + 1 + 8 + 1,
            "rim, 90 deg circle, 8 rays, axis"
        );
        assert!(
            logged.archetypes(&format!("{cam}/image")).is_empty(),
            "no Pinhole for a fisheye"
        );
    }
    let tris = logged
        .batches::<TriangleIndices>("world/scene", rerun::Mesh3D::descriptor_triangle_indices());
    assert_eq!(tris[0].len(), ds.manifest.scene.triangles);
}

#[test]
fn pinhole_dataset_logs_a_pinhole_with_opencv_axes_and_z_depth() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = render(
        &tmp.path().join("ph"),
        Camera::pinhole_hfov(48, 32, 90.0).unwrap(),
    );
    let logged = record(|rec| {
        assert_eq!(
            log_dataset(rec, &ds, &DatasetLogOptions::default()).unwrap(),
            2
        )
    });
    let k = ds.rig.camera.intrinsics;
    for view in ["left", "right"] {
        let image = format!("world/{view}/image");
        assert_eq!(
            logged.archetypes(&image),
            BTreeSet::from(["Pinhole".to_string()])
        );
        assert_eq!(logged.timed(&image), (true, false));
        let res = logged.batches::<Resolution>(&image, rerun::Pinhole::descriptor_resolution());
        assert_eq!(res[0][0].0 .0, [48.0, 32.0]);
        let xyz =
            logged.batches::<ViewCoordinates>(&image, rerun::Pinhole::descriptor_camera_xyz());
        assert_eq!(xyz[0][0], ViewCoordinates::RDF);
        let proj = logged.batches::<rerun::components::PinholeProjection>(
            &image,
            rerun::Pinhole::descriptor_image_from_camera(),
        );
        let m = proj[0][0].0 .0; // column-major
        assert_eq!(
            [m[0], m[4], m[6], m[7]],
            [
                k.fx as f32,
                k.fy as f32,
                (k.cx + 0.5) as f32,
                (k.cy + 0.5) as f32
            ]
        );
        let depth = format!("{image}/depth");
        let data = ds
            .read_view(
                &ds.manifest.frames[1],
                if view == "left" {
                    chi_geometry::View::Master
                } else {
                    chi_geometry::View::Reference
                },
            )
            .unwrap();
        let buffer =
            &logged.batches::<ImageBuffer>(&depth, rerun::DepthImage::descriptor_buffer())[1][0];
        let z: Vec<u8> = data
            .depth
            .unwrap()
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let bytes: &[u8] = &buffer.0;
        assert_eq!(bytes, z.as_slice(), "pinhole depth is z-depth");
        assert!(
            !logged.paths().contains(&format!("/world/{view}/points")),
            "no points for pinhole views"
        );
    }
    let err = record(|rec| {
        let opts = DatasetLogOptions {
            frames: Some(vec![7]),
            ..Default::default()
        };
        let e = log_dataset(rec, &ds, &opts).unwrap_err().to_string();
        assert!(e.contains("no frame 7") && e.contains("ph"), "{e}");
    });
    assert!(
        err.paths().iter().all(|p| !p.starts_with("/world")),
        "nothing logged before the error"
    );
}

#[test]
fn attention_maps_queries_and_curves_are_logged_on_the_right_images() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = render(
        &tmp.path().join("fe"),
        Camera::equidistant_fov(32, 32, 190.0).unwrap(),
    );
    let (cfg, model) = load_model(&ModelSource::Preset("micro".into())).unwrap();
    assert_eq!(cfg.patch_size(), 8, "micro: 4x4 tokens on 32x32");
    let queries: Vec<QueryToken> = ["1,2", "2,1"].iter().map(|q| q.parse().unwrap()).collect();
    let tokens: Vec<(usize, usize)> = queries.iter().map(|q| (q.row, q.col)).collect();
    let logged = record(|rec| {
        let inspection = inspect_frame(&model, &ds, 1, &tokens).unwrap();
        assert_eq!(inspection.intro.grid, (4, 4));
        log_inspection(rec, &cfg, &ds, &inspection).unwrap();
    });
    assert!(logged.blueprint);
    let marks = logged.batches::<Position2D>(
        "world/left/image/queries",
        rerun::Points2D::descriptor_positions(),
    );
    let marks: Vec<Vec<[f32; 2]>> = marks
        .iter()
        .map(|b| b.iter().map(|p| p.0 .0).collect())
        .collect();
    assert_eq!(
        marks,
        vec![vec![[20.0, 12.0], [12.0, 20.0]]],
        "patch centres"
    );
    for q in ["q1_2", "q2_1"] {
        let base = format!("world/right/image/attention/{q}/dcr0");
        let mut names = vec!["positional".to_string()];
        for m in 0..cfg.polarized.modes {
            names.extend([format!("content/mode{m}"), format!("combined/mode{m}")]);
        }
        for name in names {
            let path = format!("{base}/{name}");
            let f = logged.batches::<ImageFormat>(&path, rerun::Image::descriptor_format());
            assert_eq!(
                (f[0][0].0.width, f[0][0].0.height, f[0][0].0.color_model),
                (32, 32, Some(rerun::datatypes::ColorModel::RGBA)),
                "{path}"
            );
            let rgba =
                &logged.batches::<ImageBuffer>(&path, rerun::Image::descriptor_buffer())[0][0];
            let rgba: &[u8] = &rgba.0;
            let alpha: Vec<u8> = rgba.iter().skip(3).step_by(4).copied().collect();
            assert_eq!(alpha.len(), 32 * 32);
            assert_eq!(
                *alpha.iter().max().unwrap(),
                200,
                "{path}: normalised to its maximum"
            );
            assert_eq!(
                logged.batches::<DrawOrder>(&path, rerun::Image::descriptor_draw_order())[0][0]
                    .0
                     .0,
                0.0
            );
        }
        let in_image = |s: &LineStrip2D| {
            s.0.iter()
                .all(|p| (0.0..=32.0).contains(&p.x()) && (0.0..=32.0).contains(&p.y()))
        };
        let learned = logged.batches::<LineStrip2D>(
            &format!("world/right/image/epipolar/{q}/learned/dcr0"),
            rerun::LineStrips2D::descriptor_strips(),
        );
        assert!(learned[0].iter().all(in_image));
        if cfg.gpca.score == chi_model::config::ScoreForm::Quadratic {
            assert!(!learned[0].is_empty());
            // A fresh model's curve is q = 1 + dy^2: its valley is the query's row.
            let row_y = if q == "q1_2" { 12.0 } else { 20.0 };
            assert!(
                learned[0]
                    .iter()
                    .all(|s| s.0.iter().all(|p| (p.y() - row_y).abs() < 1e-4)),
                "{learned:?}"
            );
        }
        let analytic = logged.batches::<LineStrip2D>(
            &format!("world/right/image/epipolar/{q}/analytic"),
            rerun::LineStrips2D::descriptor_strips(),
        );
        assert!(
            !analytic[0].is_empty() && analytic[0].iter().all(|s| s.0.len() > 1 && in_image(s))
        );
    }
    // the calibrated curves: on a vertical pair (reference below the master) the analytic
    // curves are columns, and the valley the calibrated coefficients draw is the query's column
    // (the learned ones, fresh, are still the row)
    let vertical = render_rig(
        &tmp.path().join("vertical"),
        Rig::from_stereo(&StereoRig {
            direction: glam::DVec3::Y,
            ..StereoRig::new(Camera::pinhole_hfov(32, 32, 90.0).unwrap(), 0.12)
        }),
    );
    let logged = record(|rec| {
        let inspection = inspect_frame(&model, &vertical, 0, &tokens).unwrap();
        assert!(inspection.calibrated.iter().all(Option::is_some));
        log_inspection(rec, &cfg, &vertical, &inspection).unwrap();
    });
    for (q, column_x) in [("q1_2", 20.0), ("q2_1", 12.0)] {
        let calibrated = logged.batches::<LineStrip2D>(
            &format!("world/right/image/epipolar/{q}/calibrated"),
            rerun::LineStrips2D::descriptor_strips(),
        );
        let points: Vec<[f32; 2]> = calibrated[0]
            .iter()
            .flat_map(|s| s.0.iter().map(|p| p.0))
            .collect();
        assert!(points.len() > 4, "{q}: {calibrated:?}");
        assert!(
            points.iter().all(|p| (p[0] - column_x).abs() < 1e-3),
            "{q}: the calibrated valley is the column x = {column_x}: {points:?}"
        );
        // and it spans the image's rows
        let (lo, hi) = points.iter().fold((f32::MAX, f32::MIN), |(lo, hi), p| {
            (lo.min(p[1]), hi.max(p[1]))
        });
        assert!(lo < 5.0 && hi > 27.0, "{q}: rows {lo}..{hi}");
    }
    // a model whose curves start as one-sided bowls (calibrated_segment): its calibrated curve
    // is drawn as the bowl's rim q = 1, a thin band around the query's analytic segment (on a
    // rectified pair: the row, from the query leftwards to the near limit)
    let rectified = render(
        &tmp.path().join("rectified"),
        Camera::pinhole_hfov(32, 32, 90.0).unwrap(),
    );
    for score in [
        chi_model::config::ScoreForm::Conic,
        chi_model::config::ScoreForm::Quadratic,
    ] {
        let mut bowls = cfg.clone();
        bowls.gpca.score = score;
        bowls.gpca.init = chi_model::config::GpcaInit::CalibratedSegment;
        bowls.gpca.learn_constant = true;
        let (bowl_model, _) =
            chi_model::ChiTransformer::fresh(&bowls, &candle_core::Device::Cpu).unwrap();
        let logged = record(|rec| {
            let inspection = inspect_frame(&bowl_model, &rectified, 0, &[(1, 2)]).unwrap();
            log_inspection(rec, &bowls, &rectified, &inspection).unwrap();
        });
        let rim = logged.batches::<LineStrip2D>(
            "world/right/image/epipolar/q1_2/calibrated",
            rerun::LineStrips2D::descriptor_strips(),
        );
        let points: Vec<[f32; 2]> = rim[0]
            .iter()
            .flat_map(|s| s.0.iter().map(|p| p.0))
            .collect();
        assert!(points.len() > 4, "{score:?}: {rim:?}");
        // query (1, 2): pixel (20, 12); the rim stays within a patch (8 px) of the row and does
        // not reach more than a patch right of the query (beyond the point at infinity)
        assert!(
            points
                .iter()
                .all(|p| (p[1] - 12.0).abs() < 8.0 && p[0] < 28.0),
            "{score:?}: {points:?}"
        );
        assert!(
            points.iter().any(|p| p[0] < 12.0),
            "{score:?}: the rim reaches along the segment: {points:?}"
        );
    }
    let e = record(|_rec| {
        let e = inspect_frame(&model, &ds, 0, &[(4, 0)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("(4,0)") && e.contains("4x4"), "{e}");
        let e = inspect_frame(&model, &ds, 99, &[(0, 0)])
            .unwrap_err()
            .to_string();
        assert!(e.contains("no frame 99"), "{e}");
    });
    assert!(
        e.paths().iter().all(|p| !p.starts_with("/world")),
        "nothing logged before the error"
    );
}

#[test]
fn save_writes_the_rrd_under_a_temporary_name_then_renames_it() {
    let tmp = tempfile::tempdir().unwrap();
    let ds = render(
        &tmp.path().join("fe"),
        Camera::equidistant_fov(32, 32, 190.0).unwrap(),
    );
    let path = tmp.path().join("out/rec.rrd");
    let recording = RerunTarget::Save(Some(path.clone()))
        .open("chi-test", Path::new("unused.rrd"))
        .unwrap();
    assert_eq!(recording.path(), Some(path.as_path()));
    log_dataset(&recording.stream, &ds, &DatasetLogOptions::default()).unwrap();
    assert!(!path.exists(), "only the .tmp file exists while recording");
    assert_eq!(recording.finish().unwrap(), Some(path.clone()));
    assert!(!tmp.path().join("out/rec.rrd.tmp").exists());
    let bytes = std::fs::read(&path).unwrap();
    assert!(bytes.len() > 32 * 32 * 3 * 4, "{} bytes", bytes.len());
    // With the matching viewer installed (`pip install rerun-sdk==0.36.3`), it must accept the file.
    match std::env::var_os("CHI_RERUN_CLI") {
        Some(cli) => {
            let out = std::process::Command::new(cli)
                .args(["rrd", "verify"])
                .arg(&path)
                .output()
                .expect("rerun runs");
            assert!(
                out.status.success(),
                "rerun rrd verify: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        None => eprintln!("CHI_RERUN_CLI not set: skipping `rerun rrd verify`"),
    }
    // Off logs nothing and writes nothing.
    let off = RerunTarget::Off
        .open("chi-test", &tmp.path().join("off.rrd"))
        .unwrap();
    log_dataset(&off.stream, &ds, &DatasetLogOptions::default()).unwrap();
    assert_eq!(off.finish().unwrap(), None);
    assert!(!tmp.path().join("off.rrd").exists());
}

#[test]
fn a_rig_of_many_cameras_logs_each_camera_and_the_rig_frame_with_its_pairs() {
    let tmp = tempfile::tempdir().unwrap();
    let pinhole = Camera::pinhole_hfov(32, 24, 80.0).unwrap();
    let fisheye = Camera::equidistant_fov(32, 32, 190.0).unwrap();
    let camera = |name: &str, camera, x: f64, yaw_deg: f64| RigCamera {
        name: name.into(),
        camera,
        position: glam::DVec3::new(x, 0.0, 0.1),
        orientation: Orientation {
            yaw_deg,
            ..Default::default()
        },
    };
    let pair = |m: &str, r: &str| RigPair {
        master: m.into(),
        reference: r.into(),
    };
    let rig = Rig::new(
        vec![
            camera("a", pinhole, -0.2, 0.0),
            camera("b", pinhole, 0.2, 0.0),
            camera("side", fisheye, 0.3, 90.0),
        ],
        vec![pair("a", "b")],
    )
    .unwrap();
    let ds = render_rig(&tmp.path().join("rig"), rig.clone());
    let logged = record(|rec| {
        assert_eq!(
            log_dataset(rec, &ds, &DatasetLogOptions::default()).unwrap(),
            2
        )
    });
    // the rig frame follows the manifest's rig pose; its pairs join the cameras' centres
    let translations =
        logged.batches::<Translation3D>("world/rig", rerun::Transform3D::descriptor_translation());
    assert_eq!(translations.len(), 2);
    for (frame, t) in ds.manifest.frames.iter().zip(&translations) {
        for (k, row) in frame.rig_to_world.iter().take(3).enumerate() {
            assert!((t[0].0[k] as f64 - row[3]).abs() < 1e-5);
        }
    }
    let strips =
        logged.batches::<LineStrip3D>("world/rig/pairs", rerun::LineStrips3D::descriptor_strips());
    assert_eq!(logged.timed("world/rig/pairs"), (true, false));
    let ends: Vec<[f32; 3]> = strips[0][0].0.iter().map(|p| p.0).collect();
    assert_eq!(ends, vec![[-0.2, 0.0, 0.1], [0.2, 0.0, 0.1]]);
    assert!(logged.archetypes("world/rig/axes").contains("Arrows3D"));
    // every camera: its pose each frame, its name at its centre, a pinhole or a lens outline
    for c in &rig.cameras {
        let cam = format!("world/{}", c.name);
        let translations =
            logged.batches::<Translation3D>(&cam, rerun::Transform3D::descriptor_translation());
        assert_eq!(translations.len(), 2, "{cam}");
        for (frame, t) in ds.manifest.frames.iter().zip(&translations) {
            let rows = frame.views[&c.name].camera_to_world;
            for (k, row) in rows.iter().take(3).enumerate() {
                assert!((t[0].0[k] as f64 - row[3]).abs() < 1e-5, "{cam}");
            }
        }
        assert!(logged
            .archetypes(&format!("{cam}/centre"))
            .contains("Points3D"));
        assert!(logged
            .archetypes(&format!("{cam}/image/rgb"))
            .contains("Image"));
        let pinhole = logged
            .archetypes(&format!("{cam}/image"))
            .contains("Pinhole");
        let lens = logged
            .archetypes(&format!("{cam}/lens"))
            .contains("LineStrips3D");
        let is_pinhole = c.camera.projection == chi_geometry::Projection::Pinhole;
        assert_eq!((pinhole, lens), (is_pinhole, !is_pinhole), "{cam}");
    }
}

#[test]
fn a_camera_named_like_the_rig_frame_is_refused_naming_it() {
    let pinhole = Camera::pinhole_hfov(32, 24, 80.0).unwrap();
    let camera = |name: &str, x: f64| RigCamera {
        name: name.into(),
        camera: pinhole,
        position: glam::DVec3::new(x, 0.0, 0.0),
        orientation: Orientation::default(),
    };
    let (rec, _storage) = RecordingStreamBuilder::new("chi-test").memory().unwrap();
    for (name, says) in [("rig", "rig frame"), ("scene", "scene mesh")] {
        let rig = Rig::new(
            vec![camera(name, 0.0), camera("b", 0.1)],
            vec![RigPair {
                master: name.into(),
                reference: "b".into(),
            }],
        )
        .unwrap();
        let e = chi_rerun::log_rig(&rec, &rig).unwrap_err().to_string();
        assert!(e.contains(&format!("{name:?}")) && e.contains(says), "{e}");
    }
}
