//! Exhaustive small inputs: every binary 2×2×2 and 2×2×3 volume (along each axis; this
//! covers every corner configuration and every edge with both end corners), and every 2×2×2 field
//! with values in {0, 1, 2} at iso 1 (ties and both face decisions), for both extractors.
mod extract_common;
use extract_common::*;
use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::metrics::enclosed_volume;
use medsurf::volume::Volume;

#[test]
fn all_binary_2x2x2_and_2x2x3_along_each_axis() {
    for dims in [[2, 2, 2], [2, 2, 3], [2, 3, 2], [3, 2, 2]] {
        let n: usize = dims.iter().product();
        for bits in 0u32..(1 << n) {
            let vals: Vec<u8> = (0..n).map(|b| ((bits >> b) & 1) as u8).collect();
            let v = Volume::from_fortran_vec(grid(dims), vals);
            let c = cuberille(&v, &CuberilleOptions::default());
            check(&c);
            assert!((enclosed_volume(&c) - count(&v) as f64).abs() < 1e-9);
            check(&marching_cubes(&v, &McOptions::default()));
        }
    }
}

#[test]
fn all_ternary_2x2x2_fields() {
    let mut cases = 0;
    for code in 0..3u32.pow(8) {
        let mut x = code;
        let vals: Vec<f32> = (0..8)
            .map(|_| {
                let d = (x % 3) as f32;
                x /= 3;
                d
            })
            .collect();
        let v = Volume::from_fortran_vec(grid([2, 2, 2]), vals.clone());
        let m = marching_cubes(&v, &McOptions { iso: 1.0 });
        check_loose(&m);
        // Also just above the values (no ties) and with an oblique left-handed grid.
        let m = marching_cubes(&v, &McOptions { iso: 0.75 });
        check_loose(&m);
        let o = Volume::from_fortran_vec(oblique_grid([2, 2, 2]), vals);
        check_loose(&marching_cubes(&o, &McOptions { iso: 1.0 }));
        cases += 1;
    }
    assert_eq!(cases, 6561);
}
