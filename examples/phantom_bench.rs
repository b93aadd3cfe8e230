//! Benchmark-size phantoms (a timing harness, not a test; run with
//! `cargo run --release --example phantom_bench`).
use medsurf::phantom;

fn main() {
    for name in ["blobs-256", "blobs-512"] {
        let ph = phantom::load(name).unwrap();
        let t = std::time::Instant::now();
        let lm = ph.voxelise();
        let dt = t.elapsed().as_secs_f64();
        let counts = lm.label_counts();
        eprintln!(
            "{name}: {} shapes, voxelise {dt:.2}s, labels {counts:?}",
            ph.shapes.len()
        );
        assert_eq!(counts.len(), 4);
        if name == "blobs-256" {
            let t = std::time::Instant::now();
            let v = ph.exact_volume(1);
            let n = counts[0].1 as f64 * ph.grid.voxel_volume();
            eprintln!(
                "{name}#1: exact volume {v:.1} mm³ ({:.2}s), voxel count volume {n:.1}",
                t.elapsed().as_secs_f64()
            );
            assert!(((n - v) / v).abs() < 0.01);
        }
    }
}
