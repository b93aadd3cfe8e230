//! Exact nearest-triangle queries for points on or near a surface: a uniform grid in which
//! every triangle is listed in each cell its bounding box overlaps.
//!
//! # Method
//!
//! The classic uniform-grid point location (e.g. Ericson, *Real-Time Collision Detection*,
//! §7.1–7.2), with the triangles binned by their bounding box rather than by their
//! centroid. A query visits the cells in Chebyshev shells of growing radius `r` around the
//! cell holding the point; every point of a cell in shell `r ≥ 1` is at least
//! `(r − 1)·cell + o` from the query, `o` the query's distance to the nearest face of its
//! own cell's box, and a triangle with a point in a cell is listed there, so the search
//! stops before the first shell whose bound exceeds the best distance found. A point on
//! the surface finds its triangle in its own cell and usually stops there: one to a few
//! cells, where centroid binning must read every cell within the largest triangle's
//! radius (a hundred and more).
//!
//! # Contract
//!
//! - Exact (Ericson's closest point, f64); among triangles at the same distance the one
//!   with the smallest index wins, so the answer is a pure function of the triangles and
//!   the point, equal to a brute-force scan and to [`super::TriangleIndex::nearest`].
//!   The pruning tests (shell bound, triangle box) carry a relative slack of 10⁻⁹, so a
//!   triangle at the same computed distance as the best is always scanned, whatever the
//!   cell and the scan order.
//! - Meant for query points near the surface (the cost grows with the cube of the
//!   distance in cells); the cell is chosen by the caller, the grid coarsened so it holds
//!   at most about one cell per triangle ([`SurfaceGrid::new`]; a caller may allow more,
//!   [`SurfaceGrid::with_mean_edge_cells`]) and never more than 2²⁴ cells.

use super::{closest_point_on_triangle, Nearest};
use glam::DVec3;
use rayon::prelude::*;

/// Relative slack of the pruning tests: a shell or a triangle box is skipped only when
/// its lower bound exceeds the best distance by more than this, so a triangle at the
/// same computed distance as the best (e.g. one sharing the nearest vertex, whose box
/// gap squared rounds a few ulps above the square of the best's rounded square root)
/// is always scanned and the smallest index wins whatever the scan order.
const SLACK: f64 = 1.0 + 1e-9;

/// Triangles listed in every cell of a uniform grid that their bounding box overlaps:
/// the layout of [`SurfaceGrid`]. (Tried for the distance guard's face grid too: on
/// atlas-like 7 % fewer samples in its queries, 50-60 MB more peak, not kept.)
struct BoxBins {
    pub lo: DVec3,
    /// Cell edge (coarsened from the one asked for until the grid has at most `most`
    /// cells).
    pub cell: f64,
    pub dims: [usize; 3],
    /// CSR over the cells: `start[c]..start[c + 1]` indexes `items` (triangle indices,
    /// increasing within a cell).
    pub start: Vec<u32>,
    pub items: Vec<u32>,
}

impl BoxBins {
    pub fn new(tris: &[[DVec3; 3]], cell: f64, most: f64) -> BoxBins {
        let (mut lo, mut hi) = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        for t in tris {
            for v in t {
                lo = lo.min(*v);
                hi = hi.max(*v);
            }
        }
        if tris.is_empty() {
            (lo, hi) = (DVec3::ZERO, DVec3::ZERO);
        }
        let ext = (hi - lo).max(DVec3::splat(1e-9));
        let mut cell = cell.max(1e-9);
        while (ext.x / cell + 1.0) * (ext.y / cell + 1.0) * (ext.z / cell + 1.0) > most.max(1.0) {
            cell *= 1.25;
        }
        let dims = [0, 1, 2].map(|a| (ext[a] / cell).floor() as usize + 1);
        let cell_of = |v: DVec3| -> [usize; 3] {
            let k = ((v - lo) / cell).floor();
            [0, 1, 2].map(|a| (k[a].max(0.0) as usize).min(dims[a] - 1))
        };
        // Per triangle its box of cells, then counts, prefix sums and fill.
        let boxes: Vec<([usize; 3], [usize; 3])> = tris
            .par_iter()
            .map(|t| {
                let (a, b) = (t[0].min(t[1]).min(t[2]), t[0].max(t[1]).max(t[2]));
                (cell_of(a), cell_of(b))
            })
            .collect();
        let n = dims[0] * dims[1] * dims[2];
        let mut start = vec![0u32; n + 1];
        let for_cells = |(a, b): &([usize; 3], [usize; 3]), f: &mut dyn FnMut(usize)| {
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        f(x + dims[0] * (y + dims[1] * z));
                    }
                }
            }
        };
        for bx in &boxes {
            for_cells(bx, &mut |c| start[c + 1] += 1);
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut items = vec![0u32; start[n] as usize];
        for (t, bx) in boxes.iter().enumerate() {
            for_cells(bx, &mut |c| {
                items[fill[c] as usize] = t as u32;
                fill[c] += 1;
            });
        }
        BoxBins {
            lo,
            cell,
            dims,
            start,
            items,
        }
    }
}

/// Triangles binned by bounding box in a uniform grid (module docs).
pub struct SurfaceGrid {
    tris: Vec<[DVec3; 3]>,
    lo: DVec3,
    cell: f64,
    dims: [usize; 3],
    /// CSR over the cells: `start[c]..start[c + 1]` indexes `items` (triangle indices).
    start: Vec<u32>,
    items: Vec<u32>,
}

impl SurfaceGrid {
    /// A grid over `tris` with cells of about `cell` (coarsened to at most about one cell
    /// per triangle and 2²⁴ cells).
    pub fn new(tris: Vec<[DVec3; 3]>, cell: f64) -> Self {
        Self::with_budget(tris, cell, 1.0)
    }

    /// A grid over `tris` with cells of `edges` times their mean edge, coarsened until it
    /// has at most about `per_face` cells per triangle (and 2²⁴ cells): with 2 and 1, about
    /// one cell per face on a surface, so a query on or near it reads its own cell and
    /// seldom a neighbour; finer cells list fewer faces each, for more memory.
    pub fn with_mean_edge_cells(tris: Vec<[DVec3; 3]>, edges: f64, per_face: f64) -> Self {
        let sum: f64 = tris
            .iter()
            .map(|t| {
                (0..3)
                    .map(|k| (t[k] - t[(k + 1) % 3]).length())
                    .sum::<f64>()
            })
            .sum();
        let cell = edges * sum / (3.0 * tris.len().max(1) as f64);
        Self::with_budget(tris, cell, per_face)
    }

    fn with_budget(tris: Vec<[DVec3; 3]>, cell: f64, per_face: f64) -> Self {
        let most = (per_face * tris.len().max(1) as f64).min((1u64 << 24) as f64);
        let b = BoxBins::new(&tris, cell, most);
        SurfaceGrid {
            tris,
            lo: b.lo,
            cell: b.cell,
            dims: b.dims,
            start: b.start,
            items: b.items,
        }
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// True when there is no triangle.
    pub fn is_empty(&self) -> bool {
        self.tris.is_empty()
    }

    /// The triangle `f`.
    pub fn tri(&self, f: usize) -> [DVec3; 3] {
        self.tris[f]
    }

    /// The exact nearest point of the triangles to `p` (module docs); `None` when there
    /// is no triangle.
    pub fn nearest(&self, p: DVec3) -> Option<Nearest> {
        if self.tris.is_empty() || !p.is_finite() {
            return None;
        }
        let d = self.dims.map(|x| x as i64);
        let k = ((p - self.lo) / self.cell).floor();
        let centre = [0, 1, 2].map(|a| (k[a] as i64).clamp(0, d[a] - 1));
        // The query's distance to the nearest face of its cell's box (0 outside it).
        let own_lo =
            self.lo + DVec3::new(centre[0] as f64, centre[1] as f64, centre[2] as f64) * self.cell;
        let off = (p - own_lo)
            .min(own_lo + DVec3::splat(self.cell) - p)
            .min_element()
            .max(0.0);
        let mut best: Option<Nearest> = None;
        let max_r = d[0].max(d[1]).max(d[2]);
        for r in 0..=max_r {
            if r > 0 {
                let bound = (r - 1) as f64 * self.cell + off;
                if best.is_some_and(|b| bound > b.distance * SLACK) {
                    break;
                }
            }
            let (zlo, zhi) = ((centre[2] - r).max(0), (centre[2] + r).min(d[2] - 1));
            let (ylo, yhi) = ((centre[1] - r).max(0), (centre[1] + r).min(d[1] - 1));
            let (xlo, xhi) = ((centre[0] - r).max(0), (centre[0] + r).min(d[0] - 1));
            for z in zlo..=zhi {
                for y in ylo..=yhi {
                    let on_face = (z - centre[2]).abs() == r || (y - centre[1]).abs() == r;
                    let mut visit = |x: i64| {
                        let c = (x + d[0] * (y + d[1] * z)) as usize;
                        self.scan_cell(c, p, &mut best);
                    };
                    if on_face {
                        (xlo..=xhi).for_each(&mut visit);
                    } else {
                        for x in [centre[0] - r, centre[0] + r] {
                            if (0..d[0]).contains(&x) {
                                visit(x);
                            }
                        }
                    }
                }
            }
        }
        best
    }

    fn scan_cell(&self, c: usize, p: DVec3, best: &mut Option<Nearest>) {
        let (s, e) = (self.start[c] as usize, self.start[c + 1] as usize);
        for &t in &self.items[s..e] {
            let t = t as usize;
            let [a, b, w] = self.tris[t];
            // The triangle's box against the running best first (no closest point).
            if let Some(bst) = best {
                let gap = (a.min(b).min(w) - p)
                    .max(p - a.max(b).max(w))
                    .max(DVec3::ZERO);
                let reach = bst.distance * SLACK;
                if gap.length_squared() > reach * reach {
                    continue;
                }
            }
            let q = closest_point_on_triangle(p, a, b, w);
            let dist = (q - p).length();
            let better = match best {
                None => true,
                Some(n) => dist < n.distance || (dist == n.distance && t < n.triangle),
            };
            if better {
                *best = Some(Nearest {
                    distance: dist,
                    triangle: t,
                    point: q,
                });
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::Mesh;
    use crate::metrics::TriangleIndex;
    use proptest::prelude::*;

    /// The k-d index over `tris` (corners through f32, as a mesh holds them), the
    /// brute-force reference of the grid's answers.
    fn brute_force(tris: &[[DVec3; 3]]) -> TriangleIndex {
        TriangleIndex::new(&Mesh {
            positions: tris.iter().flatten().map(|v| v.as_vec3()).collect(),
            triangles: (0..tris.len() as u32)
                .map(|f| [3 * f, 3 * f + 1, 3 * f + 2])
                .collect(),
            ..Default::default()
        })
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// The grid's answer is the brute-force nearest (distance, then smallest index),
        /// i.e. [`TriangleIndex::nearest`]'s, for points on, near and far from the
        /// triangles, whatever the cell.
        #[test]
        fn nearest_is_the_brute_force_nearest(
            seed in any::<u64>(),
            faces in 1usize..1500,
            cell in 0.2f64..5.0,
        ) {
            let mut next = crate::test_rng::unit_stream(seed);
            let tris = crate::test_rng::triangle_soup(&mut next, faces, 20.0, 0.5, 8.0, 0.05);
            // Through f32, as a mesh holds them, so the k-d index sees the same triangles.
            let tris: Vec<[DVec3; 3]> = tris
                .iter()
                .map(|t| t.map(|v| v.as_vec3().as_dvec3()))
                .collect();
            let index = brute_force(&tris);
            let grid = SurfaceGrid::new(tris.clone(), cell);
            for q in 0..150 {
                // On a triangle, near one, or anywhere in and around the box.
                let p = match q % 3 {
                    0 => {
                        let t = tris[(next() * tris.len() as f64) as usize % tris.len()];
                        let (u, v) = (next(), next());
                        let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
                        t[0] + (t[1] - t[0]) * u + (t[2] - t[0]) * v
                    }
                    1 => {
                        let t = tris[(next() * tris.len() as f64) as usize % tris.len()];
                        t[0] + (DVec3::new(next(), next(), next()) - 0.5) * 0.6
                    }
                    _ => DVec3::new(next(), next(), next()) * 40.0 - 10.0,
                };
                let got = grid.nearest(p).unwrap();
                let want = index.nearest(p).unwrap();
                prop_assert_eq!(got.distance, want.distance);
                prop_assert_eq!(got.triangle, want.triangle);
                prop_assert_eq!(got.point, want.point);
            }
        }
    }

    /// A wavy sheet: triangles share vertices and edges, so the nearest point of many
    /// queries is a vertex several triangles hold at the same computed distance. The
    /// grid must return the smallest index among them, as the brute force does,
    /// whatever cell it is built with (the scan order changes with the cell).
    #[test]
    fn ties_at_shared_vertices_go_to_the_smallest_index() {
        let mut next = crate::test_rng::unit_stream(11);
        let n = 12;
        let z: Vec<f64> = (0..(n + 1) * (n + 1)).map(|_| 0.2 * next()).collect();
        let v = |i: usize, j: usize| {
            DVec3::new(0.5 * i as f64, 0.5 * j as f64, z[i + (n + 1) * j])
                .as_vec3()
                .as_dvec3()
        };
        let tris: Vec<[DVec3; 3]> = (0..n)
            .flat_map(|j| (0..n).map(move |i| (i, j)))
            .flat_map(|(i, j)| {
                [
                    [v(i, j), v(i + 1, j), v(i + 1, j + 1)],
                    [v(i, j), v(i + 1, j + 1), v(i, j + 1)],
                ]
            })
            .collect();
        let index = brute_force(&tris);
        let mut ties = 0;
        for cell in [0.3, 0.5, 0.8, 1.3] {
            let grid = SurfaceGrid::new(tris.clone(), cell);
            for _ in 0..2000 {
                // Above and below the sheet, beside it and off its corners.
                let p = DVec3::new(next() * 9.0 - 1.5, next() * 9.0 - 1.5, next() * 6.0 - 3.0);
                let (got, want) = (grid.nearest(p).unwrap(), index.nearest(p).unwrap());
                assert_eq!(
                    (got.distance, got.triangle),
                    (want.distance, want.triangle),
                    "{p}"
                );
                let at_same = tris
                    .iter()
                    .filter(|t| {
                        (closest_point_on_triangle(p, t[0], t[1], t[2]) - p).length()
                            == want.distance
                    })
                    .count();
                ties += usize::from(at_same > 1);
            }
        }
        assert!(ties > 1000, "the queries must exercise ties ({ties})");
    }

    #[test]
    fn empty_grid_answers_none() {
        let g = SurfaceGrid::new(Vec::new(), 1.0);
        assert!(g.is_empty());
        assert!(g.nearest(DVec3::ZERO).is_none());
    }
}
