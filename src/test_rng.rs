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

/// `n` random triangles from `next` over the cube `[0, side)³`: corners within `size / 2`
/// of a random centre, a share `large_share` of them `large` instead (the property tests'
/// soup of small faces with a few large ones).
pub(crate) fn triangle_soup(
    next: &mut impl FnMut() -> f64,
    n: usize,
    side: f64,
    size: f64,
    large: f64,
    large_share: f64,
) -> Vec<[glam::DVec3; 3]> {
    use glam::DVec3;
    (0..n)
        .map(|_| {
            let c = DVec3::new(next(), next(), next()) * side;
            let s = if next() < large_share { large } else { size };
            let mut corner = || c + (DVec3::new(next(), next(), next()) - 0.5) * s;
            [corner(), corner(), corner()]
        })
        .collect()
}
