//! Analytic test scenes built in code: planes, boxes and spheres with a smooth procedural texture.
#![allow(dead_code)]

use chi_dataset::ViewData;
use chi_geometry::{Rig, StereoRig, View};
use chi_render::{Lighting, Sampling, Shader, Tracer};
use chi_scene::{Material, Scene, Texture, TextureRef, Triangle, UvTransform, Vertex, WrapMode};
use glam::{DMat4, Vec2, Vec3, Vec4};

/// Both views of frame `index` of `scene` through `rig` at `poses[index]` under the default
/// lighting, and with `flow` their forward flow to `poses[index + 1]`
/// (`chi_render::job::add_flow`).
pub fn render_frame(
    scene: &Scene,
    rig: &StereoRig,
    poses: &[DMat4],
    index: usize,
    sampling: Sampling,
    flow: bool,
) -> Vec<(View, ViewData)> {
    render_rig_frame(scene, &Rig::from_stereo(rig), poses, index, sampling, flow)
        .into_iter()
        .map(|(name, data)| {
            let view = View::BOTH.into_iter().find(|v| v.name() == name).unwrap();
            (view, data)
        })
        .collect()
}

/// Every camera's view of frame `index` of `scene` through an N-camera `rig`, named by its
/// camera, as [`render_frame`].
pub fn render_rig_frame(
    scene: &Scene,
    rig: &Rig,
    poses: &[DMat4],
    index: usize,
    sampling: Sampling,
    flow: bool,
) -> Vec<(String, ViewData)> {
    let tracer = Tracer::new(scene);
    let shader = Shader::new(scene, &tracer, Lighting::default());
    let mut views = chi_render::job::render_frame(&shader, rig, poses[index], sampling, index);
    if flow {
        chi_render::job::add_flow(&mut views, &tracer, rig, poses, index);
    }
    views
}

/// Collects triangles of several shapes into one scene.
#[derive(Default)]
pub struct Builder {
    vertices: Vec<Vertex>,
    triangles: Vec<Triangle>,
    foreground: bool,
}

impl Builder {
    /// Marks the shapes added after this call foreground (or not).
    pub fn foreground(&mut self, on: bool) -> &mut Self {
        self.foreground = on;
        self
    }

    /// A quad with corners `o`, `o + a`, `o + a + b`, `o + b`; UVs in metres along a and b.
    pub fn quad(&mut self, o: Vec3, a: Vec3, b: Vec3) -> &mut Self {
        let n = a.cross(b).normalize();
        let base = self.vertices.len() as u32;
        let (la, lb) = (a.length(), b.length());
        for (p, uv) in [
            (o, Vec2::ZERO),
            (o + a, Vec2::new(la, 0.0)),
            (o + a + b, Vec2::new(la, lb)),
            (o + b, Vec2::new(0.0, lb)),
        ] {
            self.vertices.push(Vertex {
                position: p,
                normal: n,
                uv: [uv, uv],
                color: Vec4::ONE,
            });
        }
        for t in [[0, 1, 2], [0, 2, 3]] {
            self.triangles.push(Triangle {
                indices: t.map(|i| base + i),
                material: 0,
                foreground: self.foreground,
                instance: 0,
            });
        }
        self
    }

    /// An axis-aligned box from `min` to `max`, faces outward.
    pub fn cuboid(&mut self, min: Vec3, max: Vec3) -> &mut Self {
        let d = max - min;
        let (x, y, z) = (Vec3::X * d.x, Vec3::Y * d.y, Vec3::Z * d.z);
        self.quad(min, y, x).quad(min + z, x, y); // -z, +z
        self.quad(min, z, y).quad(min + x, y, z); // -x, +x
        self.quad(min, x, z).quad(min + y, z, x) // -y, +y
    }

    /// An icosphere with `subdivisions` levels, vertices exactly on the sphere.
    pub fn sphere(&mut self, centre: Vec3, radius: f32, subdivisions: u32) -> &mut Self {
        let t = (1.0 + 5f32.sqrt()) / 2.0;
        let mut pts: Vec<Vec3> = [
            [-1.0, t, 0.0],
            [1.0, t, 0.0],
            [-1.0, -t, 0.0],
            [1.0, -t, 0.0],
            [0.0, -1.0, t],
            [0.0, 1.0, t],
            [0.0, -1.0, -t],
            [0.0, 1.0, -t],
            [t, 0.0, -1.0],
            [t, 0.0, 1.0],
            [-t, 0.0, -1.0],
            [-t, 0.0, 1.0],
        ]
        .iter()
        .map(|p| Vec3::from(*p).normalize())
        .collect();
        let mut faces: Vec<[usize; 3]> = vec![
            [0, 11, 5],
            [0, 5, 1],
            [0, 1, 7],
            [0, 7, 10],
            [0, 10, 11],
            [1, 5, 9],
            [5, 11, 4],
            [11, 10, 2],
            [10, 7, 6],
            [7, 1, 8],
            [3, 9, 4],
            [3, 4, 2],
            [3, 2, 6],
            [3, 6, 8],
            [3, 8, 9],
            [4, 9, 5],
            [2, 4, 11],
            [6, 2, 10],
            [8, 6, 7],
            [9, 8, 1],
        ];
        for _ in 0..subdivisions {
            let mut cache = std::collections::HashMap::new();
            let mut mid = |a: usize, b: usize, pts: &mut Vec<Vec3>| {
                *cache.entry((a.min(b), a.max(b))).or_insert_with(|| {
                    pts.push(((pts[a] + pts[b]) * 0.5).normalize());
                    pts.len() - 1
                })
            };
            faces = faces
                .iter()
                .flat_map(|&[a, b, c]| {
                    let (ab, bc, ca) = (
                        mid(a, b, &mut pts),
                        mid(b, c, &mut pts),
                        mid(c, a, &mut pts),
                    );
                    [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
                })
                .collect();
        }
        let base = self.vertices.len() as u32;
        self.vertices.extend(pts.iter().map(|&n| Vertex {
            position: centre + n * radius,
            normal: n,
            uv: [Vec2::new(n.x, n.y); 2],
            color: Vec4::ONE,
        }));
        let foreground = self.foreground;
        self.triangles.extend(faces.iter().map(|f| Triangle {
            indices: f.map(|i| base + i as u32),
            material: 0,
            foreground,
            instance: 0,
        }));
        self
    }

    /// The scene, untextured white.
    pub fn plain(&self) -> Scene {
        Scene::from_mesh(
            "analytic",
            self.vertices.clone(),
            self.triangles.clone(),
            vec![Material::default()],
            vec![],
        )
    }

    /// The scene with a smooth multi-frequency texture repeating every 2 m (so stereo matching has
    /// texture and bilinear resampling is accurate).
    pub fn textured(&self) -> Scene {
        let size = 128;
        let texels = (0..size * size)
            .map(|k| {
                let (x, y) = (
                    (k % size) as f32 / size as f32,
                    (k / size) as f32 / size as f32,
                );
                let tau = std::f32::consts::TAU;
                let f = |a: f32, b: f32, p: f32| 0.5 + 0.5 * (tau * (a * x + b * y) + p).sin();
                Vec4::new(
                    0.2 + 0.6 * f(2.0, 1.0, 0.0),
                    0.2 + 0.6 * f(-1.0, 3.0, 1.0),
                    0.2 + 0.6 * f(3.0, 2.0, 2.0),
                    1.0,
                )
            })
            .collect();
        let texture = Texture::new(size as u32, size as u32, texels);
        let material = Material {
            name: None,
            base_color_factor: Vec4::ONE,
            base_color_texture: Some(TextureRef {
                texture: 0,
                tex_coord: 0,
                wrap_s: WrapMode::Repeat,
                wrap_t: WrapMode::Repeat,
                transform: UvTransform::new([0.0, 0.0], 0.0, [0.5, 0.5]),
            }),
            ..Material::default()
        };
        Scene::from_mesh(
            "analytic-textured",
            self.vertices.clone(),
            self.triangles.clone(),
            vec![material],
            vec![texture],
        )
    }
}
