//! Process settings that suit candle's CPU training step.
//!
//! Every candle op allocates its output; with glibc's defaults, buffers above a dynamic
//! threshold are `mmap`ed and returned to the kernel when freed, so each training step
//! page-faults (and the kernel zeroes) its whole working set again: about 30 % of a `small`
//! step in the profile of `docs/performance.md`. [`tune_allocator`] keeps freed memory in
//! the process instead.
//!
//! Candle 0.11 reads its CPU thread count from `RAYON_NUM_THREADS` at every matmul; when the
//! variable is unset it counts the physical cores by parsing `/proc/cpuinfo`, again at every
//! call (about 3,700 reads per `small` training step). [`pin_threads`] sets the variable once.

/// glibc `mallopt` parameter numbers (`malloc.h`).
#[cfg(all(target_os = "linux", target_env = "gnu"))]
mod glibc {
    pub const M_TRIM_THRESHOLD: i32 = -1;
    pub const M_MMAP_THRESHOLD: i32 = -3;
    extern "C" {
        pub fn mallopt(param: i32, value: i32) -> i32;
    }
}

/// Largest `mmap` threshold glibc accepts on 64-bit targets (32 MiB).
pub const MMAP_THRESHOLD: usize = 32 << 20;

/// Raises glibc's `mmap` threshold to [`MMAP_THRESHOLD`] and disables heap trimming, the
/// same as `GLIBC_TUNABLES=glibc.malloc.mmap_threshold=33554432:glibc.malloc.trim_threshold=4294967295`.
/// Call once at the start of a training or benchmark process. Returns whether the
/// settings were applied (`false` on other platforms or C libraries). Peak memory grows
/// slightly (freed buffers are reused, not returned).
pub fn tune_allocator() -> bool {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    {
        // SAFETY: `mallopt` only changes allocator parameters; glibc serialises it with
        // its own lock and both values are in range.
        unsafe {
            glibc::mallopt(glibc::M_MMAP_THRESHOLD, MMAP_THRESHOLD as i32) == 1
                && glibc::mallopt(glibc::M_TRIM_THRESHOLD, i32::MAX) == 1
        }
    }
    #[cfg(not(all(target_os = "linux", target_env = "gnu")))]
    {
        false
    }
}

/// Environment variable candle (and rayon's global pool) take their thread count from.
pub const THREADS_VAR: &str = "RAYON_NUM_THREADS";

/// Sets [`THREADS_VAR`] to `threads`, or when `None` and the variable is unset, to the cores
/// available to the process, so candle's kernels use that many threads and stop
/// re-counting cores at every call. Call at the start of `main`, before any thread is
/// spawned (it changes the process environment). Returns the thread count in effect.
pub fn pin_threads(threads: Option<usize>) -> usize {
    let current = std::env::var(THREADS_VAR)
        .ok()
        .and_then(|v| v.parse::<usize>().ok())
        .filter(|&n| n > 0);
    let n = match (threads, current) {
        (Some(n), _) => n.max(1),
        (None, Some(n)) => return n,
        (None, None) => std::thread::available_parallelism().map_or(1, usize::from),
    };
    std::env::set_var(THREADS_VAR, n.to_string());
    n
}

/// Runs `f` in a rayon pool of its own of `threads` threads (at least one, named `name` in
/// profiles and debuggers), so that the
/// parallel loops inside it neither wait for nor hold up those of the global pool (a batch
/// reader beside the training step, or one data-parallel slice beside another); on the
/// calling thread, in the global pool, if no pool can be built.
pub fn in_own_pool<R: Send>(threads: usize, name: &'static str, f: impl FnOnce() -> R + Send) -> R {
    match rayon::ThreadPoolBuilder::new()
        .num_threads(threads.max(1))
        .thread_name(move |_| name.to_string())
        .build()
    {
        Ok(pool) => pool.install(f),
        Err(_) => f(),
    }
}

#[cfg(test)]
mod tests {
    #[test]
    fn own_pool_has_its_threads() {
        assert_eq!(super::in_own_pool(1, "test", rayon::current_num_threads), 1);
        assert_eq!(super::in_own_pool(0, "test", rayon::current_num_threads), 1);
        assert_eq!(super::in_own_pool(3, "test", rayon::current_num_threads), 3);
    }

    #[test]
    fn allocator_settings_apply_on_glibc() {
        let glibc = cfg!(all(target_os = "linux", target_env = "gnu"));
        assert_eq!(super::tune_allocator(), glibc);
    }

    #[test]
    fn pinned_threads_are_what_candle_uses() {
        // The only test in this crate that touches the variable.
        assert_eq!(super::pin_threads(Some(3)), 3);
        assert_eq!(candle_core::utils::get_num_threads(), 3);
        assert_eq!(super::pin_threads(None), 3, "an explicit setting is kept");
        assert_eq!(super::pin_threads(Some(1)), 1);
        assert_eq!(candle_core::utils::get_num_threads(), 1);
    }
}
