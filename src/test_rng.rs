//! Deterministic uniform numbers for the crate's property tests (xorshift64, Marsaglia
//! 2003): a proptest case draws one seed, the test draws its geometry from it.

/// A stream of uniform numbers in [0, 1) from `seed` (any value; 0 is mapped to 1).
pub(crate) fn unit_stream(seed: u64) -> impl FnMut() -> f64 {
    let mut s = seed | 1;
    move || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        (s >> 11) as f64 / (1u64 << 53) as f64
    }
}
