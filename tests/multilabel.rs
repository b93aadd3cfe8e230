//! Multi-label separating surface (Nielson & Franke 1997 and the hybrid with marching
//! tetrahedra): every label's surface is closed, 2-manifold and outward-oriented for any
//! label pattern; its volume is exactly the voxel volume (dual cells) or within the cut
//! tetrahedra's volume of it (hybrid); interfaces are shared (same vertex ids, opposite
//! orientation); flat interfaces are planar (hybrid); distance to the analytic truth within
//! the bound derived in `docs/multilabel.md`.

use glam::{DMat3, DVec3};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::extract::multilabel::{separating_surface, MultilabelMethod, MultilabelOptions};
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

fn opts(method: MultilabelMethod) -> MultilabelOptions {
    MultilabelOptions { method }
}

/// The 6 Kuhn tetrahedra of the unit cube as corner codes (bit 0 = +x, 1 = +y, 2 = +z).
fn kuhn_tets() -> Vec<[u8; 4]> {
    [
        [0, 1, 2],
        [0, 2, 1],
        [1, 0, 2],
        [1, 2, 0],
        [2, 0, 1],
        [2, 1, 0],
    ]
    .iter()
    .map(|p| [0u8, 1 << p[0], (1 << p[0]) | (1 << p[1]), 7])
    .collect()
}

/// Per label, the number of lattice tetrahedra (padded lattice, background outside) with
/// some but not all corners in the label: the hybrid and dual-cell regions of a label
/// differ only inside these, each of volume 1/6 voxel.
fn cut_tets(map: &LabelMap) -> HashMap<u16, usize> {
    let [nx, ny, nz] = map.volume.grid.dims;
    let d = map.volume.as_fortran_slice();
    let at = |i: isize, j: isize, k: isize| -> u16 {
        if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
            0
        } else {
            d[i as usize + nx * (j as usize + ny * k as usize)]
        }
    };
    let tets = kuhn_tets();
    let mut out: HashMap<u16, usize> = HashMap::new();
    for k in -1..nz as isize {
        for j in -1..ny as isize {
            for i in -1..nx as isize {
                let l: [u16; 8] = std::array::from_fn(|c| {
                    at(
                        i + (c & 1) as isize,
                        j + ((c >> 1) & 1) as isize,
                        k + (c >> 2) as isize,
                    )
                });
                if l.iter().all(|&v| v == l[0]) {
                    continue;
                }
                for t in &tets {
                    let lab = t.map(|c| l[c as usize]);
                    let mut seen: Vec<u16> = lab.to_vec();
                    seen.sort();
                    seen.dedup();
                    for v in seen {
                        *out.entry(v).or_default() += 1;
                    }
                }
            }
        }
    }
    out
}

/// Checks every claim of the contract on one extraction; returns the per-label meshes.
fn check_contract(
    map: &LabelMap,
    s: &SharedSurface,
    method: MultilabelMethod,
) -> Result<(), TestCaseError> {
    let vv = map.volume.grid.voxel_volume();
    let c = counts(map);
    let cut = cut_tets(map);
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
    // Per label: closed, 2-manifold, consistently oriented, volume exact (dual cells) or
    // within the volume of the label's cut tetrahedra of it (hybrid).
    let mut faces_of: HashMap<(u16, u16), BTreeSet<[u32; 3]>> = HashMap::new();
    let mut verts_of: HashMap<u16, BTreeSet<u32>> = HashMap::new();
    for &l in &labels {
        let (m, back) = s.label_mesh(l);
        let t = metrics::topology(&m);
        prop_assert!(t.closed() && t.manifold(), "label {}: {:?}", l, t);
        let v = metrics::enclosed_volume(&m);
        let want = c[&l] as f64 * vv;
        let mut tol = (1e-9 * want).max(f32_volume_bound(&m));
        if method == MultilabelMethod::Hybrid {
            tol += cut[&l] as f64 * vv / 6.0;
        }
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
        let Some(nb) = m.cell_attribute("neighbour_label").and_then(|a| a.as_i32()) else {
            return Err(TestCaseError::fail("no neighbour_label"));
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
    fn every_label_closed_manifold_volume_shared(map in label_map()) {
        for method in [MultilabelMethod::Hybrid, MultilabelMethod::DualCells] {
            let s = separating_surface(&map, &[], &opts(method));
            check_contract(&map, &s, method)?;
        }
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
        check_contract(&m, &s, MultilabelMethod::Hybrid)?;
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

/// One voxel. Dual cells: its barycentric dual cell, volume exactly 1 voxel. Hybrid: every
/// one of its 24 tetrahedra is split 1–3, one midpoint triangle each: a closed polyhedron
/// on the 14 edge midpoints enclosing 24 × (1/6)(1/2)³ = 1/2 voxel. Vertices distinct.
#[test]
fn single_voxel_cell() {
    let g = Grid::new([3, 3, 3], [1.0; 3], DVec3::ZERO);
    let mut data = vec![0u16; 27];
    data[13] = 5;
    let map = LabelMap::new(Volume::from_fortran_vec(g, data));
    // In the Freudenthal triangulation a lattice point has 14 edges (7 directions, both
    // ways), 24 tetrahedra and 36 faces (3 per tetrahedron at the point, each shared by
    // 2): one vertex each; dual cells: 2 triangles per (cut edge, tetrahedron), 3 cut edges
    // per tetrahedron.
    for (method, nv, nf, vol) in [
        (MultilabelMethod::DualCells, 14 + 36 + 24, 24 * 3 * 2, 1.0),
        (MultilabelMethod::Hybrid, 14, 24, 0.5),
    ] {
        let s = separating_surface(&map, &[], &opts(method));
        let (m, _) = s.label_mesh(5);
        let t = metrics::topology(&m);
        assert!(
            t.closed() && t.manifold() && t.euler == 2,
            "{method:?}: {t:?}"
        );
        assert!(
            (metrics::enclosed_volume(&m) - vol).abs() < 1e-6,
            "{method:?}"
        );
        assert_eq!(m.num_vertices(), nv, "{method:?}");
        assert_eq!(m.num_faces(), nf, "{method:?}");
        let mut pos: Vec<[u32; 3]> = s
            .positions
            .iter()
            .map(|p| p.to_array().map(f32::to_bits))
            .collect();
        pos.sort();
        pos.dedup();
        assert_eq!(pos.len(), s.num_vertices(), "duplicated vertex positions");
    }
}

/// Two labels split by the lattice plane i = 2.5 (a voxel-face plane): away from the
/// volume border (where background makes triple lines) the interface is exactly planar
/// with the hybrid, 8 triangles per lattice square; dual cells are corrugated.
#[test]
fn flat_interface_is_planar() {
    let (nx, ny, nz) = (6usize, 7, 5);
    let mut data = vec![0u16; nx * ny * nz];
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                data[i + nx * (j + ny * k)] = if i < 3 { 1 } else { 2 };
            }
        }
    }
    let mut rot = Grid::new([nx, ny, nz], [0.7, 1.1, 1.9], DVec3::new(3.0, -2.0, 5.0));
    rot.direction = rotation(DVec3::new(0.3, 1.0, -0.4), 0.9);
    for g in [Grid::new([nx, ny, nz], [1.0; 3], DVec3::ZERO), rot] {
        let map = LabelMap::new(Volume::from_fortran_vec(g, data.clone()));
        let p0 = g.to_world(DVec3::new(2.5, 0.0, 0.0));
        let n = (g.to_world(DVec3::new(2.5, 1.0, 0.0)) - p0)
            .cross(g.to_world(DVec3::new(2.5, 0.0, 1.0)) - p0)
            .normalize();
        let dist = |p: glam::Vec3| (p.as_dvec3() - p0).dot(n).abs();
        // Faces inside the volume's y and z range (beyond it, background makes triple
        // lines with cone vertices off the plane).
        let w2i = g.world_to_index();
        let interior = |p: glam::Vec3| {
            let x = w2i.transform_point3(p.as_dvec3());
            let e = 1e-3;
            x.y >= -e && x.y <= (ny - 1) as f64 + e && x.z >= -e && x.z <= (nz - 1) as f64 + e
        };
        let maxc = (0..8)
            .map(|c| {
                let q = DVec3::new((c & 1) as f64, ((c >> 1) & 1) as f64, (c >> 2) as f64);
                g.to_world(q * DVec3::new(nx as f64, ny as f64, nz as f64))
                    .abs()
                    .max_element()
            })
            .fold(0.0, f64::max);
        let tol = 1e-6f64.max(4.0 * next_ulp(maxc as f32));
        for (method, planar) in [
            (MultilabelMethod::Hybrid, true),
            (MultilabelMethod::DualCells, false),
        ] {
            let s = separating_surface(&map, &[], &opts(method));
            let mut worst: f64 = 0.0;
            let mut faces = 0;
            for (t, l) in s.triangles.iter().zip(&s.face_labels) {
                if *l != [2, 1] || !t.iter().all(|&v| interior(s.positions[v as usize])) {
                    continue;
                }
                faces += 1;
                for &v in t {
                    worst = worst.max(dist(s.positions[v as usize]));
                }
            }
            assert!(faces > 0);
            eprintln!(
                "flat interface {method:?}: {faces} interior faces, max off-plane {worst:.2e}"
            );
            if planar {
                assert!(worst <= tol, "{method:?}: {worst} > {tol}");
                // (ny - 1) × (nz - 1) lattice squares in the plane, each cut by its cube's 6
                // tetrahedra: 4 split 1–3 (1 triangle), 2 split 2–2 (2 triangles).
                assert_eq!(faces, 8 * (ny - 1) * (nz - 1), "{method:?}");
            } else {
                let min_sp = g.spacing.iter().cloned().fold(f64::INFINITY, f64::min);
                assert!(worst > 0.1 * min_sp, "{method:?}: dual cells are flat?");
            }
        }
    }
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

/// The bound on mesh → truth distance: a point x on a triangle whose plane passes through
/// the midpoint of a lattice edge (v_a, v_b) with v_a in the label and v_b not is within
/// max(|x − v_a|, |x − v_b|) of the true boundary, because the boundary crosses the segment
/// v_a v_b. The function is convex, so over a convex piece its maximum is at a corner;
/// several such edges may serve a triangle, and each piece of a subdivided triangle may use
/// the edge best for it. This is the maximum over
/// every triangle either method can emit in the Kuhn cube (dual-cell sub-faces
/// `(m_e, c_f, c_t)`, face-segment cones `(m_op1, m_op2, c_t)`, marching-tetrahedra
/// triangles of 1–3 and 2–2 splits), with the grid's linear map,
/// computed here independently of the extractor.
fn sub_face_bound(grid: &Grid) -> f64 {
    let lin = grid.linear();
    let c = |b: u8| DVec3::new((b & 1) as f64, ((b >> 1) & 1) as f64, ((b >> 2) & 1) as f64);
    // Over a convex piece, the best single edge; over a triangle, the worst of its pieces
    // after 4 levels of midpoint subdivision (each point lies in some piece).
    let piece_bound = |xs: &[DVec3; 3], edges: &[(DVec3, DVec3)]| -> f64 {
        edges
            .iter()
            .map(|&(a, b)| {
                xs.iter()
                    .map(|&x| (lin * (x - a)).length().max((lin * (x - b)).length()))
                    .fold(0.0, f64::max)
            })
            .fold(f64::INFINITY, f64::min)
    };
    let tri_bound = |xs: &[DVec3], edges: &[(DVec3, DVec3)]| -> f64 {
        let mut pieces = vec![[xs[0], xs[1], xs[2]]];
        for _ in 0..4 {
            pieces = pieces
                .iter()
                .flat_map(|&[a, b, c]| {
                    let (ab, bc, ca) = ((a + b) / 2.0, (b + c) / 2.0, (c + a) / 2.0);
                    [[a, ab, ca], [ab, b, bc], [ca, bc, c], [ab, bc, ca]]
                })
                .collect();
        }
        pieces
            .iter()
            .map(|p| piece_bound(p, edges))
            .fold(0.0, f64::max)
    };
    let mut best: f64 = 0.0;
    for t in kuhn_tets() {
        let v = t.map(c);
        let ct = v.iter().sum::<DVec3>() / 4.0;
        let mid = |i: usize, j: usize| (v[i] + v[j]) / 2.0;
        for i in 0..4 {
            for j in i + 1..4 {
                for k in (0..4).filter(|&k| k != i && k != j) {
                    let cf = (0..4).filter(|&m| m != k).map(|m| v[m]).sum::<DVec3>() / 3.0;
                    best = best.max(tri_bound(&[mid(i, j), cf, ct], &[(v[i], v[j])]));
                }
            }
        }
        for o in 0..4 {
            let r: Vec<usize> = (0..4).filter(|&i| i != o).collect();
            // 1–3 split at o.
            let xs: Vec<DVec3> = r.iter().map(|&q| mid(o, q)).collect();
            let es: Vec<(DVec3, DVec3)> = r.iter().map(|&q| (v[o], v[q])).collect();
            best = best.max(tri_bound(&xs, &es));
            // Face segments around o on the 3 faces containing o.
            for a in 0..3 {
                for b in a + 1..3 {
                    let (p1, p2) = (r[a], r[b]);
                    best = best.max(tri_bound(
                        &[mid(o, p1), mid(o, p2), ct],
                        &[(v[o], v[p1]), (v[o], v[p2])],
                    ));
                }
            }
        }
        // 2–2 splits {0, a} | {b1, b2}: the quad's diagonal m(0 b1)–m(a b2), as emitted.
        for a in 1..4 {
            let bs: Vec<usize> = (1..4).filter(|&q| q != a).collect();
            let (a1, a2, b1, b2) = (0, a, bs[0], bs[1]);
            let es = [
                (v[a1], v[b1]),
                (v[a1], v[b2]),
                (v[a2], v[b1]),
                (v[a2], v[b2]),
            ];
            let q = [mid(a1, b1), mid(a1, b2), mid(a2, b2), mid(a2, b1)];
            for s in [0, 2] {
                best = best.max(tri_bound(&[q[s], q[(s + 1) % 4], q[(s + 2) % 4]], &es));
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
    check_contract(&map, &s, MultilabelMethod::Hybrid).unwrap();
    let d = separating_surface(&map, &[], &opts(MultilabelMethod::DualCells));
    check_contract(&map, &d, MultilabelMethod::DualCells).unwrap();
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
        // exact volume (the dual cells' volume); the hybrid cuts the box edges and corners.
        let v = metrics::enclosed_volume(&m);
        let exact = ph.exact_volume(label);
        assert!((c[&label] as f64 * vv - exact).abs() < 1e-9 * exact);
        let dm = d.label_mesh(label).0;
        assert!(
            (metrics::enclosed_volume(&dm) - exact).abs() <= f32_volume_bound(&dm),
            "#{label}: dual cells {} vs {exact}",
            metrics::enclosed_volume(&dm)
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
            "three-labels#{label}: hybrid: {} faces (dual cells {}), volume {:+.3e}, mesh→truth mean {:.3} max {:.3}, truth→mesh max {:.3} (bound {bound:.3}); MC: {} faces, volume {:+.3e}, mesh→truth mean {:.3} max {:.3}, truth→mesh max {:.3}",
            m.num_faces(), dm.num_faces(), (v - exact) / exact, m2t.mean, m2t.max, t2m.max, mc.num_faces(),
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
        "three-labels: shared faces {} (dual cells {}) vs MC faces (sum over labels) {mc_faces}",
        s.num_faces(),
        d.num_faces()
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
#[ignore = "slow: about 5 min on the shared 2-core machine (2.6 M faces, exact quadrature volumes and SDFs of 300 shapes); run with --ignored before changing the extractor"]
fn blobs_256_phantom() {
    blobs_case(&phantom::load("blobs-256").unwrap());
}

/// The production-scale invariants of [`blobs_256_phantom`] on a size CI runs: the same
/// blob recipe (four labels painted over each other, radii 4–14 voxels, half of them
/// ellipsoids) on an 80³ grid with 12 shapes.
#[test]
fn blobs_80_phantom() {
    let dir = tempfile::tempdir().unwrap();
    let def = dir.path().join("blobs-80.toml");
    std::fs::write(
        &def,
        r#"name = "blobs-80"
description = "blobs-256's recipe at 80^3: 12 seeded spheres/ellipsoids, labels 1-4"

[grid]
dims = [80, 80, 80]
spacing = [1.0, 1.0, 1.0]
origin = [-39.5, -39.5, -39.5]

[[shapes]]
kind = "blobs"
labels = [1, 2, 3, 4]
count = 12
seed = 80
radius = [4.0, 14.0]
ellipsoid_fraction = 0.5
"#,
    )
    .unwrap();
    blobs_case(&phantom::load(def.to_str().unwrap()).unwrap());
}

fn blobs_case(ph: &phantom::Phantom) {
    let name = ph.name.as_str();
    let map = ph.voxelise();
    let s = separating_surface(&map, &[], &MultilabelOptions::default());
    let bound = sub_face_bound(&ph.grid);
    let vv = ph.grid.voxel_volume();
    let c = counts(&map);
    let labels = ph.labels();
    assert_eq!(s.labels(), labels);
    let junctions = s.junction_vertices().iter().filter(|&&b| b).count();
    assert!(junctions > 0, "blobs have triple lines");
    let cut = cut_tets(&map);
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
        let tol = f32_volume_bound(&m) + cut[&label] as f64 * vv / 6.0;
        assert!(
            (v - want).abs() <= tol,
            "#{label}: {v} vs {want} (tol {tol})"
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
            "{name}#{label}: {} faces ({} vertices), volume {:+.3e} vs exact, {:+.3e} vs voxels (MC {:+.3e}); {} faces measured: mesh→truth mean {:.3} p95 {:.3} max {:.3} (bound {bound:.3}); MC {} faces ({} measured): mean {:.3} p95 {:.3} max {:.3}",
            m.num_faces(), back.len(), (v - exact) / exact, (v - want) / want,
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
        // below 0.2 % for these blobs (radii 4–14 voxels); the hybrid's midpoint triangles
        // cut convex corners like MC, but less than MC does on the same masks.
        assert!(
            ((want - exact) / exact).abs() < 2e-3,
            "#{label}: voxels {want} vs exact {exact}"
        );
        let mc_v = metrics::enclosed_volume(&mc);
        assert!(
            (v - exact).abs() < (mc_v - exact).abs(),
            "#{label}: {v} vs exact {exact}, MC {mc_v}"
        );
    }
    let total: usize = c.values().sum();
    eprintln!(
        "{name}: total volume {:+.3e} vs voxels",
        (sum_v - total as f64 * vv) / (total as f64 * vv)
    );
    eprintln!(
        "{name}: separating surface {} faces, {} vertices, {junctions} junction vertices; MC faces (sum over labels) {mc_faces}, ratio {:.1}",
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
    check_contract(&map, &s, MultilabelMethod::Hybrid).unwrap();
    let d = separating_surface(&map, &[], &opts(MultilabelMethod::DualCells));
    check_contract(&map, &d, MultilabelMethod::DualCells).unwrap();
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
        let d = separating_surface(&map, &[], &opts(MultilabelMethod::DualCells));
        let t_dual = t0.elapsed().as_secs_f64();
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
            "blobs-256 ({} threads): hybrid {t_sep:.2} s, {} faces, {} vertices; dual cells {t_dual:.2} s, {} faces; MC (4 masks) {t_mc:.2} s, {mc_faces} faces",
            rayon::current_num_threads(),
            s.num_faces(),
            s.num_vertices(),
            d.num_faces()
        );
    }
}
