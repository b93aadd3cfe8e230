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

/// The spacing of f32 values at magnitude `x`.
fn next_ulp(x: f32) -> f64 {
    (f32::from_bits(x.to_bits() + 1) - x) as f64
}

fn half_voxel_diagonal(spacing: [f64; 3]) -> f64 {
    0.5 * (spacing[0].powi(2) + spacing[1].powi(2) + spacing[2].powi(2)).sqrt()
}

#[test]
fn cuberille_on_zoo_is_closed_manifold_and_exact() {
    for &(name, euler) in ZOO {
        let ph = phantom::load(name).unwrap();
        let lm = ph.voxelise();
        let vv = ph.grid.voxel_volume();
        // The algorithm is exact: in index space (unit voxels at the origin, where every
        // corner is exactly representable) the volume equals the voxel count to 1e-12.
        // In world space positions are stored as f32 mm (DESIGN.md), so each coordinate
        // carries up to half an ulp of rounding; to first order that moves the volume by
        // at most sqrt(3)·ulp/2·area. Measured: torus 1.3e-8, sphere-oblique 4.1e-9
        // relative, far below that bound.
        for (label, count) in lm.label_counts() {
            let mask = lm.mask_of(label);
            let m = cuberille(&mask, &CuberilleOptions::default());
            let t = metrics::topology(&m);
            assert!(t.closed() && t.manifold(), "{name}#{label}: {t:?}");
            assert_eq!(t.euler, euler, "{name}#{label}: {t:?}");
            let v = metrics::enclosed_volume(&m);
            let exact = count as f64 * vv;
            let maxc = m
                .positions
                .iter()
                .fold(0.0f32, |a, p| a.max(p.abs().max_element()));
            let ulp = next_ulp(maxc);
            let f32_bound = 3f64.sqrt() * 0.5 * ulp * metrics::area(&m);
            let tol = (1e-9 * exact).max(f32_bound);
            assert!(
                (v - exact).abs() <= tol,
                "{name}#{label}: {v} vs {exact} (bound {tol})"
            );
            // The same mask in index space (unit voxels at the origin): exact.
            let mut unit = mask.clone();
            unit.grid = medsurf::volume::Grid::new(mask.grid.dims, [1.0; 3], glam::DVec3::ZERO);
            let vi = metrics::enclosed_volume(&cuberille(&unit, &CuberilleOptions::default()));
            assert!(
                (vi - count as f64).abs() <= 1e-12 * count as f64,
                "{name}#{label}: {vi} vs {count}"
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

/// Bound on |MC volume − exact| / exact for binary masks over the zoo. Marching cubes at
/// iso 0.5 on a 0/1 mask cuts every convex voxel corner, so it shrinks; the shrinkage is
/// larger for small or thin shapes. Measured (2026-12): sphere −0.14 %, sphere-aniso
/// −0.31 %, sphere-oblique −0.29 %, torus −0.83 %, two-spheres −1.03 / −2.53 %,
/// three-labels −0.95 / −0.91 / −1.22 %, vessel-tree −1.48 %.
const VOLUME_TOL: f64 = 0.03;
