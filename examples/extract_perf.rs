//! Hand-run timing on a 512³ blob mask (a timing harness, not a test):
//! `cargo run --release --example extract_perf`
#[path = "../tests/extract_common/mod.rs"]
mod extract_common;
use extract_common::*;
use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::volume::{Grid, Volume};
use rayon::prelude::*;
use std::time::Instant;

/// A 512³ mask: a large blob with a wavy surface (≈ 50 % of the voxels inside).
fn blob(n: usize) -> Volume<u8> {
    let g = Grid::new([n; 3], [0.5; 3], glam::DVec3::ZERO);
    let c = n as f64 / 2.0;
    let mut data = vec![0u8; n * n * n];
    data.par_chunks_mut(n * n).enumerate().for_each(|(k, sl)| {
        for j in 0..n {
            for i in 0..n {
                let (x, y, z) = (i as f64 - c, j as f64 - c, k as f64 - c);
                let r = (x * x + y * y + z * z).sqrt();
                let wav = 12.0 * ((x * 0.05).sin() * (y * 0.043).cos() + (z * 0.061).sin());
                sl[i + n * j] = (r < 0.4 * n as f64 + wav) as u8;
            }
        }
    });
    Volume::from_fortran_vec(g, data)
}

fn time<R>(f: impl Fn() -> R) -> (f64, R) {
    let mut best = f64::INFINITY;
    let mut out = None;
    for _ in 0..3 {
        let t = Instant::now();
        let r = f();
        best = best.min(t.elapsed().as_secs_f64());
        out = Some(r);
    }
    (best, out.unwrap())
}

fn main() {
    let n = 512;
    let v = blob(n);
    // Optional raw dump (u8, i fastest) to compare with other tools on the same input.
    if let Ok(path) = std::env::var("MEDSURF_DUMP_RAW") {
        std::fs::write(path, v.as_fortran_slice()).unwrap();
    }
    let vox = (n * n * n) as f64;
    for threads in [1, 2] {
        let (t, m) = in_pool(threads, || {
            time(|| marching_cubes(&v, &McOptions::default()))
        });
        eprintln!(
            "MC {n}^3, {threads} thread(s): {:.3} s, {:.0} Mvox/s, {} triangles, {} vertices",
            t,
            vox / t / 1e6,
            m.num_faces(),
            m.num_vertices()
        );
        let (t, m) = in_pool(threads, || {
            time(|| cuberille(&v, &CuberilleOptions::default()))
        });
        eprintln!(
            "cuberille {n}^3, {threads} thread(s): {:.3} s, {:.0} Mvox/s, {} triangles",
            t,
            vox / t / 1e6,
            m.num_faces()
        );
    }
}
