//! The renderer benchmark behind `chi bench render`: BVH build time, primary-ray closest-hit
//! throughput (1 thread and all threads; one ray at a time and in packets of
//! [`chi_render::PACKET`]), the wall time of one fisheye stereo pair with depth,
//! and peak memory on a large generated scene; optionally Embree 3 on the same triangles and rays.
//!
//! Every figure is measured [`BenchConfig::repetitions`] times, interleaved (build, chi 1 thread,
//! Embree 1 thread, chi all threads, Embree all threads, render, then again), and reported as the
//! median with the min..max spread.
//!
//! # Ray dump format
//!
//! [`BenchConfig::dump_rays`] writes the throughput scene's triangles and its pinhole camera rays
//! (the Embree runs get each ray set in a temporary file of the same format), little-endian:
//!
//! | bytes       | content                                                            |
//! |-------------|--------------------------------------------------------------------|
//! | 8           | magic `CHIRAYS1` (closest hit), `CHIOCCL1` (occlusion)             |
//! | u64         | triangle count T                                                   |
//! | u64         | ray count R                                                        |
//! | T x 9 f32   | vertices v0.xyz v1.xyz v2.xyz of each triangle, world metres       |
//! | R x 8 f32   | origin.xyz, unit direction.xyz, t_min (0), t_max (+inf)            |
//!
//! (The rays are the pixels of 4x4 tiles, tile after tile in row-major order, each tile's pixels
//! row-major: the order a renderer traces them in, and chi's packets.)
//! | R x f32     | chi's closest-hit distance (+inf for a miss; occlusion: 0 blocked)  |
//!
//! The f32 values are exactly those chi's f32 BVH traversal starts from.
//! `crates/chi-render/benches/embree_rays.cpp` reads it and traces with `rtcIntersect1`.

use std::fmt;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use chi_geometry::{Camera, CameraError, Rig, StereoRig};
use chi_scene::{Scene, SceneError};
use chi_scenegen::{Detail, SceneGenError, SceneKind, SceneParams};
use glam::{DMat4, DVec2, DVec3};
use rayon::prelude::*;
use rayon::ThreadPool;

use chi_render::job::{add_flow, render_frame};
use chi_render::poses::{make_poses, PoseError, PoseSource};
use chi_render::{Lighting, Sampling, Shader, Tracer};

use crate::render_cmd::defaults;

/// Rays per rayon work item in the throughput measurement (the Embree program uses the same; a
/// multiple of [`chi_render::PACKET`]).
const CHUNK: usize = 1024;
/// Horizontal field of view of the throughput camera, degrees.
const RAY_CAMERA_HFOV_DEG: f64 = defaults::HFOV_DEG;
/// Full field of view of the rendered equidistant fisheye pair, degrees.
const RENDER_FOV_DEG: f64 = defaults::FOV_DEG;
/// Baseline of the rendered stereo pair, metres (the benchmark's own, not `chi render`'s
/// default: the recorded figures were measured with it).
const RENDER_BASELINE: f64 = 0.1;
/// Seed of the generated memory scene.
const MEMORY_SCENE_SEED: u64 = 1;
/// Magic number opening a ray dump of closest-hit rays.
const DUMP_MAGIC: &[u8; 8] = b"CHIRAYS1";
/// Magic number opening a ray dump of occlusion (shadow) rays.
const DUMP_MAGIC_OCCLUDED: &[u8; 8] = b"CHIOCCL1";

/// What to measure and how often.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchConfig {
    /// Repetitions of every measurement; medians and min..max are reported.
    pub repetitions: usize,
    /// Threads of the "all threads" measurements (the 1-thread ones always use one).
    pub threads: usize,
    /// The generated scene of the build, throughput and render measurements.
    pub scene: SceneParams,
    /// Size (width, height) of the pinhole camera (90 deg horizontal FOV, at the scene's camera
    /// node) whose pixel-centre rays are traced for throughput.
    pub ray_camera: (u32, u32),
    /// Width and height of each rendered equidistant-fisheye (190 deg) view.
    pub render_size: u32,
    /// Colour samples per pixel of the rendered pair.
    pub render_spp: u32,
    /// Triangle target of the generated clutter scene for the peak-memory measurement; `None`
    /// skips it.
    pub memory_triangles: Option<u64>,
    /// Where to write the throughput scene's triangles and pinhole camera rays (format in the
    /// module docs).
    pub dump_rays: Option<PathBuf>,
    /// The built `benches/embree_rays.cpp` program; when set, Embree traces the same rays,
    /// interleaved with chi's throughput measurements.
    pub embree: Option<PathBuf>,
}

impl Default for BenchConfig {
    /// Five repetitions on every available thread: the standard street scene (seed 1), 1024x768
    /// rays, a 320x320 pair at 4 spp, and peak memory on a 1,000,000-triangle clutter scene.
    fn default() -> Self {
        Self {
            repetitions: 5,
            threads: std::thread::available_parallelism().map_or(1, |n| n.get()),
            scene: SceneParams::new(SceneKind::Street, 1),
            ray_camera: (1024, 768),
            render_size: 320,
            render_spp: defaults::SPP,
            memory_triangles: Some(1_000_000),
            dump_rays: None,
            embree: None,
        }
    }
}

/// Why the benchmark could not run.
#[derive(Debug, thiserror::Error)]
pub enum BenchError {
    /// A configuration value is out of range.
    #[error("invalid benchmark configuration: {0}")]
    Config(String),
    /// The benchmark scene could not be generated.
    #[error("generating the {kind} benchmark scene: {source}")]
    Generate {
        /// The scene kind.
        kind: SceneKind,
        /// Why.
        source: SceneGenError,
    },
    /// The generated scene could not be loaded back.
    #[error(transparent)]
    Scene(#[from] SceneError),
    /// A benchmark camera could not be made.
    #[error("benchmark camera: {0}")]
    Camera(#[from] CameraError),
    /// The benchmark scene has no usable camera pose.
    #[error("benchmark camera pose: {0}")]
    Pose(#[from] PoseError),
    /// A file (temporary scene or ray dump) could not be written.
    #[error("writing {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// A rayon thread pool could not be built.
    #[error("building a {threads}-thread pool: {source}")]
    Pool {
        /// Requested threads.
        threads: usize,
        /// Why.
        source: rayon::ThreadPoolBuildError,
    },
    /// The Embree program failed or printed something unexpected.
    #[error("Embree program {}: {message}", program.display())]
    Embree {
        /// The program.
        program: PathBuf,
        /// What went wrong.
        message: String,
    },
}

/// Median and range of repeated measurements.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Spread {
    /// The median (mean of the middle two for an even count).
    pub median: f64,
    /// The smallest value.
    pub min: f64,
    /// The largest value.
    pub max: f64,
}

impl Spread {
    /// Median, min and max of `values`; all zero when empty.
    pub fn of(values: &[f64]) -> Self {
        let mut v: Vec<f64> = values.to_vec();
        v.sort_by(f64::total_cmp);
        match v.len() {
            0 => Self {
                median: 0.0,
                min: 0.0,
                max: 0.0,
            },
            n => {
                let median = if n % 2 == 1 {
                    v[n / 2]
                } else {
                    0.5 * (v[n / 2 - 1] + v[n / 2])
                };
                Self {
                    median,
                    min: v[0],
                    max: v[n - 1],
                }
            }
        }
    }

    fn scaled(self, k: f64) -> Self {
        Self {
            median: self.median * k,
            min: self.min * k,
            max: self.max * k,
        }
    }
}

/// Embree 3's figures on the same triangles and rays.
#[derive(Debug, Clone, PartialEq)]
pub struct EmbreeFigures {
    /// Version the program reported, e.g. "3.13.5".
    pub version: String,
    /// BVH build (rtcCommitScene) seconds.
    pub build_s: Spread,
    /// Single-ray (rtcIntersect1) throughput on 1 thread, Mrays/s.
    pub mrays_1: Spread,
    /// Single-ray throughput on all threads, Mrays/s.
    pub mrays_all: Spread,
    /// Smallest fraction of rays whose hit/miss and distance agreed with chi over all runs.
    pub agreement: f64,
}

/// Peak memory of loading, BVH-building and rendering a large generated scene.
#[derive(Debug, Clone, PartialEq)]
pub struct MemoryFigures {
    /// Triangles of the loaded scene.
    pub triangles: usize,
    /// Seconds to load the .glb.
    pub load_s: f64,
    /// Seconds to build the BVH.
    pub build_s: f64,
    /// Seconds to render one stereo pair (same camera and spp as the render measurement).
    pub render_s: f64,
    /// Peak resident set (Linux `VmHWM`), bytes; `None` where /proc/self/status has none.
    pub peak_bytes: Option<u64>,
    /// Whether the peak was reset (/proc/self/clear_refs) after generating the scene, so that it
    /// covers only load + build + render; if not, it includes generation.
    pub peak_reset: bool,
}

/// Everything the benchmark measured.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchReport {
    /// Generated scene of the build, throughput and render figures, e.g. "street seed 1 (standard
    /// detail)".
    pub scene: String,
    /// Its triangle count.
    pub triangles: usize,
    /// Threads of the "all threads" figures.
    pub threads: usize,
    /// Repetitions of each figure.
    pub repetitions: usize,
    /// BVH build (`Tracer::build_time`), seconds.
    pub build_s: Spread,
    /// Throughput camera size (width, height); rays = width x height.
    pub ray_camera: (u32, u32),
    /// Throughput on each ray set: pinhole and fisheye camera rays, shadow rays.
    pub ray_sets: Vec<RaySetFigures>,
    /// Rendered view size (square) and spp.
    pub render: (u32, u32),
    /// Wall time of one stereo pair with depth and labels on all threads, seconds.
    pub render_s: Spread,
    /// Wall time of the pair's forward flow to the next frame (`chi render --flow`), on all
    /// threads, seconds: the extra cost of the flow outputs.
    pub flow_s: Spread,
    /// Peak memory on the large scene, when measured.
    pub memory: Option<MemoryFigures>,
}

/// Which query a ray set asks.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Query {
    /// The closest hit (`Tracer::closest_hit`, Embree `rtcIntersect1`).
    ClosestHit,
    /// Whether anything blocks the ray (`Tracer::occluded`, Embree `rtcOccluded1`).
    Occluded,
}

/// Throughput figures on one set of rays.
#[derive(Debug, Clone, PartialEq)]
pub struct RaySetFigures {
    /// What the rays are, e.g. "pinhole camera rays (1024x768, 90 deg)".
    pub name: String,
    /// The query traced.
    pub query: Query,
    /// Ray count.
    pub rays: usize,
    /// Fraction of the rays that hit (or are blocked).
    pub hit_fraction: f64,
    /// One ray at a time, 1 thread, Mrays/s.
    pub single_1: Spread,
    /// One ray at a time, all threads, Mrays/s.
    pub single_all: Spread,
    /// In packets (`Tracer::closest_hits` / `occluded_all`), 1 thread, Mrays/s.
    pub packets_1: Spread,
    /// In packets, all threads, Mrays/s.
    pub packets_all: Spread,
    /// Fraction of the rays whose packet answer equals the single-ray answer (for closest hits:
    /// triangle, distance and barycentrics, bit for bit).
    pub packet_agreement: f64,
    /// Embree on the same triangles and rays, when configured.
    pub embree: Option<EmbreeFigures>,
}

impl RaySetFigures {
    /// Median chi packets / median Embree throughput on (1 thread, all threads), when Embree ran.
    pub fn embree_ratio(&self) -> Option<(f64, f64)> {
        self.embree.as_ref().map(|e| {
            (
                self.packets_1.median / e.mrays_1.median,
                self.packets_all.median / e.mrays_all.median,
            )
        })
    }

    fn write(&self, f: &mut fmt::Formatter<'_>, threads: usize) -> fmt::Result {
        let (verb, embree_call) = match self.query {
            Query::ClosestHit => ("hit", "rtcIntersect1"),
            Query::Occluded => ("blocked", "rtcOccluded1"),
        };
        writeln!(
            f,
            "{}: {} rays, {:.1}% {verb}",
            self.name,
            self.rays,
            100.0 * self.hit_fraction
        )?;
        let all = format!("{threads} threads");
        let packets = format!("{}-ray packets", chi_render::PACKET);
        for (what, spread) in [
            ("chi one ray at a time, 1 thread".to_string(), self.single_1),
            (format!("chi one ray at a time, {all}"), self.single_all),
            (format!("chi {packets}, 1 thread"), self.packets_1),
            (format!("chi {packets}, {all}"), self.packets_all),
        ] {
            row(f, &what, spread, "Mrays/s", 2)?;
        }
        if let Some(e) = &self.embree {
            row(
                f,
                &format!("Embree {embree_call}, 1 thread"),
                e.mrays_1,
                "Mrays/s",
                2,
            )?;
            row(
                f,
                &format!("Embree {embree_call}, {all}"),
                e.mrays_all,
                "Mrays/s",
                2,
            )?;
        }
        writeln!(
            f,
            "  packet answers identical to single-ray answers: {:.4}%",
            100.0 * self.packet_agreement
        )?;
        if let (Some((r1, rn)), Some(e)) = (self.embree_ratio(), &self.embree) {
            writeln!(f, "  chi packets / Embree {embree_call} (ratio of medians): {r1:.2} on 1 thread, {rn:.2} on {all}")?;
            writeln!(
                f,
                "  rays agreeing with Embree (same hit/miss, |dt| <= 1e-4 max(1, t)): {:.4}%",
                100.0 * e.agreement
            )?;
        }
        Ok(())
    }
}

fn row(
    f: &mut fmt::Formatter<'_>,
    what: &str,
    s: Spread,
    unit: &str,
    digits: usize,
) -> fmt::Result {
    let range = format!("{:.d$} .. {:.d$}", s.min, s.max, d = digits);
    writeln!(
        f,
        "  {what:<44} {:>10.d$} {unit:<8} {range:>20}",
        s.median,
        d = digits
    )
}

impl fmt::Display for BenchReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "chi renderer benchmark: generated {}, {} triangles",
            self.scene, self.triangles
        )?;
        writeln!(
            f,
            "median and min .. max of {} repetitions; \"all threads\" = {} threads",
            self.repetitions, self.threads
        )?;
        writeln!(
            f,
            "  {:<44} {:>10} {:<8} {:>20}",
            "measure", "median", "unit", "range"
        )?;
        row(
            f,
            "BVH build (Tracer::new)",
            self.build_s.scaled(1e3),
            "ms",
            1,
        )?;
        if let Some(e) = self.ray_sets.iter().find_map(|r| r.embree.as_ref()) {
            row(
                f,
                &format!("Embree {} BVH build (rtcCommitScene)", e.version),
                e.build_s.scaled(1e3),
                "ms",
                1,
            )?;
        }
        let (size, spp) = self.render;
        row(
            f,
            &format!("render {size}x{size} fisheye {RENDER_FOV_DEG:.0} deg pair, {spp} spp"),
            self.render_s,
            "s",
            3,
        )?;
        row(
            f,
            "  + its flow to the next frame (--flow)",
            self.flow_s,
            "s",
            3,
        )?;
        writeln!(
            f,
            "render with flow / without (ratio of medians): {:.2}",
            (self.render_s.median + self.flow_s.median) / self.render_s.median
        )?;
        for set in &self.ray_sets {
            set.write(f, self.threads)?;
        }
        if let Some(m) = &self.memory {
            writeln!(
                f,
                "large scene: generated clutter, {} triangles, 1 run",
                m.triangles
            )?;
            writeln!(
                f,
                "  load {:.2} s, BVH build {:.2} s, render pair {:.2} s",
                m.load_s, m.build_s, m.render_s
            )?;
            match m.peak_bytes {
                Some(b) => {
                    writeln!(
                    f,
                    "  peak memory (VmHWM, load + BVH + render{}): {:.0} MiB (target < 1024 MiB)",
                    if m.peak_reset { "" } else { ", including scene generation" },
                    b as f64 / (1u64 << 20) as f64
                )?
                }
                None => writeln!(
                    f,
                    "  peak memory: not available (no VmHWM in /proc/self/status)"
                )?,
            }
        }
        Ok(())
    }
}

/// A generated scene written to a temporary .glb (deleted on drop), for `chi_scene::load`.
fn write_generated(params: &SceneParams) -> Result<tempfile::NamedTempFile, BenchError> {
    let bytes = chi_scenegen::generate(params).map_err(|source| BenchError::Generate {
        kind: params.kind,
        source,
    })?;
    let mut file = tempfile::Builder::new()
        .prefix("chi-bench-")
        .suffix(".glb")
        .tempfile()
        .map_err(|source| BenchError::Io {
            path: std::env::temp_dir(),
            source,
        })?;
    let written = file.write_all(&bytes).and_then(|()| file.flush());
    written.map_err(|source| BenchError::Io {
        path: file.path().to_path_buf(),
        source,
    })?;
    Ok(file)
}

fn describe(params: &SceneParams) -> String {
    let detail = match params.detail {
        Detail::Standard => "standard detail".to_string(),
        Detail::Triangles(t) => format!("{t}-triangle target"),
    };
    format!("{} seed {} ({detail})", params.kind, params.seed)
}

/// Peak resident set size in bytes from the text of /proc/self/status.
fn parse_vm_hwm(status: &str) -> Option<u64> {
    let line = status.lines().find(|l| l.starts_with("VmHWM:"))?;
    let mut words = line["VmHWM:".len()..].split_whitespace();
    let value: u64 = words.next()?.parse().ok()?;
    (words.next()? == "kB").then_some(value * 1024)
}

fn peak_memory() -> Option<u64> {
    parse_vm_hwm(&std::fs::read_to_string("/proc/self/status").ok()?)
}

/// Resets the kernel's peak-RSS counter (`echo 5 > /proc/self/clear_refs`); whether it worked.
fn reset_peak_memory() -> bool {
    std::fs::write("/proc/self/clear_refs", "5").is_ok()
}

fn pool(threads: usize) -> Result<ThreadPool, BenchError> {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|source| BenchError::Pool { threads, source })
}

/// One primary ray: f64 origin and unit direction, as `Tracer::closest_hit` takes them.
type PrimaryRay = (DVec3, DVec3);

/// The pixel-centre rays of `camera`, in the renderer's tile order ([`chi_render::tile_order`];
/// see the module docs).
fn pixel_rays(camera: &Camera, camera_to_world: DMat4) -> Vec<PrimaryRay> {
    let origin = camera_to_world.transform_point3(DVec3::ZERO);
    chi_render::tile_order(camera.width as usize, camera.height as usize)
        .map(|(i, j)| DVec2::new(i as f64, j as f64))
        .filter_map(|px| camera.unproject(px))
        .map(|d| (origin, camera_to_world.transform_vector3(d).normalize()))
        .collect()
}

/// Traces every ray in chunks on the current rayon pool, one at a time or in packets; returns
/// the number of hits (or blocked rays).
fn trace_all(tracer: &Tracer, query: Query, packets: bool, rays: &[PrimaryRay]) -> usize {
    rays.par_chunks(CHUNK)
        .map(|chunk| {
            let inf = f64::INFINITY;
            match (query, packets) {
                (Query::ClosestHit, false) => chunk
                    .iter()
                    .filter(|(o, d)| tracer.closest_hit(*o, *d, 0.0, inf).is_some())
                    .count(),
                (Query::Occluded, false) => chunk
                    .iter()
                    .filter(|(o, d)| tracer.occluded(*o, *d, 0.0, inf))
                    .count(),
                (Query::ClosestHit, true) => {
                    let mut hits = [None; CHUNK];
                    let hits = &mut hits[..chunk.len()];
                    tracer.closest_hits(chunk, 0.0, inf, hits);
                    hits.iter().filter(|h| h.is_some()).count()
                }
                (Query::Occluded, true) => {
                    let mut blocked = [false; CHUNK];
                    let blocked = &mut blocked[..chunk.len()];
                    tracer.occluded_all(chunk, 0.0, inf, blocked);
                    blocked.iter().filter(|b| **b).count()
                }
            }
        })
        .sum()
}

/// Seconds for one pass of [`trace_all`] on `pool`.
fn time_trace(
    pool: &ThreadPool,
    tracer: &Tracer,
    query: Query,
    packets: bool,
    rays: &[PrimaryRay],
) -> f64 {
    let start = Instant::now();
    std::hint::black_box(pool.install(|| trace_all(tracer, query, packets, rays)));
    start.elapsed().as_secs_f64()
}

/// Per ray, the single-ray answer as the dump stores it (closest-hit distance, or 0 for a
/// blocked ray; +inf for a miss), and the fraction of rays whose packet answer is identical.
fn answers(tracer: &Tracer, query: Query, rays: &[PrimaryRay]) -> (Vec<f32>, f64) {
    let inf = f64::INFINITY;
    let (answer, same): (Vec<f32>, Vec<bool>) = rays
        .par_chunks(CHUNK)
        .flat_map_iter(|chunk| {
            let mut out = Vec::with_capacity(chunk.len());
            match query {
                Query::ClosestHit => {
                    let mut hits = vec![None; chunk.len()];
                    tracer.closest_hits(chunk, 0.0, inf, &mut hits);
                    for (&(o, d), packed) in chunk.iter().zip(hits) {
                        let single = tracer.closest_hit(o, d, 0.0, inf);
                        out.push((
                            single.map_or(f32::INFINITY, |h| h.t as f32),
                            single == packed,
                        ));
                    }
                }
                Query::Occluded => {
                    let mut blocked = vec![false; chunk.len()];
                    tracer.occluded_all(chunk, 0.0, inf, &mut blocked);
                    for (&(o, d), packed) in chunk.iter().zip(blocked) {
                        let single = tracer.occluded(o, d, 0.0, inf);
                        out.push((if single { 0.0 } else { f32::INFINITY }, single == packed));
                    }
                }
            }
            out
        })
        .unzip();
    let agreement = same.iter().filter(|s| **s).count() as f64 / rays.len().max(1) as f64;
    (answer, agreement)
}

/// The sun's shadow rays (default lighting) of the hits of `rays`, from just off each hit
/// surface, in the order of their camera rays.
fn shadow_rays(scene: &Scene, tracer: &Tracer, rays: &[PrimaryRay]) -> Vec<PrimaryRay> {
    let shader = Shader::new(scene, tracer, Lighting::default());
    rays.par_iter()
        .filter_map(|&(o, d)| {
            let hit = tracer.closest_hit(o, d, 0.0, f64::INFINITY)?;
            // the renderer's own shadow ray, where the sun lights the side the camera sees
            shader
                .sun_shadow_ray(o, d, &hit, 0)
                .map(|ray| (ray.origin, ray.dir))
        })
        .collect()
}

fn put(out: &mut impl Write, values: &[f32]) -> std::io::Result<()> {
    values
        .iter()
        .try_for_each(|v| out.write_all(&v.to_le_bytes()))
}

fn write_dump(
    path: &Path,
    scene: &Scene,
    query: Query,
    rays: &[PrimaryRay],
    hit_t: &[f32],
) -> Result<(), BenchError> {
    let write = || -> std::io::Result<()> {
        let mut out = BufWriter::new(std::fs::File::create(path)?);
        out.write_all(match query {
            Query::ClosestHit => DUMP_MAGIC,
            Query::Occluded => DUMP_MAGIC_OCCLUDED,
        })?;
        out.write_all(&(scene.triangles.len() as u64).to_le_bytes())?;
        out.write_all(&(rays.len() as u64).to_le_bytes())?;
        for i in 0..scene.triangles.len() {
            let [a, b, c] = scene.triangle_positions(i);
            put(&mut out, &[a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z])?;
        }
        for (o, d) in rays {
            let (o, d) = (o.as_vec3a(), d.as_vec3a());
            put(
                &mut out,
                &[o.x, o.y, o.z, d.x, d.y, d.z, 0.0, f32::INFINITY],
            )?;
        }
        put(&mut out, hit_t)?;
        out.flush()
    };
    write().map_err(|source| BenchError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// One run of the Embree program: (version, build seconds, agreement, trace seconds).
fn run_embree(
    program: &Path,
    dump: &Path,
    threads: usize,
) -> Result<(String, f64, f64, f64), BenchError> {
    let fail = |message: String| BenchError::Embree {
        program: program.to_path_buf(),
        message,
    };
    let out = Command::new(program)
        .arg(dump)
        .arg(threads.to_string())
        .arg("1")
        .output()
        .map_err(|e| fail(format!("cannot start: {e}")))?;
    let stdout = String::from_utf8_lossy(&out.stdout);
    if !out.status.success() {
        return Err(fail(format!(
            "{}: {}",
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        )));
    }
    let field = |prefix: &str, key: &str| -> Result<f64, BenchError> {
        stdout
            .lines()
            .find(|l| l.starts_with(prefix))
            .and_then(|l| l.split_whitespace().find_map(|w| w.strip_prefix(key)))
            .and_then(|v| v.parse().ok())
            .ok_or_else(|| {
                fail(format!(
                    "no `{prefix} ... {key}<number>` line in its output:\n{stdout}"
                ))
            })
    };
    let version = stdout
        .lines()
        .find_map(|l| l.strip_prefix("embree "))
        .unwrap_or("3")
        .to_string();
    Ok((
        version,
        field("build ", "seconds=")?,
        field("agreement ", "fraction=")?,
        field("trace ", "seconds=")?,
    ))
}

fn check(config: &BenchConfig) -> Result<(), BenchError> {
    let bad = |what: &str| Err(BenchError::Config(what.to_string()));
    if config.repetitions == 0 {
        return bad("repetitions must be at least 1");
    }
    if config.threads == 0 {
        return bad("threads must be at least 1");
    }
    if config.render_spp == 0 {
        return bad("render_spp must be at least 1");
    }
    Ok(())
}

/// Runs the benchmark, reporting each step through `progress`.
pub fn run(config: &BenchConfig, progress: impl Fn(&str)) -> Result<BenchReport, BenchError> {
    check(config)?;
    let one = pool(1)?;
    let all = pool(config.threads)?;
    let fisheye = Camera::equidistant_fov(config.render_size, config.render_size, RENDER_FOV_DEG)?;
    let rig = Rig::from_stereo(&StereoRig::new(fisheye, RENDER_BASELINE));
    let sampling = Sampling {
        spp: config.render_spp,
        seed: 0,
    };
    let pose_of = |scene: &Scene| -> Result<DMat4, BenchError> {
        Ok(make_poses(&PoseSource::CameraNode { name: None }, scene, 1, 0)?[0])
    };

    // Peak memory first, so that nothing else this process did can raise it even where the
    // peak cannot be reset.
    let memory = match config.memory_triangles {
        None => None,
        Some(target) => {
            let params = SceneParams {
                kind: SceneKind::Clutter,
                seed: MEMORY_SCENE_SEED,
                detail: Detail::Triangles(target),
            };
            progress(&format!(
                "memory: generating the {} scene",
                describe(&params)
            ));
            let file = write_generated(&params)?;
            let peak_reset = reset_peak_memory();
            progress("memory: loading it");
            let start = Instant::now();
            let scene = chi_scene::load(file.path())?;
            let load_s = start.elapsed().as_secs_f64();
            drop(file);
            progress(&format!(
                "memory: building the BVH over {} triangles",
                scene.triangles.len()
            ));
            let tracer = Tracer::new(&scene);
            progress("memory: rendering one stereo pair");
            let pose = pose_of(&scene)?;
            let shader = Shader::new(&scene, &tracer, Lighting::default());
            let start = Instant::now();
            std::hint::black_box(all.install(|| render_frame(&shader, &rig, pose, sampling, 0)));
            let render_s = start.elapsed().as_secs_f64();
            Some(MemoryFigures {
                triangles: scene.triangles.len(),
                load_s,
                build_s: tracer.build_time().as_secs_f64(),
                render_s,
                peak_bytes: peak_memory(),
                peak_reset,
            })
        }
    };

    progress(&format!(
        "generating and loading the {} scene",
        describe(&config.scene)
    ));
    let scene = chi_scene::load(write_generated(&config.scene)?.path())?;
    let tracer = Tracer::new(&scene);
    let pose = pose_of(&scene)?;
    let (w, h) = config.ray_camera;
    let pinhole = pixel_rays(&Camera::pinhole_hfov(w, h, RAY_CAMERA_HFOV_DEG)?, pose);
    let fisheye_size = w.max(h);
    let fisheye = pixel_rays(
        &Camera::equidistant_fov(fisheye_size, fisheye_size, RENDER_FOV_DEG)?,
        pose,
    );
    let shadow = all.install(|| shadow_rays(&scene, &tracer, &pinhole));
    let sets = [
        (
            format!("pinhole camera rays ({w}x{h}, {RAY_CAMERA_HFOV_DEG:.0} deg, at the scene camera)"),
            Query::ClosestHit,
            pinhole,
        ),
        (
            format!("fisheye camera rays ({fisheye_size}x{fisheye_size} equidistant, {RENDER_FOV_DEG:.0} deg, same pose)"),
            Query::ClosestHit,
            fisheye,
        ),
        (
            "shadow rays (the pinhole hits towards the sun)".to_string(),
            Query::Occluded,
            shadow,
        ),
    ];
    // Untimed warm-up passes, which also record chi's answers for the dumps and compare the
    // packets' with them.
    let mut dumps = Vec::new();
    let mut checked = Vec::new();
    for (k, (name, query, rays)) in sets.iter().enumerate() {
        let (answer, agreement) = all.install(|| answers(&tracer, *query, rays));
        let hit_fraction =
            answer.iter().filter(|t| t.is_finite()).count() as f64 / rays.len().max(1) as f64;
        checked.push((hit_fraction, agreement));
        let path = match (&config.dump_rays, &config.embree) {
            (Some(path), _) if k == 0 => Some((path.clone(), None)),
            (_, Some(_)) => {
                let file = tempfile::Builder::new()
                    .prefix("chi-rays-")
                    .suffix(".bin")
                    .tempfile()
                    .map_err(|source| BenchError::Io {
                        path: std::env::temp_dir(),
                        source,
                    })?;
                Some((file.path().to_path_buf(), Some(file)))
            }
            _ => None,
        };
        if let Some((path, _)) = &path {
            progress(&format!(
                "writing {} triangles and {} {name} to {}",
                scene.triangles.len(),
                rays.len(),
                path.display()
            ));
            write_dump(path, &scene, *query, rays, &answer)?;
        }
        dumps.push(path);
    }
    let shader = Shader::new(&scene, &tracer, Lighting::default());
    let mut build = Vec::new();
    let (mut render, mut flow) = (Vec::new(), Vec::new());
    // per ray set: chi single and packets, Embree (1 thread, all threads), Embree build times
    let mut times = vec![[(); 6].map(|_| Vec::new()); sets.len()];
    let mut em_build = Vec::new();
    let (mut em_agreement, mut version) = (vec![1.0f64; sets.len()], String::new());
    // the next frame of a sequence: 10 cm further along the optical axis
    let flow_poses = [
        pose,
        pose * DMat4::from_translation(glam::DVec3::new(0.0, 0.0, 0.1)),
    ];
    for rep in 1..=config.repetitions {
        progress(&format!("repetition {rep} of {}", config.repetitions));
        build.push(Tracer::new(&scene).build_time().as_secs_f64());
        for (k, (_, query, rays)) in sets.iter().enumerate() {
            let mrays = |seconds: f64| rays.len() as f64 / seconds / 1e6;
            for (t, (threads, pool)) in [(1, &one), (config.threads, &all)].into_iter().enumerate()
            {
                times[k][t].push(mrays(time_trace(pool, &tracer, *query, false, rays)));
                times[k][2 + t].push(mrays(time_trace(pool, &tracer, *query, true, rays)));
                if let (Some(program), Some((path, _))) = (&config.embree, &dumps[k]) {
                    let (v, build_s, agree, trace_s) = run_embree(program, path, threads)?;
                    times[k][4 + t].push(mrays(trace_s));
                    em_build.push(build_s);
                    em_agreement[k] = em_agreement[k].min(agree);
                    version = v;
                }
            }
        }
        let start = Instant::now();
        let mut views = all.install(|| render_frame(&shader, &rig, pose, sampling, 0));
        render.push(start.elapsed().as_secs_f64());
        let start = Instant::now();
        all.install(|| add_flow(&mut views, &tracer, &rig, &flow_poses, 0));
        flow.push(start.elapsed().as_secs_f64());
        std::hint::black_box(views);
    }
    let ray_sets = sets
        .iter()
        .enumerate()
        .map(|(k, (name, query, rays))| RaySetFigures {
            name: name.clone(),
            query: *query,
            rays: rays.len(),
            hit_fraction: checked[k].0,
            single_1: Spread::of(&times[k][0]),
            single_all: Spread::of(&times[k][1]),
            packets_1: Spread::of(&times[k][2]),
            packets_all: Spread::of(&times[k][3]),
            packet_agreement: checked[k].1,
            embree: config.embree.as_ref().map(|_| EmbreeFigures {
                version: version.clone(),
                build_s: Spread::of(&em_build),
                mrays_1: Spread::of(&times[k][4]),
                mrays_all: Spread::of(&times[k][5]),
                agreement: em_agreement[k],
            }),
        })
        .collect();
    Ok(BenchReport {
        scene: describe(&config.scene),
        triangles: scene.triangles.len(),
        threads: config.threads,
        repetitions: config.repetitions,
        build_s: Spread::of(&build),
        ray_camera: config.ray_camera,
        ray_sets,
        render: (config.render_size, config.render_spp),
        render_s: Spread::of(&render),
        flow_s: Spread::of(&flow),
        memory,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_takes_median_and_range() {
        assert_eq!(
            Spread::of(&[3.0, 1.0, 2.0]),
            Spread {
                median: 2.0,
                min: 1.0,
                max: 3.0
            }
        );
        assert_eq!(
            Spread::of(&[4.0, 1.0, 2.0, 3.0]),
            Spread {
                median: 2.5,
                min: 1.0,
                max: 4.0
            }
        );
    }

    #[test]
    fn vm_hwm_is_parsed_in_bytes() {
        let status = "Name:\tchi\nVmPeak:\t  200 kB\nVmHWM:\t    1234 kB\nVmRSS:\t 1000 kB\n";
        assert_eq!(parse_vm_hwm(status), Some(1234 * 1024));
        assert_eq!(parse_vm_hwm("VmRSS:\t 1000 kB\n"), None);
        assert_eq!(parse_vm_hwm("VmHWM:\t lots kB\n"), None);
    }

    #[test]
    fn zero_repetitions_are_rejected() {
        let config = BenchConfig {
            repetitions: 0,
            ..BenchConfig::default()
        };
        assert!(
            matches!(run(&config, |_| {}), Err(BenchError::Config(m)) if m.contains("repetitions"))
        );
    }

    #[test]
    fn small_run_reports_every_figure_and_dumps_rays() {
        let dir = tempfile::tempdir().unwrap();
        let dump = dir.path().join("rays.bin");
        let config = BenchConfig {
            repetitions: 1,
            threads: 2,
            scene: SceneParams::new(SceneKind::Room, 3),
            ray_camera: (16, 12),
            render_size: 16,
            render_spp: 1,
            memory_triangles: None,
            dump_rays: Some(dump.clone()),
            embree: None,
        };
        let report = run(&config, |_| {}).unwrap();
        assert!(report.triangles > 0);
        let queries: Vec<Query> = report.ray_sets.iter().map(|r| r.query).collect();
        assert_eq!(
            queries,
            [Query::ClosestHit, Query::ClosestHit, Query::Occluded]
        );
        for set in &report.ray_sets {
            for spread in [set.single_1, set.single_all, set.packets_1, set.packets_all] {
                assert!(spread.median > 0.0, "{}", set.name);
            }
            assert_eq!(set.packet_agreement, 1.0, "{}", set.name);
            assert!(set.embree.is_none());
        }
        let (pinhole, fisheye) = (&report.ray_sets[0], &report.ray_sets[1]);
        assert!(
            pinhole.hit_fraction > 0.9,
            "a closed room is hit everywhere: {}",
            pinhole.hit_fraction
        );
        // A 190-degree image circle inscribed in the 16x16 fisheye image.
        assert!(fisheye.rays > 150 && fisheye.rays < 256, "{}", fisheye.rays);
        // Shadow rays start at the pinhole hits the sun lights.
        assert!(report.ray_sets[2].rays > 0 && report.ray_sets[2].rays <= pinhole.rays);
        assert!(
            report.render_s.median > 0.0 && report.flow_s.median > 0.0 && report.memory.is_none()
        );
        let text = report.to_string();
        assert!(
            text.contains("pinhole camera rays (16x12")
                && text.contains("192 rays")
                && text.contains("chi 16-ray packets, 2 threads"),
            "{text}"
        );
        let bytes = std::fs::read(&dump).unwrap();
        assert_eq!(&bytes[..8], DUMP_MAGIC);
        let tris = u64::from_le_bytes(bytes[8..16].try_into().unwrap()) as usize;
        let rays = u64::from_le_bytes(bytes[16..24].try_into().unwrap()) as usize;
        assert_eq!((tris, rays), (report.triangles, 192));
        assert_eq!(bytes.len(), 24 + 4 * (9 * tris + 9 * rays));
    }
}
