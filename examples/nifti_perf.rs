//! Timing of the NIfTI reader/writer on a 512³ label map (a timing harness, not a test):
//! `cargo run --release --example nifti_perf`.

use glam::DVec3;
use medsurf::io::nifti;
use medsurf::io::Image;
use medsurf::volume::{Grid, Volume};
use std::io::Write;
use std::time::Instant;

fn main() {
    let n = 512usize;
    let grid = Grid::new([n; 3], [0.8, 0.8, 1.0], DVec3::new(-200.0, -200.0, -250.0));
    let c = n as f64 / 2.0;
    let mut vals = Vec::with_capacity(n * n * n);
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let r2 = (i as f64 - c).powi(2) + (j as f64 - c).powi(2) + (k as f64 - c).powi(2);
                vals.push(if r2 < (0.3 * c).powi(2) {
                    2u16
                } else {
                    (r2 < (0.45 * c).powi(2)) as u16
                });
            }
        }
    }
    let vol = Volume::from_fortran_vec(grid, vals);
    let dir = tempfile::tempdir().unwrap();
    for name in ["big.nii", "big.nii.gz"] {
        let p = dir.path().join(name);
        let t = Instant::now();
        nifti::write_labels(&p, &vol).unwrap();
        let tw = t.elapsed();
        let size = std::fs::metadata(&p).unwrap().len();
        let _ = nifti::read(&p).unwrap(); // warm the page cache
        let t = Instant::now();
        let (img, _) = nifti::read(&p).unwrap();
        let tr = t.elapsed();
        let Image::Labels(l) = img else {
            panic!("labels expected")
        };
        assert_eq!(l.volume.as_fortran_slice(), vol.as_fortran_slice());
        println!(
            "{name}: write {tw:.2?}, read {tr:.2?}, {:.1} MB",
            size as f64 / 1e6
        );
    }
    // Baseline: a plain sequential u8 → u16 widening of the same number of samples.
    let raw: Vec<u8> = vol.as_fortran_slice().iter().map(|&v| v as u8).collect();
    for _ in 0..2 {
        let t = Instant::now();
        let wide: Vec<u16> = raw.iter().map(|&v| v as u16).collect();
        println!("baseline widen: {:.2?} ({})", t.elapsed(), wide.len());
    }
    // Compression level trade-off on the same bytes (uint8 on disk).
    for level in [1, 2, 3, 6] {
        let t = Instant::now();
        let mut e = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::new(level));
        e.write_all(&raw).unwrap();
        let out = e.finish().unwrap();
        println!(
            "gzip level {level}: {:.2?}, {:.2} MB",
            t.elapsed(),
            out.len() as f64 / 1e6
        );
    }
}
