//! The generated `atlas` kind on a small case (CI-sized; the built-in atlas-like and
//! atlas-large are measured by examples/phantom_bench.rs): deterministic generation inside
//! the ellipsoid, label-0 (background) painting under the truth contract, the sulci that
//! `Phantom::gaps()` reports, the last-painter volume decomposition against the plain
//! quadrature, and errors naming the field.
use glam::DVec3;
use medsurf::phantom::{self, Phantom, Shape};

const SMALL_ATLAS: &str = r#"
name = "small-atlas"
description = "14 cells, two sulcus widths, capsules and a plate"
[truth]
volume_rel_tol = 1e-4
[grid]
spacing = [1.0, 1.0, 1.0]
fit_margin = 3.0
[[shapes]]
kind = "atlas"
centre = [0.3, -0.2, 0.1]
radii = [30.0, 36.0, 28.0]
cells = 14
seed = 5
cell_radius = [5.0, 7.0]
gaps = [{ fraction = 0.3, width = 1.0 }, { fraction = 0.3, width = 2.0 }]
capsules = 2
capsule_radius = [1.0, 1.5]
capsule_length = [10.0, 16.0]
plates = 1
plate_thickness = 2.0
plate_size = [6.0, 8.0]
"#;

fn small() -> Phantom {
    phantom::from_toml(SMALL_ATLAS, "small-atlas").unwrap()
}

/// The painting rule written out: the label of the last shape containing `p`, 0 if none
/// (label-0 shapes paint background).
fn reference_label(ph: &Phantom, p: DVec3) -> u16 {
    ph.shapes
        .iter()
        .rev()
        .find(|(_, s)| s.contains(p))
        .map_or(0, |(l, _)| *l)
}

#[test]
fn atlas_is_deterministic_inside_its_ellipsoid_with_contiguous_labels() {
    let (a, b) = (small(), small());
    assert_eq!(format!("{:?}", a.shapes), format!("{:?}", b.shapes));
    // Fill, 14 cells, 2 capsules, 1 plate: labels 1..=18.
    assert_eq!(a.labels(), (1..=18).collect::<Vec<u16>>());
    let brain = &a.shapes[0].1;
    assert!(matches!(brain, Shape::Ellipsoid { .. }) && a.shapes[0].0 == 1);
    for (l, s) in &a.shapes[1..] {
        assert!(s.within(brain), "label {l}: {s:?} leaves the ellipsoid");
    }
    // The background balls (label 0) are the sulci: one per gap cell, before it.
    let zeros = a.shapes.iter().filter(|(l, _)| *l == 0).count();
    assert!(zeros >= 4, "{zeros} sulci");
    // Another seed gives another atlas.
    let c = phantom::from_toml(&SMALL_ATLAS.replace("seed = 5", "seed = 6"), "x").unwrap();
    assert_ne!(format!("{:?}", a.shapes), format!("{:?}", c.shapes));
}

#[test]
fn background_shapes_paint_under_the_truth_contract() {
    let ph = small();
    let lm = ph.voxelise();
    let g = ph.grid;
    let [nx, ny, _] = g.dims;
    let d = lm.volume.as_fortran_slice();
    let centre = |n: usize| {
        g.to_world(DVec3::new(
            (n % nx) as f64,
            ((n / nx) % ny) as f64,
            (n / (nx * ny)) as f64,
        ))
    };
    for (n, &v) in d.iter().enumerate() {
        assert_eq!(v, reference_label(&ph, centre(n)), "voxel {n}");
    }
    // The painted regions' signs follow the same rule, sulci (label-0 cutters) included:
    // the fill label and two gap cells.
    let gaps = ph.gaps();
    let mut check: Vec<u16> = vec![1, gaps[0].label, gaps[gaps.len() - 1].label];
    check.dedup();
    for l in check {
        let region = ph.painted(l);
        let (mut inside, mut wrong) = (0usize, 0usize);
        for (n, &v) in d.iter().enumerate() {
            let s = region.sdf(centre(n));
            inside += (v == l) as usize;
            wrong += ((s <= 0.0) != (v == l)) as usize;
        }
        assert!(inside > 0 && wrong == 0, "label {l}: {wrong} of {inside}");
        // Boundary samples lie on the painted boundary (the sulcus' sphere included).
        let samples = ph.painted_surface_samples(l, 0.7);
        assert!(!samples.is_empty());
        assert!(
            samples.iter().all(|&p| region.sdf(p).abs() < 1e-9),
            "label {l}"
        );
    }
}

#[test]
fn gaps_are_sulci_of_the_stated_width() {
    let ph = small();
    let gaps = ph.gaps();
    assert!(!gaps.is_empty());
    assert!(gaps.iter().any(|g| g.width_mm == 1.0) && gaps.iter().any(|g| g.width_mm == 2.0));
    let lm = ph.voxelise();
    let g = ph.grid;
    let [nx, ny, _] = g.dims;
    let d = lm.volume.as_fortran_slice();
    let centres = |l: u16| -> Vec<DVec3> {
        d.iter()
            .enumerate()
            .filter(|(_, &v)| v == l)
            .map(|(n, _)| {
                g.to_world(DVec3::new(
                    (n % nx) as f64,
                    ((n / nx) % ny) as f64,
                    (n / (nx * ny)) as f64,
                ))
            })
            .collect()
    };
    for gap in &gaps {
        assert!(
            gap.rays > 0 && gap.label != gap.other && gap.other != 0,
            "{gap:?}"
        );
        let a = centres(gap.label);
        let (lo, hi) = a.iter().fold(
            (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
            |(lo, hi), &p| (lo.min(p), hi.max(p)),
        );
        let pad = gap.width_mm + 3.0;
        let b: Vec<DVec3> = centres(gap.other)
            .into_iter()
            .filter(|p| p.cmpge(lo - pad).all() && p.cmple(hi + pad).all())
            .collect();
        let min = a
            .iter()
            .flat_map(|&p| b.iter().map(move |&q| (p - q).length()))
            .fold(f64::INFINITY, f64::min);
        // Voxel centres lie in the painted regions, which are width_mm apart; the sulcus
        // is intact somewhere (rays > 0), so the centres come within a voxel diagonal.
        eprintln!("{gap:?}: voxel-centre distance {min:.3}");
        assert!(min >= gap.width_mm - 1e-9, "{gap:?}: {min}");
        assert!(min <= gap.width_mm + 3f64.sqrt(), "{gap:?}: {min}");
    }
}

#[test]
fn decomposed_volumes_match_the_plain_quadrature_and_the_voxels() {
    let ph = small();
    let counts: std::collections::BTreeMap<u16, usize> =
        ph.voxelise().label_counts().into_iter().collect();
    // The fill (its volume minus its painted-over parts) and two cells.
    for l in [1u16, 2, 9] {
        let (v, q) = (ph.exact_volume(l), ph.integrated_volume(l));
        let rel = (v - q) / q;
        let vox = counts[&l] as f64 * ph.grid.voxel_volume();
        eprintln!(
            "label {l}: decomposed {v:.2} quadrature {q:.2} ({rel:+.1e}) voxels {vox:.0} ({:+.2} %)",
            100.0 * (vox - v) / v
        );
        assert!(rel.abs() < 2.0 * ph.volume_rel_tol, "label {l}: {rel}");
        assert!(((vox - v) / v).abs() < 0.03, "label {l}");
    }
}

#[test]
fn atlas_errors_name_the_field() {
    let cases = [
        (
            SMALL_ATLAS.replace("fraction = 0.3, width = 2.0", "fraction = 0.8, width = 2.0"),
            "gaps",
        ),
        (SMALL_ATLAS.replace("cells = 14", "cells = 900"), "cells"),
        (
            SMALL_ATLAS.replace("cell_radius = [5.0, 7.0]", "cell_radius = [7.0, 5.0]"),
            "cell_radius",
        ),
        (
            SMALL_ATLAS.replace("seed = 5", "seed = 5\nlabel = 0"),
            "label",
        ),
        (
            SMALL_ATLAS.replace("volume_rel_tol = 1e-4", "volume_rel_tol = 0.5"),
            "volume_rel_tol",
        ),
    ];
    for (text, field) in cases {
        let e = phantom::from_toml(&text, "bad").unwrap_err().to_string();
        assert!(e.contains(field), "{field}: {e}");
    }
}
