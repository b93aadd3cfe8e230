//! Exact distance metrics: point–triangle, TriangleIndex, sampling, Hausdorff, min gap.
mod io_support;

use glam::{DVec3, Vec3};
use medsurf::mesh::Mesh;
use medsurf::metrics::*;

/// Deterministic xorshift-style generator (tests only).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self
            .0
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        ((self.0 >> 11) as f64) / ((1u64 << 53) as f64)
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
    fn vec(&mut self, s: f64) -> DVec3 {
        DVec3::new(self.range(-s, s), self.range(-s, s), self.range(-s, s))
    }
}

/// Icosphere (the shared test mesh of `io_support`), radius `r` about `c`, attributes
/// dropped.
fn icosphere(level: usize, r: f64, c: DVec3) -> Mesh {
    let mut m = io_support::icosphere(level as u32, r as f32, c.as_vec3());
    m.point_data.clear();
    m.cell_data.clear();
    m
}

/// Independent brute-force closest distance: plane projection if inside, else edges.
fn brute_point_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    let n = (b - a).cross(c - a).normalize();
    let q = p - n * n.dot(p - a);
    let inside = [(a, b), (b, c), (c, a)]
        .iter()
        .all(|&(x, y)| n.dot((y - x).cross(q - x)) >= 0.0);
    if inside {
        return (p - q).length();
    }
    let seg = |x: DVec3, y: DVec3| {
        let t = ((p - x).dot(y - x) / (y - x).length_squared()).clamp(0.0, 1.0);
        (p - (x + (y - x) * t)).length()
    };
    seg(a, b).min(seg(b, c)).min(seg(c, a))
}

#[test]
fn point_triangle_matches_brute_force_in_all_voronoi_regions() {
    let mut rng = Rng(1);
    // Regions: 3 vertices, 3 edges, face → 7 classes, all must be hit.
    let mut hit = [0usize; 7];
    for _ in 0..200 {
        let (a, b, c) = (rng.vec(2.0), rng.vec(2.0), rng.vec(2.0));
        if (b - a).cross(c - a).length() < 1e-3 {
            continue;
        }
        for _ in 0..100 {
            let p = rng.vec(4.0);
            let d = point_triangle_distance(p, a, b, c);
            let e = brute_point_triangle(p, a, b, c);
            assert!((d - e).abs() < 1e-9 * (1.0 + e), "{d} vs {e}");
            let q = closest_point_on_triangle(p, a, b, c);
            assert!(((q - p).length() - d).abs() < 1e-12);
            // Classify the closest point by its barycentric coordinates.
            let m = DVec3::new(
                (q - b).cross(q - c).length(),
                (q - c).cross(q - a).length(),
                (q - a).cross(q - b).length(),
            );
            let s = m.x + m.y + m.z;
            let z: Vec<bool> = m.to_array().iter().map(|w| *w < 1e-9 * s).collect();
            let class = match (z[0], z[1], z[2]) {
                (false, true, true) => 0,
                (true, false, true) => 1,
                (true, true, false) => 2,
                (true, false, false) => 3,
                (false, true, false) => 4,
                (false, false, true) => 5,
                _ => 6,
            };
            hit[class] += 1;
        }
    }
    assert!(hit.iter().all(|&h| h > 50), "regions hit: {hit:?}");
}

#[test]
fn degenerate_triangles_are_segments() {
    let (a, b) = (DVec3::ZERO, DVec3::X);
    let p = DVec3::new(0.5, 1.0, 0.0);
    assert!((point_triangle_distance(p, a, b, (a + b) * 0.5) - 1.0).abs() < 1e-12);
    assert!((point_triangle_distance(p, a, a, a) - p.length()).abs() < 1e-12);
}

fn random_soup(rng: &mut Rng, n: usize) -> Mesh {
    let mut m = Mesh::default();
    for i in 0..n {
        let c = rng.vec(10.0);
        // Mixed sizes: mostly small, a few large (exercises the size classes).
        let s = if i % 17 == 0 { 6.0 } else { 0.5 };
        for _ in 0..3 {
            m.positions.push((c + rng.vec(s)).as_vec3());
        }
        let k = 3 * i as u32;
        m.triangles.push([k, k + 1, k + 2]);
    }
    m
}

#[test]
fn triangle_index_equals_brute_force() {
    let mut rng = Rng(7);
    for (trial, mesh) in [
        random_soup(&mut Rng(3), 400),
        icosphere(3, 5.0, DVec3::new(1.0, 2.0, 3.0)),
    ]
    .into_iter()
    .enumerate()
    {
        let idx = TriangleIndex::new(&mesh);
        assert_eq!(idx.len(), mesh.num_faces());
        for _ in 0..2000 {
            let p = rng.vec(15.0);
            let brute = (0..mesh.num_faces())
                .map(|f| {
                    let [a, b, c] = mesh.tri(f);
                    point_triangle_distance(p, a, b, c)
                })
                .fold(f64::INFINITY, f64::min);
            let n = idx.nearest(p).unwrap();
            assert_eq!(n.distance, brute, "trial {trial} p {p}");
            let [a, b, c] = mesh.tri(n.triangle);
            assert_eq!(point_triangle_distance(p, a, b, c), brute);
        }
    }
    assert!(TriangleIndex::new(&Mesh::default())
        .nearest(DVec3::ZERO)
        .is_none());
}

#[test]
fn sample_points_cover_every_triangle() {
    let m = icosphere(2, 3.0, DVec3::ZERO);
    // Coarse spacing: n = 1, exactly one interior sample (the centroid) per triangle.
    let s = sample_points(&m, 1e3);
    assert_eq!(s.len(), m.num_vertices() + m.num_faces());
    // Fine spacing: n² per triangle, all on the surface.
    let fine = sample_points(&m, 0.1);
    assert!(fine.len() > 50 * m.num_faces());
    let idx = TriangleIndex::new(&m);
    assert!(fine.iter().all(|&p| idx.distance(p) < 1e-5));
    // Samples of a triangle are strictly interior.
    let tri = Mesh {
        positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y],
        triangles: vec![[0, 1, 2]],
        ..Default::default()
    };
    let s = sample_points(&tri, 0.4); // longest edge √2 → n = 4
    assert_eq!(s.len(), 3 + 16);
    assert!(s[3..]
        .iter()
        .all(|p| p.x > 0.0 && p.y > 0.0 && p.x + p.y < 1.0));
}

fn grid_sheet(n: usize, z: f32) -> Mesh {
    let mut m = Mesh::default();
    for j in 0..=n {
        for i in 0..=n {
            m.positions.push(Vec3::new(i as f32, j as f32, z));
        }
    }
    let w = n as u32 + 1;
    for j in 0..n as u32 {
        for i in 0..n as u32 {
            let v = j * w + i;
            m.triangles.push([v, v + 1, v + w + 1]);
            m.triangles.push([v, v + w + 1, v + w]);
        }
    }
    m
}

#[test]
fn hausdorff_self_zero_and_unit_offset_one() {
    let m = icosphere(3, 10.0, DVec3::new(-40.0, 12.0, 300.0));
    let (ab, ba) = hausdorff(&m, &m);
    assert!(ab.max < 1e-5 && ba.max < 1e-5, "{ab:?} {ba:?}");
    assert!(ab.samples > m.num_faces());
    let (a, b) = (grid_sheet(20, 0.0), grid_sheet(20, 1.0));
    let (ab, ba) = hausdorff(&a, &b);
    for s in [ab, ba] {
        assert!(
            (s.max - 1.0).abs() < 1e-9 && (s.mean - 1.0).abs() < 1e-9 && (s.p95 - 1.0).abs() < 1e-9,
            "{s:?}"
        );
    }
    // A sphere and its copy shifted by 1 mm: the Hausdorff distance is ~1.
    let mut shifted = m.clone();
    for p in &mut shifted.positions {
        p.x += 1.0;
    }
    let (ab, ba) = hausdorff(&m, &shifted);
    assert!(
        (ab.max - 1.0).abs() < 0.02 && (ba.max - 1.0).abs() < 0.02,
        "{ab:?} {ba:?}"
    );
    // distance_to_sdf of the sphere mesh against the true sphere: the chord sag.
    let c = DVec3::new(-40.0, 12.0, 300.0);
    let d = distance_to_sdf(&m, &|p: DVec3| (p - c).length() - 10.0);
    assert!(d.max < 0.05 && d.max > 0.0, "{d:?}");
    // distance_points_to_mesh from true-sphere samples.
    let pts: Vec<DVec3> = (0..500)
        .map(|i| {
            let z = 1.0 - 2.0 * (i as f64 + 0.5) / 500.0;
            let phi = i as f64 * 2.399963;
            let r = (1.0 - z * z).sqrt();
            c + DVec3::new(r * phi.cos(), r * phi.sin(), z) * 10.0
        })
        .collect();
    let d = distance_points_to_mesh(&pts, &m);
    assert!(d.max < 0.05 && d.samples == 500, "{d:?}");
}

/// Brute-force triangle–triangle distance over all pairs.
fn brute_min_distance(a: &Mesh, b: &Mesh) -> f64 {
    let mut best = f64::INFINITY;
    for fa in 0..a.num_faces() {
        let ta = a.tri(fa);
        for fb in 0..b.num_faces() {
            let tb = b.tri(fb);
            for e in 0..3 {
                let (p, q) = (ta[e], ta[(e + 1) % 3]);
                best = best.min(segment_triangle_distance(p, q, tb[0], tb[1], tb[2]));
                let (p, q) = (tb[e], tb[(e + 1) % 3]);
                best = best.min(segment_triangle_distance(p, q, ta[0], ta[1], ta[2]));
            }
        }
    }
    best
}

#[test]
fn min_distance_between_icospheres() {
    let a = icosphere(2, 5.0, DVec3::ZERO);
    let b0 = icosphere(2, 5.0, DVec3::ZERO);
    // Rotate b so vertices do not face vertices (edge–edge closest pairs), then shift.
    let rot = glam::DQuat::from_axis_angle(DVec3::new(0.3, 1.0, 0.2).normalize(), 0.7);
    let mut b = b0.clone();
    for p in &mut b.positions {
        *p = (rot * p.as_dvec3() + DVec3::new(12.0, 0.3, -0.2)).as_vec3();
    }
    let d = min_distance_between(&a, &b);
    let brute = brute_min_distance(&a, &b);
    assert!((d - brute).abs() < 1e-9, "{d} vs {brute}");
    // The polyhedra are inscribed in spheres 2 mm apart: the gap is a bit more than 2.
    assert!((2.0 - 1e-6..2.6).contains(&d), "{d}");
    // Overlapping spheres: 0.
    let mut c = b0.clone();
    for p in &mut c.positions {
        p.x += 7.0;
    }
    assert_eq!(min_distance_between(&a, &c), 0.0);
    // Two parallel sheets 1 mm apart.
    assert!((min_distance_between(&grid_sheet(5, 0.0), &grid_sheet(5, 1.0)) - 1.0).abs() < 1e-12);
}

#[test]
fn segment_segment_cases() {
    let d = segment_segment_distance(
        DVec3::ZERO,
        DVec3::X,
        DVec3::new(0.5, 1.0, -1.0),
        DVec3::new(0.5, 1.0, 1.0),
    );
    assert!((d - 1.0).abs() < 1e-12);
    // Parallel, overlapping in projection.
    let d = segment_segment_distance(
        DVec3::ZERO,
        DVec3::X,
        DVec3::new(0.5, 2.0, 0.0),
        DVec3::new(3.0, 2.0, 0.0),
    );
    assert!((d - 2.0).abs() < 1e-12);
    // Parallel, disjoint.
    let d = segment_segment_distance(
        DVec3::ZERO,
        DVec3::X,
        DVec3::new(2.0, 0.0, 0.0),
        DVec3::new(3.0, 0.0, 0.0),
    );
    assert!((d - 1.0).abs() < 1e-12);
}

#[test]
fn stats_percentile_nearest_rank() {
    let d: Vec<f64> = (1..=100).map(|i| i as f64).collect();
    let s = DistanceStats::from_distances(&d);
    assert_eq!((s.p95, s.max, s.samples), (95.0, 100.0, 100));
    assert!((s.mean - 50.5).abs() < 1e-12);
    assert_eq!(DistanceStats::from_distances(&[]), DistanceStats::default());
}
