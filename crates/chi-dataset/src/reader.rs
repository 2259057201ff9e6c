//! Opening a dataset folder and reading frames.

use std::path::{Path, PathBuf};

use chi_geometry::{Rig, RigPair, StereoRig, View};

use crate::{
    images, Box2d, DatasetError, FrameInfo, Manifest, ViewData, ViewFlow, ViewLabels, FORMAT_NAME,
    FORMAT_VERSION,
};

/// Reads and checks `dataset.json`: format name and version first, then every field and the
/// rig. A version-1 manifest (one stereo pair) reads as the version-2 manifest of its
/// two-camera rig ([`migrate_v1`]).
pub(crate) fn read_manifest(path: &Path) -> Result<Manifest, DatasetError> {
    let bytes = std::fs::read(path).map_err(DatasetError::io(path))?;
    let json_error = |source| DatasetError::Json {
        path: path.into(),
        source,
    };
    let mut value: serde_json::Value = serde_json::from_slice(&bytes).map_err(json_error)?;
    let format = value
        .get("format")
        .and_then(|f| f.as_str())
        .unwrap_or_default()
        .to_string();
    let version = value
        .get("format_version")
        .and_then(|v| v.as_u64())
        .unwrap_or(0) as u32;
    if format != FORMAT_NAME || !(1..=FORMAT_VERSION).contains(&version) {
        return Err(DatasetError::Format {
            path: path.into(),
            found: format,
            version,
            expected: FORMAT_NAME,
            expected_version: FORMAT_VERSION,
        });
    }
    if version == 1 {
        migrate_v1(&mut value).map_err(json_error)?;
    }
    let manifest: Manifest = serde_json::from_value(value).map_err(json_error)?;
    manifest
        .rig
        .validate()
        .map_err(|source| DatasetError::Rig {
            path: path.into(),
            source,
        })?;
    let cameras: std::collections::BTreeSet<&str> = manifest
        .rig
        .cameras
        .iter()
        .map(|c| c.name.as_str())
        .collect();
    if let Some(frame) = manifest.frames.iter().find(|f| {
        f.views
            .keys()
            .map(String::as_str)
            .ne(cameras.iter().copied())
    }) {
        return Err(DatasetError::Manifest {
            path: path.into(),
            problem: format!(
                "frame {} has views {:?}, but rig.cameras are {:?}; the file is damaged or \
                 edited: render the dataset again",
                frame.id,
                frame.views.keys().collect::<Vec<_>>(),
                cameras
            ),
        });
    }
    Ok(manifest)
}

/// Rewrites a version-1 manifest as version 2 (`docs/dataset-format.md`, "Migration"): its
/// `rig` (one stereo pair) becomes the two-camera rig "left" (at the rig origin) and "right",
/// `fov_deg` goes (each camera has its own), the conventions are this version's. Frame folders
/// and every file in them stay as they are.
pub fn migrate_v1(value: &mut serde_json::Value) -> Result<(), serde_json::Error> {
    use serde::de::Error;
    let object = value
        .as_object_mut()
        .ok_or_else(|| serde_json::Error::custom("a manifest is a JSON object"))?;
    let stereo: StereoRig = serde_json::from_value(
        object
            .remove("rig")
            .ok_or_else(|| serde_json::Error::missing_field("rig"))?,
    )?;
    object.remove("fov_deg");
    object.insert(
        "rig".into(),
        serde_json::to_value(Rig::from_stereo(&stereo))?,
    );
    object.insert("format_version".into(), FORMAT_VERSION.into());
    object.insert(
        "conventions".into(),
        serde_json::to_value(crate::manifest::conventions())?,
    );
    Ok(())
}

/// A dataset folder opened for reading, with the stereo pair its [`View`]s mean.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
    /// The cameras that are [`View::Master`] and [`View::Reference`].
    pub pair: RigPair,
    /// That pair's geometry.
    pub rig: StereoRig,
}

impl Dataset {
    /// Opens a folder written by `DatasetWriter` (or `chi render`), its rig's default pair
    /// selected.
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let dir = dir.as_ref();
        let manifest = read_manifest(&dir.join("dataset.json"))?;
        let pair = manifest.rig.default_pair().clone();
        let rig = manifest
            .rig
            .stereo_pair(&pair.master, &pair.reference)
            .expect("read_manifest validated the rig's pairs");
        Ok(Self {
            dir: dir.into(),
            manifest,
            pair,
            rig,
        })
    }

    /// This dataset with cameras `master` and `reference` as its pair (any two cameras of the
    /// rig), or the error naming the camera or the problem.
    pub fn with_pair(self, master: &str, reference: &str) -> Result<Self, DatasetError> {
        let rig = self
            .manifest
            .rig
            .stereo_pair(master, reference)
            .map_err(|source| DatasetError::Rig {
                path: self.dir.join("dataset.json"),
                source,
            })?;
        Ok(Self {
            pair: RigPair {
                master: master.into(),
                reference: reference.into(),
            },
            rig,
            ..self
        })
    }

    /// The camera that is `view` of the selected pair.
    pub fn camera_of(&self, view: View) -> &str {
        match view {
            View::Master => &self.pair.master,
            View::Reference => &self.pair.reference,
        }
    }

    /// The frame with index `index`, if the manifest lists one.
    pub fn frame(&self, index: usize) -> Option<&FrameInfo> {
        self.manifest.frames.iter().find(|f| f.index == index)
    }

    /// Folder of one view of a frame.
    pub fn view_dir(&self, frame: &FrameInfo, view: View) -> PathBuf {
        self.camera_dir(frame, self.camera_of(view))
    }

    /// Folder of camera `camera`'s view of a frame.
    pub fn camera_dir(&self, frame: &FrameInfo, camera: &str) -> PathBuf {
        self.dir.join("frames").join(&frame.id).join(camera)
    }

    /// Frames whose folder is absent (not yet rendered, or in another shard).
    pub fn missing_frames(&self) -> Vec<&FrameInfo> {
        self.manifest
            .frames
            .iter()
            .filter(|f| !self.dir.join("frames").join(&f.id).is_dir())
            .collect()
    }

    /// Fails naming the first frame whose folder is missing.
    pub fn check_complete(&self) -> Result<(), DatasetError> {
        match self.missing_frames().first() {
            None => Ok(()),
            Some(f) => Err(DatasetError::MissingFrame {
                path: self.dir.clone(),
                frame: f.id.clone(),
                missing: self.dir.join("frames").join(&f.id),
            }),
        }
    }

    /// The path of file `name` of a view of a frame, or the error that it is missing.
    fn view_file(
        &self,
        frame: &FrameInfo,
        camera: &str,
        name: &str,
    ) -> Result<PathBuf, DatasetError> {
        let p = self.camera_dir(frame, camera).join(name);
        if p.is_file() {
            Ok(p)
        } else {
            Err(DatasetError::MissingFrame {
                path: self.dir.clone(),
                frame: frame.id.clone(),
                missing: p,
            })
        }
    }

    /// The lens, intrinsics and size of camera `camera`.
    fn camera(&self, camera: &str) -> Result<&chi_geometry::Camera, DatasetError> {
        self.manifest
            .rig
            .camera(camera)
            .map(|c| &c.camera)
            .map_err(|source| DatasetError::Rig {
                path: self.dir.join("dataset.json"),
                source,
            })
    }

    /// Fails when an image's size is not its camera's.
    fn check_size(&self, camera: &str, p: &Path, (w, h): (u32, u32)) -> Result<(), DatasetError> {
        let cam = self.camera(camera)?;
        if (w, h) != (cam.width, cam.height) {
            return Err(DatasetError::Image {
                path: p.into(),
                problem: format!("is {w}x{h}, the manifest says {}x{}", cam.width, cam.height),
            });
        }
        Ok(())
    }

    /// Reads the normals, instance and class images and boxes of a view of the selected pair
    /// ([`Self::read_camera_labels`]).
    pub fn read_labels(
        &self,
        frame: &FrameInfo,
        view: View,
    ) -> Result<Option<ViewLabels>, DatasetError> {
        self.read_camera_labels(frame, self.camera_of(view))
    }

    /// Reads the normals, instance and class images and boxes of camera `view`'s view of a
    /// frame (`None` for datasets written before they existed), checking sizes against the
    /// camera.
    pub fn read_camera_labels(
        &self,
        frame: &FrameInfo,
        view: &str,
    ) -> Result<Option<ViewLabels>, DatasetError> {
        let listed = |name: &str| self.manifest.view_files.iter().any(|f| f == name);
        if !listed("normal.exr") {
            return Ok(None);
        }
        let p = self.view_file(frame, view, "normal.exr")?;
        let (normal, w, h) = images::read_exr_vectors(&p, &["R", "G", "B"])?;
        self.check_size(view, &p, (w, h))?;
        // ids index the manifest's tables: a larger one is a damaged or foreign file
        let ids =
            |name: &str, table: usize, what: &str| -> Result<Option<Vec<u16>>, DatasetError> {
                if !listed(name) {
                    return Ok(None);
                }
                let p = self.view_file(frame, view, name)?;
                let (v, w, h) = images::read_png_gray16(&p)?;
                self.check_size(view, &p, (w, h))?;
                if let Some(&id) = v.iter().find(|&&id| id as usize > table) {
                    return Err(DatasetError::Image {
                        path: p,
                        problem: format!(
                        "holds id {id}, but the manifest lists {table} {what}; re-render the frame"
                    ),
                    });
                }
                Ok(Some(v))
            };
        let boxes = if listed("boxes.json") {
            let p = self.view_file(frame, view, "boxes.json")?;
            let text = std::fs::read_to_string(&p).map_err(DatasetError::io(&p))?;
            #[derive(serde::Deserialize)]
            struct Boxes {
                boxes: Vec<Box2d>,
            }
            serde_json::from_str::<Boxes>(&text)
                .map_err(|e| DatasetError::Image {
                    path: p.clone(),
                    problem: format!("is not a boxes file: {e}"),
                })?
                .boxes
        } else {
            Vec::new()
        };
        let vectors = |name: &str, channels: &[&str]| -> Result<Vec<f32>, DatasetError> {
            let p = self.view_file(frame, view, name)?;
            let (v, w, h) = images::read_exr_vectors(&p, channels)?;
            self.check_size(view, &p, (w, h))?;
            Ok(v)
        };
        let flow = if listed("flow.exr") {
            let p = self.view_file(frame, view, "flow_valid.png")?;
            let (visible, w, h) = images::read_png_gray(&p)?;
            self.check_size(view, &p, (w, h))?;
            Some(ViewFlow {
                flow: vectors("flow.exr", &["R", "G"])?,
                scene_flow: vectors("scene_flow.exr", &["R", "G", "B"])?,
                visible,
            })
        } else {
            None
        };
        Ok(Some(ViewLabels {
            flow,
            normal,
            instance: ids(
                "instance.png",
                self.manifest.scene.instances.len(),
                "instances",
            )?,
            class: ids("class.png", self.manifest.scene.classes.len(), "classes")?,
            boxes,
        }))
    }

    /// Reads the colour, depth and mask files of a view of the selected pair
    /// ([`Self::read_camera_view`]).
    pub fn read_view(&self, frame: &FrameInfo, view: View) -> Result<ViewData, DatasetError> {
        self.read_camera_view(frame, self.camera_of(view))
    }

    /// Reads the colour, depth and mask files of camera `view`'s view of a frame (not the
    /// labels: [`Self::read_camera_labels`]), checking sizes against the camera.
    pub fn read_camera_view(
        &self,
        frame: &FrameInfo,
        view: &str,
    ) -> Result<ViewData, DatasetError> {
        let cam = self.camera(view)?;
        let file = |name: &str| self.view_file(frame, view, name);
        let check = |p: &Path, size: (u32, u32)| self.check_size(view, p, size);
        let exr = |name: &str| -> Result<Vec<f32>, DatasetError> {
            let p = file(name)?;
            let (v, w, h) = images::read_exr(&p)?;
            check(&p, (w, h))?;
            Ok(v)
        };
        let rgb_path = file("rgb.png")?;
        let (rgb, w, h) = images::read_png_rgb(&rgb_path)?;
        check(&rgb_path, (w, h))?;
        let gray = |name: &str| -> Result<Vec<u8>, DatasetError> {
            let p = file(name)?;
            let (v, w, h) = images::read_png_gray(&p)?;
            check(&p, (w, h))?;
            Ok(v)
        };
        let files = self.manifest.camera_files(view);
        let listed = |name: &str| files.contains(&name);
        let pinhole = listed("depth.exr");
        Ok(ViewData {
            width: cam.width,
            height: cam.height,
            rgb,
            range: exr("range.exr")?,
            depth: if pinhole {
                Some(exr("depth.exr")?)
            } else {
                None
            },
            disparity: if listed("disparity.exr") {
                Some(exr("disparity.exr")?)
            } else {
                None
            },
            mask: gray("mask.png")?,
            foreground: if listed("foreground.png") {
                Some(gray("foreground.png")?)
            } else {
                None
            },
            labels: None,
        })
    }
}
