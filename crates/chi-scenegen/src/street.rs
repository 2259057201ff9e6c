//! A street canyon: a road with sidewalks between two rows of building blocks with windows and
//! balconies, street lamps, parked cars and blocks closing both ends.

use std::f32::consts::FRAC_PI_2;

use glam::{Quat, Vec2, Vec3};
use rand::Rng;

use crate::draft::{SceneDraft, Viewpoint};
use crate::shapes::{transform_group, Aabb, Placed, Shape};
use crate::textures::Pattern;

/// Height of the sidewalk kerb, metres.
const KERB: f32 = 0.15;
/// Storey height, metres.
const STOREY: f32 = 3.0;
/// Horizontal pitch of windows, metres.
const WINDOW_PITCH: f32 = 2.5;
/// Window size (width, height) and depth of the window box, metres.
const WINDOW: Vec3 = Vec3::new(1.2, 1.5, 0.1);
/// How far window boxes stand out of the facade, metres.
const WINDOW_PROUD: f32 = 0.06;
/// Lowest and highest camera height in the free space, metres.
const FREE_SPACE_HEIGHT: (f32, f32) = (1.0, 3.0);
/// Distance kept between the free space and parked cars, metres.
const CAR_CLEARANCE: f32 = 0.25;
/// Width of a parked car, metres.
const CAR_WIDTH: f32 = 1.8;
/// Metres per texture repeat on large surfaces.
const LARGE_REPEAT: f32 = 2.0;
/// Metres per texture repeat on small parts.
const SMALL_REPEAT: f32 = 0.8;

/// The street's cross-section, metres.
struct Street {
    length: f32,
    road_half_width: f32,
    sidewalk: f32,
}

impl Street {
    /// Distance from the street's axis to the building line.
    fn building_line(&self) -> f32 {
        self.road_half_width + self.sidewalk
    }
}

/// Materials shared across the street.
struct Palette {
    facades: Vec<usize>,
    windows: usize,
    metal: usize,
    cars: usize,
    car_windows: usize,
    wheels: usize,
}

/// Generates a street 40-80 m long with a 7-11 m road.
pub(crate) fn layout(rng: &mut impl Rng) -> SceneDraft {
    let street = Street {
        length: rng.gen_range(40.0..80.0),
        road_half_width: rng.gen_range(3.5..5.5),
        sidewalk: rng.gen_range(1.5..3.0),
    };
    let free_half_x = street.length * 0.5 - 3.0;
    let free_half_z = street.road_half_width - 0.3 - CAR_WIDTH - CAR_CLEARANCE;
    let free_space = Aabb::new(
        Vec3::new(-free_half_x, FREE_SPACE_HEIGHT.0, -free_half_z),
        Vec3::new(free_half_x, FREE_SPACE_HEIGHT.1, free_half_z),
    );
    let camera = Viewpoint {
        eye: Vec3::new(-free_half_x, 1.6, 0.0),
        target: Vec3::new(street.length * 0.5, 2.0, 0.0),
    };
    let mut draft = SceneDraft::new(free_space, camera);
    let asphalt = draft.material(("asphalt", "road"), Pattern::Noise, rng);
    let paving = draft.material(("paving", "sidewalk"), Pattern::Checker, rng);
    let marking = draft.material(("marking", "road"), Pattern::Noise, rng);
    let palette = Palette {
        facades: [
            Pattern::Bricks,
            Pattern::Noise,
            Pattern::Bricks,
            Pattern::Checker,
        ]
        .map(|p| draft.material(("facade", "building"), p, rng))
        .to_vec(),
        windows: draft.material(("window", "building"), Pattern::Noise, rng),
        metal: draft.material(("metal", "pole"), Pattern::Noise, rng),
        cars: draft.object_material(("car", "car"), Pattern::Noise, rng),
        car_windows: draft.object_material(("car-window", "car"), Pattern::Noise, rng),
        wheels: draft.object_material(("wheel", "car"), Pattern::Noise, rng),
    };
    let ground = street.length + 60.0;
    draft.add(Placed::at(
        Shape::Quad {
            size: Vec2::splat(ground),
        },
        Vec3::ZERO,
        asphalt,
        LARGE_REPEAT,
    ));
    add_markings(&mut draft, &street, marking);
    for side in [-1.0f32, 1.0] {
        let sidewalk = Placed::at(
            Shape::Cuboid {
                size: Vec3::new(street.length, KERB, street.sidewalk),
            },
            Vec3::new(
                0.0,
                KERB * 0.5,
                side * (street.road_half_width + street.sidewalk * 0.5),
            ),
            paving,
            1.0,
        );
        draft.add(sidewalk);
        add_buildings(&mut draft, rng, &street, side, &palette);
        add_lamps(&mut draft, rng, &street, side, palette.metal);
        add_cars(&mut draft, rng, &street, side, &palette);
    }
    for end in [-1.0f32, 1.0] {
        let depth = rng.gen_range(6.0..12.0);
        let height = rng.gen_range(8.0..25.0);
        let width = 2.0 * street.building_line() + 20.0;
        let facade = palette.facades[rng.gen_range(0..palette.facades.len())];
        draft.add(Placed::at(
            Shape::Cuboid {
                size: Vec3::new(depth, height, width),
            },
            Vec3::new(
                end * (street.length * 0.5 + 5.0 + depth * 0.5),
                height * 0.5,
                0.0,
            ),
            facade,
            LARGE_REPEAT,
        ));
    }
    draft
}

/// A dashed centre line of thin boxes lying on the road.
fn add_markings(draft: &mut SceneDraft, street: &Street, material: usize) {
    let dash = Shape::Cuboid {
        size: Vec3::new(2.0, 0.01, 0.12),
    };
    let count = (street.length / 4.0) as i32;
    for i in 0..count {
        let x = -street.length * 0.5 + 2.0 + 4.0 * i as f32;
        draft.add(Placed::at(
            dash,
            Vec3::new(x, 0.005, 0.0),
            material,
            SMALL_REPEAT,
        ));
    }
}

/// A row of building blocks behind the sidewalk on `side` (-1 or +1 along z).
fn add_buildings(
    draft: &mut SceneDraft,
    rng: &mut impl Rng,
    street: &Street,
    side: f32,
    palette: &Palette,
) {
    let mut x = -street.length * 0.5 - 5.0;
    while x < street.length * 0.5 + 5.0 {
        let width = rng.gen_range(4.0..14.0f32);
        let depth = rng.gen_range(6.0..14.0);
        let height = rng.gen_range(5.0..25.0);
        let front = street.building_line() + rng.gen_range(0.0..1.0);
        let facade = palette.facades[rng.gen_range(0..palette.facades.len())];
        let centre_x = x + width * 0.5;
        draft.add(Placed::at(
            Shape::Cuboid {
                size: Vec3::new(width, height, depth),
            },
            Vec3::new(centre_x, height * 0.5, side * (front + depth * 0.5)),
            facade,
            LARGE_REPEAT,
        ));
        // Facade details in a frame whose +z points from the facade towards the street.
        let facing = Quat::from_rotation_y(if side > 0.0 {
            std::f32::consts::PI
        } else {
            0.0
        });
        let origin = Vec3::new(centre_x, 0.0, side * front);
        let details = facade_details(rng, width, height, palette);
        draft
            .shapes
            .extend(transform_group(&details, facing, origin));
        x += width;
    }
}

/// Windows on every storey and a few balconies, for a facade in the local xy-plane facing +z.
fn facade_details(rng: &mut impl Rng, width: f32, height: f32, palette: &Palette) -> Vec<Placed> {
    let mut parts = Vec::new();
    let columns = ((width - 1.0) / WINDOW_PITCH).floor().max(0.0) as i32;
    let storeys = ((height - 1.0) / STOREY).floor() as i32;
    let window = Shape::Cuboid { size: WINDOW };
    for storey in 0..storeys {
        let floor = STOREY * storey as f32;
        let sill = floor + 1.0;
        for c in 0..columns {
            if rng.gen_bool(0.1) {
                continue;
            }
            let x = WINDOW_PITCH * (c as f32 - (columns - 1) as f32 * 0.5);
            let at = Vec3::new(x, sill + WINDOW.y * 0.5, WINDOW_PROUD - WINDOW.z * 0.5);
            parts.push(Placed::at(window, at, palette.windows, SMALL_REPEAT));
        }
        if storey > 0 && columns > 1 && rng.gen_bool(0.25) {
            let size = Vec3::new(rng.gen_range(2.0..4.0f32).min(width - 1.0), 0.15, 1.0);
            let at = Vec3::new(0.0, floor + size.y * 0.5, size.z * 0.5);
            parts.push(Placed::at(
                Shape::Cuboid { size },
                at,
                palette.metal,
                SMALL_REPEAT,
            ));
        }
    }
    parts
}

/// Street lamps: poles with a sphere on top, near the kerb on `side`.
fn add_lamps(
    draft: &mut SceneDraft,
    rng: &mut impl Rng,
    street: &Street,
    side: f32,
    material: usize,
) {
    let z = side * (street.road_half_width + 0.4);
    let mut x = -street.length * 0.5 + rng.gen_range(2.0..6.0);
    while x < street.length * 0.5 - 2.0 {
        let (radius, height) = (rng.gen_range(0.06..0.1), rng.gen_range(4.0..6.0));
        let pole = Shape::Cylinder { radius, height };
        let lamp = Shape::Sphere { radius: 0.2 };
        draft.add_object([
            Placed::at(
                pole,
                Vec3::new(x, KERB + height * 0.5, z),
                material,
                SMALL_REPEAT,
            ),
            Placed::at(
                lamp,
                Vec3::new(x, KERB + height + 0.15, z),
                material,
                SMALL_REPEAT,
            ),
        ]);
        x += rng.gen_range(8.0..15.0);
    }
}

/// Cars parked along the kerb on `side`: body, cabin and four wheels (all foreground).
fn add_cars(
    draft: &mut SceneDraft,
    rng: &mut impl Rng,
    street: &Street,
    side: f32,
    palette: &Palette,
) {
    let z = side * (street.road_half_width - 0.3 - CAR_WIDTH * 0.5);
    let mut x = -street.length * 0.5 + rng.gen_range(1.0..8.0);
    while x < street.length * 0.5 - 5.0 {
        let length = rng.gen_range(3.8..4.8);
        if rng.gen_bool(0.6) {
            let car = car(length, palette);
            draft.add_object(transform_group(
                &car,
                Quat::IDENTITY,
                Vec3::new(x + length * 0.5, 0.0, z),
            ));
        }
        x += length + rng.gen_range(0.8..4.0);
    }
}

/// A car of `length` metres along x, centred on the origin and standing on y = 0.
fn car(length: f32, palette: &Palette) -> Vec<Placed> {
    const WHEEL_RADIUS: f32 = 0.32;
    let body = Vec3::new(length, 0.75, CAR_WIDTH);
    let cabin = Vec3::new(length * 0.55, 0.6, CAR_WIDTH - 0.2);
    let mut parts = vec![
        Placed::at(
            Shape::Cuboid { size: body },
            Vec3::Y * (0.2 + body.y * 0.5),
            palette.cars,
            SMALL_REPEAT,
        ),
        Placed::at(
            Shape::Cuboid { size: cabin },
            Vec3::new(-0.1 * length, 0.2 + body.y + cabin.y * 0.5, 0.0),
            palette.car_windows,
            SMALL_REPEAT,
        ),
    ];
    let wheel = Shape::Cylinder {
        radius: WHEEL_RADIUS,
        height: 0.22,
    };
    let axle = Quat::from_rotation_x(FRAC_PI_2);
    for (sx, sz) in [(-1.0, -1.0), (1.0, -1.0), (-1.0, 1.0), (1.0, 1.0)] {
        let at = Vec3::new(
            sx * (length * 0.5 - 0.75),
            WHEEL_RADIUS,
            sz * (CAR_WIDTH * 0.5 - 0.1),
        );
        parts.push(
            Placed::at(wheel, Vec3::ZERO, palette.wheels, SMALL_REPEAT).transformed(axle, at),
        );
    }
    parts
}
