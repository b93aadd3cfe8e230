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

/// Below this many faces a batch is answered on the whole grid ([`LazyGrid::near`]).
const NEAR_MIN_FACES: usize = 200_000;

/// A [`SurfaceGrid`] of a mesh's triangles, built when first asked for.
struct LazyGrid<'m> {
    mesh: &'m Mesh,
    pos: &'m [DVec3],
    grid: std::sync::OnceLock<SurfaceGrid>,
    /// The mesh's longest edge and largest absolute coordinate, once asked for
    /// ([`LazyGrid::near`]).
    scale: std::sync::OnceLock<(f64, f64)>,
}

impl<'m> LazyGrid<'m> {
    fn new(mesh: &'m Mesh, pos: &'m [DVec3]) -> Self {
        LazyGrid {
            mesh,
            pos,
            grid: std::sync::OnceLock::new(),
            scale: std::sync::OnceLock::new(),
        }
    }

    /// The exact distance from `p` to the mesh.
    fn distance(&self, p: DVec3) -> f64 {
        self.whole()
            .nearest(p)
            .map_or(f64::INFINITY, |n| n.distance)
    }

    /// The grid of all the mesh's faces, built on the first call.
    fn whole(&self) -> &SurfaceGrid {
        self.grid.get_or_init(|| {
            SurfaceGrid::with_mean_edge_cells(
                self.mesh
                    .triangles
                    .par_iter()
                    .map(|t| t.map(|v| self.pos[v as usize]))
                    .collect(),
                2.0,
                1.0,
            )
        })
    }

    /// A face grid of only the faces that can be nearest to one of `queries`, each
    /// `(point, r)` with `r` an upper bound of the point's distance to the mesh; `None`
    /// (use [`LazyGrid::distance`]) when a bound is not finite, the whole grid is built
    /// already, the mesh has fewer than [`NEAR_MIN_FACES`] faces, or there are more than
    /// one query per 64 faces: then the filter keeps most faces or costs more than the
    /// grid it saves (atlas-like's label meshes, 10–30 k faces against the 1 024 probes,
    /// measured slower with it). When it would keep more than a quarter of the faces the
    /// whole grid is built instead (and `None` returned).
    ///
    /// A face within `r` of its point has its centroid within `r + L` of it (`L` the
    /// mesh's longest edge), so with cubic cells of `max r + L` the centroid lies in the
    /// point's cell or one of its 26 neighbours: one pass over the faces with one lookup
    /// each keeps every face a query can end on (its nearest over the kept faces is its
    /// nearest over all), instead of binning every face into the cells its box covers for
    /// the few thousand exact queries a measurement makes.
    fn near(&self, queries: &[(DVec3, f64)]) -> Option<SurfaceGrid> {
        self.near_with(queries, 1 << 27, NEAR_MIN_FACES)
    }

    /// [`LazyGrid::near`] with a bit set of at most `bitset_cells` cells (else sorted),
    /// for meshes of at least `min_faces` faces.
    fn near_with(
        &self,
        queries: &[(DVec3, f64)],
        bitset_cells: u64,
        min_faces: usize,
    ) -> Option<SurfaceGrid> {
        let nf = self.mesh.triangles.len();
        if queries.is_empty()
            || nf < min_faces
            || queries.len() > nf / 64
            || self.grid.get().is_some()
            || queries.iter().any(|q| !q.1.is_finite() || !q.0.is_finite())
        {
            return None;
        }
        let tri = |t: &[u32; 3]| t.map(|v| self.pos[v as usize]);
        let (lmax, mesh_extent) = *self.scale.get_or_init(|| {
            self.mesh
                .triangles
                .par_iter()
                .with_min_len(4096)
                .map(|t| {
                    let [a, b, c] = tri(t);
                    let l = (a - b).length().max((b - c).length()).max((c - a).length());
                    (l, a.abs().max(b.abs()).max(c.abs()).max_element())
                })
                .reduce(|| (0.0, 0.0), |x, y| (x.0.max(y.0), x.1.max(y.1)))
        });
        let rmax = queries.iter().map(|q| q.1).fold(0.0, f64::max);
        let cell = (rmax + lmax) * (1.0 + 1e-9);
        // Cells far beyond i64 (a tiny cell against large coordinates): the whole grid.
        let extent = queries
            .iter()
            .map(|q| q.0.abs().max_element())
            .fold(mesh_extent, f64::max);
        let representable = cell > 0.0 && extent / cell < 1e15; // false for NaN too
        if !representable {
            return None;
        }
        let key = |p: DVec3| {
            let k = (p / cell).floor();
            [k.x as i64, k.y as i64, k.z as i64]
        };
        let mut marks: Vec<[i64; 3]> = Vec::with_capacity(27 * queries.len());
        for q in queries {
            let k = key(q.0);
            for dz in -1..=1 {
                for dy in -1..=1 {
                    for dx in -1..=1 {
                        marks.push([k[0] + dx, k[1] + dy, k[2] + dz]);
                    }
                }
            }
        }
        // The marked cells as a bit set over their box (one lookup a face), or sorted
        // for a binary search when that box is too large.
        let lo = marks
            .iter()
            .fold([i64::MAX; 3], |m, k| [0, 1, 2].map(|a| m[a].min(k[a])));
        let hi = marks
            .iter()
            .fold([i64::MIN; 3], |m, k| [0, 1, 2].map(|a| m[a].max(k[a])));
        let dims = [0, 1, 2].map(|a| (hi[a] - lo[a] + 1) as u64);
        let cells = dims[0].saturating_mul(dims[1]).saturating_mul(dims[2]);
        let index = |k: [i64; 3]| -> Option<u64> {
            let d = [0, 1, 2].map(|a| k[a] - lo[a]);
            (0..3)
                .all(|a| d[a] >= 0 && (d[a] as u64) < dims[a])
                .then(|| d[0] as u64 + dims[0] * (d[1] as u64 + dims[1] * d[2] as u64))
        };
        let bits: Option<Vec<u64>> = (cells <= bitset_cells).then(|| {
            let mut b = vec![0u64; cells.div_ceil(64) as usize];
            for &k in &marks {
                let i = index(k).expect("a mark inside the marks' box");
                b[(i / 64) as usize] |= 1 << (i % 64);
            }
            b
        });
        if bits.is_none() {
            marks.sort_unstable();
            marks.dedup();
        }
        let marked = |k: [i64; 3]| match &bits {
            Some(b) => index(k).is_some_and(|i| b[(i / 64) as usize] >> (i % 64) & 1 == 1),
            None => marks.binary_search(&k).is_ok(),
        };
        let kept: Vec<[DVec3; 3]> = self
            .mesh
            .triangles
            .par_iter()
            .with_min_len(4096)
            .filter_map(|t| {
                let tr = tri(t);
                marked(key((tr[0] + tr[1] + tr[2]) / 3.0)).then_some(tr)
            })
            .collect();
        if kept.len() > nf / 4 {
            // The batch is spread over most of the mesh (e.g. a decimation's long edges
            // make the cells large): the whole grid, built once for every later query.
            drop(kept);
            self.whole();
            return None;
        }
        Some(SurfaceGrid::with_mean_edge_cells(kept, 2.0, 1.0))
    }
}

/// The exact distance from `p` to the target: on the filtered grid of the batch when
/// there is one ([`LazyGrid::near`]), else on the target's whole grid.
fn exact_distance(local: Option<&SurfaceGrid>, target: &LazyGrid, p: DVec3) -> f64 {
    match local {
        Some(g) => g.nearest(p).map_or(f64::INFINITY, |n| n.distance),
        None => target.distance(p),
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
    let queries: Vec<(DVec3, f64)> = top
        .iter()
        .map(|&i| (points[i as usize], bound[i as usize]))
        .collect();
    let local = target.near(&queries);
    top.par_iter()
        .map(|&i| exact_distance(local.as_ref(), target, points[i as usize]))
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
    let queries: Vec<(DVec3, f64)> = order
        .iter()
        .map(|&i| (points[i as usize], upper[i as usize]))
        .collect();
    let local = target.near(&queries);
    drop(queries);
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
            .map(|&i| exact_distance(local.as_ref(), target, points[i as usize]))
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

    /// The filtered grid of a batch answers each query with its exact distance to the
    /// whole mesh, whatever its bound (tight, loose, or a point far off the surface), and
    /// is refused where it cannot be right (an unbounded query) or does not pay.
    #[test]
    fn near_grid_gives_the_whole_meshs_distance() {
        let lm = crate::phantom::load("vessel-tree").unwrap().voxelise();
        let label = lm.label_counts()[0].0;
        let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let whole = crate::metrics::TriangleIndex::new(&m);
        let lazy = LazyGrid::new(&m, &pos);
        let mut rnd = crate::test_rng::unit_stream(7);
        // Points near vertices, off by up to 0.3 mm, half by up to 1 mm; bounds from exact
        // to 1.5× loose (a measurement's are its copies' distances: a little above).
        let mut queries = Vec::new();
        for k in 0..8 {
            let v = pos[(k * 7919) % pos.len()];
            let far = if k % 2 == 0 { 1.0 } else { 0.3 };
            let off = DVec3::new(rnd() - 0.5, rnd() - 0.5, rnd() - 0.5) * 2.0 * far;
            let p = v + off;
            let d = whole.distance(p);
            queries.push((p, d * (1.0 + 0.5 * rnd())));
        }
        for bitset in [1 << 27, 0] {
            let g = LazyGrid::new(&m, &pos)
                .near_with(&queries, bitset, 0)
                .expect("a small bounded batch is filtered");
            assert!(
                g.len() < m.num_faces(),
                "{} of {} faces kept",
                g.len(),
                m.num_faces()
            );
            for &(p, _) in &queries {
                let (got, want) = (g.nearest(p).unwrap().distance, whole.distance(p));
                assert_eq!(got, want, "query {p}, bit set up to {bitset} cells");
            }
        }
        let mut unbounded = queries.clone();
        unbounded[0].1 = f64::INFINITY;
        assert!(lazy.near_with(&unbounded, 1 << 27, 0).is_none());
        assert!(
            lazy.near(&queries).is_none(),
            "a small mesh: the whole grid"
        );
        let many = vec![queries[0]; m.num_faces() / 64 + 1];
        assert!(lazy.near_with(&many, 1 << 27, 0).is_none());
    }

    /// The filter's cell must cover a long face whose centroid is far from the query's
    /// nearest point on it: a query just above a corner of a 10 mm triangle finds that
    /// triangle, not the small ones 30 mm away.
    #[test]
    fn near_grid_keeps_a_long_face_seen_from_its_corner() {
        let mut positions = vec![
            glam::Vec3::new(0.0, 0.0, 0.0),
            glam::Vec3::new(10.0, 0.0, 0.0),
            glam::Vec3::new(0.0, 10.0, 0.0),
        ];
        let mut triangles = vec![[0u32, 1, 2]];
        for k in 0..400u32 {
            let (x, y) = ((k % 20) as f32 * 0.5 + 30.0, (k / 20) as f32 * 0.5);
            let b = positions.len() as u32;
            positions.extend([
                glam::Vec3::new(x, y, 0.0),
                glam::Vec3::new(x + 0.4, y, 0.0),
                glam::Vec3::new(x, y + 0.4, 0.0),
            ]);
            triangles.push([b, b + 1, b + 2]);
        }
        let m = Mesh {
            positions,
            triangles,
            ..Default::default()
        };
        let pos: Vec<DVec3> = m.positions.iter().map(|p| p.as_dvec3()).collect();
        let p = DVec3::new(9.5, 0.2, 0.1);
        let want = crate::metrics::TriangleIndex::new(&m).distance(p);
        let g = LazyGrid::new(&m, &pos)
            .near_with(&[(p, 0.3)], 1 << 27, 0)
            .expect("filtered");
        assert_eq!(g.nearest(p).unwrap().distance, want);
        assert!(want < 0.11, "{want}");
    }
}
