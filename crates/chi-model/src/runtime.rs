//! Process settings that suit candle's CPU training step.
//!
//! Every candle op allocates its output; with glibc's defaults, buffers above a dynamic
//! threshold are `mmap`ed and returned to the kernel when freed, so each training step
//! page-faults (and the kernel zeroes) its whole working set again: about 30 % of a `small`
//! step in the profile of `docs/performance.md`. [`tune_allocator`] keeps freed memory in
//! the process instead.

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

#[cfg(test)]
mod tests {
    #[test]
    fn allocator_settings_apply_on_glibc() {
        let glibc = cfg!(all(target_os = "linux", target_env = "gnu"));
        assert_eq!(super::tune_allocator(), glibc);
    }
}
