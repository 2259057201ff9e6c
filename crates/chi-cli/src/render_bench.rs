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
//! [`BenchConfig::dump_rays`] writes the throughput scene's triangles and rays, little-endian:
//!
//! | bytes       | content                                                            |
//! |-------------|--------------------------------------------------------------------|
//! | 8           | magic `CHIRAYS1`                                                   |
//! | u64         | triangle count T                                                   |
//! | u64         | ray count R                                                        |
//! | T x 9 f32   | vertices v0.xyz v1.xyz v2.xyz of each triangle, world metres       |
//! | R x 8 f32   | origin.xyz, unit direction.xyz, t_min (0), t_max (+inf)            |
//!
//! (The rays are the pixels of 4x4 tiles, tile after tile in row-major order, each tile's pixels
//! row-major: the order a renderer traces them in, and chi's packets.)
//! | R x f32     | chi's closest-hit distance (+inf for a miss)                       |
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
/// Side of the pixel tiles the throughput rays are ordered in (one tile is one packet).
const TILE: u32 = 4;
/// Horizontal field of view of the throughput camera, degrees.
const RAY_CAMERA_HFOV_DEG: f64 = defaults::HFOV_DEG;
/// Full field of view of the rendered equidistant fisheye pair, degrees.
const RENDER_FOV_DEG: f64 = defaults::FOV_DEG;
/// Baseline of the rendered stereo pair, metres (the benchmark's own, not `chi render`'s
/// default: the recorded figures were measured with it).
const RENDER_BASELINE: f64 = 0.1;
/// Seed of the generated memory scene.
const MEMORY_SCENE_SEED: u64 = 1;
/// Magic number opening a ray dump.
const DUMP_MAGIC: &[u8; 8] = b"CHIRAYS1";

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
    /// Where to write the throughput scene's triangles and rays (format in the module docs).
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
    /// Fraction of the throughput rays that hit geometry.
    pub hit_fraction: f64,
    /// Closest-hit throughput on 1 thread, Mrays/s.
    pub mrays_1: Spread,
    /// Closest-hit throughput on all threads, Mrays/s.
    pub mrays_all: Spread,
    /// Closest-hit throughput in packets ([`Tracer::closest_hits`]) on 1 thread, Mrays/s.
    pub packet_mrays_1: Spread,
    /// Closest-hit throughput in packets on all threads, Mrays/s.
    pub packet_mrays_all: Spread,
    /// Fraction of the rays whose packet hit equals the single-ray hit (triangle, distance and
    /// barycentrics, bit for bit).
    pub packet_agreement: f64,
    /// Embree on the same triangles and rays, when configured.
    pub embree: Option<EmbreeFigures>,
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

impl BenchReport {
    /// Median chi / median Embree throughput on (1 thread, all threads), one ray at a time and
    /// in packets, when Embree ran: ((single 1, single all), (packets 1, packets all)).
    pub fn embree_ratio(&self) -> Option<((f64, f64), (f64, f64))> {
        self.embree.as_ref().map(|e| {
            (
                (
                    self.mrays_1.median / e.mrays_1.median,
                    self.mrays_all.median / e.mrays_all.median,
                ),
                (
                    self.packet_mrays_1.median / e.mrays_1.median,
                    self.packet_mrays_all.median / e.mrays_all.median,
                ),
            )
        })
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
        let (w, h) = self.ray_camera;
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
            "closest hit: {} primary rays of a {w}x{h} pinhole ({RAY_CAMERA_HFOV_DEG:.0} deg) at the scene camera, {:.1}% hit",
            w as u64 * h as u64,
            100.0 * self.hit_fraction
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
        row(f, "closest hit, 1 thread", self.mrays_1, "Mrays/s", 2)?;
        row(
            f,
            &format!("closest hit, {} threads", self.threads),
            self.mrays_all,
            "Mrays/s",
            2,
        )?;
        let packets = format!("closest hit, {}-ray packets", chi_render::PACKET);
        row(
            f,
            &format!("{packets}, 1 thread"),
            self.packet_mrays_1,
            "Mrays/s",
            2,
        )?;
        row(
            f,
            &format!("{packets}, {} threads", self.threads),
            self.packet_mrays_all,
            "Mrays/s",
            2,
        )?;
        if let Some(e) = &self.embree {
            row(
                f,
                &format!("Embree {} BVH build (rtcCommitScene)", e.version),
                e.build_s.scaled(1e3),
                "ms",
                1,
            )?;
            row(f, "Embree rtcIntersect1, 1 thread", e.mrays_1, "Mrays/s", 2)?;
            row(
                f,
                &format!("Embree rtcIntersect1, {} threads", self.threads),
                e.mrays_all,
                "Mrays/s",
                2,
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
        writeln!(
            f,
            "packet hits identical to single-ray hits: {:.4}%",
            100.0 * self.packet_agreement
        )?;
        if let (Some(((r1, rn), (p1, pn))), Some(e)) = (self.embree_ratio(), &self.embree) {
            writeln!(f, "chi / Embree throughput (ratio of medians): {r1:.2} on 1 thread, {rn:.2} on {} threads", self.threads)?;
            writeln!(f, "chi packets / Embree rtcIntersect1 (ratio of medians): {p1:.2} on 1 thread, {pn:.2} on {} threads", self.threads)?;
            writeln!(
                f,
                "rays agreeing with Embree (same hit/miss, |dt| <= 1e-4 max(1, t)): {:.4}%",
                100.0 * e.agreement
            )?;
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

/// The pixel-centre rays of `camera`, in [`TILE`] x [`TILE`] tiles (see the module docs).
fn pixel_rays(camera: &Camera, camera_to_world: DMat4) -> Vec<PrimaryRay> {
    let origin = camera_to_world.transform_point3(DVec3::ZERO);
    let (w, h) = (camera.width, camera.height);
    let tile = |(tx, ty): (u32, u32)| {
        (ty..(ty + TILE).min(h)).flat_map(move |j| (tx..(tx + TILE).min(w)).map(move |i| (i, j)))
    };
    (0..h)
        .step_by(TILE as usize)
        .flat_map(|ty| (0..w).step_by(TILE as usize).map(move |tx| (tx, ty)))
        .flat_map(tile)
        .map(|(i, j)| DVec2::new(i as f64, j as f64))
        .filter_map(|px| camera.unproject(px))
        .map(|d| (origin, camera_to_world.transform_vector3(d).normalize()))
        .collect()
}

/// Traces every ray in chunks on the current rayon pool; returns the number of hits.
fn trace_all(tracer: &Tracer, rays: &[PrimaryRay]) -> usize {
    rays.par_chunks(CHUNK)
        .map(|chunk| {
            chunk
                .iter()
                .filter(|(o, d)| tracer.closest_hit(*o, *d, 0.0, f64::INFINITY).is_some())
                .count()
        })
        .sum()
}

/// [`trace_all`] in packets ([`Tracer::closest_hits`]).
fn trace_all_packets(tracer: &Tracer, rays: &[PrimaryRay]) -> usize {
    rays.par_chunks(CHUNK)
        .map(|chunk| {
            let mut hits = [None; CHUNK];
            let hits = &mut hits[..chunk.len()];
            tracer.closest_hits(chunk, 0.0, f64::INFINITY, hits);
            hits.iter().filter(|h| h.is_some()).count()
        })
        .sum()
}

/// Seconds for one pass of `trace` on `pool`.
fn time_trace(
    pool: &ThreadPool,
    trace: fn(&Tracer, &[PrimaryRay]) -> usize,
    tracer: &Tracer,
    rays: &[PrimaryRay],
) -> f64 {
    let start = Instant::now();
    std::hint::black_box(pool.install(|| trace(tracer, rays)));
    start.elapsed().as_secs_f64()
}

fn put(out: &mut impl Write, values: &[f32]) -> std::io::Result<()> {
    values
        .iter()
        .try_for_each(|v| out.write_all(&v.to_le_bytes()))
}

fn write_dump(
    path: &Path,
    scene: &Scene,
    rays: &[PrimaryRay],
    hit_t: &[f32],
) -> Result<(), BenchError> {
    let write = || -> std::io::Result<()> {
        let mut out = BufWriter::new(std::fs::File::create(path)?);
        out.write_all(DUMP_MAGIC)?;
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
    let rays = pixel_rays(&Camera::pinhole_hfov(w, h, RAY_CAMERA_HFOV_DEG)?, pose);
    // Untimed warm-up passes, which also record chi's hits for the dump and compare the packets'.
    let single: Vec<_> = all.install(|| {
        rays.par_iter()
            .map(|(o, d)| tracer.closest_hit(*o, *d, 0.0, f64::INFINITY))
            .collect()
    });
    let mut packed = vec![None; rays.len()];
    all.install(|| {
        rays.par_chunks(CHUNK)
            .zip(packed.par_chunks_mut(CHUNK))
            .for_each(|(rays, hits)| tracer.closest_hits(rays, 0.0, f64::INFINITY, hits))
    });
    let packet_agreement = single.iter().zip(&packed).filter(|(a, b)| a == b).count() as f64
        / rays.len().max(1) as f64;
    let hit_t: Vec<f32> = single
        .iter()
        .map(|h| h.map_or(f32::INFINITY, |h| h.t as f32))
        .collect();
    let hit_fraction =
        hit_t.iter().filter(|t| t.is_finite()).count() as f64 / rays.len().max(1) as f64;
    let temp_dump;
    let dump = match (&config.dump_rays, &config.embree) {
        (Some(path), _) => Some(path.clone()),
        (None, Some(_)) => {
            temp_dump = tempfile::Builder::new()
                .prefix("chi-rays-")
                .suffix(".bin")
                .tempfile()
                .map_err(|source| BenchError::Io {
                    path: std::env::temp_dir(),
                    source,
                })?;
            Some(temp_dump.path().to_path_buf())
        }
        (None, None) => None,
    };
    if let Some(path) = &dump {
        progress(&format!(
            "writing {} triangles and {} rays to {}",
            scene.triangles.len(),
            rays.len(),
            path.display()
        ));
        write_dump(path, &scene, &rays, &hit_t)?;
    }
    let shader = Shader::new(&scene, &tracer, Lighting::default());
    let mut build = Vec::new();
    let (mut chi_1, mut chi_all, mut render, mut flow) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut packets_1, mut packets_all) = (Vec::new(), Vec::new());
    // the next frame of a sequence: 10 cm further along the optical axis
    let flow_poses = [
        pose,
        pose * DMat4::from_translation(glam::DVec3::new(0.0, 0.0, 0.1)),
    ];
    let (mut em_build, mut em_1, mut em_all, mut agreement, mut version) =
        (Vec::new(), Vec::new(), Vec::new(), 1.0f64, String::new());
    let mrays = |seconds: f64| rays.len() as f64 / seconds / 1e6;
    for rep in 1..=config.repetitions {
        progress(&format!("repetition {rep} of {}", config.repetitions));
        build.push(Tracer::new(&scene).build_time().as_secs_f64());
        for (threads, pool, chi, packets, em) in [
            (1, &one, &mut chi_1, &mut packets_1, &mut em_1),
            (
                config.threads,
                &all,
                &mut chi_all,
                &mut packets_all,
                &mut em_all,
            ),
        ] {
            chi.push(mrays(time_trace(pool, trace_all, &tracer, &rays)));
            packets.push(mrays(time_trace(pool, trace_all_packets, &tracer, &rays)));
            if let (Some(program), Some(path)) = (&config.embree, &dump) {
                let (v, build_s, agree, trace_s) = run_embree(program, path, threads)?;
                em.push(mrays(trace_s));
                em_build.push(build_s);
                agreement = agreement.min(agree);
                version = v;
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
    let embree = config.embree.as_ref().map(|_| EmbreeFigures {
        version,
        build_s: Spread::of(&em_build),
        mrays_1: Spread::of(&em_1),
        mrays_all: Spread::of(&em_all),
        agreement,
    });
    Ok(BenchReport {
        scene: describe(&config.scene),
        triangles: scene.triangles.len(),
        threads: config.threads,
        repetitions: config.repetitions,
        build_s: Spread::of(&build),
        ray_camera: config.ray_camera,
        hit_fraction,
        mrays_1: Spread::of(&chi_1),
        mrays_all: Spread::of(&chi_all),
        packet_mrays_1: Spread::of(&packets_1),
        packet_mrays_all: Spread::of(&packets_all),
        packet_agreement,
        embree,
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
        assert!(
            report.triangles > 0 && report.mrays_1.median > 0.0 && report.mrays_all.median > 0.0
        );
        assert!(report.packet_mrays_1.median > 0.0 && report.packet_mrays_all.median > 0.0);
        assert_eq!(report.packet_agreement, 1.0);
        assert!(
            report.hit_fraction > 0.9,
            "a closed room is hit everywhere: {}",
            report.hit_fraction
        );
        assert!(
            report.render_s.median > 0.0
                && report.flow_s.median > 0.0
                && report.embree.is_none()
                && report.memory.is_none()
        );
        let text = report.to_string();
        assert!(
            text.contains("192 primary rays") && text.contains("closest hit, 2 threads"),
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
