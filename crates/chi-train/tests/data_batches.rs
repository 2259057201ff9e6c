//! Batches against independent truth: the scene geometry (ray tracing through the batch's
//! camera), stereo warping with the ground truth, and the dataset files.

mod data_support;

use candle_core::{Device, Tensor};
use chi_dataset::{Dataset, ViewData};
use chi_geometry::{Projection, StereoRig, View};
use chi_render::Tracer;
use chi_train::data::{target_depth, Batch, CropPlacement, DataConfig, StereoData};
use data_support::{fisheye, pinhole, trinocular_and_fisheye, Rendered};
use glam::{DMat4, DVec2, DVec3};

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn config(
    crop: Option<[usize; 2]>,
    flip: bool,
    color_jitter: f32,
    batch_size: usize,
) -> DataConfig {
    DataConfig {
        train: vec![],
        val: vec![],
        test: vec![],
        crop,
        flip,
        color_jitter,
        batch_size,
        crop_placement: Default::default(),
        full_frames: false,
        pair: None,
    }
}

/// A batch's b-th pair as planar arrays: (master, reference, gt depth).
fn pair(batch: &Batch, b: usize) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let cam = &batch.rig.camera;
    let n = (cam.width * cam.height) as usize;
    let (m, r, g) = (
        values(&batch.master),
        values(&batch.reference),
        values(&batch.gt_depth),
    );
    (
        m[3 * n * b..3 * n * (b + 1)].to_vec(),
        r[3 * n * b..3 * n * (b + 1)].to_vec(),
        g[n * b..n * (b + 1)].to_vec(),
    )
}

/// The 3D point (master camera frame) of pixel (i, j) with ground truth `depth`: z-depth for
/// pinhole rigs, range otherwise.
fn point(rig: &StereoRig, i: usize, j: usize, depth: f32) -> Option<DVec3> {
    let d = rig.camera.unproject(DVec2::new(i as f64, j as f64))?;
    Some(match rig.camera.projection {
        Projection::Pinhole => d * (depth as f64 / d.z),
        _ => d * depth as f64,
    })
}

/// Bilinear sample of a planar RGB image at continuous pixel `q`.
fn bilinear(img: &[f32], w: usize, h: usize, q: DVec2) -> Option<[f64; 3]> {
    let (x0, y0) = (q.x.floor(), q.y.floor());
    if x0 < 0.0 || y0 < 0.0 || x0 as usize + 1 >= w || y0 as usize + 1 >= h {
        return None;
    }
    let (fx, fy, x0, y0) = (q.x - x0, q.y - y0, x0 as usize, y0 as usize);
    let at = |x: usize, y: usize, c: usize| img[c * w * h + y * w + x] as f64;
    Some([0, 1, 2].map(|c| {
        (at(x0, y0, c) * (1.0 - fx) + at(x0 + 1, y0, c) * fx) * (1.0 - fy)
            + (at(x0, y0 + 1, c) * (1.0 - fx) + at(x0 + 1, y0 + 1, c) * fx) * fy
    }))
}

/// Median (over master pixels with ground truth whose warp lands in the reference image) of
/// the mean absolute 8-bit colour difference between the master and the reference sampled
/// where the master's ground-truth depth projects into the reference camera; and the count.
fn warp_error(master: &[f32], reference: &[f32], gt: &[f32], rig: &StereoRig) -> (f64, usize) {
    let (w, h) = (rig.camera.width as usize, rig.camera.height as usize);
    let mut errors = Vec::new();
    for j in 0..h {
        for i in 0..w {
            let k = j * w + i;
            let Some(p) = (gt[k] > 0.0).then(|| point(rig, i, j, gt[k])).flatten() else {
                continue;
            };
            let Some(q) = rig.camera.project(rig.to_reference(p)) else {
                continue;
            };
            let Some(c) = bilinear(reference, w, h, q) else {
                continue;
            };
            errors.push(
                (0..3)
                    .map(|ch| (c[ch] - master[ch * w * h + k] as f64).abs())
                    .sum::<f64>()
                    / 3.0
                    * 255.0,
            );
        }
    }
    errors.sort_by(f64::total_cmp);
    (
        errors
            .get(errors.len() / 2)
            .copied()
            .unwrap_or(f64::INFINITY),
        errors.len(),
    )
}

/// Share of ground-truth pixels whose depth equals the scene's depth along the ray of the
/// batch camera `rig`, traced from `pose` (camera-to-world of the view the batch master was
/// cut from), with the ray's x mirrored when the batch is a flipped one.
fn traced_agreement(
    tracer: &Tracer,
    rig: &StereoRig,
    gt: &[f32],
    pose: DMat4,
    mirrored: bool,
) -> f64 {
    let (w, h) = (rig.camera.width as usize, rig.camera.height as usize);
    let (mut agree, mut total) = (0usize, 0usize);
    for j in 0..h {
        for i in 0..w {
            let z = gt[j * w + i];
            let Some(mut d) = (z > 0.0)
                .then(|| rig.camera.unproject(DVec2::new(i as f64, j as f64)))
                .flatten()
            else {
                continue;
            };
            total += 1;
            if mirrored {
                d.x = -d.x;
            }
            let Some(hit) = tracer.closest_hit(
                pose.transform_point3(DVec3::ZERO),
                pose.transform_vector3(d),
                0.0,
                f64::INFINITY,
            ) else {
                continue;
            };
            // Compare ranges: pinhole ground truth is z-depth, range = z / cos(theta).
            let range = if rig.camera.projection == Projection::Pinhole {
                z as f64 / d.z
            } else {
                z as f64
            };
            agree += usize::from((hit.t - range).abs() <= 1e-4 * range);
        }
    }
    agree as f64 / total.max(1) as f64
}

/// Finds where a batch master image was cut from: the unique (x0, y0, flipped) such that it
/// equals the left (or, flipped, the mirrored right) image of the frame at that offset.
fn locate(
    master: &[f32],
    w: usize,
    h: usize,
    left: &ViewData,
    right: &ViewData,
) -> (usize, usize, bool) {
    let full_w = left.width as usize;
    let mut found = Vec::new();
    for flip in [false, true] {
        let src = if flip { right } else { left };
        for y0 in 0..=left.height as usize - h {
            for x0 in 0..=full_w - w {
                let same = (0..3).all(|c| {
                    (0..h).all(|j| {
                        (0..w).all(|i| {
                            let x = x0 + if flip { w - 1 - i } else { i };
                            master[c * w * h + j * w + i]
                                == src.rgb[((y0 + j) * full_w + x) * 3 + c] as f32 / 255.0
                        })
                    })
                });
                if same {
                    found.push((x0, y0, flip));
                }
            }
        }
    }
    assert_eq!(found.len(), 1, "batch image found at {found:?}");
    found[0]
}

#[test]
fn eval_batches_are_the_dataset_files_in_order() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    assert_eq!(data.len(), 4);
    let batch = data.eval_batch(1, 2, &Device::Cpu).unwrap();
    assert_eq!(batch.master.dims(), &[2, 3, 64, 128]);
    assert_eq!(batch.reference.dims(), &[2, 3, 64, 128]);
    assert_eq!(batch.gt_depth.dims(), &[2, 1, 64, 128]);
    assert_eq!(batch.gt_valid.dims(), &[2, 1, 64, 128]);
    assert_eq!(batch.rig, *data.rig());
    assert_eq!(
        batch.frames,
        vec![
            (r.dir.clone(), "000001".to_string()),
            (r.dir.clone(), "000002".to_string())
        ]
    );
    let ds = Dataset::open(&r.dir).unwrap();
    let frame = &ds.manifest.frames[2];
    let (left, right) = (
        ds.read_view(frame, View::Master).unwrap(),
        ds.read_view(frame, View::Reference).unwrap(),
    );
    let (m, rf, gt) = pair(&batch, 1);
    let n = 128 * 64;
    for k in (0..n).step_by(37) {
        for c in 0..3 {
            assert_eq!(m[c * n + k], left.rgb[3 * k + c] as f32 / 255.0);
            assert_eq!(rf[c * n + k], right.rgb[3 * k + c] as f32 / 255.0);
        }
    }
    // Pinhole ground truth is z-depth (depth.exr), 0 where the mask is 0.
    let z = left.depth.as_ref().unwrap();
    let valid = values(&batch.gt_valid);
    for k in 0..n {
        let expect_valid = left.mask[k] > 0 && z[k] > 0.0;
        assert_eq!(valid[n + k] == 1.0, expect_valid, "pixel {k}");
        assert_eq!(gt[k], if expect_valid { z[k] } else { 0.0 });
    }
    assert!(valid[n..].iter().filter(|&&v| v == 1.0).count() > n / 2);
    // The foreground mask is foreground.png (room scenes mark their furniture).
    let fg = values(batch.gt_foreground.as_ref().expect("foreground.png"));
    let file = left.foreground.as_ref().unwrap();
    assert!(fg[n..]
        .iter()
        .zip(file)
        .all(|(&b, &f)| (b == 1.0) == (f == 255)));
    assert!(file.contains(&255) && file.contains(&0));
    assert!(data
        .eval_batch(3, 2, &Device::Cpu)
        .unwrap_err()
        .to_string()
        .contains("frames 3..5 requested, the split has 4"));
}

#[test]
fn fisheye_target_is_range_and_pinhole_target_is_z_depth() {
    for r in [pinhole(), fisheye()] {
        let ds = Dataset::open(&r.dir).unwrap();
        let rig = ds.rig;
        let view = ds.read_view(&ds.manifest.frames[0], View::Master).unwrap();
        let target = target_depth(&view, &rig);
        let w = view.width as usize;
        for (k, (&t, &range)) in target
            .iter()
            .zip(&view.range)
            .enumerate()
            .filter(|(_, (_, &r))| r > 0.0)
        {
            let d = rig
                .camera
                .unproject(DVec2::new((k % w) as f64, (k / w) as f64))
                .unwrap();
            let expected = if rig.camera.projection == Projection::Pinhole {
                range as f64 * d.z
            } else {
                range as f64
            };
            assert!(
                (t as f64 - expected).abs() < 1e-4 * expected,
                "pixel {k}: {t} vs {expected}"
            );
        }
        // Without depth.exr a pinhole view gets z from the range and the camera model.
        let no_depth = ViewData {
            depth: None,
            ..view.clone()
        };
        let from_range = target_depth(&no_depth, &rig);
        assert!(from_range
            .iter()
            .zip(&target)
            .all(|(a, b)| (a - b).abs() <= 1e-4 * b.abs()));
    }
}

/// Every pair of flipped and unflipped training batches is geometrically consistent: the
/// reference warped into the master with the gt depth and the batch rig reproduces the master.
#[test]
fn flipped_batches_swap_the_views_and_stay_geometrically_consistent() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let ds = Dataset::open(&r.dir).unwrap();
    let cfg = config(None, true, 0.0, 2);
    let mut flips = [0, 0];
    for step in 0..6 {
        let batch = data.train_batch(&cfg, 11, step, &Device::Cpu).unwrap();
        for b in 0..2 {
            let (m, rf, gt) = pair(&batch, b);
            let frame = ds
                .manifest
                .frames
                .iter()
                .find(|f| f.id == batch.frames[b].1)
                .unwrap();
            let (left, right) = (
                ds.read_view(frame, View::Master).unwrap(),
                ds.read_view(frame, View::Reference).unwrap(),
            );
            let (_, _, flipped) = locate(&m, 128, 64, &left, &right);
            flips[usize::from(flipped)] += 1;
            // The master's foreground mask follows the master image: the mirrored right view's.
            let fg = values(batch.gt_foreground.as_ref().expect("foreground.png"));
            let source = if flipped { &right } else { &left };
            let file = source.foreground.as_ref().unwrap();
            for j in 0..64 {
                for i in 0..128 {
                    let si = if flipped { 127 - i } else { i };
                    assert_eq!(
                        fg[b * 128 * 64 + j * 128 + i] == 1.0,
                        file[j * 128 + si] == 255
                    );
                }
            }
            let (good, n) = warp_error(&m, &rf, &gt, &batch.rig);
            assert!(n > 3000, "{n} pixels compared");
            assert!(
                good < 6.0,
                "step {step} pair {b} (flipped: {flipped}): warp error {good} / 255"
            );
            // A flip that forgot to swap the views puts the reference on the wrong side.
            let (unswapped, _) = warp_error(&rf, &m, &gt, &batch.rig);
            assert!(
                unswapped > 3.0 * good,
                "unswapped warp error {unswapped} vs {good}"
            );
        }
    }
    assert!(flips[0] > 0 && flips[1] > 0, "flips (no, yes): {flips:?}");
}

/// Crops and flips give the camera the scene agrees with: tracing the batch rig's rays from
/// the pose of the view the master shows reproduces the batch's ground truth (pinhole z and
/// fisheye range), and a principal point off by one pixel does not. (The rendered poses are
/// rolled: a level pinhole camera's z-depth of floors and ceilings depends on the row only,
/// which would hide errors in cx.)
#[test]
fn cropped_and_flipped_cameras_match_the_scene() {
    for (r, crop) in [(pinhole(), [32, 64]), (fisheye(), [32, 48])] {
        let Rendered { dir, scene } = r;
        let data = StereoData::open(std::slice::from_ref(dir)).unwrap();
        let ds = Dataset::open(dir).unwrap();
        let scene = chi_scene::load(scene).unwrap();
        let tracer = Tracer::new(&scene);
        let cfg = config(Some(crop), true, 0.0, 1);
        let mut offsets = Vec::new();
        for step in 0..6 {
            let batch = data.train_batch(&cfg, 3, step, &Device::Cpu).unwrap();
            assert_eq!(batch.master.dims(), &[1, 3, crop[0], crop[1]]);
            assert_eq!(
                (
                    batch.rig.camera.height as usize,
                    batch.rig.camera.width as usize
                ),
                (crop[0], crop[1])
            );
            let (m, _, gt) = pair(&batch, 0);
            let frame = ds
                .manifest
                .frames
                .iter()
                .find(|f| f.id == batch.frames[0].1)
                .unwrap();
            let (left, right) = (
                ds.read_view(frame, View::Master).unwrap(),
                ds.read_view(frame, View::Reference).unwrap(),
            );
            let (x0, y0, flipped) = locate(&m, crop[1], crop[0], &left, &right);
            offsets.push((x0, y0, flipped));
            let pose = ds.manifest.view_to_world(
                frame,
                ds.camera_of(if flipped {
                    View::Reference
                } else {
                    View::Master
                }),
            );
            let agree = traced_agreement(&tracer, &batch.rig, &gt, pose, flipped);
            assert!(
                agree > 0.97,
                "{}: step {step} at {:?}: {agree} of gt pixels agree with the scene",
                dir.display(),
                (x0, y0, flipped)
            );
            let mut off = batch.rig;
            off.camera.intrinsics.cx += 1.0;
            let control = traced_agreement(&tracer, &off, &gt, pose, flipped);
            assert!(
                control < 0.5,
                "the check must notice a 1 px principal point error ({control})"
            );
        }
        offsets.sort();
        offsets.dedup();
        assert!(
            offsets.len() > 3 && offsets.iter().any(|o| o.2) && offsets.iter().any(|o| !o.2),
            "offsets {offsets:?}"
        );
    }
}

#[test]
fn colour_jitter_changes_both_views_alike_and_stays_in_range() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let plain = data
        .train_batch(&config(None, false, 0.0, 2), 4, 0, &Device::Cpu)
        .unwrap();
    let jittered = data
        .train_batch(&config(None, false, 0.3, 2), 4, 0, &Device::Cpu)
        .unwrap();
    assert_eq!(plain.frames, jittered.frames);
    let v = values(&jittered.master);
    assert!(v.iter().all(|x| (0.0..=1.0).contains(x)));
    assert_ne!(v, values(&plain.master));
    for b in 0..2 {
        let (m, rf, gt) = pair(&jittered, b);
        let (base, _) = warp_error(&pair(&plain, b).0, &pair(&plain, b).1, &gt, &plain.rig);
        let (err, _) = warp_error(&m, &rf, &gt, &jittered.rig);
        // Factors of up to 1.3 on brightness and contrast scale differences by <= ~1.7; a
        // different change per view would add a colour offset of tens of levels.
        assert!(
            err < 2.0 * base + 1.0,
            "jittered warp error {err} vs {base}"
        );
    }
}

#[test]
fn batches_are_a_function_of_seed_and_step_and_epochs_permute_frames() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let cfg = config(Some([32, 64]), true, 0.2, 2);
    let a = data.train_batch(&cfg, 9, 5, &Device::Cpu).unwrap();
    let b = data.train_batch(&cfg, 9, 5, &Device::Cpu).unwrap();
    for (x, y) in [
        (&a.master, &b.master),
        (&a.reference, &b.reference),
        (&a.gt_depth, &b.gt_depth),
        (&a.gt_valid, &b.gt_valid),
    ] {
        assert_eq!(values(x), values(y));
    }
    assert_eq!((a.rig, &a.frames), (b.rig, &b.frames));
    let other = data.train_batch(&cfg, 9, 6, &Device::Cpu).unwrap();
    assert_ne!(values(&a.master), values(&other.master));
    // 4 frames, batch 2: steps 2e and 2e+1 show every frame once; epochs differ in order.
    let order = |seed: u64, epoch: usize| -> Vec<String> {
        (2 * epoch..2 * epoch + 2)
            .flat_map(|s| {
                data.train_batch(&cfg, seed, s, &Device::Cpu)
                    .unwrap()
                    .frames
            })
            .map(|f| f.1)
            .collect()
    };
    let epochs: Vec<Vec<String>> = (0..4).map(|e| order(9, e)).collect();
    for e in &epochs {
        let mut sorted = e.clone();
        sorted.sort();
        assert_eq!(sorted, ["000000", "000001", "000002", "000003"]);
    }
    assert!(epochs.windows(2).any(|w| w[0] != w[1]), "epochs {epochs:?}");
    assert_ne!(
        (0..4).map(|e| order(10, e)).collect::<Vec<_>>(),
        epochs,
        "another seed, another order"
    );
    // Batch 3 over 4 frames: step 1 spans the end of epoch 0 and the start of epoch 1.
    let cfg3 = config(None, false, 0.0, 3);
    let first: Vec<String> = (0..2)
        .flat_map(|s| data.train_batch(&cfg3, 1, s, &Device::Cpu).unwrap().frames)
        .map(|f| f.1)
        .collect();
    let mut epoch0 = first[..4].to_vec();
    epoch0.sort();
    assert_eq!(epoch0, ["000000", "000001", "000002", "000003"]);
}

#[test]
fn bad_configs_name_the_field() {
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let err = data
        .train_batch(&config(Some([65, 64]), false, 0.0, 1), 0, 0, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`crop`") && err.contains("64x128"), "{err}");
    let err = data
        .train_batch(&config(None, false, 0.0, 0), 0, 0, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`batch_size`"), "{err}");
    let err = data
        .train_batch(&config(None, false, 1.5, 1), 0, 0, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`color_jitter`"), "{err}");
    let toml_err = toml::from_str::<DataConfig>("train = []\nval = []\ntest = []\nflip = true\ncolor_jitter = 0.0\nbatch_size = 2\ncrops = [1, 2]\n").unwrap_err().to_string();
    assert!(toml_err.contains("crops"), "{toml_err}");
}

#[test]
fn full_frame_context_is_the_whole_frame_the_crop_was_cut_from() {
    // data.full_frames: the batch carries its frames whole, mirrored like the batch, and
    // FrameContext::crop cuts the batch's window back out of them, flipped or not
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    // with colour jitter: the whole frames get the batch's factors and its mean grey
    let cfg = DataConfig {
        full_frames: true,
        ..config(Some([32, 80]), true, 0.2, 2)
    };
    let (mut flips, mut offsets) = (Vec::new(), Vec::new());
    for step in 0..8 {
        let batch = data.train_batch(&cfg, 5, step, &Device::Cpu).unwrap();
        let context = batch.context.as_ref().expect("full_frames gives a context");
        assert!(context.full.context.is_none());
        assert_eq!(context.full.master.dims(), &[2, 3, 64, 128]);
        assert_eq!(context.full.frames, batch.frames);
        let cut = |t: &Tensor| values(&context.crop(t).unwrap());
        assert_eq!(
            cut(&context.full.master),
            values(&batch.master),
            "step {step}"
        );
        assert_eq!(cut(&context.full.reference), values(&batch.reference));
        assert_eq!(cut(&context.full.gt_depth), values(&batch.gt_depth));
        // the rigs: the whole frame's principal point is the window's, shifted back
        let (k, kf) = (
            batch.rig.camera.intrinsics,
            context.full.rig.camera.intrinsics,
        );
        assert_eq!(k.cx + context.x0 as f64, kf.cx);
        assert_eq!(k.cy + context.y0 as f64, kf.cy);
        assert_eq!(context.full.rig.camera.width, 128);
        // flipped: the whole master's depth is not the dataset's left view's (the images are
        // jittered, the depth is not)
        let frame: usize = batch.frames[0].1.parse().unwrap();
        let plain = data.eval_batch(frame, 1, &Device::Cpu).unwrap();
        let first = context.full.gt_depth.narrow(0, 0, 1).unwrap();
        flips.push(values(&first) != values(&plain.gt_depth));
        offsets.push(context.x0);
    }
    assert!(
        flips.iter().any(|&f| f) && flips.iter().any(|&f| !f),
        "{flips:?}"
    );
    offsets.sort();
    offsets.dedup();
    assert!(offsets.len() > 3, "offsets {offsets:?}");
    // without a crop the whole frames are the batch: refused, naming the field
    let err = data
        .train_batch(
            &DataConfig {
                full_frames: true,
                ..config(None, false, 0.0, 1)
            },
            0,
            0,
            &Device::Cpu,
        )
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`full_frames`") && err.contains("crop"),
        "{err}"
    );
}

#[test]
fn centre_crops_are_the_frames_middle_with_the_random_crops_order_and_flips() {
    // data.crop_placement = "centre": every batch is the middle window of its whole frames,
    // and only the offset differs from the random placement of the same seed (frames, flips)
    let r = pinhole();
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    let random = DataConfig {
        full_frames: true,
        ..config(Some([32, 80]), true, 0.0, 2)
    };
    let centre = DataConfig {
        crop_placement: CropPlacement::Centre,
        ..random.clone()
    };
    let mut offsets = Vec::new();
    for step in 0..8 {
        let batch = |cfg| data.train_batch(cfg, 5, step, &Device::Cpu).unwrap();
        let (a, b) = (batch(&random), batch(&centre));
        assert_eq!(a.frames, b.frames, "step {step}");
        let (whole_a, whole_b) = (a.context.unwrap(), b.context.unwrap());
        // 128x64 frames, an 80x32 crop: columns 24..104, rows 16..48
        assert_eq!((whole_b.x0, whole_b.y0), (24, 16), "step {step}");
        offsets.push(whole_a.x0);
        // the same flip: the whole frames, mirrored or not, are the same
        assert_eq!(values(&whole_a.full.master), values(&whole_b.full.master));
        let middle = |t: &Tensor| values(&t.narrow(2, 16, 32).unwrap().narrow(3, 24, 80).unwrap());
        assert_eq!(values(&b.master), middle(&whole_b.full.master));
        assert_eq!(values(&b.reference), middle(&whole_b.full.reference));
        assert_eq!(values(&b.gt_depth), middle(&whole_b.full.gt_depth));
        // the principal point moves by the offset
        let (k, kf) = (b.rig.camera.intrinsics, whole_b.full.rig.camera.intrinsics);
        assert_eq!((k.cx + 24.0, k.cy + 16.0), (kf.cx, kf.cy));
    }
    assert!(
        offsets.iter().any(|&x| x != 24),
        "random offsets {offsets:?}"
    );
    // the config spellings, and a centre placement without a crop is refused, naming the field
    for spelling in ["centre", "center"] {
        let text = format!(
            "train = []\nval = []\ntest = []\nflip = true\ncolor_jitter = 0.0\nbatch_size = 2\n\
             crop = [32, 80]\ncrop_placement = \"{spelling}\"\n"
        );
        let cfg: DataConfig = toml::from_str(&text).unwrap();
        assert_eq!(cfg.crop_placement, CropPlacement::Centre);
    }
    let err = data
        .train_batch(
            &DataConfig {
                crop_placement: CropPlacement::Centre,
                ..config(None, false, 0.0, 1)
            },
            0,
            0,
            &Device::Cpu,
        )
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`crop_placement`") && err.contains("data.crop"),
        "{err}"
    );
}

#[test]
fn an_unlike_pair_of_one_size_opens_with_both_cameras_and_refuses_the_flip() {
    let data = StereoData::open(&[data_support::unlike_pinholes().dir.clone()]).unwrap();
    let rig = *data.rig();
    assert!((rig.camera.intrinsics.fx - 64.0).abs() < 1e-9);
    assert_eq!(rig.camera_of(View::Reference).intrinsics.fx, 52.0);
    // a crop moves both principal points
    let cfg = DataConfig {
        crop: Some([32, 96]),
        ..config(None, false, 0.0, 1)
    };
    let batch = data.train_batch(&cfg, 3, 0, &Device::Cpu).unwrap();
    let (x0, y0) = (
        rig.camera.intrinsics.cx - batch.rig.camera.intrinsics.cx,
        rig.camera.intrinsics.cy - batch.rig.camera.intrinsics.cy,
    );
    let reference = batch.rig.camera_of(View::Reference);
    assert_eq!((reference.width, reference.height), (96, 32));
    assert_eq!(reference.intrinsics.cx, 61.0 - x0);
    assert_eq!(reference.intrinsics.cy, 33.5 - y0);
    assert_eq!(reference.intrinsics.fx, 52.0);
    // mirroring would swap the two cameras: refused, naming the field
    let err = data
        .train_batch(&config(None, true, 0.0, 1), 0, 0, &Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(err.contains("`flip`") && err.contains("differ"), "{err}");
}

#[test]
fn any_two_like_cameras_of_a_rig_are_a_pair_with_their_own_geometry() {
    let r = trinocular_and_fisheye();
    let names = |m: &str, r: &str| chi_geometry::RigPair {
        master: m.into(),
        reference: r.into(),
    };
    // the default pair is the rig's first, left/right: 0.3 m, rectified
    let data = StereoData::open(std::slice::from_ref(&r.dir)).unwrap();
    assert!((data.rig().baseline - 0.3).abs() < 1e-12 && data.rig().is_rectified());
    // middle/left: 0.15 m with the reference on the master's left (not rectified)
    let data = StereoData::open_pair(std::slice::from_ref(&r.dir), Some(&names("middle", "left")))
        .unwrap();
    let rig = *data.rig();
    assert!((rig.baseline - 0.15).abs() < 1e-12, "{rig:?}");
    assert_eq!(rig.direction, DVec3::NEG_X);
    assert!(!rig.is_rectified());
    // its batches are the middle and left cameras' files
    let batch = data.eval_batch(0, 1, &Device::Cpu).unwrap();
    let ds = Dataset::open(&r.dir).unwrap();
    let frame = &ds.manifest.frames[0];
    let (middle, left) = (
        ds.read_camera_view(frame, "middle").unwrap(),
        ds.read_camera_view(frame, "left").unwrap(),
    );
    assert_ne!(middle.rgb, left.rgb);
    let (m, rf, gt) = pair(&batch, 0);
    let n = 128 * 64;
    for k in (0..n).step_by(29) {
        assert_eq!(m[k], middle.rgb[3 * k] as f32 / 255.0);
        assert_eq!(rf[k], left.rgb[3 * k] as f32 / 255.0);
        if middle.mask[k] > 0 {
            assert_eq!(gt[k], middle.depth.as_ref().unwrap()[k]);
        }
    }
    // the fisheye has range only; paired with a pinhole of another image size, it is read on
    // the pinhole's grid (its camera and images resampled to 128x64)
    assert!(!ds.manifest.camera_files("fisheye").contains(&"depth.exr"));
    assert!(ds
        .read_camera_view(frame, "fisheye")
        .unwrap()
        .depth
        .is_none());
    assert!(!ds
        .manifest
        .view_files
        .contains(&"disparity.exr".to_string()));
    let err = |p| match StereoData::open_pair(std::slice::from_ref(&r.dir), Some(&p)) {
        Err(e) => e.to_string(),
        Ok(_) => panic!("pair {p:?} must be refused"),
    };
    let unlike = StereoData::open_pair(
        std::slice::from_ref(&r.dir),
        Some(&names("middle", "fisheye")),
    )
    .unwrap();
    let fisheye = unlike.rig().camera_of(View::Reference);
    assert_eq!((fisheye.width, fisheye.height), (128, 64));
    let batch = unlike.eval_batch(0, 1, &Device::Cpu).unwrap();
    assert_eq!(batch.reference.dims(), batch.master.dims());
    let e = err(names("middle", "top"));
    assert!(
        e.contains("\"top\"") && e.contains("left, middle, right, fisheye"),
        "{e}"
    );
    // the config names the pair as a person writes it
    let cfg: DataConfig = toml::from_str(
        "train = []\nval = []\ntest = []\nflip = false\ncolor_jitter = 0.0\nbatch_size = 1\n\
         pair = { master = \"middle\", reference = \"left\" }",
    )
    .unwrap();
    assert_eq!(cfg.pair, Some(names("middle", "left")));
}
