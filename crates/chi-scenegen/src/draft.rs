//! The scene description that the kind generators fill in before tessellation and encoding.

use glam::Vec3;
use rand::Rng;

use crate::shapes::{Aabb, Placed};
use crate::textures::{Pattern, TextureSpec};

/// A textured material.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Material {
    /// Name written into the glTF.
    pub name: String,
    /// The procedural base colour texture.
    pub texture: TextureSpec,
    /// The baseColorFactor multiplied into the texture (linear RGB).
    pub tint: Vec3,
    /// Whether its node is marked foreground (objects, as opposed to the scene's layout).
    pub foreground: bool,
    /// The semantic class written into its node's extras (`chi.class`).
    pub class: &'static str,
}

/// A camera position and the point it looks at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Viewpoint {
    /// Camera centre, metres.
    pub eye: Vec3,
    /// Point on the optical axis.
    pub target: Vec3,
}

/// A KHR_lights_punctual point light.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PointLight {
    /// Position, metres.
    pub position: Vec3,
    /// Luminous intensity, candela.
    pub intensity: f32,
}

/// Materials, primitives, a viewpoint and the camera-safe free space of one scene.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct SceneDraft {
    /// Materials, referenced by index from the primitives.
    pub materials: Vec<Material>,
    /// All primitives.
    pub shapes: Vec<Placed>,
    /// Objects added with [`Self::add_object`] (their ids are `0..objects`).
    pub objects: usize,
    /// Where the scene's glTF camera node is placed.
    pub camera: Viewpoint,
    /// An optional point light.
    pub light: Option<PointLight>,
    /// Air in which cameras may be placed.
    pub free_space: Aabb,
}

impl SceneDraft {
    /// An empty scene with the given free space and viewpoint.
    pub fn new(free_space: Aabb, camera: Viewpoint) -> Self {
        Self {
            materials: Vec::new(),
            shapes: Vec::new(),
            objects: 0,
            camera,
            light: None,
            free_space,
        }
    }

    /// Adds a background (layout: walls, ground, facades) material of semantic class `class`
    /// with a random texture of `pattern` and returns its index.
    pub fn material(
        &mut self,
        (name, class): (&str, &'static str),
        pattern: Pattern,
        rng: &mut impl Rng,
    ) -> usize {
        self.add_material((name, class), pattern, false, rng)
    }

    /// Adds a foreground (object: furniture, cars, clutter) material, as [`Self::material`].
    pub fn object_material(
        &mut self,
        (name, class): (&str, &'static str),
        pattern: Pattern,
        rng: &mut impl Rng,
    ) -> usize {
        self.add_material((name, class), pattern, true, rng)
    }

    fn add_material(
        &mut self,
        (name, class): (&str, &'static str),
        pattern: Pattern,
        foreground: bool,
        rng: &mut impl Rng,
    ) -> usize {
        let texture = TextureSpec::random(pattern, rng);
        let tint = Vec3::new(
            rng.gen_range(0.85..1.0),
            rng.gen_range(0.85..1.0),
            rng.gen_range(0.85..1.0),
        );
        self.materials.push(Material {
            name: format!("{name}-{}", self.materials.len()),
            texture,
            tint,
            foreground,
            class,
        });
        self.materials.len() - 1
    }

    /// Adds a primitive of the layout (walls, ground, facades: grouped by material).
    pub fn add(&mut self, placed: Placed) {
        self.shapes.push(placed);
    }

    /// Adds the primitives of one object (a car, a table, a lamp): its own glTF node, so its own
    /// instance id when rendered; its materials share one class and foreground flag (the
    /// node's). Nothing is added for no primitives.
    pub fn add_object(&mut self, parts: impl IntoIterator<Item = Placed>) {
        let object = self.objects;
        let before = self.shapes.len();
        self.shapes.extend(parts.into_iter().map(|p| Placed {
            object: Some(object),
            ..p
        }));
        let label = |p: &Placed| {
            let m = &self.materials[p.material];
            (m.class, m.foreground)
        };
        debug_assert!(
            self.shapes[before..]
                .windows(2)
                .all(|w| label(&w[0]) == label(&w[1])),
            "an object's materials disagree on its class"
        );
        if self.shapes.len() > before {
            self.objects += 1;
        }
    }
}
