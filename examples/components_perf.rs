//! Labelling speed on the 512³ `blobs-512` phantom (mask of all labels > 0). Run once in
//! release: `cargo run --release --example components_perf`.
use medsurf::components::*;
use medsurf::phantom;
use medsurf::volume::Volume;
use std::time::Instant;

fn main() {
    let ph = phantom::load("blobs-512").unwrap();
    let lm = ph.voxelise();
    let g = lm.volume.grid;
    let mask = Volume::from_fortran_vec(
        g,
        lm.volume
            .as_fortran_slice()
            .iter()
            .map(|&l| (l > 0) as u8)
            .collect(),
    );
    drop(lm);
    let n = g.len() as f64;
    let inside = mask.as_fortran_slice().iter().filter(|&&v| v != 0).count();
    eprintln!(
        "blobs-512: {} voxels, {} inside, {} threads",
        g.len(),
        inside,
        rayon::current_num_threads()
    );
    for c in [
        Connectivity::Six,
        Connectivity::Eighteen,
        Connectivity::TwentySix,
    ] {
        let mut best = f64::INFINITY;
        let mut ncomp = 0;
        for _ in 0..3 {
            let t = Instant::now();
            let cl = label_components(&mask, c);
            best = best.min(t.elapsed().as_secs_f64());
            ncomp = cl.sizes.len();
        }
        eprintln!(
            "label_components {c:?}: {ncomp} components, best of 3 {:.3} s = {:.0} Mvoxel/s",
            best,
            n / best / 1e6
        );
        let t = Instant::now();
        let (_, r) = filter_mask(
            &mask,
            &ComponentOptions {
                connectivity: c,
                keep: KeepRule::Largest,
            },
        );
        let tf = t.elapsed().as_secs_f64();
        eprintln!(
            "filter_mask {c:?} largest: {:.3} s ({:.0} Mvoxel/s), kept {} voxels, dropped {} components",
            tf,
            n / tf / 1e6,
            r.kept_count,
            r.dropped.len()
        );
    }
}
