//! Creating or resuming a dataset folder, and writing whole frames atomically.

use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::{
    images, write_atomic, Calibration, DatasetError, FrameInfo, Manifest, ViewData, WriterLock,
};

/// Writes a dataset folder. Frames are written into `frames/.<id>.partial/` and renamed to
/// `frames/<id>/` when complete, so a frame folder either is whole or does not exist. One
/// writer at a time: the folder's [`WriterLock`] is held for the writer's lifetime.
pub struct DatasetWriter {
    dir: PathBuf,
    manifest: Manifest,
    _lock: WriterLock,
}

pub(crate) fn to_json<T: serde::Serialize>(value: &T) -> Vec<u8> {
    let mut bytes = serde_json::to_vec_pretty(value).expect("manifest types always serialise");
    bytes.push(b'\n');
    bytes
}

/// The first place where two JSON values differ: (path, a, b).
pub(crate) fn first_difference(
    a: &serde_json::Value,
    b: &serde_json::Value,
    path: &str,
) -> Option<(String, String, String)> {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(x), Value::Object(y)) => {
            let keys: std::collections::BTreeSet<_> = x.keys().chain(y.keys()).collect();
            keys.into_iter().find_map(|k| {
                let (va, vb) = (
                    x.get(k).unwrap_or(&Value::Null),
                    y.get(k).unwrap_or(&Value::Null),
                );
                first_difference(va, vb, &format!("{path}.{k}"))
            })
        }
        (Value::Array(x), Value::Array(y)) if x.len() == y.len() => x
            .iter()
            .zip(y)
            .enumerate()
            .find_map(|(i, (va, vb))| first_difference(va, vb, &format!("{path}[{i}]"))),
        _ if a == b => None,
        _ => {
            let short = |v: &Value| {
                let s = v.to_string();
                if s.len() > 80 {
                    format!("{}...", &s[..80])
                } else {
                    s
                }
            };
            Some((path.trim_start_matches('.').to_string(), short(a), short(b)))
        }
    }
}

/// Fails with the first differing field when an existing manifest differs from the requested one.
pub(crate) fn ensure_same(
    path: &Path,
    existing: &Manifest,
    requested: &Manifest,
) -> Result<(), DatasetError> {
    let (a, b) = (
        serde_json::to_value(existing),
        serde_json::to_value(requested),
    );
    let (a, b) = (
        a.expect("manifest serialises"),
        b.expect("manifest serialises"),
    );
    match first_difference(&a, &b, "") {
        None => Ok(()),
        Some((field, existing, requested)) => Err(DatasetError::Mismatch {
            path: path.into(),
            field,
            existing,
            requested,
        }),
    }
}

impl DatasetWriter {
    /// Creates the folder with `dataset.json` and `calibration.json`, or resumes one that holds
    /// the same manifest (fails naming the first differing field otherwise). Fails at once
    /// with [`DatasetError::Locked`] while another process writes the folder. Leftover partial
    /// frames of a killed run are removed.
    pub fn create_or_resume(dir: &Path, manifest: Manifest) -> Result<Self, DatasetError> {
        let frames = dir.join("frames");
        std::fs::create_dir_all(&frames).map_err(DatasetError::io(&frames))?;
        let lock = WriterLock::acquire(dir)?;
        let manifest_path = dir.join("dataset.json");
        if manifest_path.exists() {
            let existing = crate::reader::read_manifest(&manifest_path)?;
            ensure_same(&manifest_path, &existing, &manifest)?;
        } else {
            write_atomic(
                &dir.join("calibration.json"),
                &to_json(&Calibration::of(&manifest.rig)),
            )?;
            write_atomic(&manifest_path, &to_json(&manifest))?;
        }
        for entry in std::fs::read_dir(&frames).map_err(DatasetError::io(&frames))? {
            let path = entry.map_err(DatasetError::io(&frames))?.path();
            if path.extension().is_some_and(|e| e == "partial") {
                std::fs::remove_dir_all(&path).map_err(DatasetError::io(&path))?;
            }
        }
        Ok(Self {
            dir: dir.into(),
            manifest,
            _lock: lock,
        })
    }

    /// The manifest being written.
    pub fn manifest(&self) -> &Manifest {
        &self.manifest
    }

    /// Whether a frame's folder is already complete: every view's folder holds every file of
    /// the manifest's `view_files` that its camera has ([`Manifest::camera_files`]). A frame folder that lacks one (written by a chi without
    /// the writer lock, or damaged since) is removed, so the frame is written again.
    pub fn is_done(&self, frame: &FrameInfo) -> Result<bool, DatasetError> {
        let dir = self.dir.join("frames").join(&frame.id);
        if !dir.is_dir() {
            return Ok(false);
        }
        let complete = frame.views.keys().all(|view| {
            self.manifest
                .camera_files(view)
                .iter()
                .all(|file| dir.join(view).join(file).is_file())
        });
        if !complete {
            std::fs::remove_dir_all(&dir).map_err(DatasetError::io(&dir))?;
        }
        Ok(complete)
    }

    /// Writes every file of a frame (each view under its camera's name), then publishes the
    /// frame folder with one rename.
    pub fn write_frame(
        &self,
        frame: &FrameInfo,
        views: &[(String, ViewData)],
    ) -> Result<(), DatasetError> {
        let partial = self
            .dir
            .join("frames")
            .join(format!(".{}.partial", frame.id));
        if partial.exists() {
            std::fs::remove_dir_all(&partial).map_err(DatasetError::io(&partial))?;
        }
        // the views' files are encoded and written in parallel
        views.par_iter().try_for_each(|(view, data)| {
            let dir = partial.join(view);
            std::fs::create_dir_all(&dir).map_err(DatasetError::io(&dir))?;
            write_view(&dir, data)
        })?;
        let done = self.dir.join("frames").join(&frame.id);
        std::fs::rename(&partial, &done).map_err(DatasetError::io(&done))
    }
}

/// One file of a view to encode and write.
type FileJob<'a> = Box<dyn Fn() -> Result<(), DatasetError> + Send + Sync + 'a>;

/// Writes every file of one view, encoding them in parallel.
fn write_view(dir: &Path, v: &ViewData) -> Result<(), DatasetError> {
    let (w, h) = (v.width, v.height);
    let at = |name: &str| dir.join(name);
    let mut files: Vec<FileJob> = vec![
        Box::new(move || images::write_png_rgb(&at("rgb.png"), &v.rgb, w, h)),
        Box::new(move || images::write_exr(&at("range.exr"), &v.range, w, h)),
        Box::new(move || images::write_png_gray(&at("mask.png"), &v.mask, w, h)),
    ];
    if let Some(depth) = &v.depth {
        files.push(Box::new(move || {
            images::write_exr(&at("depth.exr"), depth, w, h)
        }));
    }
    if let Some(foreground) = &v.foreground {
        files.push(Box::new(move || {
            images::write_png_gray(&at("foreground.png"), foreground, w, h)
        }));
    }
    if let Some(disparity) = &v.disparity {
        files.push(Box::new(move || {
            images::write_exr(&at("disparity.exr"), disparity, w, h)
        }));
    }
    if let Some(labels) = &v.labels {
        files.push(Box::new(move || {
            images::write_exr_vectors(&at("normal.exr"), &labels.normal, &["R", "G", "B"], w, h)
        }));
        if let Some(instance) = &labels.instance {
            files.push(Box::new(move || {
                images::write_png_gray16(&at("instance.png"), instance, w, h)
            }));
            files.push(Box::new(move || {
                let boxes = serde_json::json!({ "boxes": labels.boxes });
                crate::write_atomic(&at("boxes.json"), &to_json(&boxes))
            }));
        }
        if let Some(class) = &labels.class {
            files.push(Box::new(move || {
                images::write_png_gray16(&at("class.png"), class, w, h)
            }));
        }
        if let Some(flow) = &labels.flow {
            files.push(Box::new(move || {
                images::write_exr_vectors(&at("flow.exr"), &flow.flow, &["R", "G"], w, h)
            }));
            files.push(Box::new(move || {
                let scene_flow = at("scene_flow.exr");
                images::write_exr_vectors(&scene_flow, &flow.scene_flow, &["R", "G", "B"], w, h)
            }));
            files.push(Box::new(move || {
                images::write_png_gray(&at("flow_valid.png"), &flow.visible, w, h)
            }));
        }
    }
    files.par_iter().try_for_each(|write| write())
}
