//! Datasets: per frame every camera's colour, ground-truth depth and mask; the whole rig in 3D
//! (pinhole cameras as `Pinhole`, fisheye cameras as back-projected points and a lens outline,
//! each camera labelled at its centre, the rig frame's axes and a line along each stereo
//! pair); the scene mesh; a blueprint.

use std::path::PathBuf;

use chi_dataset::{Dataset, FrameInfo, Manifest, ViewData, ViewLabels};
use chi_geometry::{Camera, Projection, Rig};
use glam::{DMat4, DVec2, DVec3};
use rerun::blueprint::{
    Blueprint, BlueprintActivation, ContainerLike, Grid, Horizontal, Spatial2DView, Spatial3DView,
};
use rerun::components::Colormap;
use rerun::{
    AnnotationContext, Arrows3D, Boxes2D, ChannelDatatype, DepthImage, Image, ImageFormat,
    LineStrips3D, Mesh3D, Pinhole, Points3D, RecordingStream, SegmentationImage, Transform3D,
    ViewCoordinates,
};

use crate::{log, log_static, RerunError};

/// Name of the frame timeline.
pub const FRAME_TIMELINE: &str = "frame";
/// Length of the drawn lens outline (metres along each outline ray).
const LENS_OUTLINE_M: f64 = 0.2;
/// Colour of the lens outline.
const LENS_COLOR: [u8; 3] = [255, 200, 0];

/// What [`log_dataset`] logs besides the images.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetLogOptions {
    /// Manifest frame indices to log; `None`: every frame present on disk.
    pub frames: Option<Vec<usize>>,
    /// Fisheye views: every `point_stride`-th pixel (in both directions) becomes a coloured 3D
    /// point; 0 logs no points.
    pub point_stride: u32,
    /// Scene file whose mesh is logged at `world/scene`; `None`: no mesh.
    pub scene: Option<PathBuf>,
    /// Send the layout blueprint.
    pub blueprint: bool,
}

impl Default for DatasetLogOptions {
    /// All frames, a point every 4 pixels, no mesh, with the blueprint.
    fn default() -> Self {
        Self {
            frames: None,
            point_stride: 4,
            scene: None,
            blueprint: true,
        }
    }
}

/// Entity of a camera (its `Transform3D` is camera-to-world).
pub(crate) fn view_entity(camera: &str) -> String {
    format!("world/{camera}")
}

/// Entity of a camera's 2D image space (a `Pinhole` for pinhole cameras).
pub(crate) fn image_entity(camera: &str) -> String {
    format!("world/{camera}/image")
}

/// Entity of the rig frame (its `Transform3D` is rig-to-world): axes and pair lines.
const RIG_ENTITY: &str = "world/rig";
/// Entity of the scene mesh.
const SCENE_ENTITY: &str = "world/scene";
/// Length of the drawn rig axes, metres.
const RIG_AXES_M: f32 = 0.3;
/// Colour of the lines joining the cameras of a stereo pair.
const PAIR_COLOR: [u8; 3] = [0, 200, 255];

/// Logs the dataset: rig and (optionally) scene once, then every chosen frame on the `frame`
/// timeline. Returns the number of frames logged.
pub fn log_dataset(
    rec: &RecordingStream,
    dataset: &Dataset,
    opts: &DatasetLogOptions,
) -> Result<usize, RerunError> {
    let frames: Vec<&FrameInfo> = match &opts.frames {
        None => {
            let missing = dataset.missing_frames();
            dataset
                .manifest
                .frames
                .iter()
                .filter(|f| !missing.contains(f))
                .collect()
        }
        Some(wanted) => wanted
            .iter()
            .map(|&i| {
                dataset.frame(i).ok_or_else(|| {
                    RerunError::Input(format!(
                        "{}: the dataset has no frame {i}",
                        dataset.dir.display()
                    ))
                })
            })
            .collect::<Result<_, _>>()?,
    };
    let rig = &dataset.manifest.rig;
    if opts.blueprint {
        send_blueprint(rec, dataset_blueprint(rig, Vec::new()))?;
    }
    log_rig(rec, rig)?;
    log_label_legends(rec, &dataset.manifest)?;
    if let Some(scene) = &opts.scene {
        log_scene(rec, scene)?;
    }
    for frame in &frames {
        rec.set_time_sequence(FRAME_TIMELINE, frame.index as i64);
        log_frame(rec, dataset, frame, opts.point_stride)?;
    }
    Ok(frames.len())
}

/// Sends a blueprint and makes it the active and default layout.
pub fn send_blueprint(rec: &RecordingStream, blueprint: Blueprint) -> Result<(), RerunError> {
    blueprint
        .send(rec, BlueprintActivation::default())
        .map_err(|source| RerunError::Log {
            entity: "blueprint".into(),
            source,
        })
}

/// The dataset layout: a grid of 2D views, one column per camera (colour, depth, mask,
/// normals, instances with their boxes, classes, flow) beside the 3D view of the whole rig,
/// plus `extra` views (e.g. attention) in the grid. Datasets without labels or flow leave those
/// views empty.
pub fn dataset_blueprint(rig: &Rig, extra: Vec<ContainerLike>) -> Blueprint {
    let view2d = |camera: &str, what: &str| -> ContainerLike {
        Spatial2DView::new(format!("{camera} {what}"))
            .with_origin(format!("/{}", image_entity(camera)))
            .with_contents([format!("+ $origin/{what}/**")])
            .into()
    };
    let mut grid: Vec<ContainerLike> = [
        "rgb", "depth", "mask", "normal", "instance", "class", "flow",
    ]
    .iter()
    .flat_map(|what| rig.cameras.iter().map(|c| view2d(&c.name, what)))
    .collect();
    grid.extend(extra);
    let mut contents = vec!["+ /world/**".to_string()];
    // Without a pinhole the 3D view cannot place 2D images; the points stand in for them.
    contents.extend(
        rig.cameras
            .iter()
            .filter(|c| c.camera.projection != Projection::Pinhole)
            .map(|c| format!("- /{}/**", image_entity(&c.name))),
    );
    let view3d = Spatial3DView::new("3D")
        .with_origin("/world")
        .with_contents(contents);
    Blueprint::new(Horizontal::new([
        Grid::new(grid)
            .with_grid_columns(rig.cameras.len() as u32)
            .into(),
        view3d.into(),
    ]))
}

/// Logs the static parts: world axes (y up); per camera a `Pinhole` (OpenCV RDF camera axes)
/// for a pinhole camera or a lens outline for a fisheye, and its name at its centre; in the rig
/// frame ([`log_frame`] places it) its x, y, z axes and a line between the cameras of each
/// stereo pair.
pub fn log_rig(rec: &RecordingStream, rig: &Rig) -> Result<(), RerunError> {
    let taken = [RIG_ENTITY, SCENE_ENTITY];
    if let Some(c) = rig
        .cameras
        .iter()
        .find(|c| taken.contains(&view_entity(&c.name).as_str()))
    {
        return Err(RerunError::Input(format!(
            "camera {:?}: its entity {} is the rig frame's or the scene mesh's in the \
             recording; give the camera another name in the rig file",
            c.name,
            view_entity(&c.name)
        )));
    }
    log_static(rec, "world", &ViewCoordinates::RIGHT_HAND_Y_UP())?;
    let axes = Arrows3D::from_vectors([
        [RIG_AXES_M, 0.0, 0.0],
        [0.0, RIG_AXES_M, 0.0],
        [0.0, 0.0, RIG_AXES_M],
    ])
    .with_colors([[255, 0, 0], [0, 255, 0], [0, 0, 255]])
    .with_labels(["rig x", "rig y", "rig z"]);
    log_static(rec, &format!("{RIG_ENTITY}/axes"), &axes)?;
    let centre = |name: &str| {
        rig.camera(name)
            .map(|c| c.position.as_vec3().to_array())
            .expect("a rig's pairs name its cameras")
    };
    let pairs = LineStrips3D::new(
        rig.pairs
            .iter()
            .map(|p| vec![centre(&p.master), centre(&p.reference)]),
    )
    .with_labels(
        rig.pairs
            .iter()
            .map(|p| format!("{}/{}", p.master, p.reference)),
    )
    .with_colors([PAIR_COLOR]);
    log_static(rec, &format!("{RIG_ENTITY}/pairs"), &pairs)?;
    for c in &rig.cameras {
        let (cam, name) = (&c.camera, c.name.as_str());
        let label = Points3D::new([[0.0f32; 3]])
            .with_labels([name])
            .with_radii([rerun::Radius::new_ui_points(4.0)]);
        log_static(rec, &format!("{}/centre", view_entity(name)), &label)?;
        if cam.projection == Projection::Pinhole {
            let k = cam.intrinsics;
            let pinhole = Pinhole::from_focal_length_and_resolution(
                [k.fx as f32, k.fy as f32],
                [cam.width as f32, cam.height as f32],
            )
            .with_principal_point(crate::to_rerun_px(k.cx, k.cy))
            .with_camera_xyz(rerun::components::ViewCoordinates::RDF)
            .with_image_plane_distance(LENS_OUTLINE_M as f32);
            log_static(rec, &image_entity(name), &pinhole)?;
        } else {
            let outline =
                LineStrips3D::new(lens_outline(cam, LENS_OUTLINE_M)).with_colors([LENS_COLOR]);
            log_static(rec, &format!("{}/lens", view_entity(name)), &outline)?;
        }
    }
    Ok(())
}

/// The FOV cone of a fisheye lens in camera coordinates: the circle at `max_theta`, the circle
/// at 90 degrees when the FOV exceeds 180, eight rays from the centre to the rim, the optical axis.
fn lens_outline(cam: &Camera, length: f64) -> Vec<Vec<[f32; 3]>> {
    let ray = |theta: f64, phi: f64| -> [f32; 3] {
        let d = DVec3::new(
            theta.sin() * phi.cos(),
            theta.sin() * phi.sin(),
            theta.cos(),
        ) * length;
        d.as_vec3().to_array()
    };
    let circle = |theta: f64| {
        (0..=64)
            .map(|i| ray(theta, i as f64 * std::f64::consts::TAU / 64.0))
            .collect::<Vec<_>>()
    };
    let mut strips = vec![circle(cam.max_theta)];
    if cam.max_theta > std::f64::consts::FRAC_PI_2 {
        strips.push(circle(std::f64::consts::FRAC_PI_2));
    }
    strips.extend((0..8).map(|i| {
        vec![
            [0.0; 3],
            ray(cam.max_theta, i as f64 * std::f64::consts::TAU / 8.0),
        ]
    }));
    strips.push(vec![[0.0; 3], ray(0.0, 0.0)]);
    strips
}

/// Logs one frame at the current time: the rig pose, and per camera its pose, colour, depth
/// (z-depth for pinhole, range for fisheye, metres), mask, and for fisheye the back-projected
/// points.
pub fn log_frame(
    rec: &RecordingStream,
    dataset: &Dataset,
    frame: &FrameInfo,
    point_stride: u32,
) -> Result<(), RerunError> {
    let rig_to_world = chi_dataset::from_rows(&frame.rig_to_world);
    log(rec, RIG_ENTITY, &camera_transform(rig_to_world))?;
    for c in &dataset.manifest.rig.cameras {
        let name = c.name.as_str();
        let data = dataset.read_camera_view(frame, name)?;
        log(
            rec,
            &view_entity(name),
            &camera_transform(dataset.manifest.view_to_world(frame, name)),
        )?;
        log_view_images(rec, name, &data)?;
        if let Some(labels) = dataset.read_camera_labels(frame, name)? {
            log_view_labels(rec, name, &labels, [data.width, data.height])?;
        }
        if c.camera.projection != Projection::Pinhole && point_stride > 0 {
            let points = back_project(&c.camera, &data, point_stride);
            log(rec, &format!("{}/points", view_entity(name)), &points)?;
        }
    }
    Ok(())
}

/// The class and instance legends (static): class ids to `scene.classes` names under each
/// view's `class` image, instance ids to node names under its `instance` image and boxes.
fn log_label_legends(rec: &RecordingStream, manifest: &Manifest) -> Result<(), RerunError> {
    let classes = AnnotationContext::new(
        (1u16..)
            .zip(&manifest.scene.classes)
            .map(|(id, name)| (id, name.as_str())),
    );
    let instances = AnnotationContext::new(
        manifest
            .scene
            .instances
            .iter()
            .map(|i| (i.id, i.name.as_str())),
    );
    for c in &manifest.rig.cameras {
        let base = image_entity(&c.name);
        log_static(rec, &format!("{base}/class"), &classes)?;
        log_static(rec, &format!("{base}/instance"), &instances)?;
    }
    Ok(())
}

/// Normals (as the usual `(n + 1) / 2` colour), instance and class segmentation and the 2D
/// boxes of one view under its image entity.
fn log_view_labels(
    rec: &RecordingStream,
    view: &str,
    labels: &ViewLabels,
    size: [u32; 2],
) -> Result<(), RerunError> {
    let base = image_entity(view);
    let colour: Vec<u8> = labels
        .normal
        .chunks_exact(3)
        .flat_map(|n| {
            let valid = n != [0.0; 3];
            n.iter().map(move |&c| {
                if valid {
                    ((c + 1.0) * 127.5).round() as u8
                } else {
                    0
                }
            })
        })
        .collect();
    log(
        rec,
        &format!("{base}/normal"),
        &Image::from_rgb24(colour, size),
    )?;
    let segmentation = |ids: &[u16]| {
        let bytes: Vec<u8> = ids.iter().flat_map(|v| v.to_le_bytes()).collect();
        SegmentationImage::new(bytes, ImageFormat::segmentation(size, ChannelDatatype::U16))
    };
    if let Some(instance) = &labels.instance {
        log(rec, &format!("{base}/instance"), &segmentation(instance))?;
        let boxes = Boxes2D::from_mins_and_sizes(
            // the viewer's pixel (i, j) covers [i, i + 1] x [j, j + 1]
            labels.boxes.iter().map(|b| [b.x[0] as f32, b.y[0] as f32]),
            labels
                .boxes
                .iter()
                .map(|b| [(b.x[1] - b.x[0] + 1) as f32, (b.y[1] - b.y[0] + 1) as f32]),
        )
        .with_class_ids(labels.boxes.iter().map(|b| b.instance));
        log(rec, &format!("{base}/instance/boxes"), &boxes)?;
    }
    if let Some(class) = &labels.class {
        log(rec, &format!("{base}/class"), &segmentation(class))?;
    }
    if let Some(flow) = &labels.flow {
        log(
            rec,
            &format!("{base}/flow"),
            &Image::from_rgb24(flow_colours(flow), size),
        )?;
    }
    Ok(())
}

/// The usual flow picture: hue = direction, saturation = length over the view's longest
/// visible flow, black where the point is not visible in the next frame.
fn flow_colours(flow: &chi_dataset::ViewFlow) -> Vec<u8> {
    let vector = |k: usize| (flow.flow[2 * k], flow.flow[2 * k + 1]);
    let longest = (0..flow.visible.len())
        .filter(|&k| flow.visible[k] == 255)
        .map(|k| vector(k).0.hypot(vector(k).1))
        .fold(1e-6f32, f32::max);
    (0..flow.visible.len())
        .flat_map(|k| {
            if flow.visible[k] != 255 {
                return [0, 0, 0];
            }
            let (u, v) = vector(k);
            let hue = (v.atan2(u) / std::f32::consts::TAU).rem_euclid(1.0) * 6.0;
            let s = (u.hypot(v) / longest).min(1.0);
            // HSV with value 1: each channel 1 - s * (distance of the hue from that primary)
            let channel = |offset: f32| {
                let d = ((hue - offset).rem_euclid(6.0) - 3.0).abs(); // 3 at the primary
                let weight = (d - 1.0).clamp(0.0, 1.0); // 1 near the primary, 0 far
                ((1.0 - s * (1.0 - weight)) * 255.0).round() as u8
            };
            [channel(0.0), channel(2.0), channel(4.0)]
        })
        .collect()
}

/// `Transform3D` (parent from child) of a camera-to-world matrix.
fn camera_transform(camera_to_world: DMat4) -> Transform3D {
    let m = camera_to_world.as_mat4();
    let cols = [m.x_axis, m.y_axis, m.z_axis].map(|c| c.truncate().to_array());
    Transform3D::from_translation_mat3x3(m.w_axis.truncate().to_array(), cols)
}

/// Colour, depth, mask and (where the dataset has one) foreground mask of one view under its
/// image entity.
pub(crate) fn log_view_images(
    rec: &RecordingStream,
    view: &str,
    data: &ViewData,
) -> Result<(), RerunError> {
    let base = image_entity(view);
    let size = [data.width, data.height];
    log(
        rec,
        &format!("{base}/rgb"),
        &Image::from_rgb24(data.rgb.clone(), size),
    )?;
    // Pinhole: z-depth, which the viewer back-projects through the Pinhole; fisheye: range.
    let depth = data.depth.as_ref().unwrap_or(&data.range);
    let bytes: Vec<u8> = depth.iter().flat_map(|v| v.to_le_bytes()).collect();
    let depth = DepthImage::from_data_type_and_bytes(bytes, size, ChannelDatatype::F32)
        .with_meter(1.0_f32)
        .with_colormap(Colormap::Turbo);
    log(rec, &format!("{base}/depth"), &depth)?;
    log(
        rec,
        &format!("{base}/mask"),
        &Image::from_l8(data.mask.clone(), size),
    )?;
    match &data.foreground {
        Some(fg) => log(
            rec,
            &format!("{base}/foreground"),
            &Image::from_l8(fg.clone(), size),
        ),
        None => Ok(()),
    }
}

/// Coloured camera-frame points of every `stride`-th valid pixel: the unit ray times the range.
fn back_project(cam: &Camera, data: &ViewData, stride: u32) -> Points3D {
    let (mut positions, mut colors) = (Vec::new(), Vec::new());
    for j in (0..data.height).step_by(stride as usize) {
        for i in (0..data.width).step_by(stride as usize) {
            let p = (j * data.width + i) as usize;
            let range = data.range[p] as f64;
            if data.mask[p] == 0 || range <= 0.0 {
                continue;
            }
            if let Some(dir) = cam.unproject(DVec2::new(i as f64, j as f64)) {
                positions.push((dir * range).as_vec3().to_array());
                colors.push([data.rgb[3 * p], data.rgb[3 * p + 1], data.rgb[3 * p + 2]]);
            }
        }
    }
    Points3D::new(positions)
        .with_colors(colors)
        .with_radii([rerun::Radius::new_ui_points(1.5)])
}

/// Logs the scene's world-space mesh at `world/scene` (static), coloured by material base
/// colour.
pub fn log_scene(rec: &RecordingStream, path: &std::path::Path) -> Result<(), RerunError> {
    let scene = chi_scene::load(path)?;
    let mut colors = vec![[200u8, 200, 200]; scene.vertices.len()];
    for t in &scene.triangles {
        let Some(material) = scene.materials.get(t.material as usize) else {
            continue;
        };
        for &i in &t.indices {
            let c = material.base_color_factor * scene.vertices[i as usize].color;
            colors[i as usize] =
                [c.x, c.y, c.z].map(|v| (v.clamp(0.0, 1.0).powf(1.0 / 2.2) * 255.0).round() as u8);
        }
    }
    let mesh = Mesh3D::new(scene.vertices.iter().map(|v| v.position.to_array()))
        .with_vertex_normals(scene.vertices.iter().map(|v| v.normal.to_array()))
        .with_vertex_colors(colors)
        .with_triangle_indices(scene.triangles.iter().map(|t| t.indices));
    log_static(rec, SCENE_ENTITY, &mesh)
}
