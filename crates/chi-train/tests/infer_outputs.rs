//! Inference writes readable depth EXRs and PNGs of the right size.

mod data_support;

use candle_core::Device;
use chi_dataset::{read_exr, read_png_rgb, write_png_rgb};
use chi_model::ChiTransformer;
use chi_train::data::StereoData;
use chi_train::infer::{infer_dataset, infer_pair, turbo, write_depth, ColorRange};
use data_support::{fisheye, pinhole};
use indicatif::ProgressBar;

/// A random-init `micro` model saved as a checkpoint and loaded back as `chi infer` does.
fn model(dir: &std::path::Path) -> ChiTransformer {
    let cfg = chi_model::presets::micro();
    let (_, varmap) = ChiTransformer::fresh(&cfg, &Device::Cpu).unwrap();
    chi_model::checkpoint::save(dir, &cfg, &varmap).unwrap();
    chi_model::checkpoint::load(dir, &Device::Cpu).unwrap().1
}

/// The error of `infer_pair` on a pair it must refuse (writing `dir/d.exr`), as text.
fn refusal(
    model: &ChiTransformer,
    left: &std::path::Path,
    right: &std::path::Path,
    rig: Option<&chi_geometry::StereoRig>,
    dir: &std::path::Path,
) -> String {
    infer_pair(
        model,
        left,
        right,
        rig,
        &dir.join("d.exr"),
        ColorRange::default(),
        &Device::Cpu,
    )
    .unwrap_err()
    .to_string()
}

#[test]
fn a_pair_gives_a_depth_exr_and_png_of_its_size() {
    let tmp = tempfile::tempdir().unwrap();
    let model = model(&tmp.path().join("ckpt"));
    let frame = pinhole().dir.join("frames/000000");
    let out = tmp.path().join("new/depth.exr");
    let png = infer_pair(
        &model,
        &frame.join("left/rgb.png"),
        &frame.join("right/rgb.png"),
        None,
        &out,
        ColorRange::default(),
        &Device::Cpu,
    )
    .unwrap();
    assert_eq!(png, tmp.path().join("new/depth.png"));
    let (depth, w, h) = read_exr(&out).unwrap();
    assert_eq!((w, h, depth.len()), (128, 64, 128 * 64));
    // micro predicts within [min_depth, max_depth] = [0.1, 100] m (f32 may round to the ends).
    let (lo, hi) = depth
        .iter()
        .fold((f32::INFINITY, 0f32), |(lo, hi), &d| (lo.min(d), hi.max(d)));
    assert!(
        lo >= 0.1 * (1.0 - 1e-6) && hi <= 100.0 && depth.iter().all(|d| d.is_finite()),
        "depth range {lo}..{hi}"
    );
    assert_eq!(read_png_rgb(&png).unwrap().1, 128);
}

#[test]
fn a_pair_not_of_its_rigs_size_is_refused_naming_both_sizes() {
    let tmp = tempfile::tempdir().unwrap();
    let model = model(&tmp.path().join("ckpt"));
    let frame = pinhole().dir.join("frames/000000");
    let rig = chi_geometry::StereoRig::new(
        chi_geometry::Camera::pinhole_hfov(64, 32, 90.0).unwrap(),
        0.3,
    );
    let err = refusal(
        &model,
        &frame.join("left/rgb.png"),
        &frame.join("right/rgb.png"),
        Some(&rig),
        tmp.path(),
    );
    assert!(
        err.contains("(128, 64)") && err.contains("(64, 32)"),
        "{err}"
    );
    assert!(!tmp.path().join("d.exr").exists());
}

#[test]
fn sizes_off_the_input_multiple_fail_naming_the_file_and_the_multiple() {
    let tmp = tempfile::tempdir().unwrap();
    let model = model(&tmp.path().join("ckpt"));
    let (left, right) = (tmp.path().join("l.png"), tmp.path().join("r.png"));
    write_png_rgb(&left, &vec![128; 40 * 32 * 3], 40, 32).unwrap();
    write_png_rgb(&right, &vec![128; 40 * 32 * 3], 40, 32).unwrap();
    let err = refusal(&model, &left, &right, None, tmp.path());
    assert!(
        err.contains(&left.display().to_string()) && err.contains("40x32") && err.contains("by 16"),
        "{err}"
    );
    write_png_rgb(&left, &vec![128; 32 * 32 * 3], 32, 32).unwrap();
    write_png_rgb(&right, &vec![128; 48 * 32 * 3], 48, 32).unwrap();
    let err = refusal(&model, &left, &right, None, tmp.path());
    assert!(
        err.contains(&right.display().to_string()) && err.contains("(48, 32)"),
        "{err}"
    );
}

#[test]
fn a_fisheye_dataset_gives_depth_inside_the_circle_only() {
    let tmp = tempfile::tempdir().unwrap();
    let model = model(&tmp.path().join("ckpt"));
    let data = StereoData::open(std::slice::from_ref(&fisheye().dir)).unwrap();
    let out = tmp.path().join("out");
    assert_eq!(
        infer_dataset(
            &model,
            &data,
            &out,
            ColorRange::default(),
            &Device::Cpu,
            &ProgressBar::hidden()
        )
        .unwrap(),
        2
    );
    let cam = data.rig().camera;
    for id in ["000000", "000001"] {
        let (depth, w, h) = read_exr(&out.join("fisheye").join(format!("{id}.exr"))).unwrap();
        assert_eq!((w, h), (64, 64));
        for (k, &d) in depth.iter().enumerate() {
            assert_eq!(
                d > 0.0,
                cam.pixel_valid(k as u32 % 64, k as u32 / 64),
                "pixel {k}: {d}"
            );
        }
        let (rgb, ..) = read_png_rgb(&out.join("fisheye").join(format!("{id}.png"))).unwrap();
        assert_eq!(&rgb[..3], &[0, 0, 0], "corner outside the circle is black");
    }
}

#[test]
fn the_png_colours_inverse_depth_from_dark_red_near_to_dark_far() {
    let tmp = tempfile::tempdir().unwrap();
    let exr = tmp.path().join("d.exr");
    // near, far, halfway in inverse depth (1/d = (1/0.5 + 1/80) / 2), none.
    let depth = [0.5, 80.0, 2.0 / (2.0 + 1.0 / 80.0), 0.0];
    let png = write_depth(&exr, &depth, 4, 1, ColorRange::default()).unwrap();
    let (rgb, ..) = read_png_rgb(&png).unwrap();
    assert_eq!(&rgb[..3], &turbo(1.0));
    assert_eq!(&rgb[3..6], &turbo(0.0));
    assert_eq!(&rgb[6..9], &turbo(0.5));
    assert_eq!(&rgb[9..], &[0, 0, 0]);
    let [r, g, b] = turbo(1.0);
    assert!(
        r > 100 && g < 30 && b < 30,
        "near is dark red: {:?}",
        turbo(1.0)
    );
    assert!(
        turbo(0.0).iter().all(|&c| c < 40),
        "far is near-black: {:?}",
        turbo(0.0)
    );
    let [r, g, b] = turbo(0.1);
    assert!(b > 200 && b > r && b > g, "then blue: {:?}", turbo(0.1));
    let [r, g, b] = turbo(0.5);
    assert!(
        g > 200 && g > r && g > b,
        "middle is green: {:?}",
        turbo(0.5)
    );
    assert!(write_depth(
        &exr,
        &depth,
        4,
        1,
        ColorRange {
            near: 5.0,
            far: 1.0
        }
    )
    .unwrap_err()
    .to_string()
    .contains("near 5"));
}

#[test]
fn a_depth_output_that_is_not_exr_is_refused_before_anything_is_written() {
    let dir = tempfile::tempdir().unwrap();
    let range = ColorRange {
        near: 0.5,
        far: 80.0,
    };
    for name in ["depth.png", "depth", "depth.exr.png"] {
        let path = dir.path().join(name);
        let err = write_depth(&path, &[1.0; 4], 2, 2, range)
            .unwrap_err()
            .to_string();
        assert!(err.contains(name) && err.contains(".exr"), "{err}");
    }
    assert_eq!(
        std::fs::read_dir(dir.path()).unwrap().count(),
        0,
        "nothing written"
    );
    // .exr (any case) writes the EXR and a PNG beside it, two different files
    let png = write_depth(&dir.path().join("d.EXR"), &[1.0; 4], 2, 2, range).unwrap();
    assert_eq!(png, dir.path().join("d.png"));
    assert_eq!(read_exr(&dir.path().join("d.EXR")).unwrap().0, vec![1.0; 4]);
    assert_eq!(read_png_rgb(&png).unwrap().1, 2);
}
