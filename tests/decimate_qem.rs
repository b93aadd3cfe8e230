//! Quadric edge collapse: exact tiny cases, phantoms, protected vertices, error bound.
use glam::{DVec3, Vec3};
use medsurf::decimate::{decimate_qem, QemDriver, QemOptions, StopReason};
use medsurf::extract::marching_cubes::{marching_cubes, McOptions};
use medsurf::mesh::{Attribute, Mesh};
use medsurf::metrics::{enclosed_volume, hausdorff, topology, Topology};
use medsurf::phantom;

fn tetra() -> Mesh {
    Mesh {
        positions: vec![
            Vec3::new(0.0, 0.0, 0.0),
            Vec3::new(1.0, 0.0, 0.0),
            Vec3::new(0.0, 1.0, 0.0),
            Vec3::new(0.0, 0.0, 1.0),
        ],
        triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
        ..Default::default()
    }
}

fn octahedron() -> Mesh {
    let p = [
        [1.0, 0.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, 0.0, -1.0],
    ];
    Mesh {
        positions: p.iter().map(|&a| Vec3::from_array(a)).collect(),
        triangles: vec![
            [0, 2, 4],
            [2, 1, 4],
            [1, 3, 4],
            [3, 0, 4],
            [2, 0, 5],
            [1, 2, 5],
            [3, 1, 5],
            [0, 3, 5],
        ],
        ..Default::default()
    }
}

/// n×n quads on [0, n]², split into triangles, z = 0.
fn grid(n: u32) -> Mesh {
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            m.positions.push(Vec3::new(i as f32, j as f32, 0.0));
        }
    }
    let id = |i: u32, j: u32| j * (n + 1) + i;
    for j in 0..n {
        for i in 0..n {
            m.triangles.push([id(i, j), id(i + 1, j), id(i + 1, j + 1)]);
            m.triangles.push([id(i, j), id(i + 1, j + 1), id(i, j + 1)]);
        }
    }
    m
}

fn assert_closed_manifold(m: &Mesh, euler: i64) -> Topology {
    let t = topology(m);
    assert_eq!(t.boundary_edges, 0, "{t:?}");
    assert_eq!(t.nonmanifold_edges, 0, "{t:?}");
    assert_eq!(t.nonmanifold_vertices, 0, "{t:?}");
    assert_eq!(t.inconsistent_edges, 0, "{t:?}");
    assert_eq!(t.euler, euler, "{t:?}");
    t
}

/// Largest angle (degrees) between a decimated face's normal and the truth's outward
/// normal (the sdf gradient) at its centroid (a flipped face would be ~180°).
fn worst_normal_deviation(dec: &Mesh, sdf: &dyn Fn(DVec3) -> f64) -> f64 {
    let mut worst: f64 = 0.0;
    let h = 1e-3;
    for f in 0..dec.num_faces() {
        let [a, b, c] = dec.tri(f);
        let n = (b - a).cross(c - a).normalize();
        let p = (a + b + c) / 3.0;
        let g = DVec3::new(
            sdf(p + DVec3::X * h) - sdf(p - DVec3::X * h),
            sdf(p + DVec3::Y * h) - sdf(p - DVec3::Y * h),
            sdf(p + DVec3::Z * h) - sdf(p - DVec3::Z * h),
        )
        .normalize();
        let ang = n.dot(g).clamp(-1.0, 1.0).acos().to_degrees();
        worst = worst.max(ang);
    }
    worst
}

#[test]
fn tetrahedron_cannot_go_below_four_faces() {
    let (m, s) = decimate_qem(
        &tetra(),
        &QemOptions {
            target_faces: Some(0),
            ..Default::default()
        },
    );
    assert_eq!(m.num_faces(), 4);
    assert_eq!(s.stop, StopReason::Exhausted);
    assert_closed_manifold(&m, 2);
}

#[test]
fn octahedron_reduces_to_tetrahedron_at_most() {
    let (m, s) = decimate_qem(
        &octahedron(),
        &QemOptions {
            target_faces: Some(0),
            min_quality: 0.0,
            max_normal_change_deg: 179.0,
            ..Default::default()
        },
    );
    eprintln!("{s:?}");
    assert!(m.num_faces() >= 4);
    assert!(m.num_faces() < 8);
    assert_closed_manifold(&m, 2);
    assert!(enclosed_volume(&m) > 0.0);
    // With default checks it stays a valid closed manifold too.
    let (m, _) = decimate_qem(&octahedron(), &QemOptions::default());
    assert_closed_manifold(&m, 2);
}

#[test]
fn flat_grid_keeps_its_outline() {
    flat_grid_case(0, QemDriver::Heap);
}

/// The same grid cut into 16 regions: the cuts get no boundary penalty and the region
/// borders are decimated by the global run.
#[test]
fn flat_grid_keeps_its_outline_in_regions() {
    flat_grid_case(64, QemDriver::Heap);
}

/// The same grid with the pass driver.
#[test]
fn flat_grid_keeps_its_outline_in_passes() {
    flat_grid_case(64, QemDriver::Passes);
}

fn flat_grid_case(region_faces: usize, driver: QemDriver) {
    let n = 20;
    let g = grid(n);
    let (m, s) = decimate_qem(
        &g,
        &QemOptions {
            reduction: 0.95,
            region_faces,
            driver,
            ..Default::default()
        },
    );
    assert_eq!(
        s.regions > 0,
        region_faces > 0 && driver == QemDriver::Heap,
        "{s:?}"
    );
    eprintln!("{s:?}");
    let t = topology(&m);
    assert!(t.manifold(), "{t:?}");
    assert_eq!(t.euler, 1);
    assert!(m.num_faces() < g.num_faces() / 4, "{}", m.num_faces());
    // Flat stays flat, area kept exactly (outline unchanged), corners kept.
    assert!(m.positions.iter().all(|p| p.z.abs() < 1e-5));
    let area = medsurf::metrics::area(&m);
    assert!((area - (n * n) as f64).abs() < 1e-3, "area {area}");
    for c in [
        [0.0, 0.0],
        [n as f32, 0.0],
        [0.0, n as f32],
        [n as f32, n as f32],
    ] {
        assert!(m
            .positions
            .iter()
            .any(|p| (p.x - c[0]).abs() < 1e-5 && (p.y - c[1]).abs() < 1e-5));
    }
    // Every vertex stays in the square, and every boundary vertex (an end of an edge with
    // one face) stays on its outline.
    let on = |x: f32| x.abs() < 1e-4 || (x - n as f32).abs() < 1e-4;
    for p in &m.positions {
        let inside = p.x > -1e-4 && p.x < n as f32 + 1e-4 && p.y > -1e-4 && p.y < n as f32 + 1e-4;
        assert!(inside, "{p} outside the grid");
    }
    let edges = medsurf::mesh::EdgeMap::new(&m);
    let mut boundary_vertices = 0;
    for (&(a, b), faces) in &edges.edges {
        if faces.len() == 1 {
            for v in [a, b] {
                let p = m.positions[v as usize];
                assert!(
                    on(p.x) || on(p.y),
                    "boundary vertex {v} at {p} left the outline"
                );
                boundary_vertices += 1;
            }
        }
    }
    assert!(boundary_vertices > 0);
    assert!(t.boundary_edges > 0, "open grid must keep a boundary");
}

fn mc_of(name: &str, label: u16) -> (phantom::Phantom, Mesh) {
    let ph = phantom::load(name).unwrap();
    let lm = ph.voxelise();
    let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
    (ph, m)
}

/// Bounds: two-sided Hausdorff vs the undecimated MC mesh, and the increase of the max
/// distance to the analytic truth, both mm (measured values in docs/decimate.md).
fn phantom_case(name: &str, label: u16, max_vs_mc: f64, max_added_truth: f64, region_faces: usize) {
    let (ph, m) = mc_of(name, label);
    let t0 = topology(&m);
    let t = std::time::Instant::now();
    let mut o = QemOptions {
        region_faces,
        ..Default::default()
    };
    if let Ok(a) = std::env::var("DEC_ANGLE") {
        o.max_deviation_deg = a.parse().unwrap();
    }
    let (d, s) = decimate_qem(&m, &o);
    let secs = t.elapsed().as_secs_f64();
    eprintln!("{name}: {s:?} in {secs:.3} s");
    assert_eq!(s.regions > 0, region_faces > 0, "{s:?}");
    assert_eq!(s.stop, StopReason::Target);
    assert!(d.num_faces() <= m.num_faces() / 10 + 1);
    assert_closed_manifold(&d, t0.euler);
    let v0 = enclosed_volume(&m);
    let v1 = enclosed_volume(&d);
    let truth = ph.exact_volume(label);
    let (ab, ba) = hausdorff(&m, &d);
    let h = ab.max.max(ba.max);
    let sdf = |p: DVec3| ph.sdf(label, p);
    let t_mc = medsurf::metrics::distance_to_sdf(&m, &sdf);
    let t_dec = medsurf::metrics::distance_to_sdf(&d, &sdf);
    let worst = worst_normal_deviation(&d, &sdf);
    let worst_mc = worst_normal_deviation(&m, &sdf);
    eprintln!(
        "{name}: faces {} -> {}, volume {v0:.1} -> {v1:.1} ({:+.3} %), truth {truth:.1}; \
         hausdorff vs MC {h:.4} mm (mean {:.4}/{:.4}); to truth max {:.4} -> {:.4} mm \
         (added {:.4}), mean {:.4} -> {:.4}; worst normal deviation {worst:.1}° (MC {worst_mc:.1}°)",
        m.num_faces(),
        d.num_faces(),
        100.0 * (v1 - v0) / v0,
        ab.mean,
        ba.mean,
        t_mc.max,
        t_dec.max,
        t_dec.max - t_mc.max,
        t_mc.mean,
        t_dec.mean
    );
    assert!(worst < 75.0, "flipped face: {worst}°");
    assert!(((v1 - v0) / v0).abs() < 0.01, "volume change");
    assert!(h < max_vs_mc, "hausdorff vs MC {h}");
    assert!(t_dec.max - t_mc.max < max_added_truth, "added vs truth");
}

#[test]
fn sphere_90_percent() {
    phantom_case("sphere", 1, 0.75, 0.1, 0);
}

#[test]
fn vessel_tree_90_percent() {
    let ph = phantom::load("vessel-tree").unwrap();
    for l in ph.labels() {
        phantom_case("vessel-tree", l, 0.45, 0.1, 0);
    }
}

/// Region-parallel driver on raw MC at regions of 2 048 faces (8 regions on the sphere,
/// 7–10 % of the vertices on a border: a stress case, the default leaves meshes below
/// 65 536 faces to the single run). Measured: sphere Hausdorff vs MC 0.791 mm (single
/// 0.695), added to truth 0.165 mm (single 0.064); vessel tree 0.456 mm (single 0.415),
/// added 0.183 mm (single 0.090). Over the single run's bounds (0.75 / 0.45 mm, 0.1 mm
/// added), so the bounds here are those figures rounded up by ~10 %; at production sizes
/// the region result matches the single run (`blobs_256_90_percent`, docs/decimate.md).
#[test]
fn sphere_90_percent_in_regions() {
    phantom_case("sphere", 1, 0.87, 0.18, 2048);
}

#[test]
fn vessel_tree_90_percent_in_regions() {
    let ph = phantom::load("vessel-tree").unwrap();
    for l in ph.labels() {
        phantom_case("vessel-tree", l, 0.5, 0.2, 2048);
    }
}

#[test]
fn max_error_stops_where_it_should() {
    let (_, m) = mc_of("sphere", 1);
    let bound = 0.05;
    let (d, s) = decimate_qem(
        &m,
        &QemOptions {
            max_error_mm: bound,
            reduction: 0.99,
            ..Default::default()
        },
    );
    eprintln!("{s:?}");
    assert_eq!(s.stop, StopReason::MaxError);
    assert!(s.max_error_mm <= bound);
    assert!(d.num_faces() > s.target_faces);
    assert!(d.num_faces() < m.num_faces());
    // A looser bound goes further.
    let (d2, s2) = decimate_qem(
        &m,
        &QemOptions {
            max_error_mm: 4.0 * bound,
            reduction: 0.99,
            ..Default::default()
        },
    );
    assert!(s2.max_error_mm <= 4.0 * bound);
    assert!(d2.num_faces() < d.num_faces());
}

#[test]
fn protected_vertices_unchanged_and_attributes_carried() {
    protected_case(0, QemDriver::Heap);
}

#[test]
fn protected_vertices_unchanged_and_attributes_carried_in_regions() {
    protected_case(2048, QemDriver::Heap);
}

#[test]
fn protected_vertices_unchanged_and_attributes_carried_in_passes() {
    protected_case(2048, QemDriver::Passes);
}

fn protected_case(region_faces: usize, driver: QemDriver) {
    let (_, mut m) = mc_of("sphere", 1);
    let n = m.num_vertices();
    // Protect every vertex with x above the centre x + 3 mm.
    let cx = m.positions.iter().map(|p| p.x as f64).sum::<f64>() / n as f64;
    let protected: Vec<bool> = m.positions.iter().map(|p| p.x as f64 > cx + 3.0).collect();
    let ids: Vec<i32> = (0..n as i32).collect();
    m.set_point_data("id", Attribute::I32(ids));
    let fid: Vec<i32> = (0..m.num_faces() as i32).collect();
    m.set_cell_data("fid", Attribute::I32(fid));
    let (d, s) = decimate_qem(
        &m,
        &QemOptions {
            protected: protected.clone(),
            region_faces,
            driver,
            // The chord balancing moves the free vertices afterwards; never these.
            balance: true,
            ..Default::default()
        },
    );
    eprintln!("{s:?}");
    assert_eq!(
        s.regions > 0,
        region_faces > 0 && driver == QemDriver::Heap,
        "{s:?}"
    );
    assert!(s.balance.moved > 0, "{s:?}");
    assert_closed_manifold(&d, 2);
    let Some(ids) = d.point_attribute("id").and_then(Attribute::as_i32) else {
        panic!("id attribute lost")
    };
    // Every protected input vertex is still there, at its place.
    let mut seen = vec![false; n];
    for (k, &i) in ids.iter().enumerate() {
        seen[i as usize] = true;
        if protected[i as usize] {
            assert_eq!(d.positions[k], m.positions[i as usize]);
        }
    }
    for i in 0..n {
        if protected[i] {
            assert!(seen[i], "protected vertex {i} removed");
        }
    }
    // Kept faces keep their id: the face's vertices' ids are consistent for protected faces.
    let Some(fid) = d.cell_attribute("fid").and_then(Attribute::as_i32) else {
        panic!("fid attribute lost")
    };
    assert_eq!(fid.len(), d.num_faces());
    for (k, t) in d.triangles.iter().enumerate() {
        let orig = m.triangles[fid[k] as usize];
        if orig.iter().all(|&v| protected[v as usize]) {
            let now: Vec<i32> = t.iter().map(|&v| ids[v as usize]).collect();
            assert_eq!(now, orig.iter().map(|&v| v as i32).collect::<Vec<_>>());
        }
    }
}

#[test]
fn deterministic() {
    let (_, m) = mc_of("sphere", 1);
    let a = decimate_qem(&m, &QemOptions::default());
    let b = decimate_qem(&m, &QemOptions::default());
    assert_eq!(a.0, b.0);
}

/// The region-parallel output does not depend on the number of threads.
#[test]
fn regions_deterministic_across_thread_counts() {
    let (_, m) = mc_of("sphere", 1);
    let o = QemOptions {
        region_faces: 1024,
        ..Default::default()
    };
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| decimate_qem(&m, &o))
    };
    let (a, sa) = on(1);
    let (b, sb) = on(2);
    let (c, _) = on(3);
    assert!(sa.regions >= 8, "{sa:?}");
    assert_eq!(sa, sb);
    assert_eq!(a, b);
    assert_eq!(a, c);
}

/// The pass driver's output does not depend on the number of threads either (its costs
/// are computed in parallel, its visit order is the edge ids').
#[test]
fn passes_deterministic_across_thread_counts() {
    let (_, m) = mc_of("sphere", 1);
    let o = QemOptions {
        driver: QemDriver::Passes,
        ..Default::default()
    };
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap()
            .install(|| decimate_qem(&m, &o))
    };
    let (a, sa) = on(1);
    let (b, sb) = on(2);
    let (c, _) = on(3);
    assert_eq!(sa.stop, StopReason::Target, "{sa:?}");
    assert_eq!(sa.regions, 0, "{sa:?}");
    assert_eq!(sa, sb);
    assert_eq!(a, b);
    assert_eq!(a, c);
}

/// The ~0.86 M-triangle blob surface (blobs-256, all labels) at 90 %: 0 non-manifold
/// edges (about 10 s in the test profile).
#[test]
fn blobs_256_90_percent() {
    let ph = phantom::load("blobs-256").unwrap();
    let lm = ph.voxelise();
    let mut m = Mesh::default();
    for l in ph.labels() {
        m.append(&marching_cubes(&lm.mask_of(l), &McOptions::default()));
    }
    let t0 = topology(&m);
    let t = std::time::Instant::now();
    let (d, s) = decimate_qem(&m, &QemOptions::default());
    let secs = t.elapsed().as_secs_f64();
    eprintln!(
        "blobs-256: {s:?} in {secs:.3} s = {:.2} M input triangles/s",
        m.num_faces() as f64 / secs / 1e6
    );
    let t1 = topology(&d);
    eprintln!("{t1:?}");
    assert!(s.regions > 1, "the default splits a mesh this size: {s:?}");
    assert_eq!(s.stop, StopReason::Target);
    assert_eq!(t1.nonmanifold_edges, 0);
    assert_eq!(t1.boundary_edges, 0);
    assert_eq!(t1.euler, t0.euler);
    // As accurate as one global run on the same surface: two-sided Hausdorff and mean
    // distances to the input within 5 % of the single run's.
    let (single, _) = decimate_qem(
        &m,
        &QemOptions {
            region_faces: 0,
            ..Default::default()
        },
    );
    let (ab, ba) = hausdorff(&m, &d);
    let (sab, sba) = hausdorff(&m, &single);
    eprintln!(
        "blobs-256 vs input: regions max {:.4}/{:.4} mean {:.4}/{:.4}; single max {:.4}/{:.4} mean {:.4}/{:.4}",
        ab.max, ba.max, ab.mean, ba.mean, sab.max, sba.max, sab.mean, sba.mean
    );
    assert!(ab.max.max(ba.max) <= 1.05 * sab.max.max(sba.max));
    assert!(ab.mean <= 1.05 * sab.mean && ba.mean <= 1.05 * sba.mean);
    // The pass driver on the same surface, in one run: the same guarantees, and no
    // farther from the input than the region-parallel heap (measured 0.911 mm against
    // 1.054 mm two-sided, docs/decimate.md "Pass driver").
    let (p, ps) = decimate_qem(
        &m,
        &QemOptions {
            driver: QemDriver::Passes,
            ..Default::default()
        },
    );
    eprintln!("blobs-256 in passes: {ps:?}");
    let tp = topology(&p);
    assert_eq!(ps.stop, StopReason::Target);
    assert_eq!(ps.regions, 0);
    assert_eq!(p.num_faces(), d.num_faces());
    assert_eq!(tp.nonmanifold_edges, 0);
    assert_eq!(tp.boundary_edges, 0);
    assert_eq!(tp.euler, t0.euler);
    let (pab, pba) = hausdorff(&m, &p);
    eprintln!(
        "blobs-256 vs input: passes max {:.4}/{:.4} mean {:.4}/{:.4}",
        pab.max, pba.max, pab.mean, pba.mean
    );
    assert!(pab.max.max(pba.max) <= ab.max.max(ba.max));
    assert!(pab.mean <= 1.05 * ab.mean && pba.mean <= 1.05 * ba.mean);
}

/// Directed boundary edges as pairs of exact position bit patterns.
fn boundary_loop(m: &Mesh) -> std::collections::BTreeSet<[[u32; 3]; 2]> {
    use std::collections::HashMap;
    let mut count: HashMap<(u32, u32), i32> = HashMap::new();
    for t in &m.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            *count.entry((a.min(b), a.max(b))).or_default() += 1;
        }
    }
    let bits = |i: u32| m.positions[i as usize].to_array().map(f32::to_bits);
    let mut out = std::collections::BTreeSet::new();
    for t in &m.triangles {
        for k in 0..3 {
            let (a, b) = (t[k], t[(k + 1) % 3]);
            if count[&(a.min(b), a.max(b))] == 1 {
                out.insert([bits(a), bits(b)]);
            }
        }
    }
    out
}

#[test]
fn sphere_patch_with_locked_boundary_keeps_its_loop_bit_identical() {
    locked_patch_case(0, QemDriver::Heap);
}

#[test]
fn sphere_patch_with_locked_boundary_keeps_its_loop_bit_identical_in_regions() {
    locked_patch_case(512, QemDriver::Heap);
}

#[test]
fn sphere_patch_with_locked_boundary_keeps_its_loop_bit_identical_in_passes() {
    locked_patch_case(512, QemDriver::Passes);
}

fn locked_patch_case(region_faces: usize, driver: QemDriver) {
    let (_, m) = mc_of("sphere", 1);
    let cz = m.positions.iter().map(|p| p.z as f64).sum::<f64>() / m.num_vertices() as f64;
    // The cap above the centre plane + 2 mm: an open disk.
    let mut cap = Mesh {
        positions: m.positions.clone(),
        triangles: m
            .triangles
            .iter()
            .copied()
            .filter(|t| {
                t.iter()
                    .all(|&v| m.positions[v as usize].z as f64 > cz + 2.0)
            })
            .collect(),
        ..Default::default()
    };
    cap.remove_unused_vertices();
    let t0 = topology(&cap);
    assert_eq!(t0.euler, 1, "{t0:?}");
    assert!(t0.manifold() && t0.boundary_edges > 20, "{t0:?}");
    let before = boundary_loop(&cap);
    let (d, s) = decimate_qem(
        &cap,
        &QemOptions {
            lock_boundary: true,
            reduction: 0.8,
            region_faces,
            driver,
            ..Default::default()
        },
    );
    eprintln!("{s:?}");
    assert_eq!(
        s.regions > 0,
        region_faces > 0 && driver == QemDriver::Heap,
        "{s:?}"
    );
    let t1 = topology(&d);
    assert!(t1.manifold(), "{t1:?}");
    assert_eq!(t1.euler, 1);
    assert_eq!(t1.nonmanifold_vertices, 0);
    assert_eq!(t1.inconsistent_edges, 0);
    assert!(d.num_faces() < cap.num_faces() / 2, "{}", d.num_faces());
    assert_eq!(boundary_loop(&d), before);
    // No new edge between two rim vertices: another mesh sharing the rim (a neighbouring
    // interface patch of a multi-label complex) may hold that edge already.
    let (c0, c1) = (rim_chords(&cap), rim_chords(&d));
    eprintln!("rim chords: {} before, {} after", c0.len(), c1.len());
    assert!(
        c1.is_subset(&c0),
        "new rim chords: {:?}",
        c1.difference(&c0)
    );
    // Without the lock the rim is simplified but stays a single loop.
    let (d2, _) = decimate_qem(
        &cap,
        &QemOptions {
            reduction: 0.8,
            region_faces,
            ..Default::default()
        },
    );
    let t2 = topology(&d2);
    assert!(t2.manifold() && t2.euler == 1, "{t2:?}");
    assert!(boundary_loop(&d2).len() < before.len());
}

/// Interior edges (two faces) whose ends are both on the boundary, by end positions.
fn rim_chords(m: &Mesh) -> std::collections::BTreeSet<[[u32; 3]; 2]> {
    let em = medsurf::mesh::EdgeMap::new(m);
    let mut on_rim = vec![false; m.num_vertices()];
    for (&(a, b), fs) in &em.edges {
        if fs.len() == 1 {
            on_rim[a as usize] = true;
            on_rim[b as usize] = true;
        }
    }
    let key = |v: u32| {
        let p = m.positions[v as usize];
        [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]
    };
    em.edges
        .iter()
        .filter(|(&(a, b), fs)| fs.len() == 2 && on_rim[a as usize] && on_rim[b as usize])
        .map(|(&(a, b), _)| {
            let mut e = [key(a), key(b)];
            e.sort();
            e
        })
        .collect()
}

/// Two closed MC spheres glued at one vertex (a non-manifold "bowtie" vertex) and a
/// fin (third face on an edge): those spots are kept as they are and no new one appears.
#[test]
fn non_manifold_input_spots_are_kept_and_none_created() {
    let (_, s) = mc_of("sphere", 1);
    let mut m = s.clone();
    // Second copy translated so that its lowest-x vertex lands on the first's highest-x one.
    let hi = (0..s.num_vertices())
        .max_by(|&a, &b| s.positions[a].x.total_cmp(&s.positions[b].x))
        .unwrap();
    let lo = (0..s.num_vertices())
        .min_by(|&a, &b| s.positions[a].x.total_cmp(&s.positions[b].x))
        .unwrap();
    let shift = s.positions[hi] - s.positions[lo];
    let n = s.num_vertices() as u32;
    m.positions.extend(s.positions.iter().map(|p| *p + shift));
    m.triangles.extend(
        s.triangles
            .iter()
            .map(|t| t.map(|v| if v as usize == lo { hi as u32 } else { v + n })),
    );
    let glue = s.positions[hi];
    m.remove_unused_vertices();
    // A fin on the first sphere: a new vertex and a face on an existing edge.
    let [a, b, _] = m.triangles[0];
    let apex = m.positions[a as usize] + Vec3::new(0.0, 0.0, 5.0);
    m.positions.push(apex);
    let apex_i = (m.positions.len() - 1) as u32;
    m.triangles.push([a, b, apex_i]);
    let t0 = topology(&m);
    assert_eq!(t0.nonmanifold_edges, 1, "{t0:?}");
    assert!(t0.nonmanifold_vertices >= 1, "{t0:?}");
    // With the chord balancing: the glue vertex and the fin stay put there too.
    let o = QemOptions {
        balance: true,
        ..Default::default()
    };
    let (d, st) = decimate_qem(&m, &o);
    eprintln!("{st:?}");
    assert!(st.locked_vertices >= 3);
    assert!(d.num_faces() < m.num_faces() / 5);
    let t1 = topology(&d);
    assert_eq!(t1.nonmanifold_edges, t0.nonmanifold_edges, "{t1:?}");
    assert_eq!(t1.nonmanifold_vertices, t0.nonmanifold_vertices, "{t1:?}");
    assert_eq!(t1.boundary_edges, t0.boundary_edges, "{t1:?}");
    assert_eq!(t1.inconsistent_edges, 0, "{t1:?}");
    assert_eq!(t1.euler, t0.euler);
    // The glue vertex and the fin's edge are where they were.
    for p in [glue, m.positions[a as usize], m.positions[b as usize], apex] {
        assert!(d.positions.contains(&p), "{p:?} moved");
    }
}

/// Issue 6's goal on smoothed input: the default smoothing first, then 90 % by QEM.
/// Measures the two-sided Hausdorff to the smoothed (undecimated) mesh and the max
/// distance to the analytic truth before and after; returns (hausdorff, added to truth).
fn smoothed_case(
    name: &str,
    label: u16,
    region_faces: usize,
    driver: QemDriver,
    balance: bool,
) -> (f64, f64, f64) {
    use medsurf::smooth::{smooth, Constraint, SmoothOptions};
    let (ph, mc) = mc_of(name, label);
    let (m, _) = smooth(&mc, &SmoothOptions::default(), &Constraint::default());
    let t0 = topology(&m);
    let o = QemOptions {
        region_faces,
        balance,
        driver,
        ..Default::default()
    };
    let (d, s) = decimate_qem(&m, &o);
    assert_eq!(s.stop, StopReason::Target, "{s:?}");
    assert_eq!(
        s.regions > 0,
        region_faces > 0 && driver == QemDriver::Heap,
        "{s:?}"
    );
    assert_eq!(s.balance.moved > 0, balance, "{s:?}");
    assert!(d.num_faces() <= m.num_faces() / 10 + 1);
    let t = assert_closed_manifold(&d, t0.euler);
    assert_eq!(t.boundary_edges, 0);
    let (ab, ba) = hausdorff(&m, &d);
    let h = ab.max.max(ba.max);
    let sdf = |p: DVec3| ph.sdf(label, p);
    let t_sm = medsurf::metrics::distance_to_sdf(&m, &sdf);
    let t_dec = medsurf::metrics::distance_to_sdf(&d, &sdf);
    let worst = worst_normal_deviation(&d, &sdf);
    let (v0, v1) = (enclosed_volume(&m), enclosed_volume(&d));
    eprintln!(
        "smoothed {name}/{label} (balance {balance}): faces {} -> {}, volume {:+.3} %, hausdorff vs smoothed \
         {h:.4} mm, to truth max {:.4} -> {:.4} (added {:.4}), worst normal vs truth {worst:.1}°",
        m.num_faces(),
        d.num_faces(),
        100.0 * (v1 - v0) / v0,
        t_sm.max,
        t_dec.max,
        t_dec.max - t_sm.max
    );
    assert!(worst < 75.0, "flipped face: {worst}°");
    assert!(((v1 - v0) / v0).abs() < 0.01, "volume change");
    (h, t_dec.max - t_sm.max, (v1 - v0) / v0)
}

// Measured (heap QEM, default options): sphere hausdorff vs smoothed 0.1009 mm, added
// to truth 0.0108 mm; vessel tree 0.1256 mm, added 0.0019 mm. The bounds below are
// those measurements rounded up by ~10 %. The goal is met for the added distance
// to the analytic truth (≤ 0.05 / ≤ 0.1 mm) but NOT for the two-sided Hausdorff to the
// undecimated smoothed mesh (goal 0.05 mm sphere, 0.1 mm vessel tree): at 1 508 faces on
// the r = 20 mm sphere an ideal equilateral triangulation has edges ≈ 2.8 mm and, with
// its vertices on the surface, a chord sag ≈ l²/(6r) ≈ 0.064 mm already (docs/decimate.md).

#[test]
fn smoothed_sphere_90_percent() {
    smoothed_sphere(0, QemDriver::Heap);
}

/// The region-parallel driver at regions of 2 048 faces (8 regions, 7 % of the vertices
/// on a border; the default 32 768 leaves meshes this small to the single run): the
/// single run's bounds.
#[test]
fn smoothed_sphere_90_percent_in_regions() {
    smoothed_sphere(2048, QemDriver::Heap);
}

/// The pass driver forced onto these small surfaces (2 048-face threshold): the vessel
/// tree within the single run's bounds; the sphere is not (below).
#[test]
fn smoothed_vessel_tree_90_percent_in_passes() {
    smoothed_vessel_tree(2048, QemDriver::Passes);
}

/// The smoothed sphere in passes ends farther from its input than the heap's single run
/// (measured 0.1388 mm against 0.1009; docs/decimate.md "Pass driver"): this asserts the
/// measured state, rounded up, not the single run's bound of 0.11 mm, and is why the pass
/// driver is not the default.
#[test]
fn smoothed_sphere_90_percent_in_passes_measured() {
    let (h, added, _) = smoothed_case("sphere", 1, 2048, QemDriver::Passes, false);
    assert!(added <= 0.05, "added to truth {added}");
    assert!(h <= 0.15, "hausdorff vs smoothed {h}");
}

#[test]
fn smoothed_vessel_tree_90_percent_in_regions() {
    smoothed_vessel_tree(2048, QemDriver::Heap);
}

fn smoothed_sphere(region_faces: usize, driver: QemDriver) {
    let (h, added, _) = smoothed_case("sphere", 1, region_faces, driver, false);
    // Issue 6 goal: added distance to the truth ≤ 0.05 mm: met.
    assert!(added <= 0.05, "added to truth {added}");
    // Goal 0.05 mm not reached; measured 0.1009 mm.
    assert!(h <= 0.11, "hausdorff vs smoothed {h}");
}

#[test]
fn smoothed_vessel_tree_90_percent() {
    smoothed_vessel_tree(0, QemDriver::Heap);
}

fn smoothed_vessel_tree(region_faces: usize, driver: QemDriver) {
    let ph = phantom::load("vessel-tree").unwrap();
    for l in ph.labels() {
        let (h, added, _) = smoothed_case("vessel-tree", l, region_faces, driver, false);
        // Issue 6 goal: added distance to the truth ≤ 0.1 mm: met.
        assert!(added <= 0.1, "added to truth {added}");
        // Goal 0.1 mm not reached; measured 0.1256 mm.
        assert!(h <= 0.14, "hausdorff vs smoothed {h}");
    }
}

/// With the chord balancing (`QemOptions::balance`, on in the pipeline after smoothing):
/// measured sphere 0.0827 mm (0.1009 without), vessel tree 0.0927 mm (0.1263); volume
/// change −0.145 % / −0.146 % (−0.258 % / −0.577 %). The vessel tree meets issue 6's goal
/// (≤ 0.1 mm); the sphere's 0.05 mm is still not met. Bounds: the measurements rounded
/// up; each also asserts the balancing beat the plain run.
#[test]
fn smoothed_phantoms_90_percent_balanced() {
    for (name, bound) in [("sphere", 0.09), ("vessel-tree", 0.1)] {
        let (h0, _, v0) = smoothed_case(name, 1, 0, QemDriver::Heap, false);
        let (h, added, v) = smoothed_case(name, 1, 0, QemDriver::Heap, true);
        assert!(h <= bound, "{name}: hausdorff vs smoothed {h}");
        assert!(h < 0.9 * h0, "{name}: balanced {h} vs plain {h0}");
        assert!(
            v.abs() < v0.abs(),
            "{name}: volume change {v} vs plain {v0}"
        );
        assert!(added <= 0.05, "{name}: added to truth {added}");
    }
}
