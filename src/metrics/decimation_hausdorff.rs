//! Vertex-sampled two-sided Hausdorff distance between a surface and a decimation of it,
//! found through the decimator's collapse map with bounded exact queries.

use super::vertex_hausdorff::vertex_faces;
use super::{point_triangle_distance, SurfaceGrid};
use crate::mesh::Mesh;
use glam::DVec3;
use rayon::prelude::*;

/// Vertex-sampled two-sided Hausdorff distance between a surface `a` and a decimation `b`
/// of it (mm): the largest exact distance from a vertex of either to the other surface,
/// the same value as querying every vertex against a [`super::TriangleIndex`] of the other mesh,
/// at a fraction of the cost.
///
/// `map[v]` is the vertex of `b` that vertex `v` of `a` was collapsed into (as returned by
/// [`crate::decimate::qem::decimate_qem_mapped`]; `u32::MAX` = unknown). It only serves to
/// find a near triangle quickly, so a wrong entry costs time, never correctness:
///
/// 1. **Upper bounds from the collapse map.** A vertex `v` of `a` is at most its distance
///    to `w = map[v]` (a point of `b`: one length per vertex). The 1 024 vertices of the
///    largest such bounds are made exact, which gives a first lower bound of the maximum;
///    only the vertices whose bound exceeds it get the tighter ring bound `u_v`, the
///    distance to the faces of `b` around `w` (branch and bound over the ring: faces in
///    increasing plane/box lower bound, exact distances until the next lower bound cannot
///    win, about 1.7 of 6), cluster by cluster. A vertex `w` of `b` is at most its
///    distance to the nearest used vertex of its cluster, and where that can beat the
///    `a → b` maximum, its distance `u_w` to the faces of `a` around the cluster (the part
///    of `a` merged into it and its rim).
/// 2. **Exact values only where the maximum can be.** Vertices are taken in decreasing
///    `u`, a chunk at a time, and queried exactly on a [`SurfaceGrid`] of the other mesh
///    (built when the first chunk needs it; a point within `u` of the surface reads a few
///    cells). Once the next bound is no larger than the largest exact distance found, no
///    later vertex can exceed it and the search stops. On a decimation the bounds are
///    nearly tight, so usually one chunk per direction (and none at all for `b → a` when
///    its bounds stay below the `a → b` maximum) is evaluated. (A pass over the other
///    mesh's triangles against a k-d tree of the chunk's points did the same before; on
///    a 121-label atlas it was half the measurement, for the large labels' chunks.)
///
/// `f64::INFINITY` when `b` has no face but `a` has; 0 when both are empty.
pub fn decimation_hausdorff(a: &Mesh, b: &Mesh, map: &[u32]) -> f64 {
    decimation_hausdorff_probing(a, b, map, PROBE)
}

/// [`decimation_hausdorff`] with the first lower bound taken from `probe` vertices (any
/// number gives the same value; 0 leaves the whole search to the refinement).
fn decimation_hausdorff_probing(a: &Mesh, b: &Mesh, map: &[u32], probe: usize) -> f64 {
    assert_eq!(map.len(), a.num_vertices(), "one map entry per vertex of a");
    if a.num_faces() == 0 || b.num_faces() == 0 {
        return if a.num_faces() == b.num_faces() {
            0.0
        } else {
            f64::INFINITY
        };
    }
    let pa: Vec<DVec3> = a.positions.iter().map(|p| p.as_dvec3()).collect();
    let pb: Vec<DVec3> = b.positions.iter().map(|p| p.as_dvec3()).collect();
    let (used_a, used_b) = (used(a), used(b));
    let (cstart, members) = clusters(map, pb.len());
    let grid_b = LazyGrid::new(b, &pb);
    let grid_a = LazyGrid::new(a, &pa);

    // a → b. Cheap bounds first: the distance to the vertex w = map[v] itself (a point of
    // b). A lower bound of the answer from the vertices of the largest cheap bounds, made
    // exact; ring bounds only for the vertices whose cheap bound exceeds it.
    let cheap: Vec<f64> = (0..pa.len())
        .into_par_iter()
        .with_min_len(4096)
        .map(|v| match map[v] as usize {
            w if w < pb.len() && used_b[w] => (pa[v] - pb[w]).length(),
            _ => f64::INFINITY,
        })
        .collect();
    let lower = exact_max_of_largest(&pa, &cheap, &used_a, &grid_b, probe);
    let ua = ring_bounds(&pa, &pb, b, &cstart, &members, &cheap, lower);
    let h = refine_max(&pa, &ua, &used_a, &grid_b, lower);
    drop(grid_b); // not needed for b → a: one grid at a time

    // b → a: the distance to the nearest vertex of w's cluster that a face of a uses (a
    // point of a's surface), and where that can beat h, the distance to the faces of a
    // around the cluster.
    let ub: Vec<f64> = (0..pb.len())
        .into_par_iter()
        .with_min_len(1024)
        .map(|w| {
            members[cstart[w] as usize..cstart[w + 1] as usize]
                .iter()
                .filter(|&&v| used_a[v as usize])
                .map(|&v| (pb[w] - pa[v as usize]).length())
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    let ub = if ub.iter().zip(&used_b).any(|(&u, &k)| k && u > h) {
        cluster_face_bounds(&pa, &pb, a, &cstart, &members, &ub, h)
    } else {
        ub
    };
    refine_max(&pb, &ub, &used_b, &grid_a, h)
}

/// Vertices of `a` whose exact distance gives the first lower bound of the `a → b`
/// maximum: those of the largest cheap bounds.
const PROBE: usize = 1024;

/// Which vertices are used by a face (only they count, as for a vertex-sampled distance
/// of a surface).
fn used(m: &Mesh) -> Vec<bool> {
    let mut u = vec![false; m.num_vertices()];
    for t in &m.triangles {
        for &v in t {
            u[v as usize] = true;
        }
    }
    u
}

/// A [`SurfaceGrid`] of a mesh's triangles, built when first asked for.
struct LazyGrid<'m> {
    mesh: &'m Mesh,
    pos: &'m [DVec3],
    grid: std::sync::OnceLock<SurfaceGrid>,
}

impl<'m> LazyGrid<'m> {
    fn new(mesh: &'m Mesh, pos: &'m [DVec3]) -> Self {
        LazyGrid {
            mesh,
            pos,
            grid: std::sync::OnceLock::new(),
        }
    }

    /// The exact distance from `p` to the mesh.
    fn distance(&self, p: DVec3) -> f64 {
        let g = self.grid.get_or_init(|| {
            SurfaceGrid::with_mean_edge_cells(
                self.mesh
                    .triangles
                    .par_iter()
                    .map(|t| t.map(|v| self.pos[v as usize]))
                    .collect(),
                2.0,
                1.0,
            )
        });
        g.nearest(p).map_or(f64::INFINITY, |n| n.distance)
    }
}

/// The largest exact distance to `target` of the (at most) `k` used points of largest
/// finite `bound` (0 when there is none): a lower bound of the maximum over all.
fn exact_max_of_largest(
    points: &[DVec3],
    bound: &[f64],
    used: &[bool],
    target: &LazyGrid,
    k: usize,
) -> f64 {
    let mut top: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| used[i as usize] && bound[i as usize].is_finite())
        .collect();
    let by_bound = |x: &u32, y: &u32| {
        bound[*y as usize]
            .total_cmp(&bound[*x as usize])
            .then(x.cmp(y))
    };
    if top.len() > k {
        top.select_nth_unstable_by(k, by_bound);
        top.truncate(k);
    }
    top.par_iter()
        .map(|&i| target.distance(points[i as usize]))
        .reduce(|| 0.0, f64::max)
}

/// Per vertex `v` of `a` whose `cheap` bound exceeds `lower`: its distance to the faces of
/// `b` around `map[v]`, by branch and bound (the face of the smallest lower bound — plane
/// distance, box gap — first, the others only where their bound can beat it: the same
/// minimum as evaluating all). Cluster by cluster, so each ring is gathered once for all
/// its vertices. Elsewhere the cheap bound (≤ `lower`, so never refined).
fn ring_bounds(
    pa: &[DVec3],
    pb: &[DVec3],
    b: &Mesh,
    cstart: &[u32],
    members: &[u32],
    cheap: &[f64],
    lower: f64,
) -> Vec<f64> {
    let tri = |t: [u32; 3]| [pb[t[0] as usize], pb[t[1] as usize], pb[t[2] as usize]];
    let (start, faces) = vertex_faces(b);
    const RUN: usize = 512;
    // `by_member[k]` is the bound of vertex `members[k]`.
    let by_member: Vec<f64> = (0..pb.len().div_ceil(RUN))
        .into_par_iter()
        .flat_map_iter(|run| {
            let mut out = Vec::new();
            let mut ring: Vec<([DVec3; 3], FaceBound)> = Vec::new();
            let mut lo: Vec<f64> = Vec::new();
            for w in run * RUN..((run + 1) * RUN).min(pb.len()) {
                ring.clear();
                let cluster = &members[cstart[w] as usize..cstart[w + 1] as usize];
                for &v in cluster {
                    let c = cheap[v as usize];
                    if c <= lower {
                        out.push(c);
                        continue;
                    }
                    if ring.is_empty() {
                        ring.extend(faces[start[w] as usize..start[w + 1] as usize].iter().map(
                            |&f| {
                                let t = tri(b.triangles[f as usize]);
                                (t, FaceBound::of(t))
                            },
                        ));
                    }
                    let p = pa[v as usize];
                    lo.clear();
                    lo.extend(ring.iter().map(|(_, fb)| fb.lower_squared(p)));
                    let Some(first) = (0..lo.len()).min_by(|&x, &y| lo[x].total_cmp(&lo[y])) else {
                        out.push(f64::INFINITY);
                        continue;
                    };
                    let [x, y, z] = ring[first].0;
                    let mut best = point_triangle_distance(p, x, y, z);
                    for (k, &l) in lo.iter().enumerate() {
                        if k != first && l < best * best {
                            let [x, y, z] = ring[k].0;
                            best = best.min(point_triangle_distance(p, x, y, z));
                        }
                    }
                    out.push(best.min(c));
                }
            }
            out
        })
        .collect();
    let mut u = cheap.to_vec();
    for (&v, &d) in members.iter().zip(&by_member) {
        u[v as usize] = d;
    }
    u
}

/// Per vertex `w` of `b` whose `cheap` bound exceeds `lower`: its distance to the faces of
/// `a` that have a corner in its cluster (the part of `a` merged into it and its rim);
/// elsewhere the cheap bound.
fn cluster_face_bounds(
    pa: &[DVec3],
    pb: &[DVec3],
    a: &Mesh,
    cstart: &[u32],
    members: &[u32],
    cheap: &[f64],
    lower: f64,
) -> Vec<f64> {
    let (start, faces) = vertex_faces(a);
    (0..pb.len())
        .into_par_iter()
        .with_min_len(256)
        .map(|w| {
            let c = cheap[w];
            if c <= lower {
                return c;
            }
            members[cstart[w] as usize..cstart[w + 1] as usize]
                .iter()
                .flat_map(|&v| &faces[start[v as usize] as usize..start[v as usize + 1] as usize])
                .map(|&f| {
                    let t = a.triangles[f as usize];
                    point_triangle_distance(
                        pb[w],
                        pa[t[0] as usize],
                        pa[t[1] as usize],
                        pa[t[2] as usize],
                    )
                })
                .fold(c, f64::min)
        })
        .collect()
}

/// The largest of `lower` and the exact distances from `points[i]` (where `used[i]`) to
/// the `target`, given upper bounds `upper[i]` on them: points are made exact in
/// decreasing bound, a chunk at a time on the target's grid, until no bound left can win.
/// Points without a bound (a vertex the map does not place) are all queried.
fn refine_max(
    points: &[DVec3],
    upper: &[f64],
    used: &[bool],
    target: &LazyGrid,
    lower: f64,
) -> f64 {
    const CHUNK: usize = 1024;
    let mut order: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| used[i as usize] && upper[i as usize] > lower)
        .collect();
    order.par_sort_unstable_by(|&x, &y| {
        upper[y as usize]
            .total_cmp(&upper[x as usize])
            .then(x.cmp(&y))
    });
    let mut best = lower;
    let mut at = 0;
    while at < order.len() && upper[order[at] as usize] > best {
        // All unbounded points at once, then chunks in decreasing bound.
        let unbounded = order[at..].partition_point(|&i| upper[i as usize] == f64::INFINITY);
        let chunk = &order[at..(at + unbounded.max(CHUNK)).min(order.len())];
        at += chunk.len();
        best = chunk
            .par_iter()
            .with_min_len(64)
            .map(|&i| target.distance(points[i as usize]))
            .reduce(|| best, f64::max);
    }
    best
}

/// The vertices of `a` per vertex of `b` they were merged into, as CSR `(start, members)`
/// over `nb` clusters (members ascending; entries of `map` out of range are in none).
fn clusters(map: &[u32], nb: usize) -> (Vec<u32>, Vec<u32>) {
    let mut start = vec![0u32; nb + 1];
    for &w in map.iter().filter(|&&w| (w as usize) < nb) {
        start[w as usize + 1] += 1;
    }
    for i in 0..nb {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut members = vec![0u32; start[nb] as usize];
    for (v, &w) in map.iter().enumerate().filter(|(_, &w)| (w as usize) < nb) {
        members[fill[w as usize] as usize] = v as u32;
        fill[w as usize] += 1;
    }
    (start, members)
}

/// A lower bound of the distance from a point to a triangle: the larger of its distance
/// to the triangle's plane and to the triangle's bounding box.
struct FaceBound {
    /// Unit normal (zero for a degenerate triangle: no plane bound).
    n: DVec3,
    /// Plane offset `n · a`.
    d: f64,
    lo: DVec3,
    hi: DVec3,
}

impl FaceBound {
    fn of([a, b, c]: [DVec3; 3]) -> FaceBound {
        let n = (b - a).cross(c - a).normalize_or_zero();
        FaceBound {
            n,
            d: n.dot(a),
            lo: a.min(b).min(c),
            hi: a.max(b).max(c),
        }
    }

    /// The square of a lower bound of the exact point–triangle distance, up to rounding.
    /// Only which faces the ring search evaluates depends on it: should rounding skip a
    /// face that was a hair nearer, the ring bound is that hair looser and still an exact
    /// distance to a face of the target, i.e. still an upper bound.
    fn lower_squared(&self, p: DVec3) -> f64 {
        let gap = (self.lo - p)
            .max(p - self.hi)
            .max(DVec3::ZERO)
            .length_squared();
        let plane = self.n.dot(p) - self.d;
        gap.max(plane * plane)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::decimate::{decimate_qem_mapped, QemOptions};
    use crate::extract::marching_cubes::{marching_cubes, McOptions};
    use crate::metrics::distance_points_to_mesh;

    /// However few vertices the first lower bound comes from, the refinement finds the
    /// brute-force maximum (with 0, all of it is the refinement's), with the decimator's
    /// map and with a wrong one (whose loose bounds leave many chunks to refine).
    #[test]
    fn any_probe_gives_the_brute_force_value() {
        let lm = crate::phantom::load("vessel-tree").unwrap().voxelise();
        let label = lm.label_counts()[0].0;
        let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
        let (d, _, map) = decimate_qem_mapped(&m, &QemOptions::default());
        let pts = |x: &Mesh| x.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
        let brute = distance_points_to_mesh(&pts(&m), &d)
            .max
            .max(distance_points_to_mesh(&pts(&d), &m).max);
        let wrong: Vec<u32> = (0..map.len() as u32)
            .map(|v| (v * 7919) % d.num_vertices() as u32)
            .collect();
        for (name, map) in [("decimator's", &map), ("wrong", &wrong)] {
            for probe in [0, 1, 16, PROBE] {
                let got = decimation_hausdorff_probing(&m, &d, map, probe);
                assert!(
                    (got - brute).abs() <= 1e-9 * brute,
                    "{name} map, probe {probe}: {got} vs brute force {brute}"
                );
            }
        }
    }
}
