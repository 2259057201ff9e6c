//! Tiny datasets rendered once per test binary (into cargo's target tmp folder) from
//! procedural room scenes, plus geometry helpers for checking batches against the scene.

#![allow(dead_code)] // each test binary uses a subset

use std::path::{Path, PathBuf};
use std::sync::{Mutex, OnceLock};

use chi_geometry::{Camera, Orientation, Rig, RigCamera, RigPair, RigRotation, StereoRig};
use chi_render::job::{RenderJob, Shard};
use chi_render::poses::PoseSource;
use chi_render::{Lighting, Sampling};
use chi_scenegen::{SceneKind, SceneParams};

/// A rendered dataset and the scene it came from.
pub struct Rendered {
    /// Dataset folder.
    pub dir: PathBuf,
    /// The .glb scene file.
    pub scene: PathBuf,
}

fn root() -> PathBuf {
    static ROOT: OnceLock<PathBuf> = OnceLock::new();
    ROOT.get_or_init(|| {
        let root = Path::new(env!("CARGO_TARGET_TMPDIR"))
            .join(format!("chi-train-{}", env!("CARGO_CRATE_NAME")));
        let _ = std::fs::remove_dir_all(&root);
        std::fs::create_dir_all(&root).unwrap();
        root
    })
    .clone()
}

fn render(name: &str, scene_seed: u64, camera: Camera, frames: usize) -> Rendered {
    render_rig(
        name,
        scene_seed,
        Rig::from_stereo(&StereoRig::new(camera, 0.3)),
        frames,
    )
}

fn render_rig(name: &str, scene_seed: u64, rig: Rig, frames: usize) -> Rendered {
    let root = root();
    let scene = root.join(format!("room-{scene_seed}.glb"));
    {
        // Datasets of one scene may be rendered by parallel tests: write the scene once.
        static WRITING: Mutex<()> = Mutex::new(());
        let _guard = WRITING.lock().unwrap_or_else(|e| e.into_inner());
        if !scene.exists() {
            chi_scenegen::write_glb(&SceneParams::new(SceneKind::Room, scene_seed), &scene)
                .unwrap();
        }
    }
    let dir = root.join(name);
    let job = RenderJob {
        scene: scene.clone(),
        rig,
        frames,
        sampling: Sampling { spp: 2, seed: 5 },
        lighting: Lighting::default(),
        sensor: Default::default(),
        poses: PoseSource::Random {
            clearance: 0.4,
            max_pitch_deg: 10.0,
            max_roll_deg: 30.0,
        },
        out: dir.clone(),
        shard: Shard::ALL,
        flow: false,
        fps: None,
    };
    chi_render::job::run(&job, &indicatif::ProgressBar::hidden()).unwrap();
    Rendered { dir, scene }
}

/// As [`pinhole`] (2 frames), with the reference camera toed in by 4 and rolled by 3 degrees.
pub fn rotated() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let rotation = RigRotation {
            toe_in_deg: 4.0,
            pitch_deg: 0.0,
            roll_deg: 3.0,
        };
        let camera = Camera::pinhole_hfov(128, 64, 90.0).unwrap();
        render_rig(
            "rotated",
            1,
            Rig::from_stereo(&StereoRig::new(camera, 0.3).with_rotation(rotation)),
            2,
        )
    })
}

/// A four-camera rig, 2 frames of room seed 1: pinhole cameras "left", "middle" and "right"
/// (128x64, 90 deg) 0.15 m apart along x, and a 190-degree fisheye "fisheye" (64x64) above the
/// middle one; one pair listed, left/right.
pub fn trinocular_and_fisheye() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let pinhole = Camera::pinhole_hfov(128, 64, 90.0).unwrap();
        let camera = |name: &str, camera, x, y| RigCamera {
            name: name.into(),
            camera,
            position: glam::DVec3::new(x, y, 0.0),
            orientation: Orientation::default(),
        };
        let rig = Rig::new(
            vec![
                camera("left", pinhole, 0.0, 0.0),
                camera("middle", pinhole, 0.15, 0.0),
                camera("right", pinhole, 0.3, 0.0),
                camera(
                    "fisheye",
                    Camera::equidistant_fov(64, 64, 190.0).unwrap(),
                    0.15,
                    -0.1,
                ),
            ],
            vec![RigPair {
                master: "left".into(),
                reference: "right".into(),
            }],
        )
        .unwrap();
        render_rig("trinocular-and-fisheye", 1, rig, 2)
    })
}

/// A rig of a "left" camera at the origin and a "right" one 0.3 m to its right (the pair
/// left/right), 2 frames of room seed 1 rendered into the fixture `name`.
fn left_right(name: &str, left: Camera, right: Camera) -> Rendered {
    let camera = |name: &str, camera, x| RigCamera {
        name: name.into(),
        camera,
        position: glam::DVec3::new(x, 0.0, 0.0),
        orientation: Orientation::default(),
    };
    let rig = Rig::new(
        vec![camera("left", left, 0.0), camera("right", right, 0.3)],
        vec![RigPair {
            master: "left".into(),
            reference: "right".into(),
        }],
    )
    .unwrap();
    render_rig(name, 1, rig, 2)
}

/// Two unlike pinhole cameras of one size, 2 frames of room seed 1, pair left/right 0.3 m
/// apart: "left" 128x64 at 90 deg (f = 64, centred), "right" 128x64 with its own intrinsics (f =
/// 52, principal point (61, 33.5)), as two calibrated cameras of a real rig differ.
pub fn unlike_pinholes() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let right = chi_geometry::Intrinsics {
            fx: 52.0,
            fy: 52.0,
            cx: 61.0,
            cy: 33.5,
        };
        left_right(
            "unlike-pinholes",
            Camera::pinhole_hfov(128, 64, 90.0).unwrap(),
            Camera::pinhole(128, 64, right).unwrap(),
        )
    })
}

/// A pair of two image sizes: a 128x64 pinhole (90 deg) master and a 192x96 pinhole (also 90
/// deg) reference 0.3 m to its right, 2 frames of room seed 1.
pub fn unlike_sizes() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        left_right(
            "unlike-sizes",
            Camera::pinhole_hfov(128, 64, 90.0).unwrap(),
            Camera::pinhole_hfov(192, 96, 90.0).unwrap(),
        )
    })
}

/// 128x64 pinhole (90 deg), 4 frames of room seed 1.
pub fn pinhole() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        render(
            "pinhole",
            1,
            Camera::pinhole_hfov(128, 64, 90.0).unwrap(),
            4,
        )
    })
}

/// 128x64 pinhole (90 deg), 2 frames of room seed 2 (another scene).
pub fn pinhole_other_scene() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        render(
            "pinhole-other",
            2,
            Camera::pinhole_hfov(128, 64, 90.0).unwrap(),
            2,
        )
    })
}

/// 64x64 equidistant fisheye (190 deg), 2 frames of room seed 1.
pub fn fisheye() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        render(
            "fisheye",
            1,
            Camera::equidistant_fov(64, 64, 190.0).unwrap(),
            2,
        )
    })
}

/// 40x24 pinhole, 1 frame: a size the `micro` model (input multiple 16) cannot take.
pub fn odd_size() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        render(
            "odd-size",
            1,
            Camera::pinhole_hfov(40, 24, 90.0).unwrap(),
            1,
        )
    })
}

/// Copies a dataset folder (recursively) to `to`.
pub fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for entry in std::fs::read_dir(from).unwrap() {
        let entry = entry.unwrap();
        let target = to.join(entry.file_name());
        if entry.file_type().unwrap().is_dir() {
            copy_dir(&entry.path(), &target);
        } else {
            std::fs::copy(entry.path(), target).unwrap();
        }
    }
}

/// 64x48 Kannala-Brandt fisheye (200 deg, fx != fy: an elliptical image circle that the
/// 8-pixel token grid cuts), 2 frames of room seed 1.
pub fn kannala_brandt() -> &'static Rendered {
    static R: OnceLock<Rendered> = OnceLock::new();
    R.get_or_init(|| {
        let k = chi_geometry::Intrinsics {
            fx: 14.0,
            fy: 11.0,
            cx: 31.5,
            cy: 23.5,
        };
        render(
            "kannala-brandt",
            1,
            Camera::kannala_brandt(64, 48, k, [0.05, -0.01, 0.002, 0.0], 200.0).unwrap(),
            2,
        )
    })
}
