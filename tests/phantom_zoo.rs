//! Invariants of both extractors over the phantom zoo, against the analytic truth:
//! closed, 2-manifold, consistently oriented, Euler characteristic as the shape's genus
//! says, cuberille volume = voxel count × voxel volume, marching-cubes volume and
//! two-sided Hausdorff distance within the measured tolerances stated in docs/extract.md.

use medsurf::extract::cuberille::{cuberille, CuberilleOptions};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::metrics;
use medsurf::phantom;

/// (phantom, Euler characteristic of every label's surface)
const ZOO: &[(&str, i64)] = &[
    ("sphere", 2),
    ("sphere-aniso", 2),
    ("sphere-oblique", 2),
    ("torus", 0),
    ("two-spheres", 2),
    ("three-labels", 2),
    ("vessel-tree", 2),
];

fn half_voxel_diagonal(spacing: [f64; 3]) -> f64 {
    0.5 * (spacing[0].powi(2) + spacing[1].powi(2) + spacing[2].powi(2)).sqrt()
}

#[test]
fn cuberille_on_zoo_is_closed_manifold_and_exact() {
    for &(name, euler) in ZOO {
        let ph = phantom::load(name).unwrap();
        let lm = ph.voxelise();
        let vv = ph.grid.voxel_volume();
        for (label, count) in lm.label_counts() {
            let m = cuberille(&lm.mask_of(label), &CuberilleOptions::default());
            let t = metrics::topology(&m);
            assert!(t.closed() && t.manifold(), "{name}#{label}: {t:?}");
            assert_eq!(t.euler, euler, "{name}#{label}: {t:?}");
            let v = metrics::enclosed_volume(&m);
            let exact = count as f64 * vv;
            assert!(
                (v - exact).abs() <= 1e-9 * exact,
                "{name}#{label}: {v} vs {exact}"
            );
        }
    }
}

#[test]
fn marching_cubes_on_zoo_is_closed_manifold_and_close_to_truth() {
    for &(name, euler) in ZOO {
        let ph = phantom::load(name).unwrap();
        let lm = ph.voxelise();
        let bound = half_voxel_diagonal(ph.grid.spacing);
        for label in ph.labels() {
            let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
            let t = metrics::topology(&m);
            assert!(t.closed() && t.manifold(), "{name}#{label}: {t:?}");
            assert_eq!(t.euler, euler, "{name}#{label}: {t:?}");
            let v = metrics::enclosed_volume(&m);
            let exact = ph.exact_volume(label);
            let rel = (v - exact) / exact;
            let sdf = |p: glam::DVec3| ph.sdf(label, p);
            let m2t = metrics::distance_to_sdf(&m, &sdf);
            let min_sp = ph
                .grid
                .spacing
                .iter()
                .cloned()
                .fold(f64::INFINITY, f64::min);
            let t2m =
                metrics::distance_points_to_mesh(&ph.surface_samples(label, 0.5 * min_sp), &m);
            let h = m2t.max.max(t2m.max);
            eprintln!(
                "{name}#{label}: MC volume {rel:+.4e}, mesh→truth mean {:.3} p95 {:.3} max {:.3}, truth→mesh max {:.3}, bound {bound:.3}",
                m2t.mean, m2t.p95, m2t.max, t2m.max
            );
            assert!(
                h <= bound,
                "{name}#{label}: Hausdorff {h} > half voxel diagonal {bound}"
            );
            assert!(rel.abs() < VOLUME_TOL, "{name}#{label}: volume error {rel}");
        }
    }
}

/// Measured bound on |MC volume − exact| / exact for binary masks over the zoo.
const VOLUME_TOL: f64 = 0.05;
