//! Splits that share a scene, datasets with missing files and mixed rigs fail naming them.

mod data_support;

use chi_train::data::{check_split, DataConfig, StereoData};
use data_support::{copy_dir, fisheye, pinhole, pinhole_other_scene, rotated};

fn split(
    train: Vec<std::path::PathBuf>,
    val: Vec<std::path::PathBuf>,
    test: Vec<std::path::PathBuf>,
) -> DataConfig {
    DataConfig {
        train,
        val,
        test,
        crop: None,
        flip: false,
        color_jitter: 0.0,
        batch_size: 1,
        crop_placement: Default::default(),
        full_frames: false,
        pair: None,
    }
}

#[test]
fn splits_sharing_a_scene_fail_naming_the_hash_and_both_folders() {
    let (a, b) = (&pinhole().dir, &pinhole_other_scene().dir);
    check_split(&split(vec![a.clone()], vec![], vec![b.clone()])).unwrap();
    // The fisheye dataset is rendered from the same scene file as `a`.
    let f = &fisheye().dir;
    let sha = chi_dataset::Dataset::open(a).unwrap().manifest.scene.sha256;
    let err = check_split(&split(vec![a.clone()], vec![b.clone()], vec![f.clone()]))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&sha)
            && err.contains(&a.display().to_string())
            && err.contains(&f.display().to_string()),
        "{err}"
    );
    assert!(err.contains("train") && err.contains("test"), "{err}");
    // Within one split a scene may repeat.
    check_split(&split(vec![a.clone(), f.clone()], vec![], vec![b.clone()])).unwrap();
}

#[test]
fn a_missing_file_or_frame_fails_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    let copy = tmp.path().join("copy");
    copy_dir(&pinhole().dir, &copy);
    StereoData::open(std::slice::from_ref(&copy)).unwrap();
    let file = copy.join("frames/000002/right/depth.exr");
    std::fs::remove_file(&file).unwrap();
    let err = StereoData::open(std::slice::from_ref(&copy))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&file.display().to_string()) && err.contains("frame 000002"),
        "{err}"
    );
    let frame = copy.join("frames/000001");
    std::fs::remove_dir_all(&frame).unwrap();
    let err = StereoData::open(&[copy]).unwrap_err().to_string();
    assert!(err.contains(&frame.display().to_string()), "{err}");
}

#[test]
fn datasets_with_different_rigs_fail_naming_both_and_the_field() {
    let (a, f) = (&pinhole().dir, &fisheye().dir);
    let err = StereoData::open(&[a.clone(), f.clone()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains(&a.display().to_string())
            && err.contains(&f.display().to_string())
            && err.contains("rig.camera.projection"),
        "{err}"
    );
    // the same camera with the right one turned is another rig
    let t = &rotated().dir;
    let err = StereoData::open(&[a.clone(), t.clone()])
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("rig.rotation") && err.contains("toe_in_deg: 4.0"),
        "{err}"
    );
    let both = StereoData::open(&[a.clone(), pinhole_other_scene().dir.clone()]).unwrap();
    assert_eq!(both.len(), 6);
    assert!(StereoData::open(&[])
        .unwrap_err()
        .to_string()
        .contains("no dataset folders"));
}

#[test]
fn a_flip_of_a_rotated_rig_fails_naming_the_field_and_the_fix() {
    let data = StereoData::open(std::slice::from_ref(&rotated().dir)).unwrap();
    let mut cfg = split(vec![rotated().dir.clone()], vec![], vec![]);
    cfg.flip = true;
    let err = data
        .train_batch(&cfg, 1, 0, &candle_core::Device::Cpu)
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("`flip`") && err.contains("flip = false"),
        "{err}"
    );
    cfg.flip = false;
    assert!(data
        .train_batch(&cfg, 1, 0, &candle_core::Device::Cpu)
        .is_ok());
}
