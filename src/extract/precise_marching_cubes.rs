//! Precise marching cubes: a marching-cubes surface refined adaptively until every triangle
//! lies within `ε` of the isosurface of the trilinear interpolant.
//!
//! # References
//! - C. Allamandri, P. Cignoni, C. Montani, R. Scopigno, "Adaptively adjustable marching
//!   cubes", Proc. Computer Graphics and Visualization (1998) — "precise marching cubes":
//!   start from each cell's marching-cubes patch, split triangles whose distance to the
//!   trilinear isosurface exceeds a threshold, and place the new vertices on the isosurface
//!   inside the cell.
//! - G. M. Nielson, B. Hamann, "The asymptotic decider", IEEE Visualization 1991 — face
//!   ambiguities (shared with [`crate::extract::marching_cubes`]).
//! - E. V. Chernyaev, "Marching cubes 33", CERN CN/95-17, 1995; A. Lopes, K. Brodlie,
//!   "Improving the robustness and accuracy of the marching cubes algorithm for
//!   isosurfacing", IEEE TVCG 9(1), 2003 — interior ambiguity: whether two face loops of a
//!   cell are joined by a tunnel of the trilinear surface.
//!
//! # Contract
//! - Input: a scalar volume and `iso`; samples `>= iso` are inside, `NaN` counts as
//!   `iso - 1`. Computed in index space; `ε` and every distance below are in voxel (index)
//!   units. The field is the piecewise trilinear interpolant of the samples. Outside the
//!   volume the samples are *reflected* about `iso` (a sample `v >= iso` on the border is
//!   continued by `2 iso - v`, one below iso by itself), so a crossing to the virtual
//!   padding sits at the edge midpoint, as in marching cubes, and the surface is closed.
//! - Topology follows the trilinear interpolant: face ambiguities by the asymptotic decider
//!   (the same decision as [`crate::extract::marching_cubes`]); interior ambiguities by
//!   testing whether the inside (or outside) corner groups that the faces keep apart are
//!   connected through the cell. The test follows axis-parallel segments of an
//!   `interior_samples`³ sub-lattice of the cell, along which the trilinear interpolant is
//!   linear, so a connection it reports is real; a tunnel thinner than the sub-lattice
//!   spacing can be missed. Two loops joined by a tunnel are meshed as a tube through a
//!   ring of vertices on the isosurface between them.
//! - Refinement splits edges (never cells): the longest edge of a triangle whose estimated
//!   distance to the isosurface exceeds `0.9 ε` is bisected, both triangles on it are
//!   split, and the new vertex is moved onto the isosurface along the gradient (Newton),
//!   kept inside the cell; a vertex on a cell face is moved within the face (the face's
//!   bilinear function is the same for both cells), so shared faces refine identically and
//!   the mesh stays closed and 2-manifold (an edge split preserves both). Every vertex lies
//!   on the isosurface (lattice-edge vertices exactly: the interpolant is linear on
//!   lattice edges).
//! - Estimated distance of a triangle: the signed distances (Newton along the gradient) at
//!   its edge midpoints define the quadratic that vanishes at its vertices; its maximum
//!   over a 66-point barycentric grid, and probes at the centroid and at `(4, 1, 1) / 6`
//!   towards each vertex, estimate the error.
//!   Edges shorter than `min_edge` are not split (the triangle counts as unconverged).
//! - Output: world LPS mm via [`crate::volume::Grid::to_world`], `f32`, triangles
//!   counter-clockwise seen from outside (flipped for left-handed grids). Deterministic.

use super::marching_cubes::mc_tables as tab;
use crate::mesh::Mesh;
use crate::union_find::UnionFind;
use crate::volume::Volume;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// Options of [`precise_marching_cubes`].
#[derive(Debug, Clone)]
pub struct PmcOptions {
    /// Isovalue; samples `>= iso` are inside. Default 0.5.
    pub iso: f32,
    /// Largest allowed distance (voxels) from any point of a triangle to the trilinear
    /// isosurface. Default 0.01.
    pub epsilon: f64,
    /// Edges shorter than this (voxels) are never split. Default 1/64.
    pub min_edge: f64,
    /// Sub-lattice resolution of the interior (tunnel) test. Default 8.
    pub interior_samples: usize,
}

impl Default for PmcOptions {
    fn default() -> Self {
        PmcOptions {
            iso: 0.5,
            epsilon: 0.01,
            min_edge: 1.0 / 64.0,
            interior_samples: 8,
        }
    }
}

/// What [`precise_marching_cubes`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct PmcStats {
    /// Cells the isosurface crosses.
    pub cells: usize,
    /// Triangles before refinement.
    pub initial_triangles: usize,
    /// Triangles after refinement.
    pub triangles: usize,
    /// Edge splits made.
    pub splits: usize,
    /// Cells whose loops were joined by a tunnel (interior ambiguity resolved as a tube).
    pub tunnels: usize,
    /// Interior connections found but not meshed (configurations beyond one tube between
    /// two single-loop groups, or a tube ring that could not be placed); left as disks.
    pub unresolved_interior: usize,
    /// New vertices that could not be placed on the isosurface (that split was skipped).
    pub projection_failures: usize,
    /// Triangles left above the acceptance threshold (all their edges at `min_edge`, or no
    /// split possible).
    pub unconverged: usize,
}

/// The piecewise trilinear interpolant of a sample volume, minus `iso`, with the reflected
/// padding described in the module docs. Index space.
pub struct TrilinearField<'a> {
    data: &'a [f32],
    dims: [usize; 3],
    iso: f64,
}

impl<'a> TrilinearField<'a> {
    /// The field of `data` (Fortran order, `dims`) at `iso`.
    pub fn new(data: &'a [f32], dims: [usize; 3], iso: f32) -> Self {
        assert_eq!(data.len(), dims[0] * dims[1] * dims[2]);
        TrilinearField {
            data,
            dims,
            iso: iso as f64,
        }
    }

    #[inline]
    fn raw(&self, i: usize, j: usize, k: usize) -> f64 {
        let v = self.data[i + self.dims[0] * (j + self.dims[1] * k)];
        if v.is_nan() {
            -1.0
        } else {
            v as f64 - self.iso
        }
    }

    /// Sample `(i, j, k)` minus iso; any index, padded by reflection outside the volume.
    #[inline]
    pub fn sample(&self, i: isize, j: isize, k: isize) -> f64 {
        let n = self.dims;
        let inside = |x: isize, n: usize| x >= 0 && (x as usize) < n;
        if inside(i, n[0]) && inside(j, n[1]) && inside(k, n[2]) {
            return self.raw(i as usize, j as usize, k as usize);
        }
        let c = |x: isize, n: usize| x.clamp(0, n as isize - 1) as usize;
        let v = self.raw(c(i, n[0]), c(j, n[1]), c(k, n[2]));
        if v >= 0.0 {
            -v.max(1e-9)
        } else {
            v
        }
    }

    /// The eight corner values of cell `c` (corner `m` at `c + (m & 1, m >> 1 & 1, m >> 2 & 1)`).
    #[inline]
    pub fn corners(&self, c: [isize; 3]) -> [f64; 8] {
        std::array::from_fn(|m| {
            self.sample(
                c[0] + (m & 1) as isize,
                c[1] + ((m >> 1) & 1) as isize,
                c[2] + ((m >> 2) & 1) as isize,
            )
        })
    }

    /// The cell whose closed box holds `p` (the upper one on shared faces), clamped to the
    /// padded lattice `-1..n`.
    #[inline]
    pub fn cell_of(&self, p: DVec3) -> [isize; 3] {
        std::array::from_fn(|a| (p[a].floor() as isize).clamp(-1, self.dims[a] as isize - 1))
    }

    /// Value (minus iso) and index-space gradient at `p`.
    #[inline]
    pub fn eval_grad(&self, p: DVec3) -> (f64, DVec3) {
        let c = self.cell_of(p);
        let v = self.corners(c);
        let l = p - DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
        trilinear(&v, l)
    }

    /// Value (minus iso) at `p`.
    #[inline]
    pub fn eval(&self, p: DVec3) -> f64 {
        self.eval_grad(p).0
    }
}

/// Value and gradient of the trilinear function with corner values `v` at local `l`.
#[inline]
fn trilinear(v: &[f64; 8], l: DVec3) -> (f64, DVec3) {
    let (x, y, z) = (l.x, l.y, l.z);
    // Along x on the four x-edges.
    let e00 = v[0] + (v[1] - v[0]) * x;
    let e10 = v[2] + (v[3] - v[2]) * x;
    let e01 = v[4] + (v[5] - v[4]) * x;
    let e11 = v[6] + (v[7] - v[6]) * x;
    let f0 = e00 + (e10 - e00) * y;
    let f1 = e01 + (e11 - e01) * y;
    let f = f0 + (f1 - f0) * z;
    let dx0 = (v[1] - v[0]) + ((v[3] - v[2]) - (v[1] - v[0])) * y;
    let dx1 = (v[5] - v[4]) + ((v[7] - v[6]) - (v[5] - v[4])) * y;
    let gx = dx0 + (dx1 - dx0) * z;
    let gy = (e10 - e00) + ((e11 - e01) - (e10 - e00)) * z;
    let gz = f1 - f0;
    (f, DVec3::new(gx, gy, gz))
}

/// An axis-aligned box in index space with an optional fixed axis (a face).
#[derive(Debug, Clone, Copy)]
struct Region {
    lo: DVec3,
    hi: DVec3,
    fixed: Option<usize>,
}

impl Region {
    fn cell(c: [isize; 3]) -> Self {
        let lo = DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
        Region {
            lo,
            hi: lo + DVec3::ONE,
            fixed: None,
        }
    }
    fn contains(&self, p: DVec3) -> bool {
        let t = 1e-9;
        (0..3).all(|a| p[a] >= self.lo[a] - t && p[a] <= self.hi[a] + t)
    }
    fn clamp(&self, p: DVec3) -> DVec3 {
        p.clamp(self.lo, self.hi)
    }
    fn mask(&self, mut g: DVec3) -> DVec3 {
        if let Some(a) = self.fixed {
            g[a] = 0.0;
        }
        g
    }
}

/// Triangles are accepted when their estimated distance is below `ACCEPT · ε` (the
/// estimate is within a few percent of the measured distance, tests/extract_pmc.rs).
const ACCEPT: f64 = 0.9;

/// Most triangles one cell may be refined into. Cells near configurations where the
/// trilinear surface folds sharply (some white-noise fields) can need more than the
/// edge-split scheme converges to; they stop here, counted as unconverged, so one cell
/// cannot take the whole budget.
const MAX_PER_CELL: u32 = 1024;

/// Largest ratio of refined to initial triangles (see [`Refiner::refine`]).
const MAX_GROWTH: usize = 64;

struct Refiner<'f, 'a> {
    field: &'f TrilinearField<'a>,
    pos: Vec<DVec3>,
    tris: Vec<[u32; 3]>,
    cell: Vec<[isize; 3]>,
    /// Undirected edge -> the (up to) two triangles on it.
    edges: HashMap<u64, [u32; 2]>,
    /// Triangles per cell (refinement stops in a cell at [`MAX_PER_CELL`]).
    per_cell: HashMap<[isize; 3], u32>,
    accept: f64,
    min_edge: f64,
    stats: PmcStats,
}

#[inline]
fn ekey(a: u32, b: u32) -> u64 {
    let (a, b) = (a.min(b), a.max(b));
    ((a as u64) << 32) | b as u64
}

/// Newton steps along the (masked) gradient from `p0` towards `f = 0`, staying in `r`.
/// A step that leaves the box through a face is clamped onto that face and the search
/// goes on inside the face (the closest part of the isosurface in the cell is then its
/// boundary curve on that face); a point that would have to sit on a lattice edge is
/// refused (the edge's only root is already a vertex).
fn newton(field: &TrilinearField, p0: DVec3, r: &Region) -> Option<DVec3> {
    let mut fixed = [false; 3];
    if let Some(a) = r.fixed {
        fixed[a] = true;
    }
    let mask = |mut g: DVec3, fixed: &[bool; 3]| {
        for a in 0..3 {
            if fixed[a] {
                g[a] = 0.0;
            }
        }
        g
    };
    let mut p = p0;
    for _ in 0..40 {
        let (f, g) = field.eval_grad(p);
        let g = mask(g, &fixed);
        let gg = g.length_squared();
        if f == 0.0 || (gg > 0.0 && f.abs() < 1e-12 * gg.sqrt()) {
            return Some(p);
        }
        if gg < 1e-24 {
            return None;
        }
        p -= g * (f / gg);
        for a in 0..3 {
            if !fixed[a] && (p[a] < r.lo[a] || p[a] > r.hi[a]) {
                p[a] = p[a].clamp(r.lo[a], r.hi[a]);
                fixed[a] = true;
            }
        }
        if fixed.iter().filter(|&&x| x).count() >= 2 {
            return None;
        }
    }
    let (f, g) = field.eval_grad(p);
    (f.abs() <= 1e-9 * mask(g, &fixed).length().max(1e-12)).then_some(p)
}

/// A root on the line `p0 + t d`, `|t| <= reach`, nearest to `p0`, inside `r`.
fn line_root(field: &TrilinearField, p0: DVec3, d: DVec3, reach: f64, r: &Region) -> Option<DVec3> {
    let d = r.mask(d);
    if d.length_squared() < 1e-24 {
        return None;
    }
    let d = d.normalize();
    let f0 = field.eval(p0);
    if f0 == 0.0 {
        return Some(p0);
    }
    const STEPS: usize = 24;
    let h = reach / STEPS as f64;
    for s in 1..=STEPS {
        for sign in [1.0, -1.0] {
            let (ta, tb) = (sign * h * (s - 1) as f64, sign * h * s as f64);
            let pb = p0 + d * tb;
            if !r.contains(pb) {
                continue;
            }
            let fa = field.eval(p0 + d * ta);
            let fb = field.eval(pb);
            if (fa < 0.0) != (fb < 0.0) {
                let (mut a, mut b, mut fa) = (ta, tb, fa);
                for _ in 0..60 {
                    let m = 0.5 * (a + b);
                    let fm = field.eval(p0 + d * m);
                    if (fm < 0.0) == (fa < 0.0) {
                        a = m;
                        fa = fm;
                    } else {
                        b = m;
                    }
                }
                return Some(r.clamp(p0 + d * (0.5 * (a + b))));
            }
        }
    }
    None
}

/// Places a point near `p0` on the isosurface inside `r`: Newton first (kept if it moved
/// at most `reach`), else the nearest root along `dir`.
fn place(field: &TrilinearField, p0: DVec3, dir: DVec3, reach: f64, r: &Region) -> Option<DVec3> {
    if let Some(p) = newton(field, p0, r) {
        if p.distance(p0) <= reach {
            return Some(p);
        }
    }
    line_root(field, p0, dir, reach, r)
}

/// Signed distance estimate from `q` to the isosurface: the length of the Newton path's
/// end point, with the sign of the field (positive inside). First-order `f / |∇f|` when
/// Newton does not converge.
fn signed_distance(field: &TrilinearField, q: DVec3) -> f64 {
    let n = field.dims;
    let dom = Region {
        lo: DVec3::splat(-1.0),
        hi: DVec3::new(n[0] as f64, n[1] as f64, n[2] as f64),
        fixed: None,
    };
    let (f, g) = field.eval_grad(q);
    let s = if f >= 0.0 { 1.0 } else { -1.0 };
    match newton(field, q, &dom) {
        Some(p) => s * p.distance(q),
        None => {
            let gl = g.length();
            if gl > 0.0 {
                f / gl
            } else {
                s * f64::INFINITY
            }
        }
    }
}

/// Barycentric points of the order-10 grid on a triangle (66 points).
fn grid66() -> &'static [[f64; 3]] {
    static G: std::sync::OnceLock<Vec<[f64; 3]>> = std::sync::OnceLock::new();
    G.get_or_init(|| {
        let mut v = Vec::with_capacity(66);
        for i in 0..=10 {
            for j in 0..=10 - i {
                let k = 10 - i - j;
                v.push([i as f64 / 10.0, j as f64 / 10.0, k as f64 / 10.0]);
            }
        }
        v
    })
}

impl Refiner<'_, '_> {
    fn add_tri(&mut self, t: [u32; 3], c: [isize; 3]) -> u32 {
        let id = self.tris.len() as u32;
        self.tris.push(t);
        self.cell.push(c);
        *self.per_cell.entry(c).or_insert(0) += 1;
        for m in 0..3 {
            self.link(t[m], t[(m + 1) % 3], id);
        }
        id
    }

    fn link(&mut self, a: u32, b: u32, t: u32) {
        let e = self.edges.entry(ekey(a, b)).or_insert([u32::MAX; 2]);
        if e[0] == u32::MAX {
            e[0] = t;
        } else {
            e[1] = t;
        }
    }

    fn relink(&mut self, a: u32, b: u32, from: u32, to: u32) {
        let e = self.edges.get_mut(&ekey(a, b)).expect("edge exists");
        for x in e.iter_mut() {
            if *x == from {
                *x = to;
                return;
            }
        }
        unreachable!("triangle {from} not on edge {a}-{b}");
    }

    /// Estimated largest distance of triangle `t` to the isosurface.
    fn error(&self, t: usize) -> f64 {
        let [a, b, c] = self.tris[t].map(|v| self.pos[v as usize]);
        let f = self.field;
        let d_ab = signed_distance(f, 0.5 * (a + b));
        let d_bc = signed_distance(f, 0.5 * (b + c));
        let d_ca = signed_distance(f, 0.5 * (c + a));
        // Probes at the centroid and between it and each vertex catch what the quadratic
        // model misses where the surface folds within the triangle.
        let mut m = signed_distance(f, (a + b + c) / 3.0).abs();
        for (p, q, r) in [(a, b, c), (b, c, a), (c, a, b)] {
            m = m.max(signed_distance(f, (4.0 * p + q + r) / 6.0).abs());
        }
        let (cab, cbc, cca) = (4.0 * d_ab, 4.0 * d_bc, 4.0 * d_ca);
        for w in grid66() {
            let e = cab * w[0] * w[1] + cbc * w[1] * w[2] + cca * w[2] * w[0];
            m = m.max(e.abs());
        }
        m
    }

    /// The region a split point of edge `a-b` (in triangle `t`) may move in.
    fn edge_region(&self, a: u32, b: u32, t: usize) -> Region {
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let mut r = Region::cell(self.cell[t]);
        for ax in 0..3 {
            if pa[ax] == pb[ax] && pa[ax].fract() == 0.0 {
                r.fixed = Some(ax);
                r.lo[ax] = pa[ax];
                r.hi[ax] = pa[ax];
                break;
            }
        }
        r
    }

    /// Splits edge `a-b` of triangle `t`; returns the new triangles, or `None` when no
    /// point on the isosurface was found for it.
    fn split(&mut self, t: usize, a: u32, b: u32) -> Option<[u32; 4]> {
        let r = self.edge_region(a, b, t);
        let (pa, pb) = (self.pos[a as usize], self.pos[b as usize]);
        let mid = 0.5 * (pa + pb);
        let [x, y, z] = self.tris[t].map(|v| self.pos[v as usize]);
        let n = (y - x).cross(z - x);
        let other = self.other(t, a, b) as u32;
        let [x2, y2, z2] = self.tris[other as usize].map(|v| self.pos[v as usize]);
        let n = n + (y2 - x2).cross(z2 - x2);
        let reach = 0.5 * pa.distance(pb) + 0.1;
        let Some(p) = place(self.field, mid, n, reach, &r) else {
            self.stats.projection_failures += 1;
            return None;
        };
        let m = self.pos.len() as u32;
        self.pos.push(p);
        self.edges.remove(&ekey(a, b));
        let mut out = [0u32; 4];
        for (slot, &tt) in [t as u32, other].iter().enumerate() {
            let tri = self.tris[tt as usize];
            // Rotate so the split edge is (tri[0], tri[1]) in this triangle's orientation.
            let rot = (0..3)
                .find(|&k| {
                    let (u, v) = (tri[k], tri[(k + 1) % 3]);
                    (u == a && v == b) || (u == b && v == a)
                })
                .expect("triangle holds the edge");
            let (u, v, w) = (tri[rot], tri[(rot + 1) % 3], tri[(rot + 2) % 3]);
            let c = self.cell[tt as usize];
            // (u, v, w) -> (u, m, w) in place and (m, v, w) new.
            self.tris[tt as usize] = [u, m, w];
            let nt = self.tris.len() as u32;
            self.tris.push([m, v, w]);
            self.cell.push(c);
            *self.per_cell.entry(c).or_insert(0) += 1;
            self.relink(v, w, tt, nt);
            self.link(u, m, tt);
            self.link(m, w, tt);
            self.link(m, w, nt);
            self.link(m, v, nt);
            out[2 * slot] = tt;
            out[2 * slot + 1] = nt;
        }
        self.stats.splits += 1;
        Some(out)
    }

    fn refine(&mut self) {
        let mut work: Vec<u32> = (0..self.tris.len() as u32).rev().collect();
        // A safety net against runaway refinement (never reached on the fields tested):
        // past it, triangles above the threshold are counted as unconverged.
        let cap = self.tris.len().saturating_mul(MAX_GROWTH).max(1 << 16);
        while let Some(t) = work.pop() {
            let t = t as usize;
            if self.error(t) <= self.accept {
                continue;
            }
            if self.tris.len() >= cap
                || self.per_cell.get(&self.cell[t]).copied().unwrap_or(0) >= MAX_PER_CELL
            {
                self.stats.unconverged += 1;
                continue;
            }
            if !self.bisect(t, &mut work, 0) {
                self.stats.unconverged += 1;
            }
        }
    }

    /// The longest edge of triangle `t` as `(length, a, b)`, ties broken by vertex ids so
    /// that "longest" is a strict order over edges.
    fn longest(&self, t: usize) -> (f64, u32, u32) {
        let tri = self.tris[t];
        (0..3)
            .map(|k| {
                let (a, b) = (tri[k], tri[(k + 1) % 3]);
                (self.pos[a as usize].distance(self.pos[b as usize]), a, b)
            })
            .max_by(|x, y| {
                x.0.total_cmp(&y.0)
                    .then(ekey(x.1, x.2).cmp(&ekey(y.1, y.2)))
            })
            .expect("three edges")
    }

    /// Longest-edge bisection of `t` after Rivara: the longest edge is split only once it
    /// is also the longest edge of the neighbour across it (the neighbour is bisected first,
    /// recursively), so no triangle is cut across a short edge and shapes stay bounded.
    /// Falls back to the other edges of `t` when no point on the isosurface is found.
    /// Returns false when nothing could be split.
    fn bisect(&mut self, t: usize, work: &mut Vec<u32>, depth: usize) -> bool {
        let before = self.tris[t];
        for _ in 0..64 {
            let (len, a, b) = self.longest(t);
            if len < self.min_edge {
                return false;
            }
            let o = self.other(t, a, b);
            let (_, oa, ob) = self.longest(o);
            if depth < 32 && ekey(oa, ob) != ekey(a, b) && self.bisect(o, work, depth + 1) {
                if self.tris[t] != before {
                    return true; // the neighbour's fallback split the shared edge
                }
                // `o` was split across another edge; `t` is unchanged, look again.
                continue;
            }
            if let Some(nt) = self.split(t, a, b) {
                work.extend(nt.iter().rev());
                return true;
            }
            // No point on the isosurface for the longest edge: try the others.
            let tri = self.tris[t];
            let mut rest: Vec<(f64, u32, u32)> = (0..3)
                .map(|k| (tri[k], tri[(k + 1) % 3]))
                .filter(|&(x, y)| ekey(x, y) != ekey(a, b))
                .map(|(x, y)| (self.pos[x as usize].distance(self.pos[y as usize]), x, y))
                .filter(|e| e.0 >= self.min_edge)
                .collect();
            rest.sort_by(|x, y| y.0.total_cmp(&x.0));
            for (_, x, y) in rest {
                if let Some(nt) = self.split(t, x, y) {
                    work.extend(nt.iter().rev());
                    return true;
                }
            }
            return false;
        }
        false
    }

    /// The triangle across edge `a-b` from `t`.
    fn other(&self, t: usize, a: u32, b: u32) -> usize {
        self.edges[&ekey(a, b)]
            .into_iter()
            .find(|&u| u as usize != t)
            .expect("closed mesh: two triangles per edge") as usize
    }
}

/// Pairs of loops of one cell joined by a tunnel of the trilinear surface, and the number
/// of interior connections that could not be expressed as such a pair.
fn tunnels(
    v: &[f64; 8],
    fmask: usize,
    am: u8,
    loops: &[Vec<usize>],
    n: usize,
) -> (Vec<(usize, usize)>, usize) {
    let inside = |c: usize| v[c] >= 0.0;
    // Corner groups on the cube surface: edge neighbours of one sign, and the diagonal of
    // each ambiguous face that the face decision connects.
    let mut g = UnionFind::new(8);
    for c in 0..8 {
        for a in 0..3 {
            let d = c ^ (1 << a);
            if d > c && inside(c) == inside(d) {
                g.union(c, d);
            }
        }
    }
    for f in 0..6 {
        if (am >> f) & 1 == 0 {
            continue;
        }
        let cc = tab::face_corners_canonical(f);
        let joined = (fmask >> f) & 1 == 1;
        // The inside diagonal is connected when joined, the outside one when separated.
        for (p, q) in [(cc[0], cc[2]), (cc[1], cc[3])] {
            if inside(p) == joined {
                g.union(p, q);
            }
        }
    }
    // Interior components on the sub-lattice (6-neighbours of one sign: the interpolant is
    // linear along each axis-parallel sub-lattice segment).
    let s = n + 1;
    let idx = |a: usize, b: usize, c: usize| a + s * (b + s * c);
    let mut val = vec![0.0f64; s * s * s];
    for c in 0..s {
        for b in 0..s {
            for a in 0..s {
                let l = DVec3::new(a as f64, b as f64, c as f64) / n as f64;
                val[idx(a, b, c)] = trilinear(v, l).0;
            }
        }
    }
    let mut u = UnionFind::new(s * s * s);
    for c in 0..s {
        for b in 0..s {
            for a in 0..s {
                let i = idx(a, b, c);
                let si = val[i] >= 0.0;
                for (da, db, dc) in [(1, 0, 0), (0, 1, 0), (0, 0, 1)] {
                    let (a2, b2, c2) = (a + da, b + db, c + dc);
                    if a2 < s && b2 < s && c2 < s {
                        let j = idx(a2, b2, c2);
                        if (val[j] >= 0.0) == si {
                            u.union(i, j);
                        }
                    }
                }
            }
        }
    }
    let corner_node = |c: usize| idx((c & 1) * n, ((c >> 1) & 1) * n, ((c >> 2) & 1) * n);
    // Each loop's group on each side.
    let loop_groups: Vec<[usize; 2]> = loops
        .iter()
        .map(|lp| {
            let (c0, c1) = tab::edge_corners(lp[0]);
            let (ci, co) = if inside(c0) { (c0, c1) } else { (c1, c0) };
            [g.find(ci), g.find(co)]
        })
        .collect();
    let mut pairs = Vec::new();
    let mut used = vec![false; loops.len()];
    let mut unresolved = 0;
    let groups: Vec<usize> = (0..8).filter(|&c| g.find(c) == c).collect();
    for (x, &ga) in groups.iter().enumerate() {
        for &gb in &groups[x + 1..] {
            if inside(ga) != inside(gb) {
                continue;
            }
            let (ra, rb) = (u.find(corner_node(ga)), u.find(corner_node(gb)));
            if ra != rb {
                continue;
            }
            let side = if inside(ga) { 0 } else { 1 };
            let la: Vec<usize> = (0..loops.len())
                .filter(|&l| loop_groups[l][side] == ga)
                .collect();
            let lb: Vec<usize> = (0..loops.len())
                .filter(|&l| loop_groups[l][side] == gb)
                .collect();
            if la.len() == 1 && lb.len() == 1 && !used[la[0]] && !used[lb[0]] {
                used[la[0]] = true;
                used[lb[0]] = true;
                pairs.push((la[0], lb[0]));
            } else {
                unresolved += 1;
            }
        }
    }
    (pairs, unresolved)
}

/// Triangles of the strip between ring `p` (kept in its direction) and ring `q` (reversed),
/// both listed in the same direction around the tube with `p[0]` facing `q[0]`.
fn stitch(p: &[u32], q: &[u32]) -> Vec<[u32; 3]> {
    let (np, nq) = (p.len(), q.len());
    let (mut i, mut j) = (0, 0);
    let mut out = Vec::with_capacity(np + nq);
    while i < np || j < nq {
        if j == nq || (i < np && (i + 1) * nq <= (j + 1) * np) {
            out.push([p[i % np], p[(i + 1) % np], q[j % nq]]);
            i += 1;
        } else {
            out.push([p[i % np], q[(j + 1) % nq], q[j % nq]]);
            j += 1;
        }
    }
    out
}

/// Point at fractional position `t` (in vertices) along the closed polygon `ring`.
fn along(ring: &[DVec3], t: f64) -> DVec3 {
    let n = ring.len();
    let i = t.floor() as usize % n;
    let f = t - t.floor();
    ring[i].lerp(ring[(i + 1) % n], f)
}

/// Precise marching cubes of `vol` (see the module docs).
pub fn precise_marching_cubes(vol: &Volume<f32>, opts: &PmcOptions) -> (Mesh, PmcStats) {
    let [nx, ny, nz] = vol.dims();
    if nx == 0 || ny == 0 || nz == 0 {
        return (Mesh::default(), PmcStats::default());
    }
    let field = TrilinearField::new(vol.as_fortran_slice(), [nx, ny, nz], opts.iso);
    let table = tab::table();

    // Cells with a crossing, in z-major order (parallel over z layers).
    let active: Vec<([isize; 3], usize)> = (-1..nz as isize)
        .into_par_iter()
        .flat_map_iter(|k| {
            let field = &field;
            let mut out = Vec::new();
            for j in -1..ny as isize {
                for i in -1..nx as isize {
                    let v = field.corners([i, j, k]);
                    let case = (0..8).fold(0usize, |m, c| m | (((v[c] >= 0.0) as usize) << c));
                    if case != 0 && case != 255 {
                        out.push(([i, j, k], case));
                    }
                }
            }
            out
        })
        .collect();

    let mut rf = Refiner {
        field: &field,
        pos: Vec::new(),
        tris: Vec::new(),
        cell: Vec::new(),
        edges: HashMap::new(),
        per_cell: HashMap::new(),
        accept: ACCEPT * opts.epsilon,
        min_edge: opts.min_edge,
        stats: PmcStats {
            cells: active.len(),
            ..Default::default()
        },
    };
    let mut edge_vertex: HashMap<u64, u32> = HashMap::new();
    let n_sub = opts.interior_samples.max(2);
    for &(c, case) in &active {
        let v = field.corners(c);
        let am = table.ambig[case];
        let mut fmask = 0usize;
        for f in 0..6 {
            if (am >> f) & 1 == 0 {
                continue;
            }
            let cc = tab::face_corners_canonical(f);
            let w = cc.map(|m| v[m]);
            let (inn, out) = if w[0] >= 0.0 {
                (w[0] * w[2], w[1] * w[3])
            } else {
                (w[1] * w[3], w[0] * w[2])
            };
            if inn > out {
                fmask |= 1 << f;
            }
        }
        let loops = tab::loops(case, fmask);
        let mut vid = |e: usize, rf: &mut Refiner| -> u32 {
            let (c0, c1) = tab::edge_corners(e);
            let a = e / 4;
            let lo = [
                c[0] + (c0 & 1) as isize,
                c[1] + ((c0 >> 1) & 1) as isize,
                c[2] + ((c0 >> 2) & 1) as isize,
            ];
            let key = (a as u64)
                | (((lo[0] + 1) as u64) << 2)
                | (((lo[1] + 1) as u64) << 23)
                | (((lo[2] + 1) as u64) << 44);
            *edge_vertex.entry(key).or_insert_with(|| {
                let (f0, f1) = (v[c0], v[c1]);
                let t = if f1 != f0 {
                    (-f0 / (f1 - f0)).clamp(0.0, 1.0)
                } else {
                    0.5
                };
                let mut p = DVec3::new(lo[0] as f64, lo[1] as f64, lo[2] as f64);
                p[a] += t;
                rf.pos.push(p);
                (rf.pos.len() - 1) as u32
            })
        };
        let (pairs, unresolved) = if loops.len() >= 2 {
            tunnels(&v, fmask, am, &loops, n_sub)
        } else {
            (Vec::new(), 0)
        };
        rf.stats.unresolved_interior += unresolved;
        let region = Region::cell(c);
        let mut in_tube = vec![false; loops.len()];
        for &(la, lb) in &pairs {
            let ia: Vec<u32> = loops[la].iter().map(|&e| vid(e, &mut rf)).collect();
            let mut ib: Vec<u32> = loops[lb].iter().map(|&e| vid(e, &mut rf)).collect();
            ib.reverse();
            let pa: Vec<DVec3> = ia.iter().map(|&i| rf.pos[i as usize]).collect();
            let pb: Vec<DVec3> = ib.iter().map(|&i| rf.pos[i as usize]).collect();
            let m = pa.len().max(pb.len());
            let (na, nb) = (pa.len() as f64, pb.len() as f64);
            // Rotation of ring b facing ring a best.
            let best = (0..pb.len())
                .min_by(|&r1, &r2| {
                    let cost = |r: usize| -> f64 {
                        (0..m)
                            .map(|j| {
                                let t = j as f64 / m as f64;
                                along(&pa, t * na).distance_squared(along(&pb, t * nb + r as f64))
                            })
                            .sum()
                    };
                    cost(r1).total_cmp(&cost(r2))
                })
                .unwrap_or(0);
            let ca = pa.iter().sum::<DVec3>() / na;
            let cb = pb.iter().sum::<DVec3>() / nb;
            let axis_mid = 0.5 * (ca + cb);
            let mut ring = Vec::with_capacity(m);
            for j in 0..m {
                let t = j as f64 / m as f64;
                let q = 0.5 * (along(&pa, t * na) + along(&pb, t * nb + best as f64));
                match place(&field, q, q - axis_mid, 1.0, &region) {
                    Some(p) => ring.push(p),
                    None => break,
                }
            }
            if ring.len() < m {
                rf.stats.unresolved_interior += 1;
                continue;
            }
            in_tube[la] = true;
            in_tube[lb] = true;
            rf.stats.tunnels += 1;
            let base = rf.pos.len() as u32;
            for p in ring {
                rf.pos.push(p);
            }
            let mid: Vec<u32> = (base..base + m as u32).collect();
            let ib_rot: Vec<u32> = (0..ib.len()).map(|k| ib[(k + best) % ib.len()]).collect();
            for t in stitch(&ia, &mid).into_iter().chain(stitch(&mid, &ib_rot)) {
                rf.add_tri(t, c);
            }
        }
        for (l, lp) in loops.iter().enumerate() {
            if in_tube[l] {
                continue;
            }
            let ids: Vec<u32> = lp.iter().map(|&e| vid(e, &mut rf)).collect();
            match tab::triangulate(lp) {
                Some(ts) => {
                    for t in ts {
                        rf.add_tri([ids[t[0]], ids[t[1]], ids[t[2]]], c);
                    }
                }
                None => {
                    let ps: Vec<DVec3> = ids.iter().map(|&i| rf.pos[i as usize]).collect();
                    let mean = ps.iter().sum::<DVec3>() / ps.len() as f64;
                    let mut normal = DVec3::ZERO;
                    for k in 0..ps.len() {
                        normal += ps[k].cross(ps[(k + 1) % ps.len()]);
                    }
                    let p = place(&field, mean, normal, 1.0, &region).unwrap_or_else(|| {
                        rf.stats.projection_failures += 1;
                        mean
                    });
                    let ci = rf.pos.len() as u32;
                    rf.pos.push(p);
                    for k in 0..ids.len() {
                        rf.add_tri([ci, ids[k], ids[(k + 1) % ids.len()]], c);
                    }
                }
            }
        }
    }
    rf.stats.initial_triangles = rf.tris.len();
    rf.refine();
    rf.stats.triangles = rf.tris.len();

    let grid = vol.grid;
    let flip = grid.is_left_handed();
    let mesh = Mesh {
        positions: rf.pos.iter().map(|&p| grid.to_world(p).as_vec3()).collect(),
        triangles: rf
            .tris
            .iter()
            .map(|&[a, b, c]| if flip { [a, c, b] } else { [a, b, c] })
            .collect(),
        ..Default::default()
    };
    (mesh, rf.stats)
}
