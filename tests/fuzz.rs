//! Seeded mutation fuzzing of every loader that reads a user's file: glTF/GLB scenes, dataset
//! manifests and calibrations, and checkpoints. Real files (the generated room and, when
//! present, `../shared/assets/gltf/`) are flipped, truncated, spliced and chunk-shuffled; each
//! mutant must load or fail with an error, never panic, hang (a 20 s watchdog per case) or
//! allocate more than [`MEMORY_BOUND`] at its peak (a counting allocator measures each load).
//!
//! `CHI_FUZZ_ITERATIONS` (default 40 per target file) sets the mutants per file and
//! `CHI_FUZZ_SEED` (default 0) shifts every file's seed, so that runs explore new mutants; the long
//! runs of docs/reliability.md use `CHI_FUZZ_ITERATIONS=20000 cargo test --release -p chi-cli
//! --test fuzz`. A failing case prints its seed, file and mutation so it can be replayed.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::path::{Path, PathBuf};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The most one load may hold allocated at once: the files are at most a few hundred KiB, so a
/// mutant that needs more has made the loader believe a size field.
const MEMORY_BOUND: usize = 256 << 20;

/// The system allocator, counting the bytes each thread holds and the peak since
/// [`reset_peak`] (per thread, so that the two tests of this binary do not mix).
struct Counting;

thread_local! {
    static LIVE: Cell<isize> = const { Cell::new(0) };
    static PEAK: Cell<isize> = const { Cell::new(0) };
}

fn account(delta: isize) {
    // `try_with`: the thread-locals may be gone while a thread shuts down
    let _ = LIVE.try_with(|live| {
        let now = live.get() + delta;
        live.set(now);
        let _ = PEAK.try_with(|peak| peak.set(peak.get().max(now)));
    });
}

unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        let p = unsafe { System.alloc(layout) };
        if !p.is_null() {
            account(layout.size() as isize);
        }
        p
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) };
        account(-(layout.size() as isize));
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        let p = unsafe { System.realloc(ptr, layout, new_size) };
        if !p.is_null() {
            account(new_size as isize - layout.size() as isize);
        }
        p
    }
}

#[global_allocator]
static ALLOCATOR: Counting = Counting;

/// Starts a new peak at what this thread holds now.
fn reset_peak() {
    PEAK.with(|peak| peak.set(LIVE.with(Cell::get)));
}

/// The most this thread held above `base` since [`reset_peak`].
fn peak_above(base: isize) -> usize {
    (PEAK.with(Cell::get) - base).max(0) as usize
}

/// Added to every file's seed: `CHI_FUZZ_SEED` (default 0) makes a run explore other mutants.
fn base_seed() -> u64 {
    std::env::var("CHI_FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

fn iterations() -> usize {
    std::env::var("CHI_FUZZ_ITERATIONS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(40)
}

/// One random mutation of `bytes` (described for the failure message); `donor` feeds splices.
fn mutate(rng: &mut ChaCha8Rng, bytes: &[u8], donor: &[u8]) -> (Vec<u8>, String) {
    let mut out = bytes.to_vec();
    let len = out.len().max(1);
    match rng.gen_range(0..5) {
        0 => {
            let flips = rng.gen_range(1..=8);
            for _ in 0..flips {
                let i = rng.gen_range(0..len).min(out.len().saturating_sub(1));
                if let Some(b) = out.get_mut(i) {
                    *b ^= 1 << rng.gen_range(0..8);
                }
            }
            (out, format!("{flips} bit flips"))
        }
        1 => {
            let at = rng.gen_range(0..len);
            out.truncate(at);
            (out, format!("truncated to {at} bytes"))
        }
        2 => {
            let from = rng.gen_range(0..donor.len().max(1));
            let n = rng
                .gen_range(1..=64)
                .min(donor.len() - from.min(donor.len()));
            let at = rng.gen_range(0..=out.len());
            let chunk = donor[from..from + n].to_vec();
            out.splice(at..at, chunk);
            (out, format!("{n} donor bytes spliced in at {at}"))
        }
        3 => {
            let at = rng.gen_range(0..len).min(out.len());
            let n = rng.gen_range(1..=64).min(out.len() - at);
            out.drain(at..at + n);
            (out, format!("{n} bytes removed at {at}"))
        }
        _ => {
            // an interesting number written over 4 bytes (sizes, counts, offsets)
            let at = rng.gen_range(0..len).min(out.len().saturating_sub(4));
            let value: u32 =
                [0, 1, 0x7fff_ffff, 0xffff_ffff, 0x8000_0000, 65536][rng.gen_range(0..6)];
            if out.len() >= 4 {
                out[at..at + 4].copy_from_slice(&value.to_le_bytes());
            }
            (out, format!("u32 {value:#x} written at {at}"))
        }
    }
}

/// Runs `load` on every mutant of `target` (a file inside `folder`, which is copied whole so
/// that relative references resolve), failing on a panic or a hang.
fn fuzz_file(name: &str, folder: &Path, target: &str, seed: u64, load: fn(&Path) -> bool) {
    fuzz_through(name, folder, target, target, seed, load);
}

/// [`fuzz_file`] that mutates `target` and loads `entry` (e.g. a `.bin` through its `.gltf`).
fn fuzz_through(
    name: &str,
    folder: &Path,
    target: &str,
    entry: &str,
    seed: u64,
    load: fn(&Path) -> bool,
) {
    let original = std::fs::read(folder.join(target)).unwrap();
    let seed = seed + base_seed();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut loaded = 0;
    let mut most_memory = 0;
    let mut slowest = Duration::ZERO;
    for i in 0..iterations() {
        let work = tempfile::tempdir().unwrap();
        copy_tree(folder, work.path());
        let (bytes, what) = mutate(&mut rng, &original, &original);
        std::fs::write(work.path().join(target), &bytes).unwrap();
        let (tx, rx) = mpsc::channel();
        let run = work.path().join(entry);
        std::thread::spawn(move || {
            let base = LIVE.with(Cell::get);
            reset_peak();
            let start = Instant::now();
            let outcome = std::panic::catch_unwind(|| load(&run));
            let _ = tx.send(outcome.map(|ok| (ok, peak_above(base), start.elapsed())));
        });
        let case = format!("{name} mutant {i} (seed {seed}): {what}");
        match rx.recv_timeout(Duration::from_secs(20)) {
            Ok(Ok((ok, memory, took))) => {
                assert!(
                    memory <= MEMORY_BOUND,
                    "{case}: the loader held {} MiB at once (bound {} MiB)",
                    memory >> 20,
                    MEMORY_BOUND >> 20
                );
                loaded += usize::from(ok);
                most_memory = most_memory.max(memory);
                slowest = slowest.max(took);
            }
            Ok(Err(_)) => panic!("{case}: the loader panicked"),
            Err(_) => panic!("{case}: the loader hung for 20 s"),
        }
    }
    eprintln!(
        "{name}: {} mutants, {loaded} still loaded, peak {:.1} MiB, slowest {:.0} ms",
        iterations(),
        most_memory as f64 / (1 << 20) as f64,
        slowest.as_secs_f64() * 1e3
    );
}

fn copy_tree(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let p = e.unwrap().path();
        let dst = to.join(p.file_name().unwrap());
        if p.is_dir() {
            copy_tree(&p, &dst);
        } else {
            std::fs::copy(&p, &dst).unwrap();
        }
    }
}

fn shared_assets() -> Option<PathBuf> {
    let dir = std::env::var_os("CHI_GLTF_ASSETS")
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/assets/gltf")
        });
    dir.is_dir().then_some(dir)
}

fn load_scene(path: &Path) -> bool {
    chi_scene::load(path).is_ok()
}

#[test]
fn mutated_scenes_load_or_fail_with_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("room.glb");
    chi_scenegen::write_glb(
        &chi_scenegen::SceneParams::new(chi_scenegen::SceneKind::Room, 1),
        &glb,
    )
    .unwrap();
    fuzz_file("generated room.glb", dir.path(), "room.glb", 1, load_scene);
    let Some(assets) = shared_assets() else {
        eprintln!("SKIPPED the shared glTF files: not found (set CHI_GLTF_ASSETS)");
        return;
    };
    let mut seed = 100;
    for folder in std::fs::read_dir(&assets).unwrap() {
        let folder = folder.unwrap().path();
        if !folder.is_dir() {
            continue;
        }
        for file in std::fs::read_dir(&folder).unwrap() {
            let file = file.unwrap().path();
            let ext = file.extension().and_then(|e| e.to_str()).unwrap_or("");
            if ["gltf", "glb", "bin"].contains(&ext) {
                seed += 1;
                let target = file.file_name().unwrap().to_str().unwrap().to_string();
                // a mutated .bin is read through the .gltf that names it
                let entries: Vec<PathBuf> = std::fs::read_dir(&folder)
                    .unwrap()
                    .map(|e| e.unwrap().path())
                    .filter(|p| p.extension().is_some_and(|e| e == "gltf" || e == "glb"))
                    .collect();
                let names_target = |p: &&PathBuf| {
                    std::fs::read(p).is_ok_and(|text| {
                        text.windows(target.len()).any(|w| w == target.as_bytes())
                    })
                };
                let entry = if ext == "bin" {
                    entries.iter().find(names_target)
                } else {
                    entries.iter().find(|p| p.ends_with(&target))
                };
                let Some(entry) = entry else { continue };
                let name = format!("{}/{target}", folder.file_name().unwrap().to_string_lossy());
                if ext == "bin" {
                    let entry_name = entry.file_name().unwrap().to_str().unwrap().to_string();
                    fuzz_through(&name, &folder, &target, &entry_name, seed, load_scene);
                } else {
                    fuzz_file(&name, &folder, &target, seed, load_scene);
                }
            }
        }
    }
}

fn open_dataset(path: &Path) -> bool {
    chi_dataset::Dataset::open(path.parent().unwrap()).is_ok()
}

fn load_checkpoint(path: &Path) -> bool {
    chi_model::checkpoint::load(path.parent().unwrap(), &candle_core::Device::Cpu).is_ok()
}

#[test]
fn mutated_manifests_calibrations_and_checkpoints_load_or_fail_with_an_error() {
    let dir = tempfile::tempdir().unwrap();
    let glb = dir.path().join("room.glb");
    chi_scenegen::write_glb(
        &chi_scenegen::SceneParams::new(chi_scenegen::SceneKind::Room, 2),
        &glb,
    )
    .unwrap();
    let data = dir.path().join("data");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_chi"))
        .args([
            "render",
            "--scene",
            glb.to_str().unwrap(),
            "--camera",
            "pinhole",
            "--size",
            "32x16",
        ])
        .args([
            "--frames",
            "1",
            "--spp",
            "1",
            "--out",
            data.to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    fuzz_file("dataset.json", &data, "dataset.json", 7, open_dataset);
    fuzz_file(
        "calibration.json",
        &data,
        "calibration.json",
        8,
        open_dataset,
    );
    let cfg = chi_model::presets::micro();
    let (_, varmap) = chi_model::ChiTransformer::fresh(&cfg, &candle_core::Device::Cpu).unwrap();
    let ckpt = dir.path().join("ckpt");
    chi_model::checkpoint::save(&ckpt, &cfg, &varmap).unwrap();
    fuzz_file("config.json", &ckpt, "config.json", 9, load_checkpoint);
    fuzz_file(
        "model.safetensors",
        &ckpt,
        "model.safetensors",
        10,
        load_checkpoint,
    );
}

#[test]
fn the_memory_accounting_sees_what_a_thread_holds_at_its_peak() {
    let held = std::thread::spawn(|| {
        let base = LIVE.with(Cell::get);
        reset_peak();
        let big = vec![1u8; 64 << 20];
        drop(std::hint::black_box(big));
        let small = vec![1u8; 1 << 20];
        let peak = peak_above(base);
        drop(small);
        peak
    })
    .join()
    .unwrap();
    assert!((64 << 20..65 << 20).contains(&held), "peak {held} bytes");
}
