//! Rig poses: from glTF camera nodes, a look-at orbit, or seeded random poses in free space that
//! keep a minimum clearance from geometry (exact point-to-triangle distance, found with a BVH).

use chi_geometry::{look_at, GLTF_TO_OPENCV};
use chi_scene::{Bounds, Scene};
use glam::{DMat3, DMat4, DVec3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// Where the rig poses of a dataset come from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "source", rename_all = "snake_case")]
pub enum PoseSource {
    /// The scene's perspective camera nodes: the named one, or all of them in turn.
    CameraNode {
        /// Node name; `None` cycles through every perspective camera.
        name: Option<String>,
    },
    /// Looking from `eye` at `target` (world, metres); frame k orbits the eye about the vertical
    /// axis through the target by k * 360 / frames degrees.
    LookAt {
        /// Eye position of frame 0.
        eye: [f64; 3],
        /// Point looked at.
        target: [f64; 3],
    },
    /// A smooth path: a centripetal Catmull-Rom spline through `waypoints` (world, metres),
    /// frames at equal arc length from the first waypoint to the last, each looking along the
    /// path's tangent with a level horizon (a vehicle or a drone flying forward).
    Path {
        /// At least two points; consecutive ones distinct.
        waypoints: Vec<[f64; 3]>,
    },
    /// A straight drive through the scene's free space (`extras.chi.free_space`: the road of a
    /// `chi scene gen` street, the air of a room): along its longest horizontal axis, through
    /// its centre at its middle height, from one end to the other at constant speed, looking
    /// ahead (the path of [`PoseSource::Path`] through the two ends).
    Drive,
    /// Independent seeded random poses inside the free space, at least `clearance` metres from
    /// any geometry, random heading, pitch within +-`max_pitch_deg`, roll within +-`max_roll_deg`.
    Random {
        /// Minimum distance to geometry, metres.
        clearance: f64,
        /// Largest pitch, degrees.
        max_pitch_deg: f64,
        /// Largest roll, degrees.
        max_roll_deg: f64,
    },
}

/// Why poses could not be made.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PoseError {
    /// The scene has no perspective camera (of that name).
    #[error("the scene has no perspective camera node{}", name.as_ref().map(|n| format!(" named {n:?}")).unwrap_or_default())]
    NoCamera {
        /// The requested name.
        name: Option<String>,
    },
    /// Eye and target coincide, or the view is straight up or down.
    #[error("look-at from {eye:?} to {target:?} has no defined orientation (same point or vertical view)")]
    BadLookAt {
        /// Eye.
        eye: [f64; 3],
        /// Target.
        target: [f64; 3],
    },
    /// No pose with the requested clearance was found.
    #[error(
        "no camera position with {clearance} m clearance found in {tries} tries inside {bounds}; try a smaller --clearance, --pose look-at --look-at EX,EY,EZ,TX,TY,TZ, or --pose camera when the scene has camera nodes"
    )]
    NoClearance {
        /// Requested clearance.
        clearance: f64,
        /// Attempts made.
        tries: usize,
        /// The sampled region.
        bounds: String,
    },
    /// The scene has no geometry to place cameras in.
    #[error("the scene is empty: no triangles to place cameras around")]
    EmptyScene,
    /// A drive needs the scene's free space.
    #[error("--pose drive follows the scene's free space (extras.chi.free_space, written by chi scene gen), and this scene has none; give --pose path --waypoints x,y,z;x,y,z instead")]
    NoFreeSpace,
    /// A path that cannot be followed.
    #[error("--waypoints: {problem}")]
    BadPath {
        /// What is wrong.
        problem: String,
    },
}

const WORLD_UP: DVec3 = DVec3::Y;

/// `frames` rig-to-world poses (OpenCV camera frame of the master view) for the scene.
pub fn make_poses(
    source: &PoseSource,
    scene: &Scene,
    frames: usize,
    seed: u64,
) -> Result<Vec<DMat4>, PoseError> {
    match source {
        PoseSource::CameraNode { name } => {
            let cams: Vec<_> = scene
                .cameras
                .iter()
                .filter(|c| name.as_ref().is_none_or(|n| &c.name == n))
                .collect();
            if cams.is_empty() {
                return Err(PoseError::NoCamera { name: name.clone() });
            }
            Ok((0..frames)
                .map(|k| cams[k % cams.len()].node_to_world * GLTF_TO_OPENCV)
                .collect())
        }
        PoseSource::LookAt { eye, target } => {
            let (e, t) = (DVec3::from(*eye), DVec3::from(*target));
            (0..frames)
                .map(|k| {
                    let angle = std::f64::consts::TAU * k as f64 / frames as f64;
                    let eye_k = t + DMat3::from_axis_angle(WORLD_UP, angle) * (e - t);
                    look_at(eye_k, t, WORLD_UP).ok_or(PoseError::BadLookAt {
                        eye: *eye,
                        target: *target,
                    })
                })
                .collect()
        }
        PoseSource::Path { waypoints } => path_poses(waypoints, frames),
        PoseSource::Drive => path_poses(&drive_waypoints(scene)?, frames),
        PoseSource::Random {
            clearance,
            max_pitch_deg,
            max_roll_deg,
        } => {
            let region = free_region(scene)?;
            let index = ClearanceIndex::new(scene);
            let mut rng = ChaCha8Rng::seed_from_u64(seed);
            (0..frames)
                .map(|_| {
                    let eye = clear_position(&mut rng, &index, region, *clearance)?;
                    let yaw = rng.gen_range(0.0..std::f64::consts::TAU);
                    let pitch = rng.gen_range(-1.0..=1.0) * max_pitch_deg.to_radians();
                    let roll = rng.gen_range(-1.0..=1.0) * max_roll_deg.to_radians();
                    Ok(oriented(eye, yaw, pitch, roll))
                })
                .collect()
        }
    }
}

/// Samples per spline segment for the arc-length table (positions between samples are
/// interpolated linearly in the curve parameter, far below a millimetre on metre-scale paths).
const PATH_SAMPLES: usize = 256;

/// Point at `t` in [0, 1] of the centripetal Catmull-Rom segment from `p1` to `p2`
/// (Barry and Goldman's pyramidal form, knot spacing sqrt of the chord length).
fn catmull_rom([p0, p1, p2, p3]: [DVec3; 4], t: f64) -> DVec3 {
    let knot = |a: DVec3, b: DVec3| (b - a).length().sqrt().max(1e-9);
    let (t0, t1) = (0.0, knot(p0, p1));
    let t2 = t1 + knot(p1, p2);
    let t3 = t2 + knot(p2, p3);
    let u = t1 + t * (t2 - t1);
    let lerp = |a: DVec3, b: DVec3, ta: f64, tb: f64| {
        a * ((tb - u) / (tb - ta)) + b * ((u - ta) / (tb - ta))
    };
    let a1 = lerp(p0, p1, t0, t1);
    let a2 = lerp(p1, p2, t1, t2);
    let a3 = lerp(p2, p3, t2, t3);
    let b1 = lerp(a1, a2, t0, t2);
    let b2 = lerp(a2, a3, t1, t3);
    lerp(b1, b2, t1, t2)
}

/// `frames` poses at equal arc length along the spline through `waypoints`, looking along it.
fn path_poses(waypoints: &[[f64; 3]], frames: usize) -> Result<Vec<DMat4>, PoseError> {
    let bad = |problem: String| PoseError::BadPath { problem };
    let p: Vec<DVec3> = waypoints.iter().map(|&w| DVec3::from(w)).collect();
    if p.len() < 2 {
        return Err(bad(format!(
            "a path needs at least 2 waypoints, got {}",
            p.len()
        )));
    }
    if let Some(i) = (1..p.len()).find(|&i| (p[i] - p[i - 1]).length() < 1e-6) {
        return Err(bad(format!("waypoints {} and {} coincide", i - 1, i)));
    }
    // the ends are mirrored so that the spline starts and ends along its first and last chords
    let n = p.len();
    let ext = |i: isize| -> DVec3 {
        match i {
            -1 => 2.0 * p[0] - p[1],
            i if i as usize == n => 2.0 * p[n - 1] - p[n - 2],
            i => p[i as usize],
        }
    };
    let samples: Vec<DVec3> = (0..n - 1)
        .flat_map(|s| {
            let s = s as isize;
            let seg = [ext(s - 1), ext(s), ext(s + 1), ext(s + 2)];
            (0..PATH_SAMPLES).map(move |k| catmull_rom(seg, k as f64 / PATH_SAMPLES as f64))
        })
        .chain(std::iter::once(p[n - 1]))
        .collect();
    let mut length = vec![0.0];
    for w in samples.windows(2) {
        length.push(length.last().unwrap() + (w[1] - w[0]).length());
    }
    let total = *length.last().unwrap();
    // the point at arc length `s`, and the direction of travel there
    let at = |s: f64| -> (DVec3, DVec3) {
        let i = length
            .partition_point(|&l| l < s)
            .clamp(1, samples.len() - 1);
        let (a, b) = (samples[i - 1], samples[i]);
        let f = ((s - length[i - 1]) / (length[i] - length[i - 1]).max(1e-12)).clamp(0.0, 1.0);
        (a + (b - a) * f, (b - a).normalize())
    };
    (0..frames)
        .map(|k| {
            let s = if frames > 1 {
                total * k as f64 / (frames - 1) as f64
            } else {
                0.0
            };
            let (eye, ahead) = at(s);
            look_at(eye, eye + ahead, WORLD_UP).ok_or_else(|| {
                bad(format!(
                    "the path is vertical at frame {k} ({eye}): the view has no horizon"
                ))
            })
        })
        .collect()
}

/// OpenCV camera-to-world at `eye`: heading `yaw` about world up (0 looks down world -z),
/// then `pitch` up, then `roll` about the view axis.
fn oriented(eye: DVec3, yaw: f64, pitch: f64, roll: f64) -> DMat4 {
    let level = DMat3::from_axis_angle(WORLD_UP, yaw) * DMat3::from_axis_angle(DVec3::X, pitch);
    let rotation =
        level * DMat3::from_diagonal(DVec3::new(1.0, -1.0, -1.0)) * DMat3::from_rotation_z(roll);
    DMat4::from_cols(
        rotation.x_axis.extend(0.0),
        rotation.y_axis.extend(0.0),
        rotation.z_axis.extend(0.0),
        eye.extend(1.0),
    )
}

/// Eye heights a scene without free space always offers: up to this far above its lowest
/// geometry (metres), so that a ground plane or a flat street has room above it.
const OPEN_HEIGHT_M: f32 = 2.0;

/// The two ends of [`PoseSource::Drive`]: the free space's centre line along its longer
/// horizontal axis (x or z), at its middle height.
pub fn drive_waypoints(scene: &Scene) -> Result<Vec<[f64; 3]>, PoseError> {
    let fs = scene.free_space.ok_or(PoseError::NoFreeSpace)?;
    let (min, max) = (fs.min.as_dvec3(), fs.max.as_dvec3());
    let centre = (min + max) * 0.5;
    let (a, b) = if max.x - min.x >= max.z - min.z {
        (
            DVec3::new(min.x, centre.y, centre.z),
            DVec3::new(max.x, centre.y, centre.z),
        )
    } else {
        (
            DVec3::new(centre.x, centre.y, min.z),
            DVec3::new(centre.x, centre.y, max.z),
        )
    };
    Ok(vec![a.to_array(), b.to_array()])
}

/// The region where cameras may go: the generator's free space, else the scene bounds shrunk by
/// 10 % on every side, reaching at least [`OPEN_HEIGHT_M`] above the lowest geometry.
fn free_region(scene: &Scene) -> Result<Bounds, PoseError> {
    if let Some(fs) = scene.free_space {
        return Ok(fs);
    }
    let b = scene.bounds().ok_or(PoseError::EmptyScene)?;
    let margin = (b.max - b.min) * 0.1;
    let (mut min, mut max) = (b.min + margin, b.max - margin);
    max.y = max.y.max(b.min.y + OPEN_HEIGHT_M);
    min.y = min.y.min(max.y);
    Ok(Bounds { min, max })
}

/// Closest point to `p` on triangle `abc` (Ericson, Real-Time Collision Detection, 5.1.5).
pub fn closest_point_on_triangle(p: DVec3, [a, b, c]: [DVec3; 3]) -> DVec3 {
    let (ab, ac, ap) = (b - a, c - a, p - a);
    let (d1, d2) = (ab.dot(ap), ac.dot(ap));
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let (d3, d4) = (ab.dot(bp), ac.dot(bp));
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let (d5, d6) = (ab.dot(cp), ac.dot(cp));
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && d4 - d3 >= 0.0 && d5 - d6 >= 0.0 {
        return b + (c - b) * ((d4 - d3) / ((d4 - d3) + (d5 - d6)));
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Exact clearance queries: a BVH2 over the triangles' boxes, searched with the box around a
/// candidate position, then exact point-to-triangle distances.
struct ClearanceIndex<'a> {
    scene: &'a Scene,
    bvh: obvhs::bvh2::Bvh2,
}

impl<'a> ClearanceIndex<'a> {
    fn new(scene: &'a Scene) -> Self {
        let tris: Vec<obvhs::triangle::Triangle> = (0..scene.triangles.len())
            .map(|i| {
                let [v0, v1, v2] = scene.triangle_positions(i).map(glam::Vec3A::from);
                obvhs::triangle::Triangle { v0, v1, v2 }
            })
            .collect();
        let mut time = std::time::Duration::ZERO;
        let bvh = obvhs::bvh2::builder::build_bvh2_from_tris(
            &tris,
            obvhs::BvhBuildParams::fast_build(),
            &mut time,
        );
        Self { scene, bvh }
    }

    /// Whether every triangle is at least `clearance` from `p`.
    fn is_clear(&self, p: DVec3, clearance: f64) -> bool {
        let r = glam::Vec3A::splat(clearance as f32 * 1.001 + 1e-6);
        let query = obvhs::aabb::Aabb::new(p.as_vec3a() - r, p.as_vec3a() + r);
        let mut clear = true;
        self.bvh.aabb_traverse(query, |bvh, node| {
            let node = &bvh.nodes[node as usize];
            let prims = &bvh.primitive_indices
                [node.first_index as usize..(node.first_index + node.prim_count) as usize];
            clear = prims.iter().all(|&t| {
                let tri = self
                    .scene
                    .triangle_positions(t as usize)
                    .map(|v| v.as_dvec3());
                closest_point_on_triangle(p, tri).distance(p) >= clearance
            });
            clear
        });
        clear
    }
}

/// A random position in `region` at least `clearance` from every triangle.
fn clear_position(
    rng: &mut ChaCha8Rng,
    index: &ClearanceIndex,
    region: Bounds,
    clearance: f64,
) -> Result<DVec3, PoseError> {
    const TRIES: usize = 1000;
    let (lo, hi) = (region.min.as_dvec3(), region.max.as_dvec3());
    for _ in 0..TRIES {
        let p = DVec3::new(
            sample(rng, lo.x, hi.x),
            sample(rng, lo.y, hi.y),
            sample(rng, lo.z, hi.z),
        );
        if index.is_clear(p, clearance) {
            return Ok(p);
        }
    }
    Err(PoseError::NoClearance {
        clearance,
        tries: TRIES,
        bounds: format!("{:?} .. {:?}", region.min, region.max),
    })
}

fn sample(rng: &mut ChaCha8Rng, lo: f64, hi: f64) -> f64 {
    if hi > lo {
        rng.gen_range(lo..hi)
    } else {
        lo
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn random_poses_stand_above_a_scene_that_is_one_ground_plane() {
        use chi_scene::{Triangle, Vertex};
        let corner = |x: f32, z: f32| Vertex {
            position: glam::Vec3::new(x, 0.0, z),
            normal: glam::Vec3::Y,
            uv: [glam::Vec2::ZERO; 2],
            color: glam::Vec4::ONE,
        };
        let vertices = vec![
            corner(-20.0, -20.0),
            corner(20.0, -20.0),
            corner(20.0, 20.0),
            corner(-20.0, 20.0),
        ];
        let triangles = [[0, 1, 2], [0, 2, 3]]
            .map(|indices| Triangle {
                indices,
                material: 0,
                foreground: false,
                instance: 0,
            })
            .to_vec();
        let scene = Scene::from_mesh("plane", vertices, triangles, vec![], vec![]);
        let source = PoseSource::Random {
            clearance: 0.3,
            max_pitch_deg: 15.0,
            max_roll_deg: 5.0,
        };
        let poses = make_poses(&source, &scene, 20, 1).unwrap();
        for pose in poses {
            let height = pose.w_axis.y;
            assert!((0.3..=OPEN_HEIGHT_M as f64).contains(&height), "{height}");
        }
    }

    #[test]
    fn closest_point_regions_match_hand_computed_points() {
        let tri = [DVec3::ZERO, DVec3::X, DVec3::Y];
        // Above the interior: straight down.
        let p = closest_point_on_triangle(DVec3::new(0.2, 0.3, 2.0), tri);
        assert!((p - DVec3::new(0.2, 0.3, 0.0)).length() < 1e-15);
        // Beyond vertex b, edge ab, and the hypotenuse.
        assert_eq!(
            closest_point_on_triangle(DVec3::new(2.0, -1.0, 0.0), tri),
            DVec3::X
        );
        assert_eq!(
            closest_point_on_triangle(DVec3::new(0.5, -1.0, 1.0), tri),
            DVec3::new(0.5, 0.0, 0.0)
        );
        let p = closest_point_on_triangle(DVec3::new(1.0, 1.0, 0.0), tri);
        assert!((p - DVec3::new(0.5, 0.5, 0.0)).length() < 1e-15);
    }
}
