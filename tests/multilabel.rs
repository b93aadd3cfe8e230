//! Multi-label separating surface (Nielson & Franke 1997): every label's surface is closed,
//! 2-manifold and outward-oriented for any label pattern; its volume is exactly the voxel
//! volume; interfaces are shared (same vertex ids, opposite orientation); distance to the
//! analytic truth within the bound derived in `docs/multilabel.md`.

use glam::{DMat3, DVec3};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::extract::multilabel::{separating_surface, MultilabelOptions};
use medsurf::metrics;
use medsurf::phantom;
use medsurf::shared_surface::SharedSurface;
use medsurf::volume::{Grid, LabelMap, Volume};
use proptest::prelude::*;
use std::collections::{BTreeSet, HashMap};

fn next_ulp(x: f32) -> f64 {
    (f32::from_bits(x.to_bits() + 1) - x) as f64
}

/// First-order bound on the volume change caused by storing positions as f32: each
/// coordinate moves by at most half an ulp of the largest coordinate, so the volume moves
/// by at most `sqrt(3) · ulp / 2 · area`.
fn f32_volume_bound(m: &medsurf::mesh::Mesh) -> f64 {
    let maxc = m
        .positions
        .iter()
        .fold(0.0f32, |a, p| a.max(p.abs().max_element()));
    3f64.sqrt() * 0.5 * next_ulp(maxc) * metrics::area(m)
}

/// Voxel counts per label (after mapping unlisted labels to 0).
fn counts(map: &LabelMap) -> HashMap<u16, usize> {
    map.label_counts().into_iter().collect()
}

/// Checks every claim of the contract on one extraction; returns the per-label meshes.
fn check_contract(map: &LabelMap, s: &SharedSurface) -> Result<(), TestCaseError> {
    let vv = map.volume.grid.voxel_volume();
    let c = counts(map);
    let labels: Vec<u16> = c
        .keys()
        .copied()
        .collect::<BTreeSet<_>>()
        .into_iter()
        .collect();
    prop_assert_eq!(s.labels(), labels.clone());
    // Canonical face labels, every vertex used.
    let mut used = vec![false; s.num_vertices()];
    for (t, l) in s.triangles.iter().zip(&s.face_labels) {
        prop_assert!(l[0] > l[1], "face labels {:?} not canonical", l);
        for &v in t {
            used[v as usize] = true;
        }
    }
    prop_assert!(used.iter().all(|&u| u), "unreferenced shared vertex");
    // Per label: closed, 2-manifold, consistently oriented, exact volume.
    let mut faces_of: HashMap<(u16, u16), BTreeSet<[u32; 3]>> = HashMap::new();
    let mut verts_of: HashMap<u16, BTreeSet<u32>> = HashMap::new();
    for &l in &labels {
        let (m, back) = s.label_mesh(l);
        let t = metrics::topology(&m);
        prop_assert!(t.closed() && t.manifold(), "label {}: {:?}", l, t);
        let v = metrics::enclosed_volume(&m);
        let want = c[&l] as f64 * vv;
        let tol = (1e-9 * want).max(f32_volume_bound(&m));
        prop_assert!(
            (v - want).abs() <= tol,
            "label {}: volume {} vs {} voxels × {} = {} (tol {})",
            l,
            v,
            c[&l],
            vv,
            want,
            tol
        );
        let nb = match m.cell_data.iter().find(|(n, _)| n == "neighbour_label") {
            Some((_, medsurf::mesh::Attribute::I32(x))) => x.clone(),
            _ => return Err(TestCaseError::fail("no neighbour_label")),
        };
        for (f, tri) in m.triangles.iter().enumerate() {
            let g = tri.map(|v| back[v as usize]);
            // Rotate so the smallest id is first (a cyclic order, orientation kept).
            let r = (0..3).min_by_key(|&i| g[i]).unwrap();
            let g = [g[r], g[(r + 1) % 3], g[(r + 2) % 3]];
            faces_of.entry((l, nb[f] as u16)).or_default().insert(g);
        }
        verts_of.insert(l, back.into_iter().collect());
    }
    // Faces of a facing b are exactly the faces of b facing a, reversed, same vertex ids;
    // every vertex of an a|b interface is a vertex of both label surfaces (no gap).
    for (&(a, b), fa) in &faces_of {
        if b == 0 {
            continue;
        }
        let fb = &faces_of[&(b, a)];
        let rev: BTreeSet<[u32; 3]> = fb.iter().map(|g| [g[0], g[2], g[1]]).collect();
        prop_assert_eq!(fa, &rev, "interface {}|{} differs between the labels", a, b);
        for g in fa {
            for v in g {
                prop_assert!(verts_of[&a].contains(v) && verts_of[&b].contains(v));
            }
        }
    }
    Ok(())
}

fn rotation(axis: DVec3, angle: f64) -> DMat3 {
    DMat3::from_axis_angle(axis.normalize(), angle)
}

/// Random small label maps on random anisotropic, rotated (sometimes left-handed) grids.
fn label_map() -> impl Strategy<Value = LabelMap> {
    (
        (1usize..=8, 1usize..=8, 1usize..=8),
        2u16..=5,
        prop::array::uniform3(0.3f64..3.0),
        (
            prop::array::uniform3(-1.0f64..1.0),
            0.0f64..6.3,
            any::<bool>(),
        ),
        prop::array::uniform3(-150.0f64..150.0),
        any::<u64>(),
        0.0f64..1.0,
    )
        .prop_map(|((nx, ny, nz), nl, sp, (ax, ang, lh), o, seed, bg)| {
            let mut g = Grid::new([nx, ny, nz], sp, DVec3::from_array(o));
            let axis = DVec3::from_array(ax) + DVec3::new(1e-3, 0.0, 0.0);
            g.direction = rotation(axis, ang);
            if lh {
                g.direction.z_axis = -g.direction.z_axis;
            }
            // A cheap deterministic generator: background with probability `bg`, else one
            // of the labels; labels are scattered over 1..=nl*3 to test sparse values.
            let mut x = seed | 1;
            let data = (0..nx * ny * nz)
                .map(|_| {
                    x ^= x << 13;
                    x ^= x >> 7;
                    x ^= x << 17;
                    let u = (x >> 11) as f64 / (1u64 << 53) as f64;
                    if u < bg * 0.6 {
                        0
                    } else {
                        1 + 3 * ((x % nl as u64) as u16)
                    }
                })
                .collect();
            LabelMap::new(Volume::from_fortran_vec(g, data))
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 400, ..ProptestConfig::default() })]

    #[test]
    fn every_label_closed_manifold_exact_volume_shared(map in label_map()) {
        let s = separating_surface(&map, &[], &MultilabelOptions::default());
        check_contract(&map, &s)?;
    }

    /// Only listed labels are extracted; the others become background.
    #[test]
    fn unlisted_labels_are_background(map in label_map()) {
        let s = separating_surface(&map, &[1, 7], &MultilabelOptions::default());
        let mut m = map.clone();
        for v in m.volume.data.iter_mut() {
            if *v != 1 && *v != 7 {
                *v = 0;
            }
        }
        check_contract(&m, &s)?;
        prop_assert_eq!(s, separating_surface(&m, &[], &MultilabelOptions::default()));
    }
}

fn in_pool<T: Send>(n: usize, f: impl FnOnce() -> T + Send) -> T {
    rayon::ThreadPoolBuilder::new()
        .num_threads(n)
        .build()
        .unwrap()
        .install(f)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 50, ..ProptestConfig::default() })]

    #[test]
    fn thread_count_does_not_change_output(map in label_map()) {
        let a = in_pool(1, || separating_surface(&map, &[], &MultilabelOptions::default()));
        let b = in_pool(3, || separating_surface(&map, &[], &MultilabelOptions::default()));
        prop_assert_eq!(a, b);
    }
}

/// The cell of one voxel is its barycentric dual cell: volume exactly 1 voxel, and the
/// vertices are distinct (no duplicated shared vertex).
#[test]
fn single_voxel_cell_is_one_voxel_and_a_sphere() {
    let g = Grid::new([3, 3, 3], [1.0; 3], DVec3::ZERO);
    let mut data = vec![0u16; 27];
    data[13] = 5;
    let map = LabelMap::new(Volume::from_fortran_vec(g, data));
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    let (m, _) = s.label_mesh(5);
    let t = metrics::topology(&m);
    assert!(t.closed() && t.manifold() && t.euler == 2, "{t:?}");
    assert!((metrics::enclosed_volume(&m) - 1.0).abs() < 1e-6);
    // In the Freudenthal triangulation a lattice point has 14 edges (7 directions, both
    // ways), 24 tetrahedra and 36 faces (3 per tetrahedron at the point, each shared by
    // 2): one vertex each; 2 triangles per (cut edge, tetrahedron), 3 cut edges per
    // tetrahedron.
    assert_eq!(m.num_vertices(), 14 + 36 + 24);
    assert_eq!(m.num_faces(), 24 * 3 * 2);
    let mut pos: Vec<[u32; 3]> = s
        .positions
        .iter()
        .map(|p| p.to_array().map(f32::to_bits))
        .collect();
    pos.sort();
    pos.dedup();
    assert_eq!(pos.len(), s.num_vertices(), "duplicated vertex positions");
}

/// Three labels meeting along a line (and four at a point): junction vertices exist and
/// every label is still closed and 2-manifold.
#[test]
fn triple_lines_are_junctions() {
    let g = Grid::new([4, 4, 4], [1.0; 3], DVec3::ZERO);
    let mut data = vec![0u16; 64];
    for k in 0..4 {
        for j in 0..4 {
            for i in 0..4 {
                data[i + 4 * (j + 4 * k)] = match (i < 2, j < 2, k < 2) {
                    (true, true, _) => 1,
                    (false, true, _) => 2,
                    (_, false, true) => 3,
                    _ => 4,
                };
            }
        }
    }
    let map = LabelMap::new(Volume::from_fortran_vec(g, data));
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    let j = s.junction_vertices();
    assert!(j.iter().any(|&b| b));
    assert!(j.iter().any(|&b| !b));
    let m = s.interface_mesh();
    assert!(metrics::topology(&m).nonmanifold_edges > 0);
    let p = s.patches();
    let pairs: Vec<[u16; 2]> = p.iter().map(|x| x.0).collect();
    for pair in [
        [2, 1],
        [3, 1],
        [3, 2],
        [4, 3],
        [4, 1],
        [4, 2],
        [1, 0],
        [4, 0],
    ] {
        assert!(pairs.contains(&pair), "{pair:?} missing in {pairs:?}");
    }
    assert_eq!(p.iter().map(|x| x.1.len()).sum::<usize>(), s.num_faces());
}

/// The bound on mesh → truth distance: a point x on the sub-face of lattice edge (v_a, v_b)
/// is within max(|x − v_a|, |x − v_b|) of the true boundary, because the boundary crosses
/// the segment v_a v_b (v_a's centre is in label a, v_b's is not). The function is convex,
/// so its maximum over a sub-face is at a corner; this is the maximum over all sub-faces of
/// the Kuhn cube with the grid's linear map (computed here independently of the extractor).
fn sub_face_bound(grid: &Grid) -> f64 {
    let lin = grid.linear();
    let c = |b: u8| DVec3::new((b & 1) as f64, ((b >> 1) & 1) as f64, ((b >> 2) & 1) as f64);
    let mut best: f64 = 0.0;
    for p in [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ] {
        let t = [0u8, 1 << p[0], (1 << p[0]) | (1 << p[1]), 7];
        let ct = t.iter().map(|&b| c(b)).sum::<DVec3>() / 4.0;
        for i in 0..4 {
            for j in i + 1..4 {
                let (a, b) = (c(t[i]), c(t[j]));
                let me = (a + b) / 2.0;
                for k in (0..4).filter(|&k| k != i && k != j) {
                    let cf = (0..4).filter(|&m| m != k).map(|m| c(t[m])).sum::<DVec3>() / 3.0;
                    for x in [me, cf, ct] {
                        best = best
                            .max((lin * (x - a)).length())
                            .max((lin * (x - b)).length());
                    }
                }
            }
        }
    }
    best
}

#[test]
fn three_labels_phantom_against_truth() {
    let ph = phantom::load("three-labels").unwrap();
    let map = ph.voxelise();
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    check_contract(&map, &s).unwrap();
    let bound = sub_face_bound(&ph.grid);
    let vv = ph.grid.voxel_volume();
    let c = counts(&map);
    let min_sp = ph
        .grid
        .spacing
        .iter()
        .cloned()
        .fold(f64::INFINITY, f64::min);
    let mut mc_faces = 0;
    for label in ph.labels() {
        let (m, _) = s.label_mesh(label);
        let t = metrics::topology(&m);
        assert!(
            t.closed() && t.manifold() && t.euler == 2,
            "#{label}: {t:?}"
        );
        // The boxes' faces lie midway between voxel centres, so the voxel count is the
        // exact volume: the surface volume equals the analytic one to f32 rounding.
        let v = metrics::enclosed_volume(&m);
        let exact = ph.exact_volume(label);
        assert!((c[&label] as f64 * vv - exact).abs() < 1e-9 * exact);
        assert!(
            (v - exact).abs() <= f32_volume_bound(&m),
            "#{label}: {v} vs {exact}"
        );
        let sdf = |p: DVec3| ph.sdf(label, p);
        let m2t = metrics::distance_to_sdf(&m, &sdf);
        let t2m = metrics::distance_points_to_mesh(&ph.surface_samples(label, 0.5 * min_sp), &m);
        let mc = marching_cubes(&map.mask_of(label), &McOptions::default());
        mc_faces += mc.num_faces();
        let mc_m2t = metrics::distance_to_sdf(&mc, &sdf);
        let mc_t2m =
            metrics::distance_points_to_mesh(&ph.surface_samples(label, 0.5 * min_sp), &mc);
        eprintln!(
            "three-labels#{label}: separating: {} faces, mesh→truth mean {:.3} max {:.3}, truth→mesh max {:.3} (bound {bound:.3}); MC: {} faces, volume {:+.3e}, mesh→truth mean {:.3} max {:.3}, truth→mesh max {:.3}",
            m.num_faces(), m2t.mean, m2t.max, t2m.max, mc.num_faces(),
            (metrics::enclosed_volume(&mc) - exact) / exact, mc_m2t.mean, mc_m2t.max, mc_t2m.max
        );
        assert!(
            m2t.max <= bound,
            "#{label}: mesh→truth {} > {bound}",
            m2t.max
        );
        // Truth → mesh: every boundary point of a box is within a tetrahedron whose corners
        // are split by the box, and the surface crosses that tetrahedron; its diameter is
        // the cube diagonal.
        let diag = (ph.grid.linear() * DVec3::ONE).length();
        assert!(t2m.max <= diag, "#{label}: truth→mesh {} > {diag}", t2m.max);
    }
    eprintln!(
        "three-labels: shared faces {} vs MC faces (sum over labels) {mc_faces}",
        s.num_faces()
    );
}

/// A mesh of the faces of `m` whose three vertices all satisfy `keep`.
fn faces_where(m: &medsurf::mesh::Mesh, keep: impl Fn(DVec3) -> bool) -> medsurf::mesh::Mesh {
    let ok: Vec<bool> = m.positions.iter().map(|p| keep(p.as_dvec3())).collect();
    let mut out = medsurf::mesh::Mesh {
        positions: m.positions.clone(),
        triangles: m
            .triangles
            .iter()
            .filter(|t| t.iter().all(|&v| ok[v as usize]))
            .copied()
            .collect(),
        ..Default::default()
    };
    out.remove_unused_vertices();
    out
}

/// blobs-256: four labels of overlapping random spheres/ellipsoids (painting order), many
/// touching interfaces and triple lines. Every label closed, 2-manifold, exact voxel
/// volume; distance to the truth measured where the label's own SDF is the truth (faces
/// whose vertices are farther than the bound from every other label's shapes, so within
/// the bound the painted region is the label's own union), on every 16th face (the SDF of
/// 300 shapes is slow to evaluate at millions of points), for this surface and for
/// marching cubes on the label's mask.
#[test]
#[ignore = "slow: about 5 min on the shared 2-core machine (12.7 M faces, exact quadrature volumes and SDFs of 300 shapes); run with --ignored before changing the extractor"]
fn blobs_256_phantom() {
    let ph = phantom::load("blobs-256").unwrap();
    let map = ph.voxelise();
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    let bound = sub_face_bound(&ph.grid);
    let vv = ph.grid.voxel_volume();
    let c = counts(&map);
    let labels = ph.labels();
    assert_eq!(s.labels(), labels);
    let junctions = s.junction_vertices().iter().filter(|&&b| b).count();
    assert!(junctions > 0, "blobs have triple lines");
    let mut mc_faces = 0;
    let mut sum_v = 0.0;
    let every_16th = |m: &medsurf::mesh::Mesh| {
        let mut out = m.clone();
        out.cell_data.clear();
        out.triangles = m.triangles.iter().step_by(16).copied().collect();
        out.remove_unused_vertices();
        out
    };
    for &label in &labels {
        let (m, back) = s.label_mesh(label);
        let t = metrics::topology(&m);
        assert!(t.closed() && t.manifold(), "#{label}: {t:?}");
        let v = metrics::enclosed_volume(&m);
        let want = c[&label] as f64 * vv;
        assert!(
            (v - want).abs() <= f32_volume_bound(&m),
            "#{label}: {v} vs {want}"
        );
        let exact = ph.exact_volume(label);
        sum_v += v;
        let others: Vec<u16> = labels.iter().copied().filter(|&l| l != label).collect();
        let far = |p: DVec3| others.iter().all(|&o| ph.sdf(o, p) > bound);
        let sdf = |p: DVec3| ph.sdf(label, p);
        let sub = faces_where(&every_16th(&m), far);
        let m2t = metrics::distance_to_sdf(&sub, &sdf);
        let mc = marching_cubes(&map.mask_of(label), &McOptions::default());
        mc_faces += mc.num_faces();
        let mc_sub = faces_where(&every_16th(&mc), far);
        let mc_m2t = metrics::distance_to_sdf(&mc_sub, &sdf);
        eprintln!(
            "blobs-256#{label}: {} faces ({} vertices), volume {:+.3e} vs exact (MC {:+.3e}); {} faces measured: mesh→truth mean {:.3} p95 {:.3} max {:.3} (bound {bound:.3}); MC {} faces ({} measured): mean {:.3} p95 {:.3} max {:.3}",
            m.num_faces(), back.len(), (v - exact) / exact,
            (metrics::enclosed_volume(&mc) - exact) / exact,
            sub.num_faces(), m2t.mean, m2t.p95, m2t.max,
            mc.num_faces(), mc_sub.num_faces(), mc_m2t.mean, mc_m2t.p95, mc_m2t.max
        );
        assert!(
            sub.num_faces() > m.num_faces() / 64,
            "#{label}: too few faces measured"
        );
        assert!(
            m2t.max <= bound,
            "#{label}: mesh→truth {} > {bound}",
            m2t.max
        );
        // Volume vs the analytic truth: the voxel count's error (centre sampling), measured
        // below 0.2 % for these blobs (radii 4–14 voxels); MC on the same masks shrinks more.
        assert!(
            ((v - exact) / exact).abs() < 2e-3,
            "#{label}: {v} vs exact {exact}"
        );
    }
    let total: usize = c.values().sum();
    assert!((sum_v - total as f64 * vv).abs() <= 1e-6 * total as f64 * vv);
    eprintln!(
        "blobs-256: separating surface {} faces, {} vertices, {junctions} junction vertices; MC faces (sum over labels) {mc_faces}, ratio {:.1}",
        s.num_faces(),
        s.num_vertices(),
        s.num_faces() as f64 / mc_faces as f64
    );
}

/// Many labels: 60 random Voronoi cells (nearest of 60 seeds, some cells left as
/// background) in a 40³ anisotropic oblique grid: quadruple points everywhere.
#[test]
fn voronoi_many_labels() {
    let n = 40;
    let mut g = Grid::new([n, n, n], [0.7, 0.9, 1.6], DVec3::new(-20.0, 5.0, 100.0));
    g.direction = rotation(DVec3::new(1.0, 2.0, 0.5), 0.7);
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let mut rnd = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    let seeds: Vec<(DVec3, u16)> = (0..66)
        .map(|s| {
            let p = DVec3::new(rnd(), rnd(), rnd()) * n as f64;
            (p, if s < 60 { s as u16 + 1 } else { 0 })
        })
        .collect();
    let mut data = vec![0u16; n * n * n];
    for k in 0..n {
        for j in 0..n {
            for i in 0..n {
                let p = DVec3::new(i as f64, j as f64, k as f64);
                let best = seeds
                    .iter()
                    .min_by(|a, b| (a.0 - p).length().total_cmp(&(b.0 - p).length()))
                    .unwrap();
                data[i + n * (j + n * k)] = best.1;
            }
        }
    }
    let map = LabelMap::new(Volume::from_fortran_vec(g, data));
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    assert!(s.labels().len() >= 50, "{} labels", s.labels().len());
    check_contract(&map, &s).unwrap();
    let j = s.junction_vertices().iter().filter(|&&b| b).count();
    eprintln!(
        "voronoi: {} labels, {} faces, {} vertices, {j} junction vertices, {} interface patches",
        s.labels().len(),
        s.num_faces(),
        s.num_vertices(),
        s.patches().len()
    );
}

/// Timing against marching cubes on the same labels (not an assertion; the machine is
/// shared). Run: `cargo test --release --test multilabel -- --ignored --nocapture`.
#[test]
#[ignore = "timing: prints seconds and triangle counts, asserts nothing"]
fn blobs_256_timing() {
    let ph = phantom::load("blobs-256").unwrap();
    let map = ph.voxelise();
    for _ in 0..2 {
        let t0 = std::time::Instant::now();
        let s = separating_surface(&map, &[], &MultilabelOptions::default());
        let t_sep = t0.elapsed().as_secs_f64();
        let t0 = std::time::Instant::now();
        let mut mc_faces = 0;
        for l in ph.labels() {
            mc_faces += marching_cubes(&map.mask_of(l), &McOptions::default()).num_faces();
        }
        let t_mc = t0.elapsed().as_secs_f64();
        eprintln!(
            "blobs-256 ({} threads): separating surface {t_sep:.2} s, {} faces, {} vertices; MC (4 masks) {t_mc:.2} s, {mc_faces} faces",
            rayon::current_num_threads(),
            s.num_faces(),
            s.num_vertices()
        );
    }
}
