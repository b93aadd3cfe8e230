//! The generated `atlas` kind on a small case (CI-sized): deterministic generation inside
//! the ellipsoid, label-0 (background) painting under the truth contract, the sulci that
//! `Phantom::gaps()` reports, the last-painter volume decomposition against the plain
//! quadrature, every label's volume against its voxel count, and errors naming the field;
//! and the built-in atlas-like's labels, sulci and plates (atlas-large is for
//! benches/compare_scale.py only).
use glam::DVec3;
use medsurf::phantom::{self, Phantom, Shape};

const SMALL_ATLAS: &str = include_str!("data/small-atlas.toml");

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
    // The fill (its volume minus its painted-over parts) and a cell.
    for l in [1u16, 9] {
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

/// Each label's exact volume against its voxel count (1 mm voxels). Measured worst
/// relative differences per kind: the fill 0.15 %, cells (r 5-7 mm, 570-1420 voxels)
/// 1.4 %, capsules (r 1-1.5 mm) and the plate (2 mm thick) 3.4 %; the bounds are those
/// with some room (0.3 %, 2 %, 5 %) — a volume off by a shape's worth fails them.
#[test]
fn every_label_volume_matches_its_voxel_count() {
    let ph = small();
    let counts: std::collections::BTreeMap<u16, usize> =
        ph.voxelise().label_counts().into_iter().collect();
    assert_eq!(counts.len(), 18, "every label is voxelised");
    let mut worst = [0f64; 3];
    for l in ph.labels() {
        let v = ph.exact_volume(l);
        let vox = counts[&l] as f64 * ph.grid.voxel_volume();
        let rel = (vox - v) / v;
        let kind = match l {
            1 => 0,
            2..=15 => 1,
            _ => 2,
        };
        worst[kind] = worst[kind].max(rel.abs());
        eprintln!(
            "label {l}: exact {v:.1} voxels {vox:.0} ({:+.2} %)",
            100.0 * rel
        );
    }
    eprintln!(
        "worst: fill {:.2e} cells {:.2e} thin {:.2e}",
        worst[0], worst[1], worst[2]
    );
    assert!(
        worst[0] < 3e-3 && worst[1] < 2e-2 && worst[2] < 5e-2,
        "{worst:?}"
    );
}

/// The built-in atlas-like at its full size (7.1 M voxels, voxelised in about a second
/// in the test profile): 121 labels all present in the voxels, both sulcus widths,
/// and plates 2 mm (two voxels) thick: every voxel column along the axis nearest a
/// plate's normal that crosses the plate away from its rim holds floor(t) or ceil(t)
/// plate voxels, `t = 2 / |n_axis|` the crossing's length in voxels, and all plate
/// voxel centres lie in the 2 mm slab. Plates are analytic (painted last, apart from
/// everything), so their exact volume is checked against the count too.
#[test]
fn atlas_like_has_121_labels_two_sulcus_widths_and_two_voxel_plates() {
    let ph = phantom::load("atlas-like").unwrap();
    assert_eq!(ph.grid.dims, [181, 217, 181]);
    assert_eq!(ph.labels(), (1..=121).collect::<Vec<u16>>());
    let lm = ph.voxelise();
    let counts: std::collections::BTreeMap<u16, usize> = lm.label_counts().into_iter().collect();
    assert_eq!(counts.keys().copied().collect::<Vec<_>>(), ph.labels());
    let gaps = ph.gaps();
    for w in [1.0, 2.0] {
        let cells: std::collections::BTreeSet<u16> = gaps
            .iter()
            .filter(|g| g.width_mm == w)
            .map(|g| g.label)
            .collect();
        eprintln!("{} cells behind a {w} mm sulcus", cells.len());
        assert!(cells.len() >= 5, "{w} mm: {cells:?}");
    }
    let g = ph.grid;
    let d = lm.volume.as_fortran_slice();
    let [nx, ny, _] = g.dims;
    let at = |i: usize, j: usize, k: usize| d[i + nx * (j + ny * k)];
    // An axis-aligned grid: index = (world - origin) / spacing.
    assert_eq!(g.direction, glam::DMat3::IDENTITY);
    let to_index = |p: DVec3| (p - g.origin) / DVec3::from_array(g.spacing);
    for l in 118u16..=121 {
        let idx = ph.shapes.iter().position(|(x, _)| *x == l).unwrap();
        let Shape::Box { c, half, rot } = ph.shapes[idx].1 else {
            panic!("label {l} is a plate")
        };
        assert_eq!(half.z, 1.0, "label {l}: 2 mm thick");
        let (u, v, n) = (rot.x_axis, rot.y_axis, rot.z_axis);
        // Voxel centres of the plate lie in its slab.
        let (lo, hi) = ph.shapes[idx].1.aabb();
        let (i0, i1) = (to_index(lo), to_index(hi));
        let mut spread = (f64::INFINITY, f64::NEG_INFINITY);
        let mut n_vox = 0;
        for k in i0.z.floor() as usize..=i1.z.ceil() as usize {
            for j in i0.y.floor() as usize..=i1.y.ceil() as usize {
                for i in i0.x.floor() as usize..=i1.x.ceil() as usize {
                    if at(i, j, k) == l {
                        let s = n.dot(g.to_world(DVec3::new(i as f64, j as f64, k as f64)) - c);
                        spread = (spread.0.min(s), spread.1.max(s));
                        n_vox += 1;
                    }
                }
            }
        }
        assert_eq!(n_vox, counts[&l]);
        assert!(spread.0 >= -1.0 && spread.1 <= 1.0, "label {l}: {spread:?}");
        // Columns along the axis nearest the normal.
        let a = (0..3)
            .max_by(|&p, &q| n[p].abs().total_cmp(&n[q].abs()))
            .unwrap();
        let t = 2.0 / n[a].abs();
        let (b0, b1) = ((a + 1) % 3, (a + 2) % 3);
        let mut columns = 0;
        for p in i0[b0].floor() as usize..=i1[b0].ceil() as usize {
            for q in i0[b1].floor() as usize..=i1[b1].ceil() as usize {
                let mut ijk = DVec3::ZERO;
                ijk[b0] = p as f64;
                ijk[b1] = q as f64;
                // The line's crossing of the slab n·(x − c) = ±1 (1 mm voxels, axis-aligned grid).
                let o = g.to_world(ijk);
                let mut step = DVec3::ZERO;
                step[a] = 1.0;
                let e = g.to_world(ijk + step) - o;
                let s0 = (-1.0 - n.dot(o - c)) / n.dot(e);
                let s1 = (1.0 - n.dot(o - c)) / n.dot(e);
                let inner = |s: f64| {
                    let x = o + e * s - c;
                    u.dot(x).abs() < half.x - 1e-6 && v.dot(x).abs() < half.y - 1e-6
                };
                if !(inner(s0) && inner(s1)) {
                    continue;
                }
                let n_in = (0..g.dims[a])
                    .filter(|&r| {
                        let mut idx3 = [0usize; 3];
                        idx3[a] = r;
                        idx3[b0] = p;
                        idx3[b1] = q;
                        at(idx3[0], idx3[1], idx3[2]) == l
                    })
                    .count();
                assert!(
                    n_in == t.floor() as usize || n_in == t.ceil() as usize,
                    "label {l}: column ({p}, {q}) holds {n_in} voxels, crossing {t:.3}"
                );
                columns += 1;
            }
        }
        let (ex, vox) = (ph.exact_volume(l), counts[&l] as f64 * g.voxel_volume());
        eprintln!(
            "plate {l}: {columns} full columns of {t:.2} voxels, exact {ex:.1} voxels {vox:.0}"
        );
        assert!(columns > 20, "label {l}: {columns}");
        // Measured: within 2.2 % (plate 121).
        assert!(((vox - ex) / ex).abs() < 0.05, "label {l}: {vox} vs {ex}");
    }
}
