//! Every vessel phantom through the pipeline as a user runs it (issue 20): `--preset
//! vessels --remesh tubes` and the default preset with `--remesh tubes`, against raw
//! marching cubes of the same mask (`--preset raw`, the same component filter). Per case:
//! faces, quad share, closed / manifold / oriented, Euler characteristic, fallbacks, the
//! two-sided Hausdorff and both mean distances to the analytic truth, and the time of the
//! remesh stage (per tree and per 100 k output faces).
//!
//! `cargo run --release --example remesh_vessels [PHANTOM...] [--out DIR]` (default: every
//! built-in `vessel-*` phantom; `--out` writes `<phantom>-<preset>.vtp`). Timings are
//! printed, never asserted.

use medsurf::metrics;
use medsurf::pipeline::{load_preset, run, Remesh};
use std::path::PathBuf;

fn main() {
    let mut names: Vec<String> = Vec::new();
    let mut out: Option<PathBuf> = None;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        if a == "--out" {
            out = args.next().map(PathBuf::from);
        } else {
            names.push(a);
        }
    }
    if names.is_empty() {
        names = medsurf::phantom::list()
            .into_iter()
            .map(|(n, _)| n)
            .filter(|n| n.starts_with("vessel-"))
            .collect();
    }
    println!(
        "| phantom | preset | faces | quads | closed/manifold/oriented | χ | Hausdorff (raw MC) | mesh→truth mean (raw MC) | truth→mesh mean (raw MC) | remesh s | s / 100 k faces | fallbacks |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|---|---|");
    for name in &names {
        let input = format!("phantom:{name}");
        for preset in ["vessels", "surgical-planning"] {
            let mut raw = load_preset("raw").unwrap();
            let mut opts = load_preset(preset).unwrap();
            raw.keep = opts.keep;
            opts.remesh = Remesh::Tubes;
            let rr = run(&input, None, None, &raw).unwrap();
            let rt = rr.surfaces[0].truth.as_ref().unwrap();
            let file = out.as_ref().map(|d| d.join(format!("{name}-{preset}.vtp")));
            let rep = run(&input, file.as_deref(), None, &opts).unwrap();
            let r = rep.surfaces[0].remesh.as_ref().unwrap();
            let secs = rep
                .timings_s
                .get("remesh")
                .and_then(|v| v.as_f64())
                .unwrap_or(f64::NAN);
            let euler = match &file {
                Some(f) => {
                    let m = medsurf::io::vtk::read_mesh(f).unwrap();
                    metrics::topology(&m).euler.to_string()
                }
                None => "-".into(),
            };
            let mut fb: Vec<String> = r.junction_fallbacks.clone();
            fb.extend(r.component_fallbacks.clone());
            if let Some(f) = &r.fallback {
                fb.push(f.clone());
            }
            println!(
                "| {name} | {preset} | {} | {:.1} % | {}/{}/{} | {euler} | {:.3} ({:.3}) | {:.3} ({:.3}) | {:.3} ({:.3}) | {secs:.2} | {:.1} | {} |",
                r.faces,
                100.0 * r.quad_share,
                r.closed,
                r.manifold,
                r.oriented,
                r.hausdorff_to_truth_mm.unwrap_or(f64::NAN),
                rt.hausdorff_mm,
                r.mesh_to_truth_mean_mm.unwrap_or(f64::NAN),
                rt.mesh_to_truth_mm.mean,
                r.truth_to_mesh_mean_mm.unwrap_or(f64::NAN),
                rt.truth_to_mesh_mm.mean,
                secs * 1e5 / r.faces.max(1) as f64,
                fb.join("; ")
            );
        }
    }
}
