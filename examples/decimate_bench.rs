//! Timing harness for the decimators (not a test: timings are printed, never asserted).
//!
//! `cargo run --release --example decimate_bench -- [qem[:REGION_FACES][+balance]|schroeder|none] [MESH.vtp|phantom:NAME] [RUNS] [OUT.vtp]`
//!
//! Decimates the mesh by 90 % `RUNS` times (default 3) and prints each run's time, the
//! median and the median input throughput (M triangles/s). A `phantom:NAME` input is the
//! raw marching-cubes surface of all labels of that phantom; `smoothed:NAME` is the same
//! surface after the default smoothing (`smooth::smooth` with `SmoothOptions::default()`,
//! no constraint), label by label. With `OUT.vtp` the result
//! of the last run is written (used by `benches/compare_decimate.py`); method `none`
//! just writes the input mesh there. For QEM it also times the pipeline's measurement of
//! the result (`metrics::decimation_hausdorff` through the collapse map, as the report's
//! `hausdorff_to_extracted_mm`) and prints it with its share of the decimation time.
use medsurf::decimate::{
    decimate_qem_mapped, decimate_schroeder, QemDriver, QemOptions, SchroederOptions,
};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::io::vtk::{read_mesh, write_vtp, VtkWriteOptions};
use medsurf::mesh::Mesh;
use medsurf::phantom;
use medsurf::smooth::{smooth, Constraint, SmoothOptions};
use std::path::Path;
use std::time::Instant;

fn load(src: &str) -> Mesh {
    let (name, smoothed) = match (src.strip_prefix("phantom:"), src.strip_prefix("smoothed:")) {
        (Some(n), _) => (Some(n), false),
        (_, Some(n)) => (Some(n), true),
        _ => (None, false),
    };
    if let Some(name) = name {
        let ph = phantom::load(name).expect("phantom");
        let lm = ph.voxelise();
        let mut m = Mesh::default();
        for l in ph.labels() {
            let mc = marching_cubes(&lm.mask_of(l), &McOptions::default());
            if smoothed {
                let (s, _) = smooth(&mc, &SmoothOptions::default(), &Constraint::default());
                m.append(&s);
            } else {
                m.append(&mc);
            }
        }
        m
    } else {
        read_mesh(Path::new(src)).expect("mesh")
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let method = args.get(1).map(String::as_str).unwrap_or("qem");
    let src = args
        .get(2)
        .map(String::as_str)
        .unwrap_or("phantom:blobs-256");
    let runs: usize = args.get(3).and_then(|s| s.parse().ok()).unwrap_or(3);
    let out = args.get(4);
    let m = load(src);
    eprintln!(
        "{src}: {} faces, {} vertices",
        m.num_faces(),
        m.num_vertices()
    );
    if method == "none" {
        if let Some(o) = out {
            write_vtp(Path::new(o), &m, &VtkWriteOptions::default()).expect("write");
        }
        return;
    }
    let mut times = Vec::new();
    let mut last = None;
    let mut last_map = None;
    for _ in 0..runs {
        let t = Instant::now();
        let (d, faces) = match method {
            q if q.starts_with("qem") => {
                // `qem:N` sets `region_faces` (`qem:0` = one global run); a `+balance`
                // suffix turns the chord balancing on (the pipeline's default after
                // smoothing), e.g. `qem+balance` or `qem:0+balance`.
                // A `+passes` suffix selects the pass driver (`QemDriver::Passes`).
                let mut o = QemOptions::default();
                let q = match q.strip_suffix("+passes") {
                    Some(rest) => {
                        o.driver = QemDriver::Passes;
                        rest
                    }
                    None => q,
                };
                let q = match q.strip_suffix("+balance") {
                    Some(rest) => {
                        o.balance = true;
                        rest
                    }
                    None => q,
                };
                if let Some(n) = q.strip_prefix("qem:") {
                    o.region_faces = n.parse().expect("qem:REGION_FACES");
                } else if q != "qem" {
                    panic!("unknown decimator {q}");
                }
                let (d, s, map) = decimate_qem_mapped(&m, &o);
                eprintln!("{s:?}");
                last_map = Some(map);
                (d, s.faces_after)
            }
            "schroeder" => {
                let (d, s) = decimate_schroeder(&m, &SchroederOptions::default());
                eprintln!("{s:?}");
                (d, s.faces_after)
            }
            other => panic!("unknown decimator {other}"),
        };
        let secs = t.elapsed().as_secs_f64();
        eprintln!("run: {faces} faces in {secs:.3} s");
        times.push(secs);
        last = Some(d);
    }
    times.sort_by(f64::total_cmp);
    let med = times[times.len() / 2];
    println!(
        "{method} {src}: {} -> {} faces, median {med:.3} s = {:.2} M input triangles/s",
        m.num_faces(),
        last.as_ref().map_or(0, |d| d.num_faces()),
        m.num_faces() as f64 / med / 1e6
    );
    if let (Some(d), Some(map)) = (&last, &last_map) {
        let t = Instant::now();
        let h = medsurf::metrics::decimation_hausdorff(&m, d, map);
        let secs = t.elapsed().as_secs_f64();
        println!(
            "measure: two-sided vertex Hausdorff {h:.4} mm in {secs:.3} s = {:.1} % of the median decimation",
            100.0 * secs / med
        );
    }
    if let (Some(o), Some(d)) = (out, last) {
        write_vtp(Path::new(o), &d, &VtkWriteOptions::default()).expect("write");
    }
}
