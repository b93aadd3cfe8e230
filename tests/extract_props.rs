//! Property tests: both extractors give closed, 2-manifold, consistently oriented surfaces
//! on random inputs.
mod extract_common;
use extract_common::*;
use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::metrics::enclosed_volume;
use medsurf::volume::Volume;
use proptest::prelude::*;

fn dims() -> impl Strategy<Value = [usize; 3]> {
    [1usize..=8, 1usize..=8, 1usize..=8]
}

/// Random binary volumes: random density, plus structured patterns (checkerboards,
/// sparse voxels that mostly touch by edges/corners).
fn binary() -> impl Strategy<Value = Volume<u8>> {
    (dims(), 0u32..=100, any::<u64>(), 0u8..4).prop_map(|(d, dens, seed, pattern)| {
        let mut s = seed | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            (s % 100) as u32
        };
        mask(d, |i, j, k| match pattern {
            0 => rnd() < dens,
            1 => (i + j + k) % 2 == 0 && rnd() < dens.max(50),
            2 => (i + j + k) % 2 == 1 || rnd() < dens / 4,
            _ => i % 2 == 0 && j % 2 == 0 && k % 2 == 0 && rnd() < 80 || rnd() < dens / 10,
        })
    })
}

/// Random f32 fields with values on a coarse set so many equal the iso exactly.
fn field() -> impl Strategy<Value = (Volume<f32>, f32)> {
    (dims(), any::<u64>(), 0i32..=8, any::<bool>()).prop_map(|(d, seed, iso, coarse)| {
        let mut s = seed | 1;
        let mut rnd = move || {
            s ^= s << 13;
            s ^= s >> 7;
            s ^= s << 17;
            s
        };
        let v = field_on(grid(d), |_, _, _| {
            let r = rnd();
            if coarse {
                (r % 9) as f32
            } else {
                (r % 100_000) as f32 / 12_500.0
            }
        });
        (v, iso as f32)
    })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 1500, ..ProptestConfig::default() })]

    #[test]
    fn cuberille_closed_manifold(v in binary()) {
        let m = cuberille(&v, &CuberilleOptions::default());
        check(&m);
        let want = count(&v) as f64;
        prop_assert!((enclosed_volume(&m) - want).abs() <= 1e-9 * want.max(1.0));
    }

    #[test]
    fn mc_binary_closed_manifold(v in binary()) {
        let m = marching_cubes(&v, &McOptions::default());
        check(&m);
        prop_assert_eq!(m.num_faces() == 0, count(&v) == 0);
    }

    #[test]
    fn mc_field_closed_manifold((v, iso) in field()) {
        let m = marching_cubes(&v, &McOptions { iso });
        check_loose(&m);
    }

    #[test]
    fn cuberille_oblique_left_handed(v in binary()) {
        let g = oblique_grid(v.grid.dims);
        let w = g.voxel_volume();
        let v = Volume::from_fortran_vec(g, v.as_fortran_slice().to_vec());
        let m = cuberille(&v, &CuberilleOptions::default());
        check(&m);
        let want = count(&v) as f64 * w;
        // f32 positions on an oblique grid: rounding-limited.
        prop_assert!((enclosed_volume(&m) - want).abs() <= 1e-5 * want.max(1.0));
    }

    #[test]
    fn mc_oblique_left_handed((v, iso) in field()) {
        let g = oblique_grid(v.grid.dims);
        let v = Volume::from_fortran_vec(g, v.as_fortran_slice().to_vec());
        let m = marching_cubes(&v, &McOptions { iso });
        check_loose(&m);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 100, ..ProptestConfig::default() })]

    #[test]
    fn thread_count_does_not_change_output((v, iso) in field(), b in binary()) {
        let a1 = in_pool(1, || marching_cubes(&v, &McOptions { iso }));
        let a2 = in_pool(2, || marching_cubes(&v, &McOptions { iso }));
        prop_assert_eq!(a1, a2);
        let c1 = in_pool(1, || cuberille(&b, &CuberilleOptions::default()));
        let c2 = in_pool(2, || cuberille(&b, &CuberilleOptions::default()));
        prop_assert_eq!(c1, c2);
    }
}
