//! Counter-based random numbers: a hash of (seed, stream, pixel, sample) gives every random
//! decision of a render, so images do not depend on thread scheduling.

/// SplitMix64: a fast, well-mixed 64-bit hash.
pub(crate) fn mix(mut x: u64) -> u64 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// A uniform number in [0, 1) from 53 bits of a hash.
pub(crate) fn unit(bits: u64) -> f64 {
    (bits >> 11) as f64 / (1u64 << 53) as f64
}

/// Two uniform numbers in [0, 1) for decision `which` of the sample with hash `key`.
pub(crate) fn pair(key: u64, which: u64) -> (f64, f64) {
    let h = mix(key ^ mix(which.wrapping_add(0x5851_F42D_4C95_7F2D)));
    (unit(h), unit(mix(h)))
}
