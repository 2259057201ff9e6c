//! An indoor room: a closed box with textured walls, floor and ceiling, furniture along the walls
//! and a ceiling lamp.

use std::f32::consts::{FRAC_PI_2, PI};

use glam::{Quat, Vec2, Vec3};
use rand::Rng;

use crate::draft::{PointLight, SceneDraft, Viewpoint};
use crate::shapes::{group_bounds, transform_group, Aabb, Placed, Shape};
use crate::textures::Pattern;

/// Distance from the walls to the free space, metres; furniture stays in this band.
const FREE_SPACE_INSET: f32 = 1.3;
/// Distance from floor and ceiling to the free space, metres.
const FREE_SPACE_HEADROOM: f32 = 0.3;
/// Gap kept between furniture and the free space, metres.
const CLEARANCE: f32 = 0.3;
/// Gap kept between two pieces of furniture, metres.
const SPACING: f32 = 0.05;
/// Placement tries per piece of furniture.
const ATTEMPTS: usize = 60;
/// Metres per texture repeat on walls, floor and ceiling.
const SHELL_REPEAT: f32 = 1.5;
/// Metres per texture repeat on furniture.
const FURNITURE_REPEAT: f32 = 0.8;
/// Luminous intensity of the ceiling lamp, candela.
const LAMP_CANDELA: f32 = 80.0;

/// Generates a room 4-8 m wide and deep and 2.5-3.5 m high.
pub(crate) fn layout(rng: &mut impl Rng) -> SceneDraft {
    let size = Vec3::new(
        rng.gen_range(4.0..8.0),
        rng.gen_range(2.5..3.5),
        rng.gen_range(4.0..8.0),
    );
    let half = Vec3::new(size.x * 0.5, 0.0, size.z * 0.5);
    let interior = Aabb::new(-half, half + Vec3::Y * size.y);
    let inset = Vec3::new(FREE_SPACE_INSET, FREE_SPACE_HEADROOM, FREE_SPACE_INSET);
    let free_space = Aabb::new(interior.min + inset, interior.max - inset);
    let corner = Vec3::new(
        if rng.gen() { half.x } else { -half.x },
        1.0,
        if rng.gen() { half.z } else { -half.z },
    );
    let eye = Vec3::new(0.0, 1.5f32.min(free_space.max.y), 0.0);
    let mut draft = SceneDraft::new(
        free_space,
        Viewpoint {
            eye,
            target: corner,
        },
    );
    draft.light = Some(PointLight {
        position: Vec3::new(0.0, size.y - FREE_SPACE_HEADROOM * 0.8, 0.0),
        intensity: LAMP_CANDELA,
    });
    add_shell(&mut draft, size, rng);
    let furniture: Vec<usize> = (0..4)
        .map(|_| {
            let pattern = [
                Pattern::Noise,
                Pattern::Checker,
                Pattern::Planks,
                Pattern::Bricks,
            ][rng.gen_range(0..4)];
            draft.object_material(("furniture", "furniture"), pattern, rng)
        })
        .collect();
    let mut occupied: Vec<Aabb> = Vec::new();
    for _ in 0..rng.gen_range(6..12) {
        let mut pick = || furniture[rng.gen_range(0..furniture.len())];
        let (a, b) = (pick(), pick());
        let parts = match rng.gen_range(0..4) {
            0 => table(rng, a, b),
            1 => drum(rng, a),
            2 => {
                let mut parts = cabinet(rng, a);
                parts.extend(ornament(rng, &parts, b));
                parts
            }
            _ => cabinet(rng, a),
        };
        if let Some(parts) = place(rng, &parts, &interior, &free_space, &occupied) {
            occupied.extend(group_bounds(&parts));
            draft.add_object(parts);
        }
    }
    draft
}

/// Floor, ceiling and four walls facing into the room.
fn add_shell(draft: &mut SceneDraft, size: Vec3, rng: &mut impl Rng) {
    let floor = draft.material(
        ("floor", "floor"),
        [Pattern::Planks, Pattern::Checker][rng.gen_range(0..2)],
        rng,
    );
    let ceiling = draft.material(("ceiling", "ceiling"), Pattern::Noise, rng);
    let walls = [Pattern::Noise, Pattern::Bricks].map(|p| draft.material(("wall", "wall"), p, rng));
    let quad = |w: f32, d: f32, material| {
        Placed::at(
            Shape::Quad {
                size: Vec2::new(w, d),
            },
            Vec3::ZERO,
            material,
            SHELL_REPEAT,
        )
    };
    draft.add(quad(size.x, size.z, floor));
    draft.add(
        quad(size.x, size.z, ceiling).transformed(Quat::from_rotation_x(PI), Vec3::Y * size.y),
    );
    // (yaw turning the wall's +z normal inwards, wall width, centre)
    let (hx, hy, hz) = (size.x * 0.5, size.y * 0.5, size.z * 0.5);
    let sides = [
        (0.0, size.x, Vec3::new(0.0, hy, -hz)),
        (PI, size.x, Vec3::new(0.0, hy, hz)),
        (FRAC_PI_2, size.z, Vec3::new(-hx, hy, 0.0)),
        (-FRAC_PI_2, size.z, Vec3::new(hx, hy, 0.0)),
    ];
    for (i, (yaw, width, centre)) in sides.into_iter().enumerate() {
        let upright = Quat::from_rotation_y(yaw) * Quat::from_rotation_x(FRAC_PI_2);
        draft.add(quad(width, size.y, walls[i % 2]).transformed(upright, centre));
    }
}

/// Moves `parts` (built around the floor origin) to a random spot inside `interior`, clear of
/// the free space and of `occupied`; `None` when no spot was found.
fn place(
    rng: &mut impl Rng,
    parts: &[Placed],
    interior: &Aabb,
    free_space: &Aabb,
    occupied: &[Aabb],
) -> Option<Vec<Placed>> {
    let keep_out = free_space.expanded(CLEARANCE);
    (0..ATTEMPTS).find_map(|_| {
        let yaw = Quat::from_rotation_y(FRAC_PI_2 * rng.gen_range(0..4) as f32);
        let at = Vec3::new(
            rng.gen_range(interior.min.x..interior.max.x),
            0.0,
            rng.gen_range(interior.min.z..interior.max.z),
        );
        let moved = transform_group(parts, yaw, at);
        let bounds = group_bounds(&moved)?;
        let fits = interior.contains(&bounds)
            && !bounds.overlaps(&keep_out)
            && occupied
                .iter()
                .all(|o| !bounds.overlaps(&o.expanded(SPACING)));
        fits.then_some(moved)
    })
}

/// A box resting on the floor: cupboard, shelf block or crate.
fn cabinet(rng: &mut impl Rng, material: usize) -> Vec<Placed> {
    let size = Vec3::new(
        rng.gen_range(0.4..1.6),
        rng.gen_range(0.4..2.2),
        rng.gen_range(0.3..0.8),
    );
    vec![Placed::at(
        Shape::Cuboid { size },
        Vec3::Y * size.y * 0.5,
        material,
        FURNITURE_REPEAT,
    )]
}

/// A cylinder standing on the floor: barrel, column or bin.
fn drum(rng: &mut impl Rng, material: usize) -> Vec<Placed> {
    let (radius, height) = (rng.gen_range(0.15..0.4), rng.gen_range(0.3..1.2));
    vec![Placed::at(
        Shape::Cylinder { radius, height },
        Vec3::Y * height * 0.5,
        material,
        FURNITURE_REPEAT,
    )]
}

/// A sphere resting on top of `base`.
fn ornament(rng: &mut impl Rng, base: &[Placed], material: usize) -> Option<Placed> {
    let top = group_bounds(base)?;
    let radius = rng
        .gen_range(0.08..0.2f32)
        .min(0.5 * (top.max.x - top.min.x).min(top.max.z - top.min.z));
    Some(Placed::at(
        Shape::Sphere { radius },
        Vec3::new(0.0, top.max.y + radius, 0.0),
        material,
        FURNITURE_REPEAT,
    ))
}

/// A table: a thin box top on four cylinder legs.
fn table(rng: &mut impl Rng, top_material: usize, leg_material: usize) -> Vec<Placed> {
    let (width, depth) = (rng.gen_range(0.8..1.6), rng.gen_range(0.5..0.9));
    let (height, thickness) = (rng.gen_range(0.7..0.78), 0.04);
    let leg_radius = rng.gen_range(0.025..0.04);
    let leg_height = height - thickness;
    let inset = leg_radius + 0.04;
    let mut parts = vec![Placed::at(
        Shape::Cuboid {
            size: Vec3::new(width, thickness, depth),
        },
        Vec3::Y * (height - thickness * 0.5),
        top_material,
        FURNITURE_REPEAT,
    )];
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let at = Vec3::new(
            sx * (width * 0.5 - inset),
            leg_height * 0.5,
            sz * (depth * 0.5 - inset),
        );
        parts.push(Placed::at(
            Shape::Cylinder {
                radius: leg_radius,
                height: leg_height,
            },
            at,
            leg_material,
            FURNITURE_REPEAT,
        ));
    }
    parts
}
