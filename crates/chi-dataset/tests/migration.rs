//! A version-1 dataset written by an earlier chi (`tests/fixtures/v1-rotated-pinhole`: a
//! 40x24 pinhole pair, baseline 0.2 m, the right camera toed in by 3 and rolled by -2 degrees)
//! reads as the version-2 dataset of its two-camera rig, its files untouched.

use std::path::PathBuf;

use chi_dataset::{Calibration, Dataset, FORMAT_VERSION};
use chi_geometry::{StereoRig, View};

fn fixture() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../tests/fixtures/v1-rotated-pinhole")
}

fn json(name: &str) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(fixture().join(name)).unwrap()).unwrap()
}

#[test]
fn a_version_1_dataset_reads_as_its_two_camera_rig() {
    let old = json("dataset.json");
    assert_eq!(
        old["format_version"], 1,
        "the fixture is a version-1 dataset"
    );
    let ds = Dataset::open(fixture()).unwrap();
    assert_eq!(ds.manifest.format_version, FORMAT_VERSION);
    // the pair is the old rig exactly
    let v1_rig: StereoRig = serde_json::from_value(old["rig"].clone()).unwrap();
    assert_eq!(v1_rig.rotation.toe_in_deg, 3.0);
    assert_eq!(ds.rig, v1_rig);
    let names: Vec<_> = ds
        .manifest
        .rig
        .cameras
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    assert_eq!(names, ["left", "right"]);
    assert_eq!(
        (ds.pair.master.as_str(), ds.pair.reference.as_str()),
        ("left", "right")
    );
    // the poses are the old file's, and the right camera's is the rig pose times its
    // camera_to_rig
    for (frame, old_frame) in ds
        .manifest
        .frames
        .iter()
        .zip(old["frames"].as_array().unwrap())
    {
        for view in ["left", "right"] {
            let rows: [[f64; 4]; 4] =
                serde_json::from_value(old_frame["views"][view]["camera_to_world"].clone())
                    .unwrap();
            assert_eq!(frame.views[view].camera_to_world, rows);
            let c = ds.manifest.rig.camera(view).unwrap();
            let m = chi_dataset::from_rows(&frame.rig_to_world) * c.camera_to_rig();
            let err = (m - chi_dataset::from_rows(&rows))
                .to_cols_array()
                .iter()
                .fold(0f64, |a, v| a.max(v.abs()));
            assert!(err < 1e-12, "{view}: {err}");
        }
    }
    // the calibration the old chi wrote is the one this chi computes from the migrated rig
    let old_cal: Calibration = serde_json::from_value(json("calibration.json")).unwrap();
    let new_cal = Calibration::of(&ds.manifest.rig);
    for (a, b) in old_cal.r.iter().flatten().zip(new_cal.r.iter().flatten()) {
        assert!((a - b).abs() < 1e-12, "{:?} vs {:?}", old_cal.r, new_cal.r);
    }
    for (a, b) in old_cal.t.iter().zip(&new_cal.t) {
        assert!((a - b).abs() < 1e-12);
    }
    assert_eq!((old_cal.k1, old_cal.k2), (new_cal.k1, new_cal.k2));
    assert_eq!(new_cal.pairs[0].baseline, 0.2);
    // and every file reads, with the views' sizes checked against the camera
    for frame in &ds.manifest.frames {
        for view in View::BOTH {
            let data = ds.read_view(frame, view).unwrap();
            assert_eq!((data.width, data.height), (40, 24));
            assert!(data.depth.is_some() && data.disparity.is_none());
            assert!(ds.read_labels(frame, view).unwrap().is_some());
        }
    }
}

#[test]
fn a_manifest_of_an_unknown_version_or_a_broken_rig_is_refused_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let write = |value: &serde_json::Value| {
        std::fs::write(dir.path().join("dataset.json"), value.to_string()).unwrap()
    };
    let mut future = json("dataset.json");
    future["format_version"] = 3.into();
    write(&future);
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("version 3") && e.contains("version 1 to 2"),
        "{e}"
    );
    // a version-2 manifest whose pair names a camera the rig lacks
    let ds = Dataset::open(fixture()).unwrap();
    let mut v2 = serde_json::to_value(&ds.manifest).unwrap();
    v2["rig"]["pairs"][0]["reference"] = "middle".into();
    write(&v2);
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(
        e.contains("dataset.json") && e.contains("\"middle\""),
        "{e}"
    );
    // and a pair asked of a dataset that lacks the camera
    let e = ds.with_pair("left", "top").unwrap_err().to_string();
    assert!(e.contains("\"top\"") && e.contains("left, right"), "{e}");
}

/// Copies the fixture into a fresh folder.
fn fixture_copy() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    let mut stack = vec![fixture()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            let to = dir.path().join(p.strip_prefix(fixture()).unwrap());
            if p.is_dir() {
                std::fs::create_dir_all(&to).unwrap();
                stack.push(p);
            } else {
                std::fs::copy(&p, &to).unwrap();
            }
        }
    }
    dir
}

#[test]
fn an_upgrade_stopped_half_way_is_finished_without_losing_the_old_files() {
    let dir = fixture_copy();
    let path = |name: &str| dir.path().join(name);
    assert!(chi_dataset::upgrade(dir.path()).unwrap());
    let original = |name: &str| std::fs::read(fixture().join(name)).unwrap();
    // as if the run had stopped after writing calibration.json: dataset.json is version 1 again
    std::fs::copy(path("dataset.v1.json"), path("dataset.json")).unwrap();
    assert!(chi_dataset::upgrade(dir.path()).unwrap());
    assert_eq!(
        std::fs::read(path("calibration.v1.json")).unwrap(),
        original("calibration.json")
    );
    assert_eq!(
        std::fs::read(path("dataset.v1.json")).unwrap(),
        original("dataset.json")
    );
    assert!(
        !chi_dataset::upgrade(dir.path()).unwrap(),
        "already version 2"
    );
    // a frame whose views are not the rig's cameras is refused, naming the frame
    let mut manifest: serde_json::Value =
        serde_json::from_slice(&std::fs::read(path("dataset.json")).unwrap()).unwrap();
    manifest["frames"][1]["views"]
        .as_object_mut()
        .unwrap()
        .remove("right");
    std::fs::write(path("dataset.json"), manifest.to_string()).unwrap();
    let e = Dataset::open(dir.path()).unwrap_err().to_string();
    assert!(e.contains("frame 000001") && e.contains("\"right\""), "{e}");
}
