//! `dataset.json`: everything needed to use a dataset without reading chi's code.

use std::collections::BTreeMap;

use chi_geometry::{DepthKind, Rig};
use glam::DMat4;
use serde::{Deserialize, Serialize};

/// Value of the manifest's `format` field.
pub const FORMAT_NAME: &str = "chi-stereo-dataset";
/// Version of the format described in `docs/dataset-format.md` (version 2: N-camera rigs;
/// version-1 manifests, one stereo pair, still read: [`crate::Dataset::open`] migrates them).
pub const FORMAT_VERSION: u32 = 2;

/// The program that wrote the dataset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ToolInfo {
    /// Program name ("chi").
    pub name: String,
    /// Program version.
    pub version: String,
}

/// The scene the dataset was rendered from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneInfo {
    /// Path as given on the command line.
    pub path: String,
    /// SHA-256 of the scene file's bytes, lower-case hex.
    pub sha256: String,
    /// Triangles after loading (degenerate ones dropped).
    pub triangles: usize,
    /// Triangles of nodes marked foreground (glTF node extras `chi.foreground`); when
    /// non-zero every view has `foreground.png`. Absent in older manifests: 0.
    #[serde(default)]
    pub foreground_triangles: usize,
    /// Object instances (one per glTF mesh node): id `k` of `instance.png` is entry `k - 1`.
    /// Absent in older manifests (then views have no instance, class or box files).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub instances: Vec<InstanceInfo>,
    /// Semantic class names: id `k` of `class.png` is entry `k - 1` (glTF node extras
    /// `chi.class`). Empty when the scene labels none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub classes: Vec<String>,
}

/// One object instance of the scene and its 3D box.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InstanceInfo {
    /// The id in `instance.png` (from 1).
    pub id: u16,
    /// The glTF node's index.
    pub node: usize,
    /// The glTF node's name, or "node <index>".
    pub name: String,
    /// Class id (from 1; 0 for unlabelled).
    pub class: u16,
    /// World-space axis-aligned box of its triangles, metres: smallest corner.
    pub min: [f32; 3],
    /// Largest corner.
    pub max: [f32; 3],
}

/// How the images were rendered.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RenderInfo {
    /// Colour samples per pixel (ground truth always uses the pixel-centre ray).
    pub spp: u32,
    /// Seed of poses and sample jitter.
    pub seed: u64,
    /// Lighting parameters (see the renderer's `Lighting`).
    pub lighting: serde_json::Value,
    /// Where the poses came from (see the renderer's `PoseSource`).
    pub poses: serde_json::Value,
    /// Whether views hold the forward flow to the next frame (`flow.exr`, `scene_flow.exr`,
    /// `flow_valid.png`). Absent in older manifests: false.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub flow: bool,
    /// Frames per second of a sequence (`chi render --fps`): frame k is at `k / fps` seconds
    /// (`frames[k].time`). Absent for unordered poses and in older manifests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub fps: Option<f64>,
    /// Sensor effects on the colour images (see the renderer's `Sensor`); absent for an ideal
    /// sensor and in older manifests.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sensor: Option<serde_json::Value>,
}

/// Camera-to-world pose of one view: 4x4, row-major, OpenCV camera frame, world in metres.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ViewPose {
    /// Camera-to-world matrix, rows.
    pub camera_to_world: [[f64; 4]; 4],
}

/// One frame: the rig pose and every camera's pose.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrameInfo {
    /// Frame number, from 0.
    pub index: usize,
    /// Folder name under `frames/` (six digits).
    pub id: String,
    /// Rig-to-world, rows (the rig frame is where `rig.cameras[].position` and `orientation`
    /// place the cameras; for a two-camera rig made by `chi render`'s flags, the left camera's).
    pub rig_to_world: [[f64; 4]; 4],
    /// Timestamp, seconds from frame 0 (`index / render.fps`); only for sequences rendered
    /// with `--fps`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub time: Option<f64>,
    /// Per-view poses, keyed by camera name (`rig.cameras[].name`; "left" and "right" for a
    /// stereo pair made by `chi render`'s flags).
    pub views: BTreeMap<String, ViewPose>,
}

/// The whole manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Manifest {
    /// Always [`FORMAT_NAME`].
    pub format: String,
    /// Always [`FORMAT_VERSION`] for this reader.
    pub format_version: u32,
    /// Writer program.
    pub tool: ToolInfo,
    /// Source scene.
    pub scene: SceneInfo,
    /// The cameras (lens, intrinsics, size, pose in the rig frame) and the stereo pairs.
    pub rig: Rig,
    /// Render settings.
    pub render: RenderInfo,
    /// Files written per view, e.g. "rgb.png".
    pub view_files: Vec<String>,
    /// The conventions of every quantity, in words.
    pub conventions: BTreeMap<String, String>,
    /// Every frame of the dataset (shards write subsets of them).
    pub frames: Vec<FrameInfo>,
}

/// A matrix as rows.
pub fn to_rows(m: DMat4) -> [[f64; 4]; 4] {
    m.transpose().to_cols_array_2d()
}

/// A matrix from rows.
pub fn from_rows(rows: &[[f64; 4]; 4]) -> DMat4 {
    DMat4::from_cols_array_2d(rows).transpose()
}

/// Six-digit frame folder name.
pub fn frame_id(index: usize) -> String {
    format!("{index:06}")
}

pub(crate) fn conventions() -> BTreeMap<String, String> {
    [
        ("camera_frame", "OpenCV: x right, y down, z forward along the optical axis"),
        ("world_frame", "the glTF scene's world: y up, metres"),
        ("matrices", "4x4 row-major; camera_to_world maps camera coordinates to world coordinates"),
        ("pixel_coordinates", "the centre of pixel (column i, row j) is at (i, j); the principal point uses the same convention (OpenCV)"),
        ("views", "one folder per camera of rig.cameras, named by it; a camera's camera_to_rig is its orientation (Ry(yaw) Rx(pitch) Rz(roll), degrees; yaw turns the optical axis towards +x, pitch towards -y, roll turns x towards y) and its position (metres, rig frame, OpenCV axes); frames[].views[name].camera_to_world = rig_to_world * camera_to_rig; rig.pairs lists the stereo pairs (master, reference), the first being the default; calibration.json gives every camera and pair in OpenCV form"),
        ("range", "range.exr: Euclidean distance from the optical centre to the surface along the pixel-centre ray, metres, float32"),
        ("depth", "depth.exr (pinhole cameras only): z-depth, the distance along the optical axis, metres, float32"),
        ("disparity", "disparity.exr (two-camera rigs whose pair is a rectified pinhole pair only: like cameras, the reference on the master's +x axis, neither turned): fx * baseline / z, pixels; the match of master pixel x is reference pixel x - disparity on the same row"),
        ("mask", "mask.png: 255 where the pixel-centre ray is inside the field of view and hit geometry, else 0"),
        ("invalid", "pixels outside the mask hold 0 in every depth file"),
        ("rgb", "rgb.png: 8-bit sRGB, mean of spp stratified samples per pixel; samples outside the fisheye circle are black"),
        ("exr", "single float32 channel named Y, lossless compression"),
        ("foreground", "foreground.png (only when the scene marks foreground nodes with glTF extras chi.foreground): 255 where the pixel-centre ray hit a foreground triangle, else 0; the fg/bg split of KITTI's D1"),
        ("fisheye", "equidistant: pixel radius r = f * theta from the principal point; kannala_brandt: r = f * theta (1 + k1 theta^2 + k2 theta^4 + k3 theta^6 + k4 theta^8), as cv2.fisheye; equisolid r = 2 f sin(theta/2); stereographic r = 2 f tan(theta/2); orthographic r = f sin(theta); double_sphere, unified (cv2.omnidir) and extended_unified as docs/conventions.md writes them"),
        ("normal", "normal.exr: unit geometric normal of the surface hit by the pixel-centre ray, camera frame, turned towards the camera; float32 channels R, G, B = x, y, z; 0 outside the mask"),
        ("instance", "instance.png: 16-bit id of the glTF mesh node hit by the pixel-centre ray (scene.instances[id - 1]), 0 where nothing was hit"),
        ("class", "class.png (only when the scene labels classes with glTF node extras chi.class, inherited by descendants): 16-bit class id (scene.classes[id - 1]), 0 for unlabelled or no hit"),
        ("flow", "flow.exr (datasets rendered with --flow): forward optical flow to the next frame of the same view, float32 channels R, G = du, dv pixels, where the pixel-centre ray's surface point projects in the next frame (0 elsewhere and in the last frame); scene_flow.exr: that point's position in the next frame's camera minus its position in this one, metres, channels R, G, B = x, y, z; flow_valid.png: 255 where the point is visible in the next frame (inside its image, not occluded)"),
        ("boxes", "boxes.json: {\"boxes\": [{instance, class, x: [left, right], y: [top, bottom], pixels}]}: inclusive pixel extent and visible pixel count of every instance in instance.png; 3D boxes are scene.instances[].min/max (world)"),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v.to_string()))
    .collect()
}

impl Manifest {
    /// Builds a manifest for `poses` (rig-to-world per frame) of the rig.
    pub fn new(scene: SceneInfo, rig: Rig, render: RenderInfo, poses: &[DMat4]) -> Self {
        let mut view_files = vec!["rgb.png", "range.exr", "mask.png"];
        if rig
            .cameras
            .iter()
            .any(|c| c.camera.projection.depth_kind() == DepthKind::ZDepth)
        {
            view_files.push("depth.exr");
        }
        if rig.has_disparity() {
            view_files.push("disparity.exr");
        }
        if scene.foreground_triangles > 0 {
            view_files.push("foreground.png");
        }
        view_files.push("normal.exr");
        if !scene.instances.is_empty() {
            view_files.extend(["instance.png", "boxes.json"]);
        }
        if !scene.classes.is_empty() {
            view_files.push("class.png");
        }
        if render.flow {
            view_files.extend(["flow.exr", "scene_flow.exr", "flow_valid.png"]);
        }
        let frames = poses
            .iter()
            .enumerate()
            .map(|(index, &pose)| FrameInfo {
                index,
                id: frame_id(index),
                rig_to_world: to_rows(pose),
                time: render.fps.map(|fps| index as f64 / fps),
                views: rig
                    .cameras
                    .iter()
                    .map(|c| {
                        let camera_to_world = to_rows(pose * c.camera_to_rig());
                        (c.name.clone(), ViewPose { camera_to_world })
                    })
                    .collect(),
            })
            .collect();
        Self {
            format: FORMAT_NAME.into(),
            format_version: FORMAT_VERSION,
            tool: ToolInfo {
                name: "chi".into(),
                version: env!("CARGO_PKG_VERSION").into(),
            },
            scene,
            rig,
            render,
            view_files: view_files.into_iter().map(String::from).collect(),
            conventions: conventions(),
            frames,
        }
    }

    /// Camera-to-world of camera `camera`'s view of a frame.
    pub fn view_to_world(&self, frame: &FrameInfo, camera: &str) -> DMat4 {
        from_rows(&frame.views[camera].camera_to_world)
    }

    /// The files of `view_files` that camera `camera`'s views hold: `depth.exr` only for
    /// pinhole (z-depth) cameras.
    pub fn camera_files(&self, camera: &str) -> Vec<&str> {
        let z_depth = self
            .rig
            .camera(camera)
            .is_ok_and(|c| c.camera.projection.depth_kind() == DepthKind::ZDepth);
        self.view_files
            .iter()
            .map(String::as_str)
            .filter(|f| z_depth || *f != "depth.exr")
            .collect()
    }
}
