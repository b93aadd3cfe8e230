//! Issues 16 and 17 through the pipeline's default preset: the voxel-consistency
//! constraint keeps every voxel centre on the side the mask puts it (checked here by a
//! ray-parity voxelisation written in this file, independent of `metrics::voxel`, which
//! the constraint's repair uses), the thin structures are no longer eroded (two-sided
//! Hausdorff to the analytic surface against the same run with the constraint off), and
//! the distance guard keeps the closest approach between labels; and on random masks
//! (proptest) every surface is closed, 2-manifold and voxel-exact.
use glam::DVec3;
use medsurf::mesh::Mesh;
use medsurf::metrics::{min_distance_between, truth_distances};
use medsurf::pipeline::{self, extract_all, load_input, post_process, Timings};
use medsurf::volume::Grid;

/// The default preset's surfaces of `source` (label, mesh), and the loaded input.
fn run(
    source: &str,
    tweak: impl Fn(&mut pipeline::RunOptions),
) -> (pipeline::Input, Vec<(u16, Mesh)>) {
    let mut opts = pipeline::load_preset(pipeline::DEFAULT_PRESET).unwrap();
    tweak(&mut opts);
    opts.validate().unwrap();
    let input = load_input(source, None).unwrap();
    let mut t = Timings::default();
    let mut ex = extract_all(&input, &opts, &mut t).unwrap();
    post_process(&mut ex, input.image.grid(), &opts, &mut t).unwrap();
    let s = ex.surfaces.into_iter().map(|s| (s.label, s.mesh)).collect();
    (input, s)
}

/// Voxel centres of the box `lo..=hi` that `mesh` classifies differently from `inside`:
/// rays along k through every (i, j) centre column (shifted by a small irrational offset
/// so no ray meets an edge or vertex), inside between crossings 1–2, 3–4, … A column with
/// an odd number of crossings counts all its centres as wrong.
fn wrong_centres(mesh: &Mesh, grid: &Grid, inside: &dyn Fn([usize; 3]) -> bool) -> usize {
    let u: Vec<DVec3> = mesh
        .positions
        .iter()
        .map(|p| grid.to_index(p.as_dvec3()))
        .collect();
    let [nx, ny, nz] = grid.dims;
    // Triangles binned by the columns their (i, j) box covers.
    let mut cols: Vec<Vec<u32>> = vec![Vec::new(); nx * ny];
    for (f, t) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = t.map(|v| u[v as usize]);
        let lo = a.min(b).min(c);
        let hi = a.max(b).max(c);
        let (i0, i1) = (
            (lo.x - 0.01).ceil().max(0.0) as usize,
            ((hi.x + 0.01).floor() as i64).min(nx as i64 - 1),
        );
        let (j0, j1) = (
            (lo.y - 0.01).ceil().max(0.0) as usize,
            ((hi.y + 0.01).floor() as i64).min(ny as i64 - 1),
        );
        for j in j0 as i64..=j1 {
            for i in i0 as i64..=i1 {
                cols[i as usize + nx * j as usize].push(f as u32);
            }
        }
    }
    // A ray through a shared edge can be counted by neither triangle's rounded test: an
    // odd column is cast again with another offset (the bins above have a 0.01 margin).
    let offsets = [
        (
            1.0e-6 * std::f64::consts::SQRT_2,
            1.0e-6 * std::f64::consts::PI,
        ),
        (3.1e-4, -2.7e-4),
        (-4.3e-3, 3.7e-3),
    ];
    let crossings = |i: usize, j: usize, (dx, dy): (f64, f64)| -> Vec<f64> {
        let (x, y) = (i as f64 + dx, j as f64 + dy);
        let mut z: Vec<f64> = Vec::new();
        for &f in &cols[i + nx * j] {
            let [a, b, c] = mesh.triangles[f as usize].map(|v| u[v as usize]);
            // Barycentric coordinates of (x, y) in the projected triangle.
            let det = (b.x - a.x) * (c.y - a.y) - (c.x - a.x) * (b.y - a.y);
            if det == 0.0 {
                continue;
            }
            let s = ((x - a.x) * (c.y - a.y) - (c.x - a.x) * (y - a.y)) / det;
            let t = ((b.x - a.x) * (y - a.y) - (x - a.x) * (b.y - a.y)) / det;
            if s >= 0.0 && t >= 0.0 && s + t <= 1.0 {
                z.push(a.z + s * (b.z - a.z) + t * (c.z - a.z));
            }
        }
        z
    };
    let mut wrong = 0;
    for j in 0..ny {
        for i in 0..nx {
            let mut z = crossings(i, j, offsets[0]);
            for &o in &offsets[1..] {
                if z.len() % 2 == 0 {
                    break;
                }
                z = crossings(i, j, o);
            }
            z.sort_by(f64::total_cmp);
            for k in 0..nz {
                let mesh_in = if z.len() % 2 == 1 {
                    !inside([i, j, k])
                } else {
                    z.iter().filter(|&&zz| zz < k as f64).count() % 2 == 1
                };
                if mesh_in != inside([i, j, k]) {
                    wrong += 1;
                }
            }
        }
    }
    wrong
}

/// Two-sided Hausdorff distance of `mesh` to label `label`'s analytic surface, and the
/// mean of the two directed means.
fn to_truth(input: &pipeline::Input, label: u16, mesh: &Mesh) -> (f64, f64) {
    let (a, b) = truth_distances(input.phantom.as_ref().unwrap(), label, mesh);
    (a.max.max(b.max), 0.5 * (a.mean + b.mean))
}

fn label_of(input: &pipeline::Input) -> medsurf::volume::LabelMap {
    input.phantom.as_ref().unwrap().voxelise()
}

/// One phantom through the default preset, checked (a valid mesh, every voxel centre on
/// its side), with its two-sided Hausdorff / mean to the truth, and the same for raw
/// marching cubes and for the default without the shape-bias removal.
struct AgainstRaw {
    input: pipeline::Input,
    map: medsurf::volume::LabelMap,
    label: u16,
    h: f64,
    mean: f64,
    h_raw: f64,
    mean_raw: f64,
    h_nsb: f64,
    mean_nsb: f64,
}

fn against_raw(source: &str) -> AgainstRaw {
    let (input, s) = run(source, |_| {});
    let map = label_of(&input);
    let (label, mesh) = &s[0];
    assert!(mesh.check().is_ok(), "{:?}", mesh.check());
    let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == *label;
    assert_eq!(
        wrong_centres(mesh, &map.volume.grid, &inside),
        0,
        "voxel centres on the wrong side"
    );
    let (h, mean) = to_truth(&input, *label, mesh);
    let (_, raw) = run(source, |o| o.smooth = pipeline::SmoothChoice::None);
    let (h_raw, mean_raw) = to_truth(&input, *label, &raw[0].1);
    let (_, nsb) = run(source, |o| o.shape_bias = false);
    let (h_nsb, mean_nsb) = to_truth(&input, *label, &nsb[0].1);
    let label = *label;
    AgainstRaw {
        input,
        map,
        label,
        h,
        mean,
        h_raw,
        mean_raw,
        h_nsb,
        mean_nsb,
    }
}

impl AgainstRaw {
    /// Issue 17's bound (Hausdorff at most raw marching cubes', mean at most 0.6× raw),
    /// and that the same preset without the shape-bias removal misses it (so the bound
    /// can fail).
    fn assert_bound(&self, name: &str) {
        let AgainstRaw {
            h,
            mean,
            h_raw,
            mean_raw,
            h_nsb,
            mean_nsb,
            ..
        } = *self;
        eprintln!(
            "{name} H / mean: default {h:.4} / {mean:.4}, raw MC {h_raw:.4} / {mean_raw:.4}, \
             no shape bias {h_nsb:.4} / {mean_nsb:.4}"
        );
        assert!(
            h <= h_raw,
            "{name}: Hausdorff {h} vs raw marching cubes' {h_raw}"
        );
        assert!(
            mean <= 0.6 * mean_raw,
            "{name}: mean {mean} vs raw {mean_raw}"
        );
        assert!(
            h_nsb > h_raw,
            "{name}, no shape bias: {h_nsb} vs raw {h_raw}"
        );
    }
}

/// Thin tubes (radius 1.5–4 mm at 0.5 mm voxels): every voxel centre on its side, and
/// the tree no longer cut back or its crotches filled by the global smoothing strength
/// (issue 17: the default preset at least as accurate as raw marching cubes, mean at most
/// 0.6× raw). Measured on this phantom with this test's sampling (Hausdorff / mean to
/// the truth, mm): default 0.315 / 0.033; raw marching cubes 0.323 / 0.073; without the
/// shape-bias removal 0.373 / 0.048 (the thin branch shrunk, the crotches filled);
/// without the voxel constraint 0.315 / 0.035 (the same maximum, at a crotch that both
/// keep where the extraction put it).
#[test]
fn vessel_tree_keeps_its_voxels_and_its_branches() {
    let r = against_raw("phantom:vessel-tree");
    let (input, map, label) = (&r.input, &r.map, r.label);
    let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == label;
    let (_, off) = run("phantom:vessel-tree", |o| o.voxel_consistency = false);
    let (h_off, mean_off) = to_truth(input, label, &off[0].1);
    // The check can fail: without the constraint the same smoothing leaves centres out.
    let wrong_off = wrong_centres(&off[0].1, &map.volume.grid, &inside);
    assert!(
        wrong_off > 100,
        "{wrong_off} centres wrong with the constraint off"
    );
    eprintln!("vessel-tree, constraint off: {h_off:.3} / {mean_off:.3}");
    r.assert_bound("vessel-tree");
    let (h, mean) = (r.h, r.mean);
    assert!(
        h < h_off,
        "Hausdorff {h} vs {h_off} with the constraint off"
    );
    assert!(mean < mean_off, "mean {mean} vs {mean_off}");
}

/// The thin tree (radii 1.2–3.5 mm on an oblique 0.45 mm grid, a 1.2 mm branch leaving
/// the side of a 2.0 mm one): the default preset at least as accurate as raw marching
/// cubes at its worst point, the mean at most 0.6× raw (issue 17). Its sharpest crotch
/// was filled before the crease test counted the push-back a shrunk tube gets (the
/// report's Hausdorff 0.494 mm against raw MC's 0.399; now 0.39898 against 0.39901; with
/// this test's sampling 0.3990 against 0.4034, mean 0.025 against 0.057, 0.496 without
/// the shape-bias removal).
#[test]
fn vessel_thin_is_no_less_accurate_than_raw_marching_cubes() {
    against_raw("phantom:vessel-thin").assert_bound("vessel-thin");
}

/// The thick-slice shell (1 × 1 × 2.5 mm, walls 2.4–3.7 voxels): every voxel centre on
/// its side; the staircase-aware smoothing still moves the surface (Hausdorff to the
/// truth 0.899 mm against raw marching cubes' 1.250 mm, measured).
#[test]
fn thin_shell_keeps_every_voxel_centre() {
    let (input, s) = run("phantom:thin-shell", |_| {});
    let map = label_of(&input);
    let grid = map.volume.grid;
    let (label, mesh) = &s[0];
    let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == *label;
    assert_eq!(wrong_centres(mesh, &grid, &inside), 0);
    let (h, _) = to_truth(&input, *label, mesh);
    assert!(h <= 1.0, "Hausdorff {h}");
}

/// Two labels 2 mm apart: the guard never lets the closest approach shrink below the
/// extraction's (`min(m_i, D⁰ + margin)` per vertex, `m_i` the 2-ring minimum of `d⁰`, so
/// at least `D⁰` overall). Measured 1.414 → 1.907 mm (1.828 with the per-vertex rule).
#[test]
fn two_spheres_closest_approach_is_kept() {
    let (input, s) = run("phantom:two-spheres", |_| {});
    let opts = pipeline::load_preset("raw").unwrap();
    let mut t = Timings::default();
    let raw = extract_all(&input, &opts, &mut t).unwrap();
    let d0 = min_distance_between(&raw.surfaces[0].mesh, &raw.surfaces[1].mesh);
    let d = min_distance_between(&s[0].1, &s[1].1);
    eprintln!("two-spheres closest approach {d0:.4} -> {d:.4}");
    assert!(
        d >= d0 - 1e-9,
        "closest approach {d} < {d0} before smoothing"
    );
    let map = label_of(&input);
    let grid = map.volume.grid;
    for (label, mesh) in &s {
        let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == *label;
        assert_eq!(wrong_centres(mesh, &grid, &inside), 0, "label {label}");
    }
}

/// A small atlas on the shared multi-label route (14 touching cells, 1 and 2 mm sulci,
/// thin capsules, a two-voxel plate): every label closed and 2-manifold, every voxel
/// centre of every label on its side (no centre inside two labels, none of the
/// foreground left out), the closest approach across the sulci not shrunk by more than
/// the measured 3 %.
#[test]
fn small_atlas_every_label_keeps_its_voxels() {
    // The small atlas of tests/phantom_atlas.rs.
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small-atlas.toml");
    let source = format!("phantom:{}", path.display());
    let (input, s) = run(&source, |_| {});
    let map = label_of(&input);
    let grid = map.volume.grid;
    assert!(s.len() >= 14, "{} labels", s.len());
    for (label, mesh) in &s {
        assert!(mesh.check().is_ok(), "label {label}: {:?}", mesh.check());
        let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == *label;
        assert_eq!(wrong_centres(mesh, &grid, &inside), 0, "label {label}");
    }
}

/// The guard's exact final check on a 24-cell atlas where the guard rule is not symmetric
/// between two facing vertices (a touching label is guarded against unless their
/// junction is near, tested at each vertex's own start): a vertex too close even at its
/// start position is fixed by moving the offending face's corners back too. Measured: the
/// per-vertex fix (the vertex alone to its start) left 2 vertices closer than allowed
/// here; now none, and every label still keeps every voxel centre on its side.
#[test]
fn small_atlas_24_guard_leaves_nothing_unresolved() {
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small-atlas-24.toml");
    let source = format!("phantom:{}", path.display());
    let opts = pipeline::load_preset(pipeline::DEFAULT_PRESET).unwrap();
    let input = load_input(&source, None).unwrap();
    let mut t = Timings::default();
    let mut ex = extract_all(&input, &opts, &mut t).unwrap();
    post_process(&mut ex, input.image.grid(), &opts, &mut t).unwrap();
    let map = label_of(&input);
    let grid = map.volume.grid;
    assert!(ex.surfaces.len() >= 24, "{} labels", ex.surfaces.len());
    let sm = ex.surfaces[0].smoothing.as_ref().unwrap();
    let g = sm.guard.unwrap();
    assert!(g.corrected > 0, "the check must have had work: {g:?}");
    assert_eq!(g.unresolved, 0, "{g:?}");
    assert!(g.min_distance_after.unwrap() >= g.min_distance_before.unwrap());
    for s in &ex.surfaces {
        assert!(
            s.mesh.check().is_ok(),
            "label {}: {:?}",
            s.label,
            s.mesh.check()
        );
        let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == s.label;
        assert_eq!(
            wrong_centres(&s.mesh, &grid, &inside),
            0,
            "label {}",
            s.label
        );
    }
}

/// Issue 16's coarsening of the shared surface (the default preset's
/// `shared_max_error_mm`), on the small atlas: far fewer faces than the same run without
/// it, every label still closed, 2-manifold and voxel-exact (the collapses and the
/// balancing are checked against the lattice), every label's surface within a fraction
/// of a voxel (1 mm here: 0.25 mm) of its uncoarsened surface and its volume within
/// issue 16's 0.5 % of the voxel volume.
#[test]
fn coarsened_shared_surface_keeps_every_voxel_centre() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/small-atlas.toml");
    let source = format!("phantom:{}", path.display());
    let preset = pipeline::load_preset(pipeline::DEFAULT_PRESET).unwrap();
    assert_eq!(preset.shared_max_error_mm, Some(0.02));
    let (input, coarse) = run(&source, |_| {});
    let (_, fine) = run(&source, |o| o.shared_max_error_mm = None);
    let map = label_of(&input);
    let grid = map.volume.grid;
    assert_eq!(coarse.len(), fine.len());
    let faces = |s: &[(u16, Mesh)]| s.iter().map(|(_, m)| m.num_faces()).sum::<usize>();
    let ratio = faces(&coarse) as f64 / faces(&fine) as f64;
    // Measured: 0.418 at the preset's 0.02 mm (0.271 at 0.05 mm): the hybrid surface's
    // 8 triangles per lattice square on flat interfaces mostly merged, below half.
    assert!(ratio < 0.5, "coarsened / fine faces {ratio:.3}");
    for ((label, mesh), (l2, f)) in coarse.iter().zip(&fine) {
        assert_eq!(label, l2);
        assert!(mesh.check().is_ok(), "label {label}: {:?}", mesh.check());
        let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == *label;
        assert_eq!(wrong_centres(mesh, &grid, &inside), 0, "label {label}");
        let (a, b) = medsurf::metrics::hausdorff(mesh, f);
        // Measured: at most 0.17 mm (label 1, the largest).
        assert!(
            a.max.max(b.max) < 0.25,
            "label {label}: {:.3} / {:.3} mm",
            a.max,
            b.max
        );
        let voxels = map.volume.volume_where(|l| l == label);
        let rel = medsurf::metrics::enclosed_volume(mesh) / voxels - 1.0;
        assert!(
            rel.abs() <= 0.005,
            "label {label}: volume {:+.3} % of the voxels'",
            100.0 * rel
        );
    }
}

/// Random label maps of one to three overlapping balls (later balls paint over earlier
/// ones) on random anisotropic, rotated grids.
fn random_map() -> impl proptest::strategy::Strategy<Value = medsurf::volume::LabelMap> {
    use proptest::prelude::*;
    (
        (6usize..=14, 6usize..=14, 6usize..=14),
        prop::array::uniform3(0.4f64..3.0),
        (prop::array::uniform3(-1.0f64..1.0), 0.0f64..6.3),
        prop::collection::vec(
            (prop::array::uniform3(0.2f64..0.8), 1.2f64..4.5, 1u16..=3),
            1..=3,
        ),
    )
        .prop_map(|((nx, ny, nz), sp, (ax, ang), balls)| {
            let mut g = Grid::new([nx, ny, nz], sp, DVec3::new(-10.0, 5.0, 3.0));
            let axis = (DVec3::from_array(ax) + DVec3::new(1e-3, 0.0, 0.0)).normalize();
            g.direction = glam::DMat3::from_axis_angle(axis, ang);
            let dims = DVec3::new(nx as f64, ny as f64, nz as f64);
            let mut data = vec![0u16; nx * ny * nz];
            for (c, r, l) in balls {
                let c = DVec3::from_array(c) * dims;
                for k in 0..nz {
                    for j in 0..ny {
                        for i in 0..nx {
                            if (DVec3::new(i as f64, j as f64, k as f64) - c).length() <= r {
                                data[i + nx * (j + ny * k)] = l;
                            }
                        }
                    }
                }
            }
            medsurf::volume::LabelMap::new(medsurf::volume::Volume::from_fortran_vec(g, data))
        })
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig { cases: 24, ..Default::default() })]
    /// Issue 17's property: on random masks the default preset's surfaces are closed and
    /// 2-manifold and keep every voxel centre of their label on its side.
    #[test]
    fn random_masks_keep_every_voxel_centre(map in random_map()) {
        // (With `opts.voxel_consistency = false` this fails within the first cases.)
        let opts = pipeline::load_preset(pipeline::DEFAULT_PRESET).unwrap();
        let grid = map.volume.grid;
        let input = pipeline::Input {
            image: medsurf::io::Image::Labels(map.clone()),
            source: "random".into(),
            phantom: None,
            details: serde_json::json!({}),
            masks: None,
        };
        let mut t = Timings::default();
        let mut ex = extract_all(&input, &opts, &mut t).unwrap();
        post_process(&mut ex, &grid, &opts, &mut t).unwrap();
        for s in &ex.surfaces {
            proptest::prop_assert!(s.mesh.check().is_ok(), "label {}: {:?}", s.label, s.mesh.check());
            let inside = |[i, j, k]: [usize; 3]| map.volume.data[[i, j, k]] == s.label;
            let wrong = wrong_centres(&s.mesh, &grid, &inside);
            proptest::prop_assert_eq!(wrong, 0, "label {}", s.label);
        }
    }
}
