//! Measurements on meshes: enclosed volume, area, topology, and exact surface distances.
//!
//! Distances (see `docs/metrics.md`): every point-to-surface distance is the exact
//! Euclidean distance to the nearest triangle (f64, [`TriangleIndex`]); surfaces are
//! sampled by [`sample_points`] (vertices plus strictly interior points of every
//! triangle). All distance functions run in parallel with rayon and are deterministic.
use crate::mesh::{EdgeMap, Mesh};
use crate::union_find::UnionFind;
use glam::DVec3;
use rayon::prelude::*;

mod decimation_hausdorff;
mod surface_grid;
mod truth;
mod vertex_hausdorff;
pub use decimation_hausdorff::decimation_hausdorff;
pub use surface_grid::SurfaceGrid;
pub use truth::truth_distances;
pub(crate) use vertex_hausdorff::vertex_face_table;
pub use vertex_hausdorff::vertex_hausdorff;
pub mod voxel;

/// Enclosed volume by signed tetrahedra (f64), mm³.
///
/// The tetrahedra are taken from the centre of the mesh's bounding box rather than from
/// the world origin: for a closed mesh the sum is the same, but a model lying 600 mm from
/// the origin (patient coordinates) would otherwise lose digits to cancellation.
pub fn enclosed_volume(mesh: &Mesh) -> f64 {
    if mesh.positions.is_empty() {
        return 0.0;
    }
    let (lo, hi) = mesh.positions.iter().fold(
        (
            glam::Vec3::splat(f32::INFINITY),
            glam::Vec3::splat(f32::NEG_INFINITY),
        ),
        |(lo, hi), &p| (lo.min(p), hi.max(p)),
    );
    let o = ((lo + hi) * 0.5).as_dvec3();
    let mut v = 0.0;
    for f in 0..mesh.num_faces() {
        let [a, b, c] = mesh.tri(f);
        v += (a - o).dot((b - o).cross(c - o));
    }
    v / 6.0
}

/// Surface area, mm².
pub fn area(mesh: &Mesh) -> f64 {
    (0..mesh.num_faces())
        .map(|f| {
            let [a, b, c] = mesh.tri(f);
            0.5 * (b - a).cross(c - a).length()
        })
        .sum()
}

/// Topology summary.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct Topology {
    /// Vertices referenced by faces.
    pub vertices: usize,
    /// Faces.
    pub faces: usize,
    /// Undirected edges.
    pub edges: usize,
    /// Edges with exactly one face.
    pub boundary_edges: usize,
    /// Edges with three or more faces.
    pub nonmanifold_edges: usize,
    /// Vertices whose incident faces do not form a single fan.
    pub nonmanifold_vertices: usize,
    /// Interior edges traversed in the same direction by both faces (inconsistent winding).
    pub inconsistent_edges: usize,
    /// Euler characteristic V − E + F.
    pub euler: i64,
    /// Connected components (by shared edges).
    pub components: usize,
}

impl Topology {
    /// Closed: no boundary edge.
    pub fn closed(&self) -> bool {
        self.boundary_edges == 0
    }
    /// 2-manifold: no non-manifold edge or vertex, consistently oriented.
    pub fn manifold(&self) -> bool {
        self.nonmanifold_edges == 0
            && self.nonmanifold_vertices == 0
            && self.inconsistent_edges == 0
    }
}

/// Computes the topology summary.
///
/// Sort-based (no hashing): the 3F half-edges are sorted by undirected key, so a mesh of
/// millions of triangles is checked in well under a second. Vertex manifoldness uses a
/// union-find over corners: the two corners of a vertex in the faces on either side of a
/// two-face edge are joined; a vertex whose corners form more than one set has several
/// fans (a bow-tie or a pinch).
pub fn topology(mesh: &Mesh) -> Topology {
    let nf = mesh.num_faces();
    let nv = mesh.num_vertices();
    // (key, face * 3 + corner index of the edge's start, forward?)
    let mut he: Vec<(u64, u32, bool)> = Vec::with_capacity(nf * 3);
    for (f, t) in mesh.triangles.iter().enumerate() {
        for e in 0..3 {
            let (a, b) = (t[e], t[(e + 1) % 3]);
            let key = ((a.min(b) as u64) << 32) | a.max(b) as u64;
            he.push((key, (f * 3 + e) as u32, a < b));
        }
    }
    he.par_sort_unstable_by_key(|h| (h.0, h.1));
    let mut t = Topology {
        faces: nf,
        ..Default::default()
    };
    let mut corners = UnionFind::new(nf * 3);
    let mut faces = UnionFind::new(nf);
    let corner_of = |f: usize, v: u32| -> usize {
        let tri = mesh.triangles[f];
        f * 3 + tri.iter().position(|&x| x == v).expect("vertex of face")
    };
    let mut i = 0;
    while i < he.len() {
        let mut j = i + 1;
        while j < he.len() && he[j].0 == he[i].0 {
            j += 1;
        }
        t.edges += 1;
        let n = j - i;
        match n {
            1 => t.boundary_edges += 1,
            2 => {
                let (f1, f2) = ((he[i].1 / 3) as usize, (he[i + 1].1 / 3) as usize);
                if he[i].2 == he[i + 1].2 {
                    t.inconsistent_edges += 1;
                }
                let (a, b) = ((he[i].0 >> 32) as u32, he[i].0 as u32);
                corners.union(corner_of(f1, a), corner_of(f2, a));
                corners.union(corner_of(f1, b), corner_of(f2, b));
                faces.union(f1, f2);
            }
            _ => {
                t.nonmanifold_edges += 1;
                for k in i + 1..j {
                    faces.union((he[i].1 / 3) as usize, (he[k].1 / 3) as usize);
                }
            }
        }
        i = j;
    }
    let mut fans = vec![0u32; nv];
    for c in 0..nf * 3 {
        let v = mesh.triangles[c / 3][c % 3] as usize;
        if corners.find(c) == c {
            fans[v] += 1;
        }
    }
    t.vertices = fans.iter().filter(|&&k| k > 0).count();
    t.nonmanifold_vertices = fans.iter().filter(|&&k| k > 1).count();
    t.components = (0..nf).filter(|&f| faces.find(f) == f).count();
    t.euler = t.vertices as i64 - t.edges as i64 + t.faces as i64;
    t
}

/// Distance statistics (mm).
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct DistanceStats {
    /// Mean.
    pub mean: f64,
    /// 95th percentile.
    pub p95: f64,
    /// Maximum.
    pub max: f64,
    /// Number of sample points.
    pub samples: usize,
}

impl DistanceStats {
    /// Statistics of a list of non-negative distances. The mean is summed in input order
    /// (deterministic); the 95th percentile is the nearest-rank value (the smallest value
    /// with at least 95 % of the samples at or below it). An empty list gives all zeros.
    pub fn from_distances(d: &[f64]) -> Self {
        if d.is_empty() {
            return DistanceStats::default();
        }
        let mean = d.iter().sum::<f64>() / d.len() as f64;
        let mut s = d.to_vec();
        s.sort_by(f64::total_cmp);
        let rank = ((0.95 * s.len() as f64).ceil() as usize).clamp(1, s.len());
        DistanceStats {
            mean,
            p95: s[rank - 1],
            max: s[s.len() - 1],
            samples: d.len(),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Exact primitives (f64).
// ---------------------------------------------------------------------------------------

/// Closest point to `p` on the (closed, filled) triangle `abc`.
///
/// Ericson's Voronoi-region walk (Real-Time Collision Detection §5.1.5): the vertex
/// regions, then the edge regions, then the face. Degenerate (zero-area) triangles are
/// handled as the union of their three edges.
pub fn closest_point_on_triangle(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> DVec3 {
    let ab = b - a;
    let ac = c - a;
    let n2 = ab.cross(ac).length_squared();
    let scale = ab.length_squared().max(ac.length_squared());
    if n2.is_nan() || n2 <= 1e-24 * scale * scale {
        // Degenerate: segment or point.
        let cands = [
            closest_point_on_segment(p, a, b),
            closest_point_on_segment(p, b, c),
            closest_point_on_segment(p, c, a),
        ];
        return cands
            .into_iter()
            .min_by(|x, y| {
                (*x - p)
                    .length_squared()
                    .total_cmp(&(*y - p).length_squared())
            })
            .expect("three candidates");
    }
    let ap = p - a;
    let d1 = ab.dot(ap);
    let d2 = ac.dot(ap);
    if d1 <= 0.0 && d2 <= 0.0 {
        return a;
    }
    let bp = p - b;
    let d3 = ab.dot(bp);
    let d4 = ac.dot(bp);
    if d3 >= 0.0 && d4 <= d3 {
        return b;
    }
    let vc = d1 * d4 - d3 * d2;
    if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
        return a + ab * (d1 / (d1 - d3));
    }
    let cp = p - c;
    let d5 = ab.dot(cp);
    let d6 = ac.dot(cp);
    if d6 >= 0.0 && d5 <= d6 {
        return c;
    }
    let vb = d5 * d2 - d1 * d6;
    if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
        return a + ac * (d2 / (d2 - d6));
    }
    let va = d3 * d6 - d5 * d4;
    if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
        let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
        return b + (c - b) * w;
    }
    let denom = 1.0 / (va + vb + vc);
    a + ab * (vb * denom) + ac * (vc * denom)
}

/// Exact Euclidean distance from `p` to the filled triangle `abc` (mm).
pub fn point_triangle_distance(p: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    (closest_point_on_triangle(p, a, b, c) - p).length()
}

/// Closest point to `p` on the segment `ab`.
pub fn closest_point_on_segment(p: DVec3, a: DVec3, b: DVec3) -> DVec3 {
    let ab = b - a;
    let l2 = ab.length_squared();
    if l2 == 0.0 {
        return a;
    }
    a + ab * ((p - a).dot(ab) / l2).clamp(0.0, 1.0)
}

/// Distance between the segments `p0p1` and `q0q1` (exact up to rounding).
pub fn segment_segment_distance(p0: DVec3, p1: DVec3, q0: DVec3, q1: DVec3) -> f64 {
    let d1 = p1 - p0;
    let d2 = q1 - q0;
    let r = p0 - q0;
    let a = d1.length_squared();
    let e = d2.length_squared();
    let f = d2.dot(r);
    let (s, t);
    if a <= f64::MIN_POSITIVE && e <= f64::MIN_POSITIVE {
        return r.length();
    }
    if a <= f64::MIN_POSITIVE {
        s = 0.0;
        t = (f / e).clamp(0.0, 1.0);
    } else {
        let c = d1.dot(r);
        if e <= f64::MIN_POSITIVE {
            t = 0.0;
            s = (-c / a).clamp(0.0, 1.0);
        } else {
            let b = d1.dot(d2);
            let denom = a * e - b * b;
            // Parallel segments: any s works for the line problem; pick 0 and clamp below.
            let s0 = if denom > 1e-14 * a * e {
                ((b * f - c * e) / denom).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let t0 = (b * s0 + f) / e;
            if t0 < 0.0 {
                t = 0.0;
                s = (-c / a).clamp(0.0, 1.0);
            } else if t0 > 1.0 {
                t = 1.0;
                s = ((b - c) / a).clamp(0.0, 1.0);
            } else {
                t = t0;
                s = s0;
            }
        }
    }
    ((p0 + d1 * s) - (q0 + d2 * t)).length()
}

/// Distance between the segment `p0p1` and the filled triangle `abc`: zero when the
/// segment pierces the triangle, else the minimum over the two endpoint-to-triangle and
/// three segment-to-edge distances (the closest pair of a segment and a triangle that do
/// not intersect always involves an endpoint or a triangle edge).
pub fn segment_triangle_distance(p0: DVec3, p1: DVec3, a: DVec3, b: DVec3, c: DVec3) -> f64 {
    if segment_pierces_triangle(p0, p1, a, b, c) {
        return 0.0;
    }
    let mut d = point_triangle_distance(p0, a, b, c).min(point_triangle_distance(p1, a, b, c));
    d = d.min(segment_segment_distance(p0, p1, a, b));
    d = d.min(segment_segment_distance(p0, p1, b, c));
    d.min(segment_segment_distance(p0, p1, c, a))
}

/// True when the segment crosses (or touches) the plane of the triangle at a point inside
/// the triangle. Coplanar segments report false (their distance is found via the edges).
fn segment_pierces_triangle(p0: DVec3, p1: DVec3, a: DVec3, b: DVec3, c: DVec3) -> bool {
    let n = (b - a).cross(c - a);
    if n.length_squared() == 0.0 {
        return false;
    }
    let s0 = n.dot(p0 - a);
    let s1 = n.dot(p1 - a);
    if (s0 > 0.0 && s1 > 0.0) || (s0 < 0.0 && s1 < 0.0) || s0 == s1 {
        return false;
    }
    let x = p0 + (p1 - p0) * (s0 / (s0 - s1));
    let e0 = n.dot((b - a).cross(x - a));
    let e1 = n.dot((c - b).cross(x - b));
    let e2 = n.dot((a - c).cross(x - c));
    e0 >= 0.0 && e1 >= 0.0 && e2 >= 0.0
}

// ---------------------------------------------------------------------------------------
// Spatial index: balls (centre, radius) in size classes.
// ---------------------------------------------------------------------------------------

/// Items (triangles, edges) summarised by a bounding ball, bucketed into size classes so
/// that one large item cannot inflate the search radius for all the small ones.
struct BallIndex {
    classes: Vec<BallClass>,
}

struct BallClass {
    tree: kiddo::ImmutableKdTree<f64, 3>,
    /// Item id per tree entry (tree item `n` is `ids[n]`).
    ids: Vec<u32>,
    /// Largest ball radius in the class.
    rmax: f64,
}

impl BallIndex {
    fn new(centres: &[[f64; 3]], radii: &[f64]) -> Self {
        let mut buckets: std::collections::BTreeMap<i32, Vec<u32>> = Default::default();
        for (i, &r) in radii.iter().enumerate() {
            // Radius classes by powers of two: within a class rmax < 2 × rmin.
            let key = if r > 0.0 {
                r.log2().floor().clamp(-60.0, 60.0) as i32
            } else {
                -61
            };
            buckets.entry(key).or_default().push(i as u32);
        }
        let classes = buckets
            .into_values()
            .map(|ids| {
                let pts: Vec<[f64; 3]> = ids.iter().map(|&i| centres[i as usize]).collect();
                let rmax = ids.iter().map(|&i| radii[i as usize]).fold(0.0, f64::max);
                let tree =
                    kiddo::ImmutableKdTree::new_from_slice(&pts).expect("u32 item ids suffice");
                BallClass { tree, ids, rmax }
            })
            .collect();
        BallIndex { classes }
    }

    /// Per class, the item whose centre is nearest to `p`.
    fn nearest_centres(&self, p: DVec3) -> impl Iterator<Item = u32> + '_ {
        let q = p.to_array();
        self.classes.iter().map(move |cl| {
            let n = cl
                .tree
                .query(&q)
                .nearest_one::<kiddo::SquaredEuclidean<f64>>()
                .execute();
            cl.ids[n.item as usize]
        })
    }

    /// Calls `f(id)` for every item whose ball may come within `reach` of `p`, i.e. every
    /// item with `|p − centre| − radius ≤ reach` is visited (plus possibly a few more).
    fn for_each_within(&self, p: DVec3, reach: f64, mut f: impl FnMut(u32)) {
        let q = p.to_array();
        for cl in &self.classes {
            let r = reach + cl.rmax;
            let hits = cl
                .tree
                .query(&q)
                .within::<kiddo::SquaredEuclidean<f64>>(r * r)
                .unsorted()
                .execute();
            for h in hits {
                f(cl.ids[h.item as usize]);
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// TriangleIndex.
// ---------------------------------------------------------------------------------------

/// The nearest point of a mesh to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Nearest {
    /// Exact Euclidean distance (mm).
    pub distance: f64,
    /// Index of the (a) nearest triangle.
    pub triangle: usize,
    /// The closest point on that triangle (world mm).
    pub point: DVec3,
}

/// Exact nearest-triangle queries on a mesh, reusable across many queries.
///
/// Built once per mesh: each triangle is summarised by its centroid `c_t` and bounding
/// radius `r_t = max |v − c_t|` over its corners, and the triangles are split into
/// power-of-two size classes, one k-d tree (kiddo) on the centroids per class.
///
/// **Why the true nearest triangle is always found.** A triangle is the convex hull of its
/// corners, all within `r_t` of `c_t`, so every point of it lies in that ball and
/// `d(p, t) ≥ |p − c_t| − r_t`. A query first takes, per class, the triangle whose centroid
/// is nearest and evaluates its exact distance; the smallest of these, `U`, is the distance
/// to an actual triangle, so the answer is `≤ U`. Any triangle `t` that could beat `U`
/// satisfies `|p − c_t| − r_t < U`, i.e. `|p − c_t| < U + r_t ≤ U + rmax(class)`. A radius
/// query of `U + rmax` per class therefore returns a superset of all triangles that can
/// be nearer than `U`; each candidate whose lower bound `|p − c_t| − r_t` is below the
/// running best is evaluated exactly (Ericson's closest point, f64). Nothing is
/// approximate: the result equals a brute-force scan (ties may pick a different triangle
/// with the same distance). The size classes keep `rmax` within 2× of every radius in
/// its class, so a few large triangles do not blow up the candidate sets of small ones.
pub struct TriangleIndex {
    tris: Vec<[DVec3; 3]>,
    centres: Vec<DVec3>,
    radii: Vec<f64>,
    balls: Option<BallIndex>,
}

impl TriangleIndex {
    /// Builds the index over all triangles of `mesh` (positions converted to f64).
    pub fn new(mesh: &Mesh) -> Self {
        Self::from_triangles((0..mesh.num_faces()).map(|f| mesh.tri(f)).collect())
    }

    /// Builds the index over a triangle soup (ids are the positions in `tris`).
    pub fn from_triangles(tris: Vec<[DVec3; 3]>) -> Self {
        let centres: Vec<DVec3> = tris.iter().map(|t| (t[0] + t[1] + t[2]) / 3.0).collect();
        let radii: Vec<f64> = tris
            .iter()
            .zip(&centres)
            .map(|(t, c)| t.iter().map(|v| (*v - *c).length()).fold(0.0, f64::max))
            .collect();
        let balls = if tris.is_empty() {
            None
        } else {
            let cs: Vec<[f64; 3]> = centres.iter().map(|c| c.to_array()).collect();
            Some(BallIndex::new(&cs, &radii))
        };
        TriangleIndex {
            tris,
            centres,
            radii,
            balls,
        }
    }

    /// Number of indexed triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// True when the mesh had no triangle.
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// The exact nearest point of the mesh to `p`; `None` for an empty mesh.
    pub fn nearest(&self, p: DVec3) -> Option<Nearest> {
        let balls = self.balls.as_ref()?;
        let eval = |t: u32| {
            let [a, b, c] = self.tris[t as usize];
            let q = closest_point_on_triangle(p, a, b, c);
            Nearest {
                distance: (q - p).length(),
                triangle: t as usize,
                point: q,
            }
        };
        let mut best = balls
            .nearest_centres(p)
            .map(eval)
            .min_by(|x, y| {
                x.distance
                    .total_cmp(&y.distance)
                    .then(x.triangle.cmp(&y.triangle))
            })
            .expect("at least one class");
        let reach = best.distance;
        balls.for_each_within(p, reach, |t| {
            let lower = (p - self.centres[t as usize]).length() - self.radii[t as usize];
            if lower <= best.distance {
                let n = eval(t);
                // Deterministic tie-break: smaller triangle id.
                if n.distance < best.distance
                    || (n.distance == best.distance && n.triangle < best.triangle)
                {
                    best = n;
                }
            }
        });
        Some(best)
    }

    /// The exact nearest point of the mesh to `p` when it is closer than `reach`; `None`
    /// when no point of the mesh is (or the mesh is empty). Much cheaper than
    /// [`TriangleIndex::nearest`] for points far from the mesh: only triangles whose
    /// bounding ball comes within `reach` are looked at.
    pub fn nearest_within(&self, p: DVec3, reach: f64) -> Option<Nearest> {
        let balls = self.balls.as_ref()?;
        if reach.is_nan() || reach <= 0.0 {
            return None;
        }
        let mut best: Option<Nearest> = None;
        let mut bound = reach;
        balls.for_each_within(p, reach, |t| {
            let lower = (p - self.centres[t as usize]).length() - self.radii[t as usize];
            if lower < bound {
                let [a, b, c] = self.tris[t as usize];
                let q = closest_point_on_triangle(p, a, b, c);
                let d = (q - p).length();
                let better = match &best {
                    None => d < bound,
                    Some(n) => d < n.distance || (d == n.distance && (t as usize) < n.triangle),
                };
                if better {
                    best = Some(Nearest {
                        distance: d,
                        triangle: t as usize,
                        point: q,
                    });
                    bound = d;
                }
            }
        });
        best
    }

    /// `min(distance(p), reach)`: exact below `reach`, `reach` otherwise.
    pub fn distance_within(&self, p: DVec3, reach: f64) -> f64 {
        self.nearest_within(p, reach).map_or(reach, |n| n.distance)
    }

    /// Exact distance from `p` to the mesh surface (`f64::INFINITY` for an empty mesh).
    pub fn distance(&self, p: DVec3) -> f64 {
        self.nearest(p).map_or(f64::INFINITY, |n| n.distance)
    }

    /// Minimum distance from the segment `p0p1` to the mesh surface, restricted to
    /// triangles that can come within `reach` of it; returns `reach` (or more) when none is
    /// closer. Used by [`min_distance_between`].
    fn segment_distance_within(&self, p0: DVec3, p1: DVec3, reach: f64) -> f64 {
        let Some(balls) = self.balls.as_ref() else {
            return f64::INFINITY;
        };
        let m = (p0 + p1) * 0.5;
        let h = (p1 - p0).length() * 0.5;
        let mut best = reach;
        // Every point of the segment is within h of m, so a triangle within `best` of the
        // segment has |m − c_t| − r_t ≤ best + h.
        balls.for_each_within(m, reach + h, |t| {
            let lower = (m - self.centres[t as usize]).length() - self.radii[t as usize] - h;
            if lower < best {
                let [a, b, c] = self.tris[t as usize];
                best = best.min(segment_triangle_distance(p0, p1, a, b, c));
            }
        });
        best
    }
}

// ---------------------------------------------------------------------------------------
// Sampling and one-sided / two-sided distances.
// ---------------------------------------------------------------------------------------

/// The smallest distance from any of `points` to the mesh of `index` (`INFINITY` when
/// either is empty): exact, with a shared shrinking search radius so that points far from
/// the mesh cost one empty range query each.
pub fn min_points_distance(points: &[DVec3], index: &TriangleIndex) -> f64 {
    use std::sync::atomic::{AtomicU64, Ordering};
    let Some(&first) = points.first() else {
        return f64::INFINITY;
    };
    let best = AtomicU64::new(index.distance(first).to_bits());
    points.par_iter().for_each(|&q| {
        let r = f64::from_bits(best.load(Ordering::Relaxed));
        if let Some(n) = index.nearest_within(q, r) {
            // Non-negative f64 bit patterns order like the values.
            best.fetch_min(n.distance.to_bits(), Ordering::Relaxed);
        }
    });
    f64::from_bits(best.into_inner())
}

/// Upper bound on the number of sample points the automatic spacing aims for per mesh.
pub const SAMPLE_BUDGET: usize = 1_000_000;

/// The sampling step [`distance_mesh_to_mesh`] and friends use for `mesh`: half the mean
/// edge length (≈ 4 interior samples per triangle), coarsened so that the interior samples
/// stay near [`SAMPLE_BUDGET`] for large meshes. Every triangle still gets at least one
/// interior sample (see [`sample_points`]), so a 1M-triangle mesh is measured with about
/// 1M + V points.
pub fn sample_spacing(mesh: &Mesh) -> f64 {
    let nf = mesh.num_faces();
    if nf == 0 {
        return 1.0;
    }
    let mut edge_sum = 0.0;
    for f in 0..nf {
        let [a, b, c] = mesh.tri(f);
        edge_sum += (b - a).length() + (c - b).length() + (a - c).length();
    }
    let mean_edge = edge_sum / (3 * nf) as f64;
    // n² samples per triangle with n = ceil(edge / spacing); an equilateral triangle of
    // side e has area 0.433 e², so the count is ≈ area / (0.433 spacing²).
    let by_budget = (area(mesh) / (0.433 * SAMPLE_BUDGET as f64)).sqrt();
    let s = (0.5 * mean_edge).max(by_budget);
    if s > 0.0 && s.is_finite() {
        s
    } else {
        1.0
    }
}

/// Points on the surface of `mesh`: every vertex referenced by a triangle, plus, per
/// triangle, the centroids of its `n × n` barycentric sub-triangles with
/// `n = max(1, ceil(longest edge / spacing_mm))`. Sub-triangle centroids are strictly
/// interior, so every triangle (even a sliver) gets at least one interior sample, and every
/// point of a triangle is within about `spacing_mm` of a sample. The order is deterministic
/// (vertices in index order, then triangles in order).
pub fn sample_points(mesh: &Mesh, spacing_mm: f64) -> Vec<DVec3> {
    assert!(spacing_mm > 0.0, "sample spacing must be > 0");
    let mut used = vec![false; mesh.num_vertices()];
    for t in &mesh.triangles {
        for &v in t {
            used[v as usize] = true;
        }
    }
    let mut out: Vec<DVec3> = mesh
        .positions
        .iter()
        .zip(&used)
        .filter(|(_, &u)| u)
        .map(|(p, _)| p.as_dvec3())
        .collect();
    let per_tri: Vec<Vec<DVec3>> = (0..mesh.num_faces())
        .into_par_iter()
        .map(|f| {
            let [a, b, c] = mesh.tri(f);
            let longest = (b - a).length().max((c - b).length()).max((a - c).length());
            let n = ((longest / spacing_mm).ceil() as usize).clamp(1, 4096);
            let inv = 1.0 / n as f64;
            let (u, v) = ((b - a) * inv, (c - a) * inv);
            let mut pts = Vec::with_capacity(n * n);
            for i in 0..n {
                for j in 0..n - i {
                    // Upward sub-triangle (i, j), (i+1, j), (i, j+1): centroid.
                    pts.push(a + u * (i as f64 + 1.0 / 3.0) + v * (j as f64 + 1.0 / 3.0));
                    if i + j + 1 < n {
                        // Downward sub-triangle (i+1, j), (i, j+1), (i+1, j+1).
                        pts.push(a + u * (i as f64 + 2.0 / 3.0) + v * (j as f64 + 2.0 / 3.0));
                    }
                }
            }
            pts
        })
        .collect();
    for p in per_tri {
        out.extend(p);
    }
    out
}

/// Exact distances from each point to the mesh surface (parallel, order preserved).
fn distances_to(points: &[DVec3], index: &TriangleIndex) -> Vec<f64> {
    points
        .par_iter()
        .with_min_len(256)
        .map(|&p| index.distance(p))
        .collect()
}

/// One-sided distance from points sampled on `a` (vertices and inside faces, spacing from
/// [`sample_spacing`]) to the surface `b` (exact point-to-triangle via [`TriangleIndex`]).
/// An empty `b` gives infinite distances; an empty `a` gives zero samples.
pub fn distance_mesh_to_mesh(a: &Mesh, b: &Mesh) -> DistanceStats {
    let index = TriangleIndex::new(b);
    let pts = sample_points(a, sample_spacing(a));
    DistanceStats::from_distances(&distances_to(&pts, &index))
}

/// Symmetric Hausdorff statistics: `(a → b, b → a)`, each as [`distance_mesh_to_mesh`].
/// The Hausdorff distance is the larger of the two maxima.
pub fn hausdorff(a: &Mesh, b: &Mesh) -> (DistanceStats, DistanceStats) {
    (distance_mesh_to_mesh(a, b), distance_mesh_to_mesh(b, a))
}

/// |sdf| at points sampled on the mesh: the one-sided distance mesh → truth surface when
/// `sdf` is an exact signed distance (e.g. a phantom's `sdf` for one label).
pub fn distance_to_sdf(mesh: &Mesh, sdf: &(dyn Fn(DVec3) -> f64 + Sync)) -> DistanceStats {
    let pts = sample_points(mesh, sample_spacing(mesh));
    let d: Vec<f64> = pts
        .par_iter()
        .with_min_len(256)
        .map(|&p| sdf(p).abs())
        .collect();
    DistanceStats::from_distances(&d)
}

/// Exact distances from given points (e.g. a phantom's `surface_samples`, the truth →
/// mesh direction) to the mesh surface.
pub fn distance_points_to_mesh(points: &[DVec3], mesh: &Mesh) -> DistanceStats {
    let index = TriangleIndex::new(mesh);
    DistanceStats::from_distances(&distances_to(points, &index))
}

/// Exact minimum distance between the surfaces of `a` and `b` (mm); 0 when they touch or
/// intersect, `f64::INFINITY` when either is empty.
///
/// Method: the distance between two triangles is attained between an edge of one and the
/// other triangle (a vertex–face pair is an edge endpoint; an intersection is an edge
/// piercing a face). First an upper bound `U` = the smallest vertex-to-surface distance
/// both ways (exact, via [`TriangleIndex`]); then every edge of each mesh is tested
/// exactly ([`segment_triangle_distance`]) against the triangles of the other that can
/// come within `U` of it (ball pruning as in [`TriangleIndex`]). Parallel; the minimum is
/// order independent, hence deterministic.
pub fn min_distance_between(a: &Mesh, b: &Mesh) -> f64 {
    if a.num_faces() == 0 || b.num_faces() == 0 {
        return f64::INFINITY;
    }
    let ia = TriangleIndex::new(a);
    let ib = TriangleIndex::new(b);
    let vert_min = |m: &Mesh, idx: &TriangleIndex| -> f64 {
        m.triangles
            .iter()
            .flatten()
            .map(|&v| v as usize)
            .collect::<std::collections::BTreeSet<usize>>()
            .into_par_iter()
            .map(|v| idx.distance(m.positions[v].as_dvec3()))
            .reduce(|| f64::INFINITY, f64::min)
    };
    let u = vert_min(a, &ib).min(vert_min(b, &ia));
    if u == 0.0 {
        return 0.0;
    }
    let edge_min = |m: &Mesh, other: &TriangleIndex| -> f64 {
        let edges: Vec<(u32, u32)> = EdgeMap::new(m).edges.keys().copied().collect();
        edges
            .into_par_iter()
            .map(|(x, y)| {
                other.segment_distance_within(
                    m.positions[x as usize].as_dvec3(),
                    m.positions[y as usize].as_dvec3(),
                    u,
                )
            })
            .reduce(|| f64::INFINITY, f64::min)
    };
    u.min(edge_min(a, &ib)).min(edge_min(b, &ia))
}

/// For every vertex of every mesh: is it within `margin` (mm, inclusive) of another of
/// the meshes? Exact (point-to-triangle). One [`TriangleIndex`] per mesh, built once; a
/// vertex only queries the meshes whose bounding box comes within `margin` of it, each
/// with a query bounded by `margin`, so the cost grows with the vertices near other
/// meshes, not with the number of mesh pairs.
pub fn within_margin_of_others(meshes: &[&Mesh], margin: f64) -> Vec<Vec<bool>> {
    let boxes: Vec<(DVec3, DVec3)> = meshes
        .iter()
        .map(|m| {
            m.positions.iter().fold(
                (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY)),
                |(lo, hi), p| (lo.min(p.as_dvec3()), hi.max(p.as_dvec3())),
            )
        })
        .collect();
    let near_box = |p: DVec3, (lo, hi): (DVec3, DVec3)| {
        let d = (lo - p).max(p - hi).max(DVec3::ZERO);
        d.length() <= margin
    };
    // Index only the meshes some other mesh's box comes near.
    let needed: Vec<bool> = (0..meshes.len())
        .map(|j| {
            (0..meshes.len()).any(|i| {
                i != j && {
                    let (a, b) = (boxes[i], boxes[j]);
                    let gap = (a.0 - b.1).max(b.0 - a.1).max(DVec3::ZERO);
                    gap.length() <= margin
                }
            })
        })
        .collect();
    let index: Vec<Option<TriangleIndex>> = meshes
        .par_iter()
        .zip(&needed)
        .map(|(m, &n)| n.then(|| TriangleIndex::new(m)))
        .collect();
    // A hair above the margin, so a distance equal to it is found.
    let reach = margin * (1.0 + 1e-12) + 1e-12;
    (0..meshes.len())
        .map(|i| {
            let others: Vec<usize> = (0..meshes.len())
                .filter(|&j| j != i && index[j].is_some())
                .collect();
            meshes[i]
                .positions
                .par_iter()
                .with_min_len(1024)
                .map(|p| {
                    let p = p.as_dvec3();
                    others.iter().any(|&j| {
                        near_box(p, boxes[j])
                            && index[j]
                                .as_ref()
                                .and_then(|x| x.nearest_within(p, reach))
                                .is_some_and(|n| n.distance <= margin)
                    })
                })
                .collect()
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use glam::Vec3;

    fn tetra() -> Mesh {
        Mesh {
            positions: vec![Vec3::ZERO, Vec3::X, Vec3::Y, Vec3::Z],
            triangles: vec![[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]],
            ..Default::default()
        }
    }

    #[test]
    fn tetrahedron_volume_and_topology() {
        let m = tetra();
        assert!((enclosed_volume(&m) - 1.0 / 6.0).abs() < 1e-12);
        let t = topology(&m);
        assert_eq!((t.vertices, t.edges, t.faces, t.euler), (4, 6, 4, 2));
        assert!(t.closed() && t.manifold());
        assert_eq!(t.components, 1);
    }

    #[test]
    fn detects_boundary_flip_and_bowtie() {
        let mut m = tetra();
        m.triangles.pop();
        let t = topology(&m);
        assert_eq!(t.boundary_edges, 3);
        let mut m = tetra();
        m.triangles[3] = [1, 3, 2];
        assert_eq!(topology(&m).inconsistent_edges, 3);
        // Two tetrahedra sharing one vertex: a non-manifold vertex.
        let mut a = tetra();
        let mut b = tetra();
        for p in &mut b.positions {
            *p = -*p;
        }
        for t in &mut b.triangles {
            t.swap(1, 2);
        }
        let off = a.positions.len() as u32;
        a.append(&b);
        for t in a.triangles.iter_mut().skip(4) {
            for v in t.iter_mut() {
                if *v == off {
                    *v = 0;
                }
            }
        }
        let t = topology(&a);
        assert_eq!(t.nonmanifold_vertices, 1);
        assert_eq!(t.nonmanifold_edges, 0);
    }
}
