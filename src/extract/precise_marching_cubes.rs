//! Precise marching cubes: marching cubes whose triangles are refined adaptively until they
//! lie within ε of the isosurface of the **trilinear interpolant** of the samples.
//!
//! # References
//! - S. Allamandri, P. Cignoni, C. Montani, R. Scopigno, "Adaptively adjustable marching
//!   cubes", in *Visualization in Scientific Computing '98*, Springer 1998 — the method:
//!   start from each cell's marching-cubes patch and refine it on the trilinear
//!   interpolant until a precision threshold is met.
//! - G. M. Nielson, B. Hamann, "The asymptotic decider", IEEE Visualization 1991 — face
//!   ambiguities (shared with [`super::marching_cubes`]).
//! - E. V. Chernyaev, "Marching cubes 33", CERN CN/95-17, 1995; A. Lopes, K. Brodlie,
//!   "Improving the robustness and accuracy of the marching cubes algorithm for
//!   isosurfacing", IEEE TVCG 9(1), 2003; G. M. Nielson, "On marching cubes", IEEE TVCG
//!   9(3), 2003 — the interior (tunnel) ambiguity. The test used here is our own exact
//!   formulation of the same question (see *Topology*).
//!
//! # Contract
//! - Input: any [`Sample`] volume and an isovalue `iso`; samples `>= iso` are inside.
//!   Samples outside the volume (virtual padding of one sample per side) and `NaN` samples
//!   take the value `iso − m`, `m` the largest `|v − iso|` over the finite samples (1 when
//!   all equal `iso`), so they are outside and the surface is closed.
//! - The surface approximated is `{F = iso}` with `F` the trilinear interpolant of the
//!   (padded) samples, cell by cell. Every output triangle is refined until its sample
//!   points (centroid, edge midpoints and six more barycentric points) lie within
//!   `epsilon` **voxel units** (index space) of that surface, measured by Newton
//!   projection along the gradient in the triangle's cell, unless `max_depth` stops the
//!   refinement first.
//! - Topology: the trilinear surface's, face ambiguities by the asymptotic decider (as
//!   marching cubes) and interior ambiguities (tunnels inside a cell) by an exact sweep
//!   test; the output is closed, 2-manifold and consistently oriented for any input.
//! - Frame: computed in index space, mapped to world (LPS mm) with the grid's
//!   index→world map in `f64`, stored as `f32`; triangles counter-clockwise seen from
//!   outside (lower values), flipped when the grid is left-handed — as marching cubes.
//! - Deterministic: identical output for any number of rayon threads.
//!
//! # Refinement that stays closed
//! Vertices are of three kinds: one per crossed lattice edge (linear interpolation of its
//! two samples, exactly on `F = iso`), points on a cell face, and points inside a cell.
//! A face's part of the surface is an arc of the bilinear interpolant's hyperbola
//! `{g = iso}` between two lattice-edge vertices. It is split by dyadic bisection of
//! the coordinate along which the arc extends most (the other coordinate is then the unique
//! root of `g`, linear in it, so the new point is exactly on the arc), recursively while the
//! new point is more than `ε / 2` from the chord. The decision and the points use only
//! the face's four samples, in a canonical order, and the points are keyed by
//! (end edges, dyadic parameter); both cells sharing the face therefore produce the same
//! polyline with the same vertices. Everything else happens inside one cell: triangles
//! whose sample points are farther than `ε` from the surface get their longest edge not on
//! a face split (conforming red-green split of all marked edges, the new vertex the edge
//! midpoint Newton-projected onto `F = iso` and kept inside the cell), or, when all three
//! edges lie on faces, a centre vertex. Face polylines are never split by a cell.
//!
//! # Topology
//! Faces are decided as in [`super::marching_cubes`]; the cell's boundary loops follow.
//! Whether two loops are joined by a tube inside the cell is decided exactly: sweeping
//! planes `z = t` through the cell, each slice's bilinear function has inside components
//! that each contain a slice corner, i.e. a point of one of the four vertical cell edges.
//! So the inside set's components are given by the four vertical edges' inside
//! intervals (`F` is linear along each) joined when two adjacent ones overlap, or two
//! diagonal ones are both inside while the others are outside and the slice's asymptotic
//! decider (a quadratic in `t`) joins them. The same sweep on `−F` gives the outside
//! components. When the cell's inside (or outside) joins two regions that are separate
//! on the cell's boundary, the two loops facing the region between them are connected by
//! a tube (an annulus through a ring of interior vertices) instead of two disks. Only one
//! tube per cell is built (a trilinear cell has at most one); a configuration that would
//! need more keeps disks (never seen in the tests).
use super::marching_cubes::mc_tables::{
    self, edge_corners, face_corners_canonical, faces_of_edge, uv,
};
use super::marching_cubes::Sample;
use crate::mesh::Mesh;
use crate::volume::{Grid, Volume};
use glam::DVec3;
use rayon::prelude::*;
use std::collections::HashMap;

/// Options of [`precise_marching_cubes`].
#[derive(Debug, Clone)]
pub struct PmcOptions {
    /// Isovalue; samples `>= iso` are inside. Default 0.5 (a mask filtered by
    /// [`mask_to_field`]).
    pub iso: f64,
    /// Largest distance, in voxel units, from any sample point of an output triangle to
    /// the trilinear isosurface. Default 0.01.
    pub epsilon: f64,
    /// Depth limit: face arcs are bisected at most this many times and a cell's triangles
    /// go through at most `2 · max_depth` refinement passes. Default 12.
    pub max_depth: usize,
}

impl Default for PmcOptions {
    fn default() -> Self {
        PmcOptions {
            iso: 0.5,
            epsilon: 0.01,
            max_depth: 12,
        }
    }
}

/// Default Gaussian σ of [`mask_to_field`] in mm (see `docs/precise_marching_cubes.md`
/// for the measurement behind it).
pub const DEFAULT_MASK_SIGMA_MM: f64 = 0.75;

/// Refinement of a cell stops when it holds more triangles than this (a guard against
/// targets the trilinear surface cannot meet, e.g. where its gradient vanishes).
const MAX_CELL_TRIANGLES: usize = 4096;

/// Barycentric sample points used by the refinement test.
const SAMPLES: [[f64; 3]; 10] = [
    [1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0],
    [0.5, 0.5, 0.0],
    [0.0, 0.5, 0.5],
    [0.5, 0.0, 0.5],
    [4.0 / 6.0, 1.0 / 6.0, 1.0 / 6.0],
    [1.0 / 6.0, 4.0 / 6.0, 1.0 / 6.0],
    [1.0 / 6.0, 1.0 / 6.0, 4.0 / 6.0],
    [0.25, 0.375, 0.375],
    [0.375, 0.25, 0.375],
    [0.375, 0.375, 0.25],
];

/// The trilinear interpolant of one cell (values minus iso), local coordinates `[0, 1]³`.
#[derive(Clone, Copy)]
pub(crate) struct Cell {
    /// Corner values, corner `c` at `(c & 1, (c >> 1) & 1, (c >> 2) & 1)`.
    pub v: [f64; 8],
}

impl Cell {
    /// Value and gradient at `p`.
    #[inline]
    pub fn eval(&self, p: DVec3) -> (f64, DVec3) {
        let v = &self.v;
        let (x, y, z) = (p.x, p.y, p.z);
        // Bilinear in (x, y) at z = 0 and z = 1, and their x/y derivatives.
        let lerp = |a: f64, b: f64, t: f64| a + (b - a) * t;
        let b0 = lerp(lerp(v[0], v[1], x), lerp(v[2], v[3], x), y);
        let b1 = lerp(lerp(v[4], v[5], x), lerp(v[6], v[7], x), y);
        let dx0 = lerp(v[1] - v[0], v[3] - v[2], y);
        let dx1 = lerp(v[5] - v[4], v[7] - v[6], y);
        let dy0 = lerp(v[2] - v[0], v[3] - v[1], x);
        let dy1 = lerp(v[6] - v[4], v[7] - v[5], x);
        (
            lerp(b0, b1, z),
            DVec3::new(lerp(dx0, dx1, z), lerp(dy0, dy1, z), b1 - b0),
        )
    }

    /// Newton projection along the gradient onto `F = 0`; `None` when it does not
    /// converge (vanishing gradient).
    pub fn project(&self, p: DVec3) -> Option<DVec3> {
        let mut q = p;
        for _ in 0..40 {
            let (f, g) = self.eval(q);
            let gg = g.length_squared();
            if gg.is_nan() || gg <= 1e-300 {
                return None;
            }
            let step = g * (f / gg);
            q -= step;
            if step.length() < 1e-11 {
                return Some(q);
            }
        }
        let (f, g) = self.eval(q);
        (f.abs() <= 1e-7 * g.length()).then_some(q)
    }

    /// Distance from `p` to its Newton projection; when that fails, the first-order
    /// estimate `|F| / |∇F|` (infinite where the gradient vanishes).
    fn dist(&self, p: DVec3) -> f64 {
        match self.project(p) {
            Some(q) => (q - p).length(),
            None => {
                let (f, g) = self.eval(p);
                let l = g.length();
                if l > 0.0 {
                    f.abs() / l
                } else {
                    f64::INFINITY
                }
            }
        }
    }
}

/// Vertex identity for sharing between cells: a lattice edge `(gid, MAX, 0)` or a face
/// point `(edge a, edge b, dyadic parameter from a)` with `a < b`.
type Key = (u64, u64, u64);

/// One cell's patch under construction (local coordinates).
struct Patch {
    pos: Vec<DVec3>,
    key: Vec<Option<Key>>,
    tris: Vec<[u32; 3]>,
    /// Undirected edges lying on a cell face (never split by the cell).
    fixed: HashMap<(u32, u32), ()>,
}

impl Patch {
    fn add(&mut self, p: DVec3, k: Option<Key>) -> u32 {
        self.pos.push(p);
        self.key.push(k);
        (self.pos.len() - 1) as u32
    }
    fn is_fixed(&self, a: u32, b: u32) -> bool {
        self.fixed.contains_key(&(a.min(b), a.max(b)))
    }
}

/// Output of one layer of cells (index-space positions).
#[derive(Default)]
struct LayerOut {
    pos: Vec<DVec3>,
    key: Vec<Option<Key>>,
    tris: Vec<[u32; 3]>,
}

struct Field<'a, T> {
    data: &'a [T],
    dims: [usize; 3],
    iso: f64,
    pad: f64,
    eps: f64,
    depth: usize,
}

impl<T: Sample> Field<'_, T> {
    #[inline]
    fn val(&self, i: isize, j: isize, k: isize) -> f64 {
        let [nx, ny, nz] = self.dims;
        if i < 0 || j < 0 || k < 0 || i >= nx as isize || j >= ny as isize || k >= nz as isize {
            return self.pad;
        }
        let x = self.data[i as usize + nx * (j as usize + ny * k as usize)].to_f32() as f64;
        if x.is_nan() {
            self.pad
        } else {
            x - self.iso
        }
    }

    /// Global id of the lattice edge from sample `lo` along `axis`.
    fn edge_gid(&self, lo: [isize; 3], axis: usize) -> u64 {
        let [nx, ny, _] = self.dims;
        let (i, j, k) = (lo[0] + 1, lo[1] + 1, lo[2] + 1);
        ((((k as u64) * (ny as u64 + 2) + j as u64) * (nx as u64 + 2) + i as u64) * 3) + axis as u64
    }

    fn cell_layer(&self, k: isize) -> LayerOut {
        let [nx, ny, _] = self.dims;
        let mut out = LayerOut::default();
        let mut local: HashMap<Key, u32> = HashMap::new();
        for j in -1..ny as isize {
            for i in -1..nx as isize {
                let mut v = [0.0; 8];
                let mut case = 0usize;
                for (c, x) in v.iter_mut().enumerate() {
                    *x = self.val(
                        i + (c & 1) as isize,
                        j + ((c >> 1) & 1) as isize,
                        k + ((c >> 2) & 1) as isize,
                    );
                    case |= ((*x >= 0.0) as usize) << c;
                }
                if case == 0 || case == 255 {
                    continue;
                }
                let p = self.cell(Cell { v }, case, [i, j, k]);
                let o = DVec3::new(i as f64, j as f64, k as f64);
                let ids: Vec<u32> = (0..p.pos.len())
                    .map(|n| {
                        let mut push = || {
                            out.pos.push(o + p.pos[n]);
                            out.key.push(p.key[n]);
                            (out.pos.len() - 1) as u32
                        };
                        match p.key[n] {
                            Some(key) => *local.entry(key).or_insert_with(push),
                            None => push(),
                        }
                    })
                    .collect();
                out.tris
                    .extend(p.tris.iter().map(|t| t.map(|x| ids[x as usize])));
            }
        }
        out
    }

    /// The refined patch of one cell with corner 0 at lattice point `o`.
    fn cell(&self, cell: Cell, case: usize, o: [isize; 3]) -> Patch {
        let v = &cell.v;
        let tab = mc_tables::table();
        let am = tab.ambig[case];
        let mut fmask = 0usize;
        for f in 0..6 {
            if (am >> f) & 1 == 0 {
                continue;
            }
            let cc = face_corners_canonical(f);
            let w = cc.map(|c| v[c]);
            let (inn, out) = if w[0] >= 0.0 {
                (w[0] * w[2], w[1] * w[3])
            } else {
                (w[1] * w[3], w[0] * w[2])
            };
            if inn > out {
                fmask |= 1 << f;
            }
        }
        let loops = mc_tables::loops(case, fmask);
        let tube = if loops.len() >= 2 {
            tunnel(v, case, fmask, &loops)
        } else {
            None
        };

        let mut p = Patch {
            pos: Vec::new(),
            key: Vec::new(),
            tris: Vec::new(),
            fixed: HashMap::new(),
        };
        // Lattice-edge vertices.
        let mut ev = [u32::MAX; 12];
        let mut gid = [0u64; 12];
        for lp in &loops {
            for &e in lp {
                let (c0, c1) = edge_corners(e);
                let (a, b) = (v[c0], v[c1]);
                let t = a / (a - b);
                let t = if t.is_finite() {
                    t.clamp(0.0, 1.0)
                } else {
                    0.5
                };
                let mut q = corner(c0);
                q[e / 4] += t;
                let lo = [
                    o[0] + (c0 & 1) as isize,
                    o[1] + ((c0 >> 1) & 1) as isize,
                    o[2] + ((c0 >> 2) & 1) as isize,
                ];
                gid[e] = self.edge_gid(lo, e / 4);
                ev[e] = p.add(q, Some((gid[e], u64::MAX, 0)));
            }
        }
        // Coarse triangulation: disks, and the tube when there is one.
        for (n, lp) in loops.iter().enumerate() {
            if tube.is_some_and(|(a, b)| n == a || n == b) {
                continue;
            }
            let ids: Vec<u32> = lp.iter().map(|&e| ev[e]).collect();
            match mc_tables::triangulate(lp) {
                Some(ts) => p
                    .tris
                    .extend(ts.iter().map(|t| [ids[t[0]], ids[t[1]], ids[t[2]]])),
                None => {
                    let m =
                        ids.iter().map(|&x| p.pos[x as usize]).sum::<DVec3>() / ids.len() as f64;
                    let c = p.add(place(&cell, m, m + DVec3::ONE), None);
                    for m in 0..ids.len() {
                        p.tris.push([c, ids[m], ids[(m + 1) % ids.len()]]);
                    }
                }
            }
        }
        if let Some((a, b)) = tube {
            let la: Vec<u32> = loops[a].iter().map(|&e| ev[e]).collect();
            let lb: Vec<u32> = loops[b].iter().map(|&e| ev[e]).collect();
            build_tube(&mut p, &cell, &la, &lb);
        }
        // Face arcs: refine every loop side on its face, then fan it into its triangle.
        for lp in &loops {
            for m in 0..lp.len() {
                let (e0, e1) = (lp[m], lp[(m + 1) % lp.len()]);
                let f = (faces_of_edge(e0) & faces_of_edge(e1)).trailing_zeros() as usize;
                let pts = self.face_arc(v, f, e0, e1, gid[e0], gid[e1], &p);
                let (a, b) = (ev[e0], ev[e1]);
                let mut chain = vec![a];
                for (q, key) in pts {
                    chain.push(p.add(q, Some(key)));
                }
                chain.push(b);
                for w in chain.windows(2) {
                    p.fixed.insert((w[0].min(w[1]), w[0].max(w[1])), ());
                }
                if chain.len() > 2 {
                    let t = p
                        .tris
                        .iter()
                        .position(|t| (0..3).any(|r| t[r] == a && t[(r + 1) % 3] == b))
                        .expect("every loop side has one triangle in its cell");
                    let tri = p.tris[t];
                    let r = (0..3).find(|&r| tri[r] == a).unwrap();
                    let c = tri[(r + 2) % 3];
                    p.tris[t] = [chain[0], chain[1], c];
                    for w in chain[1..].windows(2) {
                        p.tris.push([w[0], w[1], c]);
                    }
                }
            }
        }
        self.refine(&cell, &mut p);
        p
    }

    /// Interior points of the arc on face `f` from edge `e0` to edge `e1`, in order from
    /// `e0`, with their keys. Computed in the face's canonical frame from the canonical
    /// end (smaller edge id), so both cells sharing the face compute the same.
    #[allow(clippy::too_many_arguments)]
    fn face_arc(
        &self,
        v: &[f64; 8],
        f: usize,
        e0: usize,
        e1: usize,
        g0: u64,
        g1: u64,
        p: &Patch,
    ) -> Vec<(DVec3, Key)> {
        let (a, s) = (f / 2, f & 1);
        let (u, w) = uv(a);
        let cc = face_corners_canonical(f);
        let g = cc.map(|c| v[c]); // (0,0), (1,0), (1,1), (0,1) in (u, w)
        let (ea, eb, ga, gb) = if g0 < g1 {
            (e0, e1, g0, g1)
        } else {
            (e1, e0, g1, g0)
        };
        let pa = p.pos[edge_vertex_index(p, ga)];
        let pb = p.pos[edge_vertex_index(p, gb)];
        let _ = (ea, eb);
        let (pa, pb) = ([pa[u], pa[w]], [pb[u], pb[w]]);
        // Parameter axis: the one the arc extends most along (0: u, 1: w).
        let ax = usize::from((pb[1] - pa[1]).abs() > (pb[0] - pa[0]).abs());
        let tol = 0.5 * self.eps;
        let full = 1u64 << self.depth.min(60);
        let mut pts: Vec<([f64; 2], u64)> = Vec::new();
        // Explicit stack of (start, end, t_start, t_end, depth), left first.
        let mut stack = vec![(pa, pb, 0u64, full, 0usize)];
        while let Some((q0, q1, t0, t1, d)) = stack.pop() {
            if d >= self.depth || t1 - t0 < 2 {
                continue;
            }
            let m = 0.5 * (q0[ax] + q1[ax]);
            let Some(x) = arc_point(&g, ax, m) else {
                continue;
            };
            // Deviation from the chord at 1/4, 1/2 and 3/4 of the parameter.
            let dev = [0.25, 0.75]
                .iter()
                .filter_map(|&f| arc_point(&g, ax, q0[ax] + f * (q1[ax] - q0[ax])))
                .map(|y| seg_dist(y, q0, q1))
                .fold(seg_dist(x, q0, q1), f64::max);
            if dev <= tol {
                continue;
            }
            let tm = (t0 + t1) / 2;
            pts.push((x, tm));
            stack.push((x, q1, tm, t1, d + 1));
            stack.push((q0, x, t0, tm, d + 1));
        }
        pts.sort_unstable_by_key(|x| x.1);
        if g0 > g1 {
            pts.reverse();
        }
        pts.into_iter()
            .map(|(x, t)| {
                let mut q = DVec3::ZERO;
                q[a] = s as f64;
                q[u] = x[0];
                q[w] = x[1];
                (q, (ga, gb, t))
            })
            .collect()
    }

    /// Refines the cell's triangles until every sample point is within ε.
    fn refine(&self, cell: &Cell, p: &mut Patch) {
        let mut ok = vec![false; p.tris.len()];
        for _ in 0..2 * self.depth {
            if p.tris.len() > MAX_CELL_TRIANGLES {
                return;
            }
            let mut marked: HashMap<(u32, u32), u32> = HashMap::new();
            let mut order: Vec<(u32, u32)> = Vec::new();
            let mut centre: Vec<usize> = Vec::new();
            for (t, tri) in p.tris.iter().enumerate() {
                if ok[t] {
                    continue;
                }
                let x = tri.map(|i| p.pos[i as usize]);
                let bad = SAMPLES
                    .iter()
                    .any(|b| cell.dist(x[0] * b[0] + x[1] * b[1] + x[2] * b[2]) > self.eps);
                if !bad {
                    ok[t] = true;
                    continue;
                }
                let mut best: Option<(f64, (u32, u32))> = None;
                for r in 0..3 {
                    let (a, b) = (tri[r], tri[(r + 1) % 3]);
                    if p.is_fixed(a, b) {
                        continue;
                    }
                    let l = (x[r] - x[(r + 1) % 3]).length_squared();
                    if best.is_none_or(|(bl, _)| l > bl) {
                        best = Some((l, (a.min(b), a.max(b))));
                    }
                }
                match best {
                    Some((_, e)) => {
                        if let std::collections::hash_map::Entry::Vacant(s) = marked.entry(e) {
                            s.insert(u32::MAX);
                            order.push(e);
                        }
                    }
                    None => centre.push(t),
                }
            }
            if order.is_empty() && centre.is_empty() {
                return;
            }
            for e in &order {
                let (a, b) = (p.pos[e.0 as usize], p.pos[e.1 as usize]);
                let m = 0.5 * (a + b);
                let id = p.add(place(cell, m, m + (a - b) * 0.5), None);
                marked.insert(*e, id);
            }
            let mid = |a: u32, b: u32| marked.get(&(a.min(b), a.max(b))).copied();
            let old = std::mem::take(&mut p.tris);
            let old_ok = std::mem::take(&mut ok);
            let mut is_centre = vec![false; old.len()];
            for &t in &centre {
                is_centre[t] = true;
            }
            for (t, tri) in old.iter().enumerate() {
                let ms = [0, 1, 2].map(|r| mid(tri[r], tri[(r + 1) % 3]));
                let n = ms.iter().filter(|m| m.is_some()).count();
                let start = p.tris.len();
                match n {
                    0 if is_centre[t] => {
                        let x = tri.map(|i| p.pos[i as usize]);
                        let m = (x[0] + x[1] + x[2]) / 3.0;
                        let c = p.add(place(cell, m, x[0]), None);
                        for r in 0..3 {
                            p.tris.push([tri[r], tri[(r + 1) % 3], c]);
                        }
                    }
                    0 => {
                        p.tris.push(*tri);
                        ok.push(old_ok[t]);
                        continue;
                    }
                    1 => {
                        let r = (0..3).find(|&r| ms[r].is_some()).unwrap();
                        let (a, b, c, m) = (tri[r], tri[(r + 1) % 3], tri[(r + 2) % 3], ms[r]);
                        let m = m.unwrap();
                        p.tris.push([a, m, c]);
                        p.tris.push([m, b, c]);
                    }
                    2 => {
                        // Rotate so the unmarked edge is (c, a).
                        let r = (0..3).find(|&r| ms[(r + 2) % 3].is_none()).unwrap();
                        let (a, b, c) = (tri[r], tri[(r + 1) % 3], tri[(r + 2) % 3]);
                        let (mab, mbc) = (ms[r].unwrap(), ms[(r + 1) % 3].unwrap());
                        p.tris.push([mab, b, mbc]);
                        let pa = p.pos[a as usize];
                        let pc = p.pos[c as usize];
                        let d1 = (pa - p.pos[mbc as usize]).length_squared();
                        let d2 = (pc - p.pos[mab as usize]).length_squared();
                        if d1 <= d2 {
                            p.tris.push([a, mab, mbc]);
                            p.tris.push([a, mbc, c]);
                        } else {
                            p.tris.push([a, mab, c]);
                            p.tris.push([mab, mbc, c]);
                        }
                    }
                    _ => {
                        let (a, b, c) = (tri[0], tri[1], tri[2]);
                        let (mab, mbc, mca) = (ms[0].unwrap(), ms[1].unwrap(), ms[2].unwrap());
                        p.tris.push([a, mab, mca]);
                        p.tris.push([mab, b, mbc]);
                        p.tris.push([mca, mbc, c]);
                        p.tris.push([mab, mbc, mca]);
                    }
                }
                ok.resize(ok.len() + p.tris.len() - start, false);
            }
        }
    }
}

fn edge_vertex_index(p: &Patch, gid: u64) -> usize {
    p.key
        .iter()
        .position(|k| *k == Some((gid, u64::MAX, 0)))
        .expect("edge vertex exists")
}

/// Local position of corner `c`.
fn corner(c: usize) -> DVec3 {
    DVec3::new((c & 1) as f64, ((c >> 1) & 1) as f64, ((c >> 2) & 1) as f64)
}

/// The point of the bilinear arc `g = 0` whose coordinate `ax` is `m` (`g` linear in the
/// other coordinate); `None` when it has no root in `[0, 1]`.
fn arc_point(g: &[f64; 4], ax: usize, m: f64) -> Option<[f64; 2]> {
    // g(u, w) = g0 (1-u)(1-w) + g1 u (1-w) + g2 u w + g3 (1-u) w.
    let (alpha, beta) = if ax == 0 {
        let at0 = g[0] + (g[1] - g[0]) * m; // w = 0
        let at1 = g[3] + (g[2] - g[3]) * m; // w = 1
        (at0, at1 - at0)
    } else {
        let at0 = g[0] + (g[3] - g[0]) * m; // u = 0
        let at1 = g[1] + (g[2] - g[1]) * m; // u = 1
        (at0, at1 - at0)
    };
    let r = -alpha / beta;
    if !r.is_finite() || !(-1e-12..=1.0 + 1e-12).contains(&r) {
        return None;
    }
    let r = r.clamp(0.0, 1.0);
    Some(if ax == 0 { [m, r] } else { [r, m] })
}

fn seg_dist(x: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let d = [b[0] - a[0], b[1] - a[1]];
    let l = d[0] * d[0] + d[1] * d[1];
    let t = if l > 0.0 {
        (((x[0] - a[0]) * d[0] + (x[1] - a[1]) * d[1]) / l).clamp(0.0, 1.0)
    } else {
        0.0
    };
    ((x[0] - a[0] - t * d[0]).powi(2) + (x[1] - a[1] - t * d[1]).powi(2)).sqrt()
}

/// `m` Newton-projected onto the cell's surface and kept in the cell, or `m` itself when
/// the projection fails or moves farther than `|reach − m|`.
fn place(cell: &Cell, m: DVec3, reach: DVec3) -> DVec3 {
    let lim = (reach - m).length().max(1e-6);
    let inside = |q: DVec3| q.cmpge(DVec3::ZERO).all() && q.cmple(DVec3::ONE).all();
    let Some(mut q) = cell.project(m) else {
        return m;
    };
    // Left the cell: pin the violated coordinates to the cell's faces and solve again
    // within those planes (the point stays on the surface, on the cell's boundary).
    let mut fixed = [false; 3];
    for _ in 0..3 {
        if inside(q) {
            break;
        }
        for a in 0..3 {
            if q[a] < 0.0 || q[a] > 1.0 {
                fixed[a] = true;
            }
        }
        let mut x = q.clamp(DVec3::ZERO, DVec3::ONE);
        let mut ok = false;
        for _ in 0..40 {
            let (f, mut g) = cell.eval(x);
            for a in 0..3 {
                if fixed[a] {
                    g[a] = 0.0;
                }
            }
            let gg = g.length_squared();
            if gg.is_nan() || gg <= 1e-300 {
                break;
            }
            let step = g * (f / gg);
            x -= step;
            if step.length() < 1e-11 {
                ok = true;
                break;
            }
        }
        if !ok {
            return m;
        }
        q = x;
    }
    if inside(q) && (q - m).length() <= lim {
        q
    } else {
        m
    }
}

/// Builds the annulus joining loops `la` and `lb` (vertex ids, oriented as boundary
/// loops) through a ring of interior vertices, one per vertex of `la`.
fn build_tube(p: &mut Patch, cell: &Cell, la: &[u32], lb: &[u32]) {
    let ring: Vec<u32> = la
        .iter()
        .map(|&a| {
            let pa = p.pos[a as usize];
            let nb = lb
                .iter()
                .map(|&b| p.pos[b as usize])
                .min_by(|x, y| (*x - pa).length().total_cmp(&(*y - pa).length()))
                .unwrap();
            let m = 0.5 * (pa + nb);
            p.add(place(cell, m, pa), None)
        })
        .collect();
    let rev: Vec<u32> = ring.iter().rev().copied().collect();
    strip(p, la, &rev);
    strip(p, lb, &ring);
}

/// Triangle strip between boundary loop `x` (walked forward) and `y` (walked backward),
/// each loop side appearing in the orientation of its loop; greedy shorter diagonal.
fn strip(p: &mut Patch, x: &[u32], y: &[u32]) {
    let pos = |i: u32| p.pos[i as usize];
    let (n, m) = (x.len(), y.len());
    let x0 = pos(x[0]);
    let j0 = (0..m)
        .min_by(|&a, &b| {
            (pos(y[a]) - x0)
                .length()
                .total_cmp(&(pos(y[b]) - x0).length())
        })
        .unwrap();
    let (mut i, mut j) = (0usize, 0usize); // steps taken on x (forward) and y (backward)
    let mut tris = Vec::with_capacity(n + m);
    while i < n || j < m {
        let xi = x[i % n];
        let yj = y[(j0 + m * 2 - j) % m];
        let xn = x[(i + 1) % n];
        let yn = y[(j0 + m * 2 - j - 1) % m];
        let adv_x = if i == n {
            false
        } else if j == m {
            true
        } else {
            (pos(xn) - pos(yj)).length_squared() <= (pos(yn) - pos(xi)).length_squared()
        };
        if adv_x {
            tris.push([xi, xn, yj]);
            i += 1;
        } else {
            tris.push([yn, yj, xi]);
            j += 1;
        }
    }
    p.tris.extend(tris);
}

/// Union-find over the 8 corners.
fn find(par: &mut [usize; 8], mut a: usize) -> usize {
    while par[a] != a {
        par[a] = par[par[a]];
        a = par[a];
    }
    a
}

fn union(par: &mut [usize; 8], a: usize, b: usize) {
    let (a, b) = (find(par, a), find(par, b));
    if a != b {
        par[a.max(b)] = a.min(b);
    }
}

/// Components of `{w >= 0}` (`strict`: `{w > 0}`) inside the cell, as a partition of the
/// corners `sel`, by the z-sweep described in the module docs.
fn sweep_components(w: &[f64; 8], sel: u8) -> [usize; 8] {
    let mut par = [0, 1, 2, 3, 4, 5, 6, 7];
    // Inside interval of vertical column c (corners c, c + 4): {t : a + (b − a) t ≥ 0}.
    let interval = |c: usize| -> Option<(f64, f64)> {
        let (a, b) = (w[c], w[c + 4]);
        match (a >= 0.0, b >= 0.0) {
            (true, true) => Some((0.0, 1.0)),
            (false, false) => None,
            (true, false) => Some((0.0, a / (a - b))),
            (false, true) => Some((a / (a - b), 1.0)),
        }
    };
    let rep = |c: usize| -> usize {
        if (sel >> c) & 1 == 1 {
            c
        } else {
            c + 4
        }
    };
    let inside_col = |c: usize| (sel >> c) & 1 == 1 || (sel >> (c + 4)) & 1 == 1;
    for c in 0..4 {
        if (sel >> c) & 1 == 1 && (sel >> (c + 4)) & 1 == 1 {
            union(&mut par, c, c + 4);
        }
    }
    let iv: [Option<(f64, f64)>; 4] = [0, 1, 2, 3].map(interval);
    // Adjacent columns.
    for (c, d) in [(0usize, 1usize), (2, 3), (0, 2), (1, 3)] {
        if !inside_col(c) || !inside_col(d) {
            continue;
        }
        if let (Some(a), Some(b)) = (iv[c], iv[d]) {
            if a.0.max(b.0) < a.1.min(b.1) {
                union(&mut par, rep(c), rep(d));
            }
        }
    }
    // Diagonal columns: (0, 3) with others (1, 2), and (1, 2) with (0, 3).
    for (c, d, e, f) in [(0usize, 3usize, 1usize, 2usize), (1, 2, 0, 3)] {
        if !inside_col(c) || !inside_col(d) {
            continue;
        }
        let (Some(a), Some(b)) = (iv[c], iv[d]) else {
            continue;
        };
        let mut lo = a.0.max(b.0);
        let mut hi = a.1.min(b.1);
        // The other two columns must be outside: {t : value ≤ 0}.
        for g in [e, f] {
            let (x, y) = (w[g], w[g + 4]);
            match (x <= 0.0, y <= 0.0) {
                (true, true) => {}
                (false, false) => hi = -1.0,
                (true, false) => hi = hi.min(x / (x - y)),
                (false, true) => lo = lo.max(x / (x - y)),
            }
        }
        if lo > hi {
            continue;
        }
        let lin = |g: usize, t: f64| w[g] + (w[g + 4] - w[g]) * t;
        let q = |t: f64| lin(c, t) * lin(d, t) - lin(e, t) * lin(f, t);
        // q is quadratic: q(t) = q0 + q1 t + q2 t².
        let (q0, qh, q1v) = (q(0.0), q(0.5), q(1.0));
        let q2 = 2.0 * (q1v - 2.0 * qh + q0);
        let q1 = q1v - q0 - q2;
        let mut best = q(lo).max(q(hi));
        if q2 < 0.0 {
            let ts = -q1 / (2.0 * q2);
            if ts > lo && ts < hi {
                best = best.max(q(ts));
            }
        }
        if best > 0.0 {
            union(&mut par, rep(c), rep(d));
        }
    }
    for c in 0..8 {
        find(&mut par, c);
    }
    par
}

/// The pair of loops (indices into `loops`) joined by a tube inside the cell, if any.
fn tunnel(v: &[f64; 8], case: usize, fmask: usize, loops: &[Vec<usize>]) -> Option<(usize, usize)> {
    let inside = case as u8;
    let outside = !inside;
    let am = mc_tables::table().ambig[case];
    // Boundary regions: corners connected on the cube's surface.
    let mut bin = [0, 1, 2, 3, 4, 5, 6, 7];
    let mut bout = [0, 1, 2, 3, 4, 5, 6, 7];
    for e in 0..12 {
        let (c0, c1) = edge_corners(e);
        let (i0, i1) = ((inside >> c0) & 1, (inside >> c1) & 1);
        if i0 == 1 && i1 == 1 {
            union(&mut bin, c0, c1);
        } else if i0 == 0 && i1 == 0 {
            union(&mut bout, c0, c1);
        }
    }
    for f in 0..6 {
        if (am >> f) & 1 == 0 {
            continue;
        }
        let cc = face_corners_canonical(f);
        let (ia, ib) = if (inside >> cc[0]) & 1 == 1 {
            ((cc[0], cc[2]), (cc[1], cc[3]))
        } else {
            ((cc[1], cc[3]), (cc[0], cc[2]))
        };
        if (fmask >> f) & 1 == 1 {
            union(&mut bin, ia.0, ia.1);
        } else {
            union(&mut bout, ib.0, ib.1);
        }
    }
    let neg = v.map(|x| -x);
    let cin = sweep_components(v, inside);
    let cout = sweep_components(&neg, outside);
    // A loop borders the inside region of its edges' inside corners and the outside
    // region of their outside corners.
    let sides: Vec<(usize, usize)> = loops
        .iter()
        .map(|lp| {
            let (c0, c1) = edge_corners(lp[0]);
            let (ci, co) = if (inside >> c0) & 1 == 1 {
                (c0, c1)
            } else {
                (c1, c0)
            };
            (find(&mut bin, ci), find(&mut bout, co))
        })
        .collect();
    for (sel, b, c, mine) in [
        (inside, &mut bin, &cin, 0usize),
        (outside, &mut bout, &cout, 1),
    ] {
        let mut merged: Vec<(usize, usize)> = Vec::new();
        for x in 0..8 {
            for y in x + 1..8 {
                if (sel >> x) & 1 == 0 || (sel >> y) & 1 == 0 || c[x] != c[y] {
                    continue;
                }
                let (rx, ry) = (find(b, x), find(b, y));
                if rx != ry {
                    let pr = (rx.min(ry), rx.max(ry));
                    if !merged.contains(&pr) {
                        merged.push(pr);
                    }
                }
            }
        }
        if merged.is_empty() {
            continue;
        }
        if merged.len() > 1 {
            return None;
        }
        let (ra, rb) = merged[0];
        let own = |s: (usize, usize)| if mine == 0 { s.0 } else { s.1 };
        let other = |s: (usize, usize)| if mine == 0 { s.1 } else { s.0 };
        for la in 0..loops.len() {
            for lb in 0..loops.len() {
                if la != lb
                    && own(sides[la]) == ra
                    && own(sides[lb]) == rb
                    && other(sides[la]) == other(sides[lb])
                {
                    return Some((la, lb));
                }
            }
        }
        return None;
    }
    None
}

/// The isosurface `{F = iso}` of the trilinear interpolant of `vol`, within
/// `opts.epsilon` voxel units, closed and 2-manifold (see the module docs).
pub fn precise_marching_cubes<T: Sample>(vol: &Volume<T>, opts: &PmcOptions) -> Mesh {
    let dims = vol.dims();
    if dims.contains(&0) || !opts.iso.is_finite() {
        return Mesh::default();
    }
    let data = vol.as_fortran_slice();
    let m = data
        .par_iter()
        .map(|x| (x.to_f32() as f64 - opts.iso).abs())
        .filter(|x| x.is_finite())
        .reduce(|| 0.0, f64::max);
    let pad = if m > 0.0 { -m } else { -1.0 };
    let eps = if opts.epsilon.is_finite() && opts.epsilon > 0.0 {
        opts.epsilon
    } else {
        PmcOptions::default().epsilon
    };
    let field = Field {
        data,
        dims,
        iso: opts.iso,
        pad,
        eps,
        depth: opts.max_depth.clamp(1, 40),
    };
    let layers: Vec<LayerOut> = (-1..dims[2] as isize)
        .into_par_iter()
        .map(|k| field.cell_layer(k))
        .collect();
    assemble(layers, &vol.grid)
}

/// Joins the layers (shared vertices by key, in layer order) and maps to world.
fn assemble(layers: Vec<LayerOut>, grid: &Grid) -> Mesh {
    let mut global: HashMap<Key, u32> = HashMap::new();
    let mut positions = Vec::new();
    let mut triangles = Vec::new();
    let lin = grid.linear();
    let origin = grid.origin;
    let flip = grid.is_left_handed();
    for l in layers {
        let ids: Vec<u32> = (0..l.pos.len())
            .map(|n| {
                let mut push = || {
                    positions.push((origin + lin * l.pos[n]).as_vec3());
                    (positions.len() - 1) as u32
                };
                match l.key[n] {
                    // Only lattice points on the layer's bottom or top plane can be shared
                    // with another layer; a global lookup for all keyed vertices is simpler.
                    Some(key) => *global.entry(key).or_insert_with(push),
                    None => push(),
                }
            })
            .collect();
        for t in &l.tris {
            let [a, b, c] = t.map(|x| ids[x as usize]);
            triangles.push(if flip { [a, c, b] } else { [a, b, c] });
        }
    }
    Mesh {
        positions,
        triangles,
        ..Default::default()
    }
}

/// A smooth field from a binary mask for [`precise_marching_cubes`] at iso 0.5: the 0/1
/// mask (`!= 0` is 1) convolved with a separable Gaussian of standard deviation
/// `sigma_mm` along each grid axis (σ in voxels = `sigma_mm / spacing[axis]`, kernel
/// truncated at 3σ and normalised, samples outside the volume count as 0). `sigma_mm <= 0`
/// or not finite: the mask as 0.0/1.0. Same grid as the mask. The 0.5 level of the
/// filtered mask lies where a straight boundary was (half way between inside and outside
/// samples); curved boundaries move inward by about σ²·κ (κ the mean curvature), which is
/// what the default [`DEFAULT_MASK_SIGMA_MM`] trades against the staircase it removes.
pub fn mask_to_field(mask: &Volume<u8>, sigma_mm: f64) -> Volume<f32> {
    let g = mask.grid;
    let mut cur: Vec<f32> = mask
        .as_fortran_slice()
        .par_iter()
        .map(|&x| (x != 0) as u8 as f32)
        .collect();
    if !(sigma_mm.is_finite() && sigma_mm > 0.0) {
        return Volume::from_fortran_vec(g, cur);
    }
    let [nx, ny, nz] = g.dims;
    let stride = [1usize, nx, nx * ny];
    for axis in 0..3 {
        let s = sigma_mm / g.spacing[axis];
        if s.is_nan() || s <= 1e-3 || g.dims[axis] == 1 {
            continue;
        }
        let r = (3.0 * s).ceil() as isize;
        let mut w: Vec<f64> = (-r..=r)
            .map(|d| (-(d as f64).powi(2) / (2.0 * s * s)).exp())
            .collect();
        let sum: f64 = w.iter().sum();
        w.iter_mut().for_each(|x| *x /= sum);
        let n = g.dims[axis] as isize;
        let st = stride[axis];
        let src = &cur;
        let mut out = vec![0f32; cur.len()];
        out.par_chunks_mut(nx * ny).enumerate().for_each(|(k, o)| {
            for j in 0..ny {
                for i in 0..nx {
                    let idx = i + nx * (j + ny * k);
                    let pos = [i, j, k][axis] as isize;
                    let mut acc = 0.0f64;
                    for (t, &wt) in w.iter().enumerate() {
                        let q = pos + t as isize - r;
                        if q >= 0 && q < n {
                            let qi = (idx as isize + (q - pos) * st as isize) as usize;
                            acc += wt * src[qi] as f64;
                        }
                    }
                    o[i + nx * j] = acc as f32;
                }
            }
        });
        let _ = nz;
        cur = out;
    }
    Volume::from_fortran_vec(g, cur)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arc_points_lie_on_the_bilinear_curve() {
        let g = [-1.0, 0.5, 2.0, -0.25];
        for m in [0.3, 0.5, 0.9] {
            for ax in 0..2 {
                if let Some([u, w]) = arc_point(&g, ax, m) {
                    let val = g[0] * (1.0 - u) * (1.0 - w)
                        + g[1] * u * (1.0 - w)
                        + g[2] * u * w
                        + g[3] * (1.0 - u) * w;
                    assert!(val.abs() < 1e-12, "{val}");
                }
            }
        }
    }

    #[test]
    fn case4_tunnel_by_the_sweep() {
        // Corners 0 and 7 inside: f = xyz + (1−x)(1−y)(1−z) − iso; the two corners are
        // joined inside the cell iff iso < 1/4 (the value at the centre saddle).
        for (iso, joined) in [(0.2, true), (0.3, false)] {
            let mut v = [-iso; 8];
            v[0] = 1.0 - iso;
            v[7] = 1.0 - iso;
            let c = sweep_components(&v, 0b1000_0001);
            assert_eq!(c[0] == c[7], joined, "iso {iso}");
        }
    }
}
