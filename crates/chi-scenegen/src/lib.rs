//! Seeded procedural glTF (.glb) scenes with procedural textures for stereo training data.
//!
//! Three kinds of scene ([`SceneKind`]): an indoor room with furniture, a street canyon with
//! facades and a cluttered field of primitives at 0.5-50 m. Every surface carries a seeded,
//! tileable PNG texture (noise, bricks, checker or planks) embedded in the .glb. The same
//! [`SceneParams`] always give the same bytes. Every object (a car with its cabin and wheels,
//! a piece of furniture, a lamp, a clutter primitive) is its own glTF node, "<class>#<k>", so
//! a renderer's per-node instance ids separate objects; the layout is one node per material.
//! The scene's `extras.chi` object records the kind, the seed, the triangle count and a
//! `free_space` box of air where cameras may be placed.

#![warn(missing_docs)]

mod clutter;
mod detail;
mod document;
mod draft;
mod error;
mod glb;
mod mesh;
mod room;
mod shapes;
mod street;
mod textures;

use std::fmt;
use std::path::Path;
use std::str::FromStr;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use error::SceneGenError;

use document::ChiInfo;
use mesh::Tessellation;

/// Smallest triangle target [`Detail::Triangles`] accepts.
pub const MIN_TRIANGLE_TARGET: u64 = 1_000;
/// Largest triangle target [`Detail::Triangles`] accepts.
pub const MAX_TRIANGLE_TARGET: u64 = 20_000_000;

/// The kind of procedural scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum SceneKind {
    /// A closed box room with furniture-like boxes, cylinders and tables, and a ceiling lamp.
    Room,
    /// A road between two rows of building blocks with windows, lamps and parked cars.
    Street,
    /// Boxes, spheres and cylinders scattered 0.5-50 m from the origin on a ground plane.
    Clutter,
}

impl SceneKind {
    /// Every kind, in CLI order.
    pub const ALL: [SceneKind; 3] = [SceneKind::Room, SceneKind::Street, SceneKind::Clutter];

    /// The CLI name: "room", "street" or "clutter".
    pub fn name(self) -> &'static str {
        match self {
            SceneKind::Room => "room",
            SceneKind::Street => "street",
            SceneKind::Clutter => "clutter",
        }
    }
}

impl fmt::Display for SceneKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A scene kind name that is not one of "room", "street" or "clutter".
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("unknown scene kind `{0}`; expected room, street or clutter")]
pub struct UnknownSceneKind(pub String);

impl FromStr for SceneKind {
    type Err = UnknownSceneKind;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        SceneKind::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownSceneKind(s.to_string()))
    }
}

/// How many triangles a scene is cut into.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Detail {
    /// The standard, small tessellation (a few thousand to a few tens of thousands of triangles).
    #[default]
    Standard,
    /// Aim for about this many triangles (typically within a few percent) by tessellating
    /// curved and flat surfaces more finely; for clutter it also adds primitives.
    Triangles(u64),
}

/// Everything that determines a generated scene.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct SceneParams {
    /// Which kind of scene.
    pub kind: SceneKind,
    /// Seed of every random choice; the same parameters give byte-identical output.
    pub seed: u64,
    /// Triangle budget.
    pub detail: Detail,
}

impl SceneParams {
    /// A scene of `kind` from `seed` at standard detail.
    pub fn new(kind: SceneKind, seed: u64) -> Self {
        Self {
            kind,
            seed,
            detail: Detail::Standard,
        }
    }
}

/// Generates the scene as .glb bytes.
pub fn generate(params: &SceneParams) -> Result<Vec<u8>, SceneGenError> {
    let target = match params.detail {
        Detail::Standard => None,
        Detail::Triangles(t) if (MIN_TRIANGLE_TARGET..=MAX_TRIANGLE_TARGET).contains(&t) => Some(t),
        Detail::Triangles(requested) => {
            return Err(SceneGenError::TriangleTarget {
                requested,
                min: MIN_TRIANGLE_TARGET,
                max: MAX_TRIANGLE_TARGET,
            })
        }
    };
    let mut rng = ChaCha8Rng::seed_from_u64(params.seed);
    let draft = match params.kind {
        SceneKind::Room => room::layout(&mut rng),
        SceneKind::Street => street::layout(&mut rng),
        SceneKind::Clutter => clutter::layout(&mut rng, target),
    };
    let tess = target.map_or(Tessellation::STANDARD, |t| {
        detail::tessellation_for(&draft.shapes, t)
    });
    let meshes = document::node_meshes(&draft, tess);
    let pngs = draft
        .materials
        .iter()
        .map(|m| {
            m.texture.png().map_err(|source| SceneGenError::Png {
                name: m.name.clone(),
                source,
            })
        })
        .collect::<Result<Vec<_>, _>>()?;
    let info = ChiInfo {
        kind: params.kind.name().to_string(),
        seed: params.seed,
        triangles: meshes
            .iter()
            .flat_map(|node| &node.primitives)
            .map(|(_, mesh)| mesh.triangle_count() as u64)
            .sum(),
        free_space: draft.free_space.into(),
    };
    let (json, bin) = document::build(&draft, &meshes, &pngs, info)?;
    glb::pack(&json, &bin)
}

/// Generates the scene and writes it to `path` atomically (via `<path>.tmp` in the same folder,
/// fsync and rename).
pub fn write_glb(params: &SceneParams, path: &Path) -> Result<(), SceneGenError> {
    chi_dataset::write_atomic_io(path, &generate(params)?).map_err(|source| SceneGenError::Io {
        path: path.to_path_buf(),
        source,
    })
}
