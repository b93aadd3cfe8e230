//! Quality table of the tube/junction remesher (issue 8): per phantom (vessel tree, Y,
//! vessel tree on 0.5 × 0.5 × 0.8 mm voxels) the face and quad counts, quad corner angle
//! histogram, per-region angle extremes, two-sided Hausdorff to the analytic surface
//! with where its maximum is reached, the time per tree and per 100 k output faces, and
//! the triangle count a QEM-decimated triangle surface has at the same Hausdorff.
//!
//! `cargo run --release --example remesh_tubes_quality [out_dir]` (writes `<name>.vtp`
//! to `out_dir` when given). Timings are printed, never asserted. Environment overrides
//! of the relaxation options for experiments: `RELAX_IT`, `RELAX_STEP`, `RELAX_SHAPE`;
//! `NO_DEC` skips the QEM comparison (the slow part).

use glam::DVec3;
use medsurf::decimate::{decimate_qem, QemOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::{Attribute, Mesh};
use medsurf::metrics::TriangleIndex;
use medsurf::phantom::{self, Phantom};
use medsurf::remesh::assemble::{remesh_tubes, triangulate, TubeMeshOptions};
use medsurf::smooth::{smooth, Constraint, Method, SmoothOptions, TaubinOptions};
use std::time::Instant;

fn vessels_smoothed(raw: &Mesh) -> Mesh {
    let opts = SmoothOptions {
        method: Method::Taubin(TaubinOptions {
            iterations: 20,
            ..Default::default()
        }),
        ..Default::default()
    };
    smooth(raw, &opts, &Constraint::default()).0
}

/// Two-sided Hausdorff with the points where each side's maximum is reached.
fn hausdorff(ph: &Phantom, m: &Mesh) -> (f64, DVec3, f64, DVec3) {
    let mut m2t = (0.0, DVec3::ZERO);
    for v in &m.positions {
        let p = v.as_dvec3();
        let d = ph.sdf(1, p).abs();
        if d > m2t.0 {
            m2t = (d, p);
        }
    }
    // Face centres too (quads are split, their interior is not at the vertices).
    for f in 0..m.num_faces() {
        let [a, b, c] = m.tri(f);
        for p in [
            (a + b + c) / 3.0,
            (a + b) / 2.0,
            (b + c) / 2.0,
            (c + a) / 2.0,
        ] {
            let d = ph.sdf(1, p).abs();
            if d > m2t.0 {
                m2t = (d, p);
            }
        }
    }
    let idx = TriangleIndex::new(m);
    let sp = ph
        .grid
        .spacing
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min)
        * 0.5;
    let mut t2m = (0.0, DVec3::ZERO);
    for p in ph.surface_samples(1, sp) {
        let d = idx.distance(p);
        if d > t2m.0 {
            t2m = (d, p);
        }
    }
    (m2t.0, m2t.1, t2m.0, t2m.1)
}

/// Region kind of a region id: 0 tube, 1 junction, 2 cap.
fn kind(r: i32, nt: usize, nj: usize) -> usize {
    if (r as usize) < nt {
        0
    } else if (r as usize) < nt + nj {
        1
    } else {
        2
    }
}

const KINDS: [&str; 3] = ["tube", "junction", "cap"];

/// `DIAG=1`: where the quad mesh's error is (per region kind: vertices, face samples,
/// truth samples) and how far each candidate reference surface is from the truth at the
/// truth samples, per kind of the nearest quad-mesh face.
fn diagnose(
    ph: &Phantom,
    mask: &medsurf::volume::Volume<u8>,
    surf: &Mesh,
    pm: &medsurf::poly_mesh::PolyMesh,
    region: &[i32],
    nt: usize,
    nj: usize,
) {
    use medsurf::remesh::snap::MaskSurface;
    let tri = triangulate(pm);
    let treg: Vec<i32> = (0..pm.num_faces())
        .flat_map(|f| std::iter::repeat_n(region[f], pm.face(f).len() - 2))
        .collect();
    let sdf = |p: DVec3| ph.sdf(1, p);
    // Mesh vertices (kind of any face using them) and face samples.
    let mut vk = vec![0usize; pm.positions.len()];
    for (f, &r) in region.iter().enumerate().take(pm.num_faces()) {
        for &v in pm.face(f) {
            vk[v as usize] = vk[v as usize].max(kind(r, nt, nj));
        }
    }
    let mut vmax = [(0.0f64, 0.0f64); 3]; // (max, max signed-positive) per kind
    let mut vmean = [(0.0f64, 0usize); 3];
    for (v, p) in pm.positions.iter().enumerate() {
        let d = sdf(p.as_dvec3());
        let k = vk[v];
        vmax[k].0 = vmax[k].0.max(d.abs());
        vmax[k].1 = vmax[k].1.max(-d);
        vmean[k].0 += d;
        vmean[k].1 += 1;
    }
    let mut fmax = [0.0f64; 3];
    for (f, &r) in treg.iter().enumerate().take(tri.num_faces()) {
        let [a, b, c] = tri.tri(f);
        let k = kind(r, nt, nj);
        for p in [
            (a + b + c) / 3.0,
            (a + b) / 2.0,
            (b + c) / 2.0,
            (c + a) / 2.0,
        ] {
            fmax[k] = fmax[k].max(sdf(p).abs());
        }
    }
    let idx = TriangleIndex::new(&tri);
    let samples = ph.surface_samples(1, 0.25);
    let kinds: Vec<usize> = samples
        .iter()
        .map(|&p| kind(treg[idx.nearest(p).unwrap().triangle], nt, nj))
        .collect();
    let mut t2m = [0.0f64; 3];
    for (p, &k) in samples.iter().zip(&kinds) {
        t2m[k] = t2m[k].max(idx.distance(*p));
    }
    for k in 0..3 {
        println!(
            "  {}: vertices max |sdf| {:.3} (max inside {:.3}, mean sdf {:+.3}), face samples max {:.3}, truth→mesh max {:.3}",
            KINDS[k],
            vmax[k].0,
            vmax[k].1,
            vmean[k].0 / vmean[k].1.max(1) as f64,
            fmax[k],
            t2m[k]
        );
    }
    // Oracle: the same connectivity with every vertex moved onto the analytic surface
    // (what the mesh resolution alone allows).
    {
        let mut o = tri.clone();
        for v in o.positions.iter_mut() {
            let mut p = v.as_dvec3();
            for _ in 0..3 {
                let h = 1e-4;
                let g = DVec3::new(
                    sdf(p + DVec3::X * h) - sdf(p - DVec3::X * h),
                    sdf(p + DVec3::Y * h) - sdf(p - DVec3::Y * h),
                    sdf(p + DVec3::Z * h) - sdf(p - DVec3::Z * h),
                )
                .normalize_or_zero();
                p -= g * sdf(p);
            }
            *v = p.as_vec3();
        }
        let (a, pa, b, pb) = hausdorff(ph, &o);
        println!("  oracle (vertices on the truth): mesh→truth {a:.3} at {pa:.2}, truth→mesh {b:.3} at {pb:.2}");
    }
    if std::env::var("DIAG").as_deref() != Ok("2") {
        return;
    }
    // Reference surfaces at the truth samples.
    let tnormal = |p: DVec3| {
        let h = 1e-4;
        DVec3::new(
            sdf(p + DVec3::X * h) - sdf(p - DVec3::X * h),
            sdf(p + DVec3::Y * h) - sdf(p - DVec3::Y * h),
            sdf(p + DVec3::Z * h) - sdf(p - DVec3::Z * h),
        )
        .normalize_or_zero()
    };
    let report = |name: &str, errs: &[f64]| {
        let mut mx = [0.0f64; 3];
        let mut at = [DVec3::ZERO; 3];
        let mut mean = [(0.0, 0usize); 3];
        for ((e, &k), p) in errs.iter().zip(&kinds).zip(&samples) {
            if e.abs() > mx[k] {
                at[k] = *p;
            }
            mx[k] = mx[k].max(e.abs());
            mean[k].0 += e;
            mean[k].1 += 1;
        }
        println!(
            "  ref {name:<28} max (tube, junction, cap) {:.3} {:.3} {:.3}; mean signed {:+.3} {:+.3} {:+.3}",
            mx[0],
            mx[1],
            mx[2],
            mean[0].0 / mean[0].1.max(1) as f64,
            mean[1].0 / mean[1].1.max(1) as f64,
            mean[2].0 / mean[2].1.max(1) as f64
        );
        let mut sorted: Vec<f64> = errs.iter().map(|e| e.abs()).collect();
        sorted.sort_by(|a, b| a.total_cmp(b));
        let q = |f: f64| sorted[((sorted.len() - 1) as f64 * f) as usize];
        println!(
            "      p50 {:.3} p90 {:.3} p99 {:.3} p99.9 {:.3}; max at {:.2} {:.2} {:.2}",
            q(0.5),
            q(0.9),
            q(0.99),
            q(0.999),
            at[0],
            at[1],
            at[2]
        );
    };
    let raw = marching_cubes(mask, &McOptions::default());
    for (name, m) in [("raw MC", &raw), ("smoothed (Taubin 20)", surf)] {
        let ix = TriangleIndex::new(m);
        let e: Vec<f64> = samples.iter().map(|&p| ix.distance(p)).collect();
        report(name, &e);
    }
    for sigma in [0.5, 0.75] {
        let mut ms = MaskSurface::new(mask, sigma);
        ms.correct_curvature = false;
        let e: Vec<f64> = samples
            .iter()
            .map(|&p| {
                let n = tnormal(p);
                ms.level_point(p, n, 1.5).map_or(9.0, |q| (q - p).dot(n))
            })
            .collect();
        report(&format!("blur {sigma} level set"), &e);
        ms.correct_curvature = true;
        let e: Vec<f64> = samples
            .iter()
            .map(|&p| ms.snap(p, 1.5).map_or(9.0, sdf))
            .collect();
        report(&format!("blur {sigma} + curvature"), &e);
        let e: Vec<f64> = samples
            .iter()
            .map(|&p| ms.snap(p + 0.3 * tnormal(p), 1.5).map_or(9.0, sdf))
            .collect();
        report("  same from 0.3 mm out", &e);
    }
}

fn anisotropic(mut ph: Phantom) -> Phantom {
    let g = ph.grid;
    let sp = [0.5, 0.5, 0.8];
    let dims = [
        g.dims[0],
        g.dims[1],
        ((g.dims[2] - 1) as f64 * g.spacing[2] / sp[2]).ceil() as usize + 1,
    ];
    ph.grid = medsurf::volume::Grid::new(dims, sp, g.origin);
    ph
}

fn main() {
    let out_dir = std::env::args().nth(1);
    let cases = [
        ("vessel-tree", phantom::load("vessel-tree").unwrap()),
        ("y", phantom::load("vessel-y").unwrap()),
        (
            "vessel-tree-aniso",
            anisotropic(phantom::load("vessel-tree").unwrap()),
        ),
    ];
    for (name, ph) in cases {
        let mask = ph.voxelise().mask_of(1);
        let surf = vessels_smoothed(&marching_cubes(&mask, &McOptions::default()));
        let t0 = Instant::now();
        let mut opts = TubeMeshOptions::default();
        let env = |k: &str| std::env::var(k).ok().and_then(|v| v.parse::<f64>().ok());
        if let Some(x) = env("RELAX_IT") {
            opts.relax.iterations = x as usize;
        }
        if let Some(x) = env("RELAX_STEP") {
            opts.relax.step = x;
        }
        if let Some(x) = env("SNAP_SIGMA") {
            opts.snap.sigma_mm = x;
        }
        if let Some(x) = env("SNAP_JSIGMA") {
            opts.snap.junction_sigma_mm = x;
        }
        if let Some(x) = env("SNAP_PASSES") {
            opts.snap.balance_passes = x as usize;
        }
        if let Some(x) = env("EDGE") {
            opts.tubes.target_edge_mm = Some(x);
        }
        if let Some(x) = env("RELAX_SHAPE") {
            opts.relax.shape_weight = x;
        }
        let (pm, rep) = remesh_tubes(&mask, &surf, &opts);
        let secs = t0.elapsed().as_secs_f64();
        println!("== {name}: {rep:?}");
        println!(
            "time {:.3} s per tree, {:.2} s per 100 k output faces",
            secs,
            secs * 1e5 / rep.faces as f64
        );
        let region = match pm.cell_attribute("region") {
            Some(Attribute::I32(r)) => r.clone(),
            _ => vec![0; pm.num_faces()],
        };
        let nreg = region.iter().copied().max().unwrap_or(0) as usize + 1;
        let mut per = vec![(180.0f64, 0.0f64, 0.0f64, 0usize, 0usize); nreg];
        let mut hist = [0usize; 12];
        let (mut dev, mut nq) = (0.0, 0usize);
        for f in 0..pm.num_faces() {
            let r = &mut per[region[f] as usize];
            if pm.face(f).len() != 4 {
                r.4 += 1;
                continue;
            }
            nq += 1;
            r.3 += 1;
            for a in pm.corner_angles(f) {
                r.0 = r.0.min(a);
                r.1 = r.1.max(a);
                r.2 += (a - 90.0).abs();
                dev += (a - 90.0).abs();
                hist[((a / 15.0) as usize).min(11)] += 1;
            }
        }
        for (i, r) in per.iter().enumerate() {
            println!(
                "region {i}: {} quads, {} other, angles {:.1}..{:.1}, mean |a-90| {:.2}",
                r.3,
                r.4,
                r.0,
                r.1,
                r.2 / (4 * r.3.max(1)) as f64
            );
        }
        println!(
            "quads {nq}/{} ({:.1} %), mean |a - 90| {:.2}",
            pm.num_faces(),
            100.0 * nq as f64 / pm.num_faces() as f64,
            dev / (4 * nq.max(1)) as f64
        );
        print!("angle histogram (15° bins from 0°):");
        for (k, h) in hist.iter().enumerate() {
            print!(" [{}-{}) {h}", 15 * k, 15 * (k + 1));
        }
        println!();
        let tri = triangulate(&pm);
        let (a, pa, b, pb) = hausdorff(&ph, &tri);
        let (sa, spa, sb, spb) = hausdorff(&ph, &surf);
        println!(
            "Hausdorff quad mesh {:.3} (mesh→truth {a:.3} at {pa:.2}, truth→mesh {b:.3} at {pb:.2})",
            a.max(b)
        );
        println!(
            "Hausdorff smoothed surface ({} triangles) {:.3} (→truth {sa:.3} at {spa:.2}, truth→ {sb:.3} at {spb:.2})",
            surf.num_faces(),
            sa.max(sb)
        );
        if std::env::var("DIAG").is_ok() {
            diagnose(&ph, &mask, &surf, &pm, &region, rep.tubes, rep.junctions);
        }
        if let Some(dir) = &out_dir {
            let path = std::path::Path::new(dir).join(format!("{name}.vtp"));
            medsurf::io::vtk::write_poly_vtp(&path, &pm, &Default::default()).unwrap();
        }
        // Triangle surface decimated to the quad mesh's Hausdorff: bisect on the target.
        if std::env::var("NO_DEC").is_ok() {
            continue;
        }
        let target_h = a.max(b);
        let (mut lo, mut hi) = (0.005f64, 1.0f64);
        let mut best = surf.num_faces();
        for _ in 0..12 {
            let mid = 0.5 * (lo + hi);
            let opts = QemOptions {
                reduction: 1.0 - mid,
                ..Default::default()
            };
            let d = decimate_qem(&surf, &opts).0;
            let (x, _, y, _) = hausdorff(&ph, &d);
            if x.max(y) <= target_h {
                best = best.min(d.num_faces());
                hi = mid;
            } else {
                lo = mid;
            }
        }
        println!(
            "equal Hausdorff ({target_h:.3} mm): quad mesh {} faces ({} triangles fan-split) vs QEM triangles {best}",
            pm.num_faces(),
            tri.num_faces()
        );
    }
}
