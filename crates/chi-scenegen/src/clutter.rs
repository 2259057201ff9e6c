//! A cluttered field: boxes, spheres and cylinders scattered 0.5-50 m from the origin on a ground
//! plane, growing with distance so that far ones stay visible.

use std::f32::consts::TAU;

use glam::{EulerRot, Quat, Vec2, Vec3};
use rand::Rng;

use crate::draft::{SceneDraft, Viewpoint};
use crate::shapes::{Aabb, Placed, Shape};
use crate::textures::Pattern;

/// Nearest and farthest primitive centre from the origin, metres.
const DISTANCE: (f32, f32) = (0.5, 50.0);
/// Half width of the free space around the vertical axis, metres.
const FREE_HALF_WIDTH: f32 = 0.4;
/// Lowest and highest camera height in the free space, metres.
const FREE_SPACE_HEIGHT: (f32, f32) = (0.8, 2.0);
/// Gap kept between every primitive and the free space, metres.
const CLEARANCE: f32 = 0.5;
/// Primitives at standard detail, and the fewest with a triangle target.
const STANDARD_COUNT: usize = 160;
/// The most primitives a triangle target can ask for.
const MAX_COUNT: usize = 20_000;
/// Triangles per primitive aimed at when a triangle target sets the count.
const TRIANGLES_PER_PRIMITIVE: u64 = 1500;
/// Placement tries per primitive.
const ATTEMPTS: usize = 30;
/// Materials shared by the primitives.
const OBJECT_MATERIALS: usize = 8;

/// Generates the field; a triangle target raises the number of primitives.
pub(crate) fn layout(rng: &mut impl Rng, target_triangles: Option<u64>) -> SceneDraft {
    let free_space = Aabb::new(
        Vec3::new(-FREE_HALF_WIDTH, FREE_SPACE_HEIGHT.0, -FREE_HALF_WIDTH),
        Vec3::new(FREE_HALF_WIDTH, FREE_SPACE_HEIGHT.1, FREE_HALF_WIDTH),
    );
    let camera = Viewpoint {
        eye: Vec3::new(0.0, 1.4, 0.0),
        target: Vec3::new(0.0, 1.0, -10.0),
    };
    let mut draft = SceneDraft::new(free_space, camera);
    let ground = draft.material(
        ("ground", "ground"),
        [Pattern::Checker, Pattern::Noise][rng.gen_range(0..2)],
        rng,
    );
    let extent = 2.0 * (DISTANCE.1 + 15.0);
    draft.add(Placed::at(
        Shape::Quad {
            size: Vec2::splat(extent),
        },
        Vec3::ZERO,
        ground,
        2.0,
    ));
    let patterns = [
        Pattern::Noise,
        Pattern::Bricks,
        Pattern::Checker,
        Pattern::Planks,
    ];
    let materials: Vec<usize> = (0..OBJECT_MATERIALS)
        .map(|i| draft.object_material(("object", "object"), patterns[i % patterns.len()], rng))
        .collect();
    let count = target_triangles.map_or(STANDARD_COUNT, |t| {
        ((t / TRIANGLES_PER_PRIMITIVE) as usize).clamp(STANDARD_COUNT, MAX_COUNT)
    });
    let keep_out = free_space.expanded(CLEARANCE);
    for _ in 0..count {
        let material = materials[rng.gen_range(0..materials.len())];
        let placed = (0..ATTEMPTS)
            .map(|_| scatter(rng, material))
            .find(|p| !p.bounds().overlaps(&keep_out));
        draft.add_object(placed);
    }
    draft
}

/// One random primitive: log-uniform distance, size proportional to distance, resting on the
/// ground or floating with a random orientation.
fn scatter(rng: &mut impl Rng, material: usize) -> Placed {
    let distance = DISTANCE.0 * (DISTANCE.1 / DISTANCE.0).powf(rng.gen::<f32>());
    let azimuth = rng.gen_range(0.0..TAU);
    let size = 0.05 + distance * rng.gen_range(0.05..0.18);
    let shape = match rng.gen_range(0..3) {
        0 => Shape::Cuboid {
            size: size
                * Vec3::new(
                    rng.gen_range(0.5..1.5),
                    rng.gen_range(0.5..1.5),
                    rng.gen_range(0.5..1.5),
                ),
        },
        1 => Shape::Sphere { radius: size * 0.5 },
        _ => Shape::Cylinder {
            radius: size * rng.gen_range(0.2..0.5),
            height: size * rng.gen_range(0.5..2.0),
        },
    };
    let floating = rng.gen_bool(0.3);
    let rotation = if floating {
        let mut angle = || rng.gen_range(0.0..TAU);
        Quat::from_euler(EulerRot::YXZ, angle(), angle(), angle())
    } else {
        Quat::from_rotation_y(rng.gen_range(0.0..TAU))
    };
    let placed = Placed::at(shape, Vec3::ZERO, material, (0.4 * size).clamp(0.3, 4.0))
        .transformed(rotation, Vec3::ZERO);
    let rest = -placed.bounds().min.y;
    let lift = if floating {
        rng.gen_range(0.2..1.0) * (1.0 + 0.1 * distance)
    } else {
        0.0
    };
    let at = Vec3::new(
        distance * azimuth.cos(),
        rest + lift,
        distance * azimuth.sin(),
    );
    placed.transformed(Quat::IDENTITY, at)
}
