//! Loading a glTF / GLB file: resources, the node hierarchy, materials, cameras and lights.

use std::path::{Path, PathBuf};

use glam::{DMat4, DVec3, Vec3, Vec4};

use crate::primitive::{MeshBuilder, PrimitiveContext};
use crate::{
    Bounds, Instance, Light, LightKind, Material, NormalMap, Scene, SceneCamera, SceneError,
    Texture, TextureRef, UvTransform,
};

/// Loads the default scene (or scene 0) of a .gltf or .glb file into world space.
pub fn load(path: impl AsRef<Path>) -> Result<Scene, SceneError> {
    let path = path.as_ref();
    let bytes = std::fs::read(path).map_err(|e| SceneError::Parse {
        path: path.into(),
        source: gltf::Error::Io(e),
    })?;
    check_glb_header(path, &bytes)?;
    check_accessor_indices(path, &bytes)?;
    let gltf::Gltf { document, blob } =
        gltf::Gltf::from_slice(&bytes).map_err(|source| SceneError::Parse {
            path: path.into(),
            source,
        })?;
    let base = path.parent().unwrap_or(Path::new("."));
    check_external_files(path, base, &document)?;
    let buffers = gltf::import_buffers(&document, Some(base), blob).map_err(|source| {
        SceneError::Resource {
            path: path.into(),
            what: "buffers",
            source,
        }
    })?;
    check_views(path, &document, &buffers)?;
    let images = gltf::import_images(&document, Some(base), &buffers).map_err(|source| {
        SceneError::Resource {
            path: path.into(),
            what: "images",
            source,
        }
    })?;

    let gltf_scene = document
        .default_scene()
        .or_else(|| document.scenes().next())
        .ok_or_else(|| SceneError::NoScene { path: path.into() })?;
    // images that hold data (normal, metallic-roughness maps) get a linear copy after the
    // sRGB-decoded ones, at `images.len() + k`
    let mut data_images: Vec<usize> = Vec::new();
    for m in document.materials() {
        let pbr = m.pbr_metallic_roughness();
        let sources = [
            pbr.metallic_roughness_texture()
                .map(|t| t.texture().source().index()),
            m.normal_texture().map(|t| t.texture().source().index()),
        ];
        for i in sources.into_iter().flatten() {
            if !data_images.contains(&i) {
                data_images.push(i);
            }
        }
    }
    let data_texture = |image: usize| {
        images.len()
            + data_images
                .iter()
                .position(|&i| i == image)
                .expect("listed above")
    };
    let mut materials: Vec<Material> = document
        .materials()
        .map(|m| material(&m, &data_texture))
        .collect();
    materials.push(Material::default());
    let mut walker = Walker {
        path,
        buffers: &buffers,
        default_material: (materials.len() - 1) as u32,
        mesh: MeshBuilder::default(),
        cameras: Vec::new(),
        lights: Vec::new(),
        instances: Vec::new(),
        classes: Vec::new(),
        ancestors: Vec::new(),
    };
    for node in gltf_scene.nodes() {
        walker.visit(&node, DMat4::IDENTITY, Marks::default())?;
    }
    let Walker {
        mesh,
        cameras,
        lights,
        instances,
        classes,
        ..
    } = walker;
    Ok(Scene {
        source: path.into(),
        vertices: mesh.vertices,
        triangles: mesh.triangles,
        materials,
        textures: images
            .iter()
            .map(|image| Texture::from_gltf(image, true))
            .chain(
                data_images
                    .iter()
                    .map(|&i| Texture::from_gltf(&images[i], false)),
            )
            .collect(),
        cameras,
        lights,
        instances,
        classes,
        free_space: free_space(&gltf_scene),
        stats: mesh.stats,
    })
}

/// Fails when a GLB's header declares a total length below the header's 12 bytes: the gltf
/// crate's `Glb::from_slice` subtracts the header size from it unchecked (gltf 1.4.1,
/// binary.rs). Shorter files and other magic numbers are left to the gltf crate's error.
fn check_glb_header(path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
    const HEADER: usize = 12;
    match bytes.get(8..HEADER) {
        Some(length) if bytes.starts_with(b"glTF") => {
            let length = u32::from_le_bytes(length.try_into().expect("4 bytes"));
            if (length as usize) < HEADER {
                return Err(SceneError::InvalidGlbHeader {
                    path: path.into(),
                    length,
                });
            }
            Ok(())
        }
        _ => Ok(()),
    }
}

/// Fails when a mesh primitive names an accessor that does not exist: the gltf crate's own
/// validation indexes the accessors with it and panics (gltf-json 1.4.1, mesh.rs). A file that
/// does not parse is left to the gltf crate's error.
fn check_accessor_indices(path: &Path, bytes: &[u8]) -> Result<(), SceneError> {
    let json = if bytes.starts_with(b"glTF") {
        match gltf::Glb::from_slice(bytes) {
            Ok(glb) => glb.json.into_owned(),
            Err(_) => return Ok(()),
        }
    } else {
        bytes.to_vec()
    };
    let Ok(root) = gltf::json::Root::from_slice(&json) else {
        return Ok(());
    };
    let count = root.accessors.len();
    for (m, mesh) in root.meshes.iter().enumerate() {
        for (p, primitive) in mesh.primitives.iter().enumerate() {
            let used = primitive
                .attributes
                .values()
                .chain(primitive.indices.as_ref())
                .map(|a| a.value());
            if let Some(accessor) = used.into_iter().find(|&a| a >= count) {
                return Err(SceneError::InvalidMesh {
                    path: path.into(),
                    mesh: m.to_string(),
                    primitive: p,
                    problem: format!("accessor {accessor} does not exist ({count} accessors)"),
                });
            }
        }
    }
    Ok(())
}

/// Fails when a buffer view reaches past its buffer's data: the gltf crate slices an image's view
/// without a check and panics (gltf 1.4.1, import.rs), and its validation only compares views
/// with the declared `byteLength`, not with the data that was read.
fn check_views(
    path: &Path,
    document: &gltf::Document,
    buffers: &[gltf::buffer::Data],
) -> Result<(), SceneError> {
    for view in document.views() {
        let buffer = view.buffer().index();
        let length = buffers.get(buffer).map_or(0, |b| b.0.len());
        let end = view.offset().saturating_add(view.length());
        if end > length {
            return Err(SceneError::ViewOutOfBuffer {
                path: path.into(),
                view: view.index(),
                end,
                buffer,
                length,
            });
        }
    }
    Ok(())
}

/// Fails with the missing file's name when a buffer or image URI points to a file that is absent
/// (the gltf crate's own error does not say which).
fn check_external_files(
    path: &Path,
    base: &Path,
    document: &gltf::Document,
) -> Result<(), SceneError> {
    // `gltf::Image::source` panics on these images, which the crate's validation lets pass.
    let json = document.as_json();
    for (image, i) in json.images.iter().enumerate() {
        let problem = match (&i.uri, &i.buffer_view) {
            (None, None) => Some("has neither a uri nor a bufferView"),
            (_, Some(_)) if i.mime_type.is_none() => {
                Some("has a bufferView but no mimeType (glTF requires one)")
            }
            _ => None,
        };
        if let Some(problem) = problem {
            return Err(SceneError::InvalidImage {
                path: path.into(),
                image,
                problem,
            });
        }
    }
    let buffer_uris = document.buffers().filter_map(|b| match b.source() {
        gltf::buffer::Source::Uri(uri) => Some((format!("buffer {}", b.index()), uri)),
        gltf::buffer::Source::Bin => None,
    });
    let image_uris = document.images().filter_map(|i| match i.source() {
        gltf::image::Source::Uri { uri, .. } => Some((format!("image {}", i.index()), uri)),
        gltf::image::Source::View { .. } => None,
    });
    for (what, uri) in buffer_uris.chain(image_uris) {
        if uri.starts_with("data:") {
            continue;
        }
        let file: PathBuf = base.join(
            urlencoding::decode(uri)
                .map(|u| u.into_owned())
                .unwrap_or_else(|_| uri.to_string()),
        );
        if !file.is_file() {
            return Err(SceneError::MissingFile {
                path: path.into(),
                what,
                missing: file,
            });
        }
    }
    Ok(())
}

/// A texture slot of a material: `texture` is the index of its decoded copy in
/// `Scene::textures`.
fn texture_ref(
    texture: gltf::Texture,
    tex_coord: u32,
    transform: Option<gltf::texture::TextureTransform>,
    index: usize,
) -> TextureRef {
    let sampler = texture.sampler();
    TextureRef {
        texture: index,
        tex_coord: transform
            .as_ref()
            .and_then(|t| t.tex_coord())
            .unwrap_or(tex_coord) as usize,
        wrap_s: sampler.wrap_s().into(),
        wrap_t: sampler.wrap_t().into(),
        transform: transform.map_or(UvTransform::IDENTITY, |t| {
            UvTransform::new(t.offset(), t.rotation(), t.scale())
        }),
    }
}

/// A colour texture slot (sRGB, decoded at the image's own index).
fn color_texture(info: gltf::texture::Info) -> TextureRef {
    let index = info.texture().source().index();
    texture_ref(
        info.texture(),
        info.tex_coord(),
        info.texture_transform(),
        index,
    )
}

fn material(m: &gltf::Material, data_texture: &dyn Fn(usize) -> usize) -> Material {
    let pbr = m.pbr_metallic_roughness();
    let metallic_roughness_texture = pbr.metallic_roughness_texture().map(|info| {
        let index = data_texture(info.texture().source().index());
        texture_ref(
            info.texture(),
            info.tex_coord(),
            info.texture_transform(),
            index,
        )
    });
    let normal_texture = m.normal_texture().map(|n| NormalMap {
        // the gltf crate exposes no texture transform on normal textures
        texture: texture_ref(
            n.texture(),
            n.tex_coord(),
            None,
            data_texture(n.texture().source().index()),
        ),
        scale: n.scale(),
    });
    Material {
        name: m.name().map(str::to_owned),
        base_color_factor: Vec4::from(pbr.base_color_factor()),
        base_color_texture: pbr.base_color_texture().map(color_texture),
        metallic_factor: pbr.metallic_factor(),
        roughness_factor: pbr.roughness_factor(),
        metallic_roughness_texture,
        normal_texture,
        emissive_factor: Vec3::from(m.emissive_factor()) * m.emissive_strength().unwrap_or(1.0),
        emissive_texture: m.emissive_texture().map(color_texture),
        alpha_cutoff: (m.alpha_mode() == gltf::material::AlphaMode::Mask)
            .then(|| m.alpha_cutoff().unwrap_or(0.5)),
    }
}

fn free_space(scene: &gltf::Scene) -> Option<Bounds> {
    let extras: serde_json::Value = serde_json::from_str(scene.extras().as_ref()?.get()).ok()?;
    let fs = extras.get("chi")?.get("free_space")?;
    let corner = |key: &str| -> Option<Vec3> {
        let v: [f32; 3] = serde_json::from_value(fs.get(key)?.clone()).ok()?;
        Some(Vec3::from(v))
    };
    Some(Bounds {
        min: corner("min")?,
        max: corner("max")?,
    })
}

/// A node's `extras.chi` object, when it has one.
fn chi_extras(node: &gltf::Node) -> Option<serde_json::Value> {
    let extras: serde_json::Value = serde_json::from_str(node.extras().as_ref()?.get()).ok()?;
    extras.get("chi").cloned()
}

/// The labels a node passes to its descendants: foreground and semantic class.
#[derive(Debug, Clone, Default)]
struct Marks {
    foreground: bool,
    class: Option<String>,
}

impl Marks {
    /// A node's marks: its own `extras.chi.foreground` and `extras.chi.class` where it has
    /// them, its parent's otherwise.
    fn of(node: &gltf::Node, parent: &Marks) -> Marks {
        let chi = chi_extras(node);
        let own = |key: &str| chi.as_ref().and_then(|c| c.get(key).cloned());
        Marks {
            foreground: own("foreground")
                .and_then(|v| v.as_bool())
                .unwrap_or(parent.foreground),
            class: match own("class") {
                Some(serde_json::Value::String(name)) if !name.is_empty() => Some(name),
                _ => parent.class.clone(),
            },
        }
    }
}

/// Depth-first walk over the node hierarchy, accumulating world transforms and the
/// inherited foreground and class marks.
struct Walker<'a> {
    path: &'a Path,
    buffers: &'a [gltf::buffer::Data],
    default_material: u32,
    mesh: MeshBuilder,
    cameras: Vec<SceneCamera>,
    lights: Vec<Light>,
    instances: Vec<Instance>,
    classes: Vec<String>,
    ancestors: Vec<usize>,
}

impl Walker<'_> {
    /// The 1-based id of class `name`, added on first use (0 for none).
    fn class_id(&mut self, name: Option<&str>) -> Result<u16, SceneError> {
        let Some(name) = name else { return Ok(0) };
        let index = match self.classes.iter().position(|c| c == name) {
            Some(i) => i,
            None => {
                self.classes.push(name.to_owned());
                self.classes.len() - 1
            }
        };
        u16::try_from(index + 1).map_err(|_| SceneError::TooManyLabels {
            path: self.path.into(),
            what: "semantic classes",
        })
    }

    fn visit(
        &mut self,
        node: &gltf::Node,
        parent: DMat4,
        parent_marks: Marks,
    ) -> Result<(), SceneError> {
        if self.ancestors.contains(&node.index()) {
            return Err(SceneError::NodeCycle {
                path: self.path.into(),
                node: node.index(),
            });
        }
        let local = local_transform(&node.transform());
        let world = parent * local;
        let marks = Marks::of(node, &parent_marks);
        let foreground = marks.foreground;
        if let Some(mesh) = node.mesh() {
            let class = self.class_id(marks.class.as_deref())?;
            self.instances.push(Instance {
                node: node.index(),
                name: node
                    .name()
                    .map_or_else(|| format!("node {}", node.index()), str::to_owned),
                class,
            });
            // instance ids are written as 16-bit PNG values, 0 meaning none
            let instance =
                u16::try_from(self.instances.len()).map_err(|_| SceneError::TooManyLabels {
                    path: self.path.into(),
                    what: "mesh nodes (instances)",
                })? as u32;
            let weights = node.weights().or(mesh.weights());
            for primitive in mesh.primitives() {
                let material = primitive
                    .material()
                    .index()
                    .map_or(self.default_material, |i| i as u32);
                let ctx = PrimitiveContext {
                    path: self.path,
                    mesh: &mesh,
                    world,
                    weights,
                    material,
                    foreground,
                    instance,
                };
                self.mesh.add(&ctx, &primitive, self.buffers)?;
            }
        }
        if let Some(camera) = node.camera() {
            self.add_camera(node, &camera, world);
        }
        if let Some(light) = node.light() {
            self.lights.push(punctual_light(&light, world));
        }
        self.ancestors.push(node.index());
        for child in node.children() {
            self.visit(&child, world, marks.clone())?;
        }
        self.ancestors.pop();
        Ok(())
    }

    fn add_camera(&mut self, node: &gltf::Node, camera: &gltf::Camera, world: DMat4) {
        let name = node
            .name()
            .map_or_else(|| format!("node {}", node.index()), str::to_owned);
        match camera.projection() {
            gltf::camera::Projection::Perspective(p) => self.cameras.push(SceneCamera {
                name,
                node_to_world: world,
                yfov: p.yfov() as f64,
                aspect_ratio: p.aspect_ratio().map(f64::from),
            }),
            gltf::camera::Projection::Orthographic(_) => {
                log::warn!(
                    "{}: orthographic camera {name} skipped (not usable as a rig pose)",
                    self.path.display()
                );
                self.mesh.stats.skipped_cameras += 1;
            }
        }
    }
}

/// A node's local transform in double precision (TRS composed as T * R * S).
fn local_transform(transform: &gltf::scene::Transform) -> DMat4 {
    match transform {
        gltf::scene::Transform::Matrix { matrix } => {
            glam::Mat4::from_cols_array_2d(matrix).as_dmat4()
        }
        gltf::scene::Transform::Decomposed {
            translation,
            rotation,
            scale,
        } => DMat4::from_scale_rotation_translation(
            glam::Vec3::from(*scale).as_dvec3(),
            glam::Quat::from_array(*rotation).as_dquat().normalize(),
            glam::Vec3::from(*translation).as_dvec3(),
        ),
    }
}

fn punctual_light(light: &gltf::khr_lights_punctual::Light, world: DMat4) -> Light {
    use gltf::khr_lights_punctual::Kind;
    let position = world.transform_point3(DVec3::ZERO).as_vec3();
    let direction = world
        .transform_vector3(DVec3::NEG_Z)
        .normalize_or_zero()
        .as_vec3();
    let kind = match light.kind() {
        Kind::Directional => LightKind::Directional { direction },
        Kind::Point => LightKind::Point { position },
        Kind::Spot {
            inner_cone_angle,
            outer_cone_angle,
        } => LightKind::Spot {
            position,
            direction,
            inner_cone: inner_cone_angle,
            outer_cone: outer_cone_angle,
        },
    };
    Light {
        kind,
        color: Vec3::from(light.color()),
        intensity: light.intensity(),
        range: light.range(),
    }
}
