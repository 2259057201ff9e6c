//! Rendering a whole dataset folder: resumable, shardable, deterministic.

use std::path::PathBuf;
use std::str::FromStr;

use chi_dataset::{
    Box2d, DatasetError, DatasetWriter, FrameInfo, InstanceInfo, Manifest, RenderInfo, SceneInfo,
    ViewData, ViewLabels,
};
use chi_geometry::{Camera, DepthKind, Rig};
use chi_scene::{Scene, SceneError};
use glam::DMat4;
use indicatif::ProgressBar;
use rayon::prelude::*;
use sha2::{Digest, Sha256};

use crate::poses::{make_poses, PoseError, PoseSource};
use crate::{render_view, EnvironmentError, Lighting, Sampling, Sensor, Shader, Tracer, ViewImage};

/// Which frames this process renders: those with `index % count == shard`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, from 0.
    pub index: usize,
    /// Number of shards.
    pub count: usize,
}

impl Shard {
    /// The whole job in one process.
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// Whether frame `i` belongs to this shard.
    pub fn contains(&self, i: usize) -> bool {
        i % self.count == self.index
    }
}

impl FromStr for Shard {
    type Err = String;
    /// Parses "i/n" with 0 <= i < n.
    fn from_str(s: &str) -> Result<Self, String> {
        let bad = || format!("shard {s:?} must be i/n with 0 <= i < n, e.g. 0/4");
        let (i, n) = s.split_once('/').ok_or_else(bad)?;
        let (index, count) = (
            i.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if count == 0 || index >= count {
            return Err(bad());
        }
        Ok(Shard { index, count })
    }
}

/// Why a render job failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    /// The scene could not be loaded.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// Poses could not be made.
    #[error("{scene}: {source}")]
    Poses {
        /// The scene file.
        scene: PathBuf,
        /// Why.
        source: PoseError,
    },
    /// The dataset folder could not be written.
    #[error(transparent)]
    Dataset(#[from] DatasetError),
    /// The environment map could not be used.
    #[error(transparent)]
    Environment(#[from] EnvironmentError),
    /// The rig is unusable.
    #[error("rig: {0}")]
    Rig(#[from] chi_geometry::RigError),
}

/// Everything that defines a rendered dataset.
#[derive(Debug, Clone)]
pub struct RenderJob {
    /// glTF / GLB scene file.
    pub scene: PathBuf,
    /// The cameras and their pairs (a stereo pair: [`Rig::from_stereo`]).
    pub rig: Rig,
    /// Number of frames.
    pub frames: usize,
    /// Colour samples and seed.
    pub sampling: Sampling,
    /// Sun, ambient, sky, environment and the material model.
    pub lighting: Lighting,
    /// Exposure, vignetting and noise of the colour images (ideal by default).
    pub sensor: Sensor,
    /// Where rig poses come from.
    pub poses: PoseSource,
    /// Output folder.
    pub out: PathBuf,
    /// Also write each view's forward optical and scene flow to the next frame.
    pub flow: bool,
    /// Frames per second of a sequence: timestamps `k / fps` in the manifest.
    pub fps: Option<f64>,
    /// Which frames to render here.
    pub shard: Shard,
}

/// What a job did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct JobReport {
    /// Frames rendered by this run.
    pub rendered: usize,
    /// Frames of this shard that were already complete (resumed).
    pub skipped: usize,
    /// Frames of the whole dataset.
    pub total: usize,
}

/// Converts a view of `scene` rendered by `camera` into dataset files: pinhole views get
/// z-depth, and disparity `f B / z` with `focal_baseline`; the view keeps its foreground mask
/// where the scene marks foreground, its instance image and boxes where the scene has
/// instances, its class image where it labels classes.
pub fn view_data(
    image: ViewImage,
    camera: &Camera,
    focal_baseline: Option<f64>,
    scene: &Scene,
) -> ViewData {
    let foreground = scene.has_foreground();
    // depth.exr holds z-depth where that is the model's depth kind
    let z_depth = camera.projection.depth_kind() == DepthKind::ZDepth;
    let disparity = focal_baseline.map(|fb| {
        let fb = fb as f32;
        image
            .z_depth
            .iter()
            .map(|&z| if z > 0.0 { fb / z } else { 0.0 })
            .collect()
    });
    ViewData {
        width: image.width,
        height: image.height,
        rgb: image.rgb,
        range: image.range,
        depth: z_depth.then_some(image.z_depth),
        disparity,
        mask: image.mask,
        foreground: foreground.then_some(image.foreground),
        labels: Some(ViewLabels {
            boxes: if scene.instances.is_empty() {
                Vec::new()
            } else {
                Box2d::from_instances(&image.instance, image.width, |id| {
                    scene.instances[id as usize - 1].class
                })
            },
            normal: image.normal,
            instance: (!scene.instances.is_empty()).then_some(image.instance),
            class: scene.has_classes().then_some(image.class),
            flow: None,
        }),
    }
}

/// Renders every camera's view of the rig at `rig_to_world` (the views in parallel), named by
/// its camera; frame `index` seeds the jitter (camera k of N: seed N index + k).
pub fn render_frame(
    shader: &Shader,
    rig: &Rig,
    rig_to_world: DMat4,
    sampling: Sampling,
    index: usize,
) -> Vec<(String, ViewData)> {
    let focal_baseline = rig.disparity_pair().map(|p| p.focal_baseline());
    let n = rig.cameras.len();
    rig.cameras
        .par_iter()
        .enumerate()
        .map(|(k, c)| {
            let image = render_view(
                shader,
                shader.tracer,
                &c.camera,
                rig_to_world * c.camera_to_rig(),
                sampling,
                (n * index + k) as u64,
            );
            let data = view_data(image, &c.camera, focal_baseline, shader.scene);
            (c.name.clone(), data)
        })
        .collect()
}

/// Adds each view's forward flow from frame `index` to the next to its labels.
pub fn add_flow(
    views: &mut [(String, ViewData)],
    tracer: &Tracer,
    rig: &Rig,
    poses: &[DMat4],
    index: usize,
) {
    for (view, data) in views.iter_mut() {
        let c = rig
            .camera(view)
            .expect("views are named by the rig's cameras");
        let at = |i: usize| poses[i] * c.camera_to_rig();
        let next = (index + 1 < poses.len()).then(|| at(index + 1));
        let flow = crate::view_flow(tracer, &c.camera, at(index), next, &data.range, &data.mask);
        if let Some(labels) = data.labels.as_mut() {
            labels.flow = Some(flow);
        }
    }
}

fn scene_info(job: &RenderJob, scene: &Scene) -> Result<SceneInfo, RenderError> {
    let bytes = std::fs::read(&job.scene).map_err(DatasetError::io(&job.scene))?;
    let sha256 = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    Ok(SceneInfo {
        path: job.scene.display().to_string(),
        sha256,
        triangles: scene.triangles.len(),
        foreground_triangles: scene.triangles.iter().filter(|t| t.foreground).count(),
        instances: scene
            .instances
            .iter()
            .zip(scene.instance_bounds())
            .enumerate()
            .map(|(k, (instance, bounds))| {
                let (min, max) =
                    bounds.map_or(([0.0; 3], [0.0; 3]), |b| (b.min.into(), b.max.into()));
                InstanceInfo {
                    id: (k + 1) as u16,
                    node: instance.node,
                    name: instance.name.clone(),
                    class: instance.class,
                    min,
                    max,
                }
            })
            .collect(),
        classes: scene.classes.clone(),
    })
}

/// Runs the job: loads the scene, builds the BVH, writes (or resumes) the dataset folder and
/// renders this shard's missing frames, advancing `progress` once per frame.
pub fn run(job: &RenderJob, progress: &ProgressBar) -> Result<JobReport, RenderError> {
    job.rig.validate()?;
    let scene = chi_scene::load(&job.scene)?;
    let tracer = Tracer::new(&scene);
    let poses =
        make_poses(&job.poses, &scene, job.frames, job.sampling.seed).map_err(|source| {
            RenderError::Poses {
                scene: job.scene.clone(),
                source,
            }
        })?;
    let render = RenderInfo {
        spp: job.sampling.spp,
        seed: job.sampling.seed,
        lighting: serde_json::to_value(&job.lighting).expect("lighting serialises"),
        poses: serde_json::to_value(&job.poses).expect("pose source serialises"),
        flow: job.flow,
        fps: job.fps,
        sensor: (!job.sensor.is_ideal())
            .then(|| serde_json::to_value(job.sensor).expect("sensor serialises")),
    };
    let manifest = Manifest::new(scene_info(job, &scene)?, job.rig.clone(), render, &poses);
    let writer = DatasetWriter::create_or_resume(&job.out, manifest)?;
    let environment = job
        .lighting
        .environment
        .as_ref()
        .map(|e| e.load())
        .transpose()?;
    let shader = Shader {
        environment: environment.as_ref(),
        sensor: job.sensor,
        ..Shader::new(&scene, &tracer, job.lighting.clone())
    };
    let mine: Vec<_> = writer
        .manifest()
        .frames
        .iter()
        .filter(|f| job.shard.contains(f.index))
        .collect();
    let mut todo = Vec::new();
    for frame in &mine {
        if !writer.is_done(frame)? {
            todo.push(frame);
        }
    }
    progress.set_length(todo.len() as u64);
    let write = |frame: &FrameInfo, views: &[(String, ViewData)]| {
        writer.write_frame(frame, views).map(|()| progress.inc(1))
    };
    // each frame's files are written while the next frame renders
    let mut rendered: Option<(&FrameInfo, Vec<(String, ViewData)>)> = None;
    for &frame in &todo {
        let previous = rendered.take();
        let (written, views) = rayon::join(
            || previous.map_or(Ok(()), |(f, views)| write(f, &views)),
            || {
                let mut views = render_frame(
                    &shader,
                    &job.rig,
                    poses[frame.index],
                    job.sampling,
                    frame.index,
                );
                if job.flow {
                    add_flow(&mut views, &tracer, &job.rig, &poses, frame.index);
                }
                views
            },
        );
        written?;
        rendered = Some((frame, views));
    }
    if let Some((frame, views)) = rendered {
        write(frame, &views)?;
    }
    Ok(JobReport {
        rendered: todo.len(),
        skipped: mine.len() - todo.len(),
        total: poses.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_parse_and_partition_frames() {
        let s: Shard = "1/3".parse().unwrap();
        assert_eq!(s, Shard { index: 1, count: 3 });
        assert_eq!(
            (0..9).filter(|&i| s.contains(i)).collect::<Vec<_>>(),
            vec![1, 4, 7]
        );
        for bad in ["3/3", "1", "a/2", "0/0"] {
            assert!(bad.parse::<Shard>().unwrap_err().contains(bad));
        }
    }
}
