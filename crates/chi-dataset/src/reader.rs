//! Opening a dataset folder and reading frames.

use std::path::{Path, PathBuf};

use chi_geometry::View;

use crate::{
    images, Box2d, DatasetError, FrameInfo, Manifest, ViewData, ViewFlow, ViewLabels, FORMAT_NAME,
    FORMAT_VERSION,
};

/// Reads and checks `dataset.json`: format name and version first, then every field.
pub(crate) fn read_manifest(path: &Path) -> Result<Manifest, DatasetError> {
    let bytes = std::fs::read(path).map_err(DatasetError::io(path))?;
    let json_error = |source| DatasetError::Json {
        path: path.into(),
        source,
    };
    let value: serde_json::Value = serde_json::from_slice(&bytes).map_err(json_error)?;
    let format = value
        .get("format")
        .and_then(|f| f.as_str())
        .unwrap_or_default()
        .to_string();
    let version = value
        .get("format_version")
        .and_then(|v| v.as_u64())
        .unwrap_or(0) as u32;
    if format != FORMAT_NAME || version != FORMAT_VERSION {
        return Err(DatasetError::Format {
            path: path.into(),
            found: format,
            version,
            expected: FORMAT_NAME,
            expected_version: FORMAT_VERSION,
        });
    }
    serde_json::from_slice(&bytes).map_err(json_error)
}

/// A dataset folder opened for reading.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// The folder.
    pub dir: PathBuf,
    /// Its manifest.
    pub manifest: Manifest,
}

impl Dataset {
    /// Opens a folder written by `DatasetWriter` (or `chi render`).
    pub fn open(dir: impl AsRef<Path>) -> Result<Self, DatasetError> {
        let dir = dir.as_ref();
        let manifest = read_manifest(&dir.join("dataset.json"))?;
        Ok(Self {
            dir: dir.into(),
            manifest,
        })
    }

    /// The frame with index `index`, if the manifest lists one.
    pub fn frame(&self, index: usize) -> Option<&FrameInfo> {
        self.manifest.frames.iter().find(|f| f.index == index)
    }

    /// Folder of one view of a frame.
    pub fn view_dir(&self, frame: &FrameInfo, view: View) -> PathBuf {
        self.dir.join("frames").join(&frame.id).join(view.name())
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
        view: View,
        name: &str,
    ) -> Result<PathBuf, DatasetError> {
        let p = self.view_dir(frame, view).join(name);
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

    /// Fails when an image's size is not the manifest camera's.
    fn check_size(&self, p: &Path, (w, h): (u32, u32)) -> Result<(), DatasetError> {
        let cam = &self.manifest.rig.camera;
        if (w, h) != (cam.width, cam.height) {
            return Err(DatasetError::Image {
                path: p.into(),
                problem: format!("is {w}x{h}, the manifest says {}x{}", cam.width, cam.height),
            });
        }
        Ok(())
    }

    /// Reads the normals, instance and class images and boxes of a view (`None` for datasets
    /// written before they existed), checking sizes against the manifest's camera.
    pub fn read_labels(
        &self,
        frame: &FrameInfo,
        view: View,
    ) -> Result<Option<ViewLabels>, DatasetError> {
        let listed = |name: &str| self.manifest.view_files.iter().any(|f| f == name);
        if !listed("normal.exr") {
            return Ok(None);
        }
        let p = self.view_file(frame, view, "normal.exr")?;
        let (normal, w, h) = images::read_exr_vectors(&p, &["R", "G", "B"])?;
        self.check_size(&p, (w, h))?;
        // ids index the manifest's tables: a larger one is a damaged or foreign file
        let ids =
            |name: &str, table: usize, what: &str| -> Result<Option<Vec<u16>>, DatasetError> {
                if !listed(name) {
                    return Ok(None);
                }
                let p = self.view_file(frame, view, name)?;
                let (v, w, h) = images::read_png_gray16(&p)?;
                self.check_size(&p, (w, h))?;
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
            self.check_size(&p, (w, h))?;
            Ok(v)
        };
        let flow = if listed("flow.exr") {
            let p = self.view_file(frame, view, "flow_valid.png")?;
            let (visible, w, h) = images::read_png_gray(&p)?;
            self.check_size(&p, (w, h))?;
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

    /// Reads the colour, depth and mask files of one view of a frame (not the labels:
    /// [`Self::read_labels`]), checking sizes against the manifest's camera.
    pub fn read_view(&self, frame: &FrameInfo, view: View) -> Result<ViewData, DatasetError> {
        let cam = &self.manifest.rig.camera;
        let file = |name: &str| self.view_file(frame, view, name);
        let check = |p: &Path, size: (u32, u32)| self.check_size(p, size);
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
        let listed = |name: &str| self.manifest.view_files.iter().any(|f| f == name);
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
