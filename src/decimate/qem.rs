//! Quadric edge collapse (Garland & Heckbert, "Surface Simplification Using Quadric
//! Error Metrics", SIGGRAPH 1997).
//!
//! # Algorithm
//!
//! 1. Every vertex gets the sum of the fundamental quadrics `Kp = w·ppᵀ` of its faces'
//!    planes `p = (n, −n·x)`, `w` = face area (f64). Each boundary edge adds, to both its
//!    ends, a penalty quadric of the plane through the edge perpendicular to its face,
//!    weighted by [`QemOptions::boundary_weight`] × edge length².
//! 2. Each edge's cost is the quadric `Q = Q₀ + Q₁` evaluated at the optimal point (3×3
//!    solve of `A x = −b`). When `A` is ill-conditioned (relative determinant below
//!    1e-6) or the optimum lies farther than one edge length from the edge's midpoint,
//!    the best of the two endpoints, the midpoint and the minimiser on the segment is
//!    taken instead.
//! 3. Edges sit in a binary heap keyed by `Q(x)/W` (W = summed face area in `Q`, so the
//!    key is the area-weighted mean squared distance to the merged original planes, in
//!    mm²); stale entries (cost no longer current) are skipped lazily.
//! 4. The cheapest edge is collapsed unless one of the checks below refuses it; the
//!    kept vertex is the lower index one (or the protected one) and moves to `x`.
//!
//! # Checks per collapse
//!
//! - **Link condition**: the common neighbours of the endpoints are exactly the vertices
//!   opposite the edge (two for an interior edge, one for a boundary edge); a collapse
//!   that would duplicate a face (the tetrahedron case: a face spanning both opposite
//!   vertices and one endpoint exists) or remove an isolated triangle is refused; an
//!   interior edge between two boundary vertices is refused (it would pinch the
//!   boundary). Together these keep a manifold manifold, closed meshes closed and χ
//!   unchanged. Vertices of the input that are non-manifold (of a face on an edge with
//!   more than two faces, with more than two boundary edges, or whose faces form more
//!   than one fan) are locked like protected vertices: never moved or removed, so open meshes
//!   and meshes with non-manifold spots decimate around them and no new ones appear.
//!   With [`QemOptions::lock_boundary`] every boundary vertex is locked too.
//! - **Flip**: every surviving face around the edge must keep its normal within
//!   [`QemOptions::max_normal_change_deg`] of the old one and stay non-degenerate.
//! - **Fold**: the surviving face's normal must also stay within
//!   [`QemOptions::max_deviation_deg`] of the summed area normal of the original faces
//!   merged into its three corners (stops folds built from many small rotations).
//! - **Quality**: a surviving face may not end up with quality
//!   `q = 4√3·area / Σ edge²` (1 for equilateral) below [`QemOptions::min_quality`]
//!   unless it was already at least that bad.
//! - **Protected**: an edge between two protected vertices is never collapsed; with one
//!   protected end the collapse keeps that vertex at its place.
//!
//! # Stopping
//!
//! At the face target ([`QemOptions::target_faces`] if set, else
//! `round((1 − reduction)·faces)`), or when the cheapest remaining candidate's error
//! `sqrt(Q(x)/W)` exceeds [`QemOptions::max_error_mm`], whichever comes first. When the
//! heap runs dry before either (all remaining candidates refused), the heap is rebuilt
//! from the current edges, up to [`QemOptions::max_passes`] times.
//!
//! The reported error is that same `sqrt(Q(x)/W)`: the area-weighted RMS distance (mm)
//! from the new vertex to the original planes merged into it (for boundary vertices it
//! includes the penalty, so it overstates). It is a proxy, not the Hausdorff distance;
//! the tests measure the latter.
//!
//! # Attributes
//!
//! Point attributes take the kept vertex's value; cell attributes stay with the
//! surviving faces. Faces keep their order; vertices keep their relative order.

use crate::mesh::{Attribute, Mesh};
use glam::{DVec3, Vec3};

/// Options of [`decimate_qem`]. `Default` is the only home of the defaults.
#[derive(Debug, Clone, PartialEq)]
pub struct QemOptions {
    /// Fraction of the faces to remove, in [0, 1] (0.9 keeps 10 %). Ignored when
    /// `target_faces` is set. Default 0.9.
    pub reduction: f64,
    /// Absolute face target (faces to keep); overrides `reduction`. Default `None`.
    pub target_faces: Option<usize>,
    /// Upper bound on the collapse error `sqrt(Q(x)/W)` in mm; decimation stops before
    /// the first collapse that would exceed it. Default `f64::INFINITY` (no bound).
    pub max_error_mm: f64,
    /// Largest allowed rotation of any surviving face's normal by a collapse, degrees.
    /// Default 60.
    pub max_normal_change_deg: f64,
    /// Largest allowed angle between a surviving face's normal and the summed area
    /// normal of the original faces merged into its corners, degrees: the guard against
    /// folds built up over many small rotations. Default 60.
    pub max_deviation_deg: f64,
    /// Minimum face quality `4√3·area/Σ edge²` (dimensionless, 1 = equilateral) a
    /// collapse may create (a face already worse may not get worse). Default 0.1.
    pub min_quality: f64,
    /// Weight of the boundary penalty quadrics, relative to face quadrics (which are
    /// weighted by area in mm², the penalty by this × edge length² in mm²). Default 1000.
    pub boundary_weight: f64,
    /// Vertices never moved or removed (indexed like `mesh.positions`; empty = none,
    /// shorter = the rest unprotected). Default empty.
    pub protected: Vec<bool>,
    /// Never move or remove boundary vertices (open meshes, e.g. shared multi-label
    /// interfaces cut along their rim): the boundary loops come out bit-identical.
    /// Default false (boundaries are kept by the penalty quadrics but may be simplified).
    pub lock_boundary: bool,
    /// Maximum number of heap rebuilds after it runs dry (retrying refused edges whose
    /// neighbourhood changed). Default 3.
    pub max_passes: usize,
}

impl Default for QemOptions {
    fn default() -> Self {
        QemOptions {
            reduction: 0.9,
            target_faces: None,
            max_error_mm: f64::INFINITY,
            max_normal_change_deg: 60.0,
            max_deviation_deg: 60.0,
            min_quality: 0.1,
            boundary_weight: 1000.0,
            protected: Vec::new(),
            lock_boundary: false,
            max_passes: 3,
        }
    }
}

/// Why decimation stopped.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize)]
pub enum StopReason {
    /// The face target was reached.
    #[default]
    Target,
    /// The next collapse would have exceeded `max_error_mm`.
    MaxError,
    /// No remaining edge passes the checks.
    Exhausted,
}

/// What [`decimate_qem`] did.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct QemStats {
    /// Input faces.
    pub faces_before: usize,
    /// Output faces.
    pub faces_after: usize,
    /// Input vertices.
    pub vertices_before: usize,
    /// Output vertices (those used by a face).
    pub vertices_after: usize,
    /// The face target aimed at.
    pub target_faces: usize,
    /// Collapses performed.
    pub collapses: usize,
    /// Largest error `sqrt(Q(x)/W)` of a performed collapse, mm.
    pub max_error_mm: f64,
    /// Why it stopped.
    pub stop: StopReason,
    /// Candidates refused by the link condition (incl. duplicate face / isolated
    /// triangle / boundary pinch).
    pub rejected_link: usize,
    /// Candidates refused because a face would flip (or degenerate).
    pub rejected_flip: usize,
    /// Candidates refused because a face would fall below `min_quality`.
    pub rejected_quality: usize,
    /// Candidates refused because both ends are protected or locked.
    pub rejected_protected: usize,
    /// Vertices locked because the input is non-manifold there (edge with > 2 faces,
    /// > 2 boundary edges, or more than one fan of faces).
    pub locked_vertices: usize,
    /// Heap passes run (1 + rebuilds).
    pub passes: usize,
}

/// Symmetric 4×4 quadric (upper triangle) plus the summed face area `w`.
#[derive(Debug, Clone, Copy, Default)]
struct Quadric {
    q: [f64; 10],
    w: f64,
}

impl Quadric {
    fn plane(n: DVec3, d: f64, weight: f64, area: f64) -> Self {
        let (a, b, c) = (n.x, n.y, n.z);
        Quadric {
            q: [
                weight * a * a,
                weight * a * b,
                weight * a * c,
                weight * a * d,
                weight * b * b,
                weight * b * c,
                weight * b * d,
                weight * c * c,
                weight * c * d,
                weight * d * d,
            ],
            w: area,
        }
    }
    fn add(&mut self, o: &Quadric) {
        for i in 0..10 {
            self.q[i] += o.q[i];
        }
        self.w += o.w;
    }
    fn sum(a: &Quadric, b: &Quadric) -> Quadric {
        let mut s = *a;
        s.add(b);
        s
    }
    fn eval(&self, p: DVec3) -> f64 {
        let q = &self.q;
        let (x, y, z) = (p.x, p.y, p.z);
        let v = q[0] * x * x
            + 2.0 * q[1] * x * y
            + 2.0 * q[2] * x * z
            + 2.0 * q[3] * x
            + q[4] * y * y
            + 2.0 * q[5] * y * z
            + 2.0 * q[6] * y
            + q[7] * z * z
            + 2.0 * q[8] * z
            + q[9];
        v.max(0.0)
    }
    /// Minimiser of the quadric, if well conditioned.
    fn optimum(&self) -> Option<DVec3> {
        let q = &self.q;
        let (a00, a01, a02, a11, a12, a22) = (q[0], q[1], q[2], q[4], q[5], q[7]);
        let c00 = a11 * a22 - a12 * a12;
        let c01 = a02 * a12 - a01 * a22;
        let c02 = a01 * a12 - a02 * a11;
        let det = a00 * c00 + a01 * c01 + a02 * c02;
        let tr = a00 + a11 + a22;
        if tr <= 0.0 || det.abs() <= 1e-6 * (tr / 3.0).powi(3) {
            return None;
        }
        let c11 = a00 * a22 - a02 * a02;
        let c12 = a01 * a02 - a00 * a12;
        let c22 = a00 * a11 - a01 * a01;
        let (b0, b1, b2) = (-q[3], -q[6], -q[8]);
        let inv = 1.0 / det;
        Some(DVec3::new(
            (c00 * b0 + c01 * b1 + c02 * b2) * inv,
            (c01 * b0 + c11 * b1 + c12 * b2) * inv,
            (c02 * b0 + c12 * b1 + c22 * b2) * inv,
        ))
    }
    /// Normalised cost (mm²): Q(p)/W.
    fn cost(&self, p: DVec3) -> f64 {
        if self.w > 0.0 {
            self.eval(p) / self.w
        } else {
            self.eval(p)
        }
    }
}

/// Lazy min-priority queue of edge candidates: an 8-ary min-heap of packed `u128` keys
/// `(cost as f64 bits, v0, v1)` (non-negative f64 bit patterns order like the values;
/// ties go to the lower vertex indices, deterministically). Keys carry everything, so a
/// pop touches only the heap (~log₈ n cache lines instead of log₂ n for a binary heap).
/// Invalidation is lazy and needs no stamps: a popped entry is used only when both ends
/// are alive and its cost equals the edge's recomputed cost (an entry whose quadrics
/// changed but whose cost did not is still exact, so it may be used).
#[derive(Default)]
struct Queue {
    heap: Vec<u128>,
}

impl Queue {
    const D: usize = 8;
    fn key(cost: f64, u: u32, v: u32) -> u128 {
        let c = if cost > 0.0 { cost } else { 0.0 }; // also maps −0 and NaN to +0
        ((c.to_bits() as u128) << 64) | ((u as u128) << 32) | v as u128
    }
    fn sift_up(&mut self, mut i: usize) {
        let k = self.heap[i];
        while i > 0 {
            let p = (i - 1) / Self::D;
            if self.heap[p] <= k {
                break;
            }
            self.heap[i] = self.heap[p];
            i = p;
        }
        self.heap[i] = k;
    }
    fn sift_down(&mut self, mut i: usize) {
        let n = self.heap.len();
        let k = self.heap[i];
        loop {
            let c0 = Self::D * i + 1;
            if c0 >= n {
                break;
            }
            let end = (c0 + Self::D).min(n);
            let mut best = c0;
            let mut bk = self.heap[c0];
            for c in c0 + 1..end {
                let ck = self.heap[c];
                if ck < bk {
                    bk = ck;
                    best = c;
                }
            }
            if bk >= k {
                break;
            }
            self.heap[i] = bk;
            i = best;
        }
        self.heap[i] = k;
    }
    fn push(&mut self, key: u128) {
        self.heap.push(key);
        let i = self.heap.len() - 1;
        self.sift_up(i);
    }
    /// Pops `(cost, v0, v1)`.
    fn pop(&mut self) -> Option<(f64, u32, u32)> {
        let last = self.heap.pop()?;
        let top = if self.heap.is_empty() {
            last
        } else {
            let top = self.heap[0];
            self.heap[0] = last;
            self.sift_down(0);
            top
        };
        Some((
            f64::from_bits((top >> 64) as u64),
            (top >> 32) as u32,
            top as u32,
        ))
    }
    fn rebuild(&mut self, keys: Vec<u128>) {
        self.heap = keys;
        if self.heap.len() > 1 {
            for i in (0..=(self.heap.len() - 2) / Self::D).rev() {
                self.sift_down(i);
            }
        }
    }
}

struct State<'a> {
    pos: Vec<DVec3>,
    tris: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    vfaces: Vec<Vec<u32>>,
    quadric: Vec<Quadric>,
    alive: Vec<bool>,
    boundary: Vec<bool>,
    /// Protected by the caller or locked (non-manifold input): never moved or removed.
    fixed: Vec<bool>,
    queue: Queue,
    opts: &'a QemOptions,
    cos_max: f64,
    nb_u: Vec<u32>,
    nb_v: Vec<u32>,
    /// Area vector (Σ area·normal) of the original faces merged into each vertex.
    refn: Vec<DVec3>,
    cos_ref: f64,
}

enum Refusal {
    Link,
    Flip,
    Quality,
    Protected,
}

fn quality(a: DVec3, b: DVec3, c: DVec3, cross_len: f64) -> f64 {
    let s = (b - a).length_squared() + (c - b).length_squared() + (a - c).length_squared();
    if s <= 0.0 {
        return 0.0;
    }
    // 4√3·area / Σl² with area = |cross|/2.
    2.0 * 3f64.sqrt() * cross_len / s
}

impl State<'_> {
    /// Placement and cost of collapsing edge (u, v).
    fn placement(&self, u: u32, v: u32) -> (DVec3, f64) {
        let (ui, vi) = (u as usize, v as usize);
        let q = Quadric::sum(&self.quadric[ui], &self.quadric[vi]);
        let (pu, pv) = (self.pos[ui], self.pos[vi]);
        match (self.fixed[ui], self.fixed[vi]) {
            (true, false) => return (pu, q.cost(pu)),
            (false, true) => return (pv, q.cost(pv)),
            _ => {}
        }
        let mid = 0.5 * (pu + pv);
        let len2 = (pv - pu).length_squared();
        if let Some(x) = q.optimum() {
            if (x - mid).length_squared() <= len2 && x.is_finite() {
                return (x, q.cost(x));
            }
        }
        let mut best = (pu, q.cost(pu));
        for p in [pv, mid] {
            let c = q.cost(p);
            if c < best.1 {
                best = (p, c);
            }
        }
        // Minimiser along the segment, clamped.
        let d = pv - pu;
        let qq = &q.q;
        let ad = DVec3::new(
            qq[0] * d.x + qq[1] * d.y + qq[2] * d.z,
            qq[1] * d.x + qq[4] * d.y + qq[5] * d.z,
            qq[2] * d.x + qq[5] * d.y + qq[7] * d.z,
        );
        let dad = d.dot(ad);
        if dad > 0.0 {
            let b = DVec3::new(qq[3], qq[6], qq[8]);
            let apu = DVec3::new(
                qq[0] * pu.x + qq[1] * pu.y + qq[2] * pu.z,
                qq[1] * pu.x + qq[4] * pu.y + qq[5] * pu.z,
                qq[2] * pu.x + qq[5] * pu.y + qq[7] * pu.z,
            );
            let t = (-(d.dot(apu) + d.dot(b)) / dad).clamp(0.0, 1.0);
            let p = pu + t * d;
            let c = q.cost(p);
            if c < best.1 {
                best = (p, c);
            }
        }
        best
    }

    fn push(&mut self, a: u32, b: u32) {
        let (u, v) = (a.min(b), a.max(b));
        if self.fixed[u as usize] && self.fixed[v as usize] {
            return;
        }
        let (_, cost) = self.placement(u, v);
        self.queue.push(Queue::key(cost, u, v));
    }

    fn neighbours(&self, u: u32, out: &mut Vec<u32>) {
        out.clear();
        for &f in &self.vfaces[u as usize] {
            for &w in &self.tris[f as usize] {
                if w != u && !out.contains(&w) {
                    out.push(w);
                }
            }
        }
    }

    /// Checks a collapse of (u, v) into u at p.
    fn check(&mut self, u: u32, v: u32, p: DVec3) -> Result<(), Refusal> {
        let (ui, vi) = (u as usize, v as usize);
        if self.fixed[vi] && self.fixed[ui] {
            return Err(Refusal::Protected);
        }
        // Opposite vertices of the faces on the edge.
        let mut opp = [u32::MAX; 2];
        let mut n_edge_faces = 0;
        for &f in &self.vfaces[ui] {
            let t = self.tris[f as usize];
            if t.contains(&v) {
                if n_edge_faces >= 2 {
                    return Err(Refusal::Link);
                }
                opp[n_edge_faces] = t.iter().copied().find(|&w| w != u && w != v).unwrap();
                n_edge_faces += 1;
            }
        }
        if n_edge_faces == 0 {
            return Err(Refusal::Link);
        }
        if n_edge_faces == 2 && self.boundary[ui] && self.boundary[vi] {
            return Err(Refusal::Link); // would pinch the boundary
        }
        let mut nb_u = std::mem::take(&mut self.nb_u);
        let mut nb_v = std::mem::take(&mut self.nb_v);
        self.neighbours(u, &mut nb_u);
        self.neighbours(v, &mut nb_v);
        let mut common = 0;
        let mut ok = true;
        for &w in &nb_v {
            if w != u && nb_u.contains(&w) {
                if !opp[..n_edge_faces].contains(&w) {
                    ok = false;
                    break;
                }
                common += 1;
            }
        }
        self.nb_u = nb_u;
        self.nb_v = nb_v;
        if !ok || common != n_edge_faces {
            return Err(Refusal::Link);
        }
        if n_edge_faces == 2 {
            // Tetrahedron case: a face (x, a, b) with x ∈ {u, v} would be duplicated.
            let (a, b) = (opp[0], opp[1]);
            for &x in &[ui, vi] {
                for &f in &self.vfaces[x] {
                    let t = self.tris[f as usize];
                    if t.contains(&a) && t.contains(&b) {
                        return Err(Refusal::Link);
                    }
                }
            }
        } else {
            // Isolated triangle: both other edges of the face are boundary too.
            let a = opp[0];
            let count = |x: usize| {
                self.vfaces[x]
                    .iter()
                    .filter(|&&f| self.tris[f as usize].contains(&a))
                    .count()
            };
            if count(ui) == 1 && count(vi) == 1 {
                return Err(Refusal::Link);
            }
        }
        // Flip and quality on the surviving faces.
        for &(x, y) in &[(ui, vi), (vi, ui)] {
            for &f in &self.vfaces[x] {
                let t = self.tris[f as usize];
                if t.contains(&(y as u32)) {
                    continue;
                }
                let c = [
                    self.pos[t[0] as usize],
                    self.pos[t[1] as usize],
                    self.pos[t[2] as usize],
                ];
                let mut d = c;
                for k in 0..3 {
                    if t[k] as usize == x {
                        d[k] = p;
                    }
                }
                let n0 = (c[1] - c[0]).cross(c[2] - c[0]);
                let n1 = (d[1] - d[0]).cross(d[2] - d[0]);
                let (l0, l1) = (n0.length(), n1.length());
                if l1 <= 1e-300 || n0.dot(n1) < self.cos_max * l0 * l1 {
                    return Err(Refusal::Flip);
                }
                // Against the original surface merged into the face's corners.
                let mut r = DVec3::ZERO;
                for &w in &t {
                    let w = w as usize;
                    if w != x {
                        r += self.refn[w];
                    }
                }
                r += self.refn[ui] + self.refn[vi];
                if n1.dot(r) < self.cos_ref * l1 * r.length() {
                    return Err(Refusal::Flip);
                }
                let q1 = quality(d[0], d[1], d[2], l1);
                if q1 < self.opts.min_quality && q1 < quality(c[0], c[1], c[2], l0) {
                    return Err(Refusal::Quality);
                }
            }
        }
        Ok(())
    }

    /// Collapses v into u at p; returns the number of faces removed.
    fn collapse(&mut self, u: u32, v: u32, p: DVec3) -> usize {
        let (ui, vi) = (u as usize, v as usize);
        let vf = std::mem::take(&mut self.vfaces[vi]);
        let mut removed = 0;
        for &f in &vf {
            let t = &mut self.tris[f as usize];
            if t.contains(&u) {
                self.face_alive[f as usize] = false;
                removed += 1;
                let t = *t;
                for &w in &t {
                    if w != v {
                        let list = &mut self.vfaces[w as usize];
                        if let Some(i) = list.iter().position(|&g| g == f) {
                            list.remove(i);
                        }
                    }
                }
            } else {
                for w in t.iter_mut() {
                    if *w == v {
                        *w = u;
                    }
                }
                self.vfaces[ui].push(f);
            }
        }
        self.pos[ui] = p;
        let qv = self.quadric[vi];
        self.quadric[ui].add(&qv);
        self.boundary[ui] |= self.boundary[vi];
        let rv = self.refn[vi];
        self.refn[ui] += rv;
        self.alive[vi] = false;
        let mut nb = std::mem::take(&mut self.nb_u);
        self.neighbours(u, &mut nb);
        for &w in &nb {
            self.push(u, w);
        }
        self.nb_u = nb;
        removed
    }

    fn fill_heap(&mut self) {
        use rayon::prelude::*;
        let mut nb = Vec::new();
        let mut edges = Vec::new();
        for u in 0..self.pos.len() as u32 {
            if !self.alive[u as usize] {
                continue;
            }
            self.neighbours(u, &mut nb);
            for &w in &nb {
                if w > u && !(self.fixed[u as usize] && self.fixed[w as usize]) {
                    edges.push((u, w));
                }
            }
        }
        let this = &*self;
        let keys: Vec<u128> = edges
            .par_iter()
            .map(|&(u, w)| Queue::key(this.placement(u, w).1, u, w))
            .collect();
        self.queue.rebuild(keys);
    }
}

/// Decimates `mesh` by quadric edge collapse; see the module docs for the contract.
///
/// Returns the decimated mesh (unused vertices dropped, attributes carried) and what was
/// done. Deterministic: the same input and options give the same output.
pub fn decimate_qem(mesh: &Mesh, opts: &QemOptions) -> (Mesh, QemStats) {
    let nv = mesh.num_vertices();
    let nf = mesh.num_faces();
    let target = super::face_target(nf, opts.reduction, opts.target_faces);
    let mut stats = QemStats {
        faces_before: nf,
        vertices_before: nv,
        target_faces: target,
        ..Default::default()
    };
    let pos: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    // Vertex → faces (counting pass for exact capacities).
    let mut deg = vec![0u32; nv];
    for t in &mesh.triangles {
        for &w in t {
            deg[w as usize] += 1;
        }
    }
    let mut vfaces: Vec<Vec<u32>> = deg
        .iter()
        .map(|&d| Vec::with_capacity(d as usize + 2))
        .collect();
    for (f, t) in mesh.triangles.iter().enumerate() {
        for &w in t {
            vfaces[w as usize].push(f as u32);
        }
    }
    // Face quadrics.
    let mut quadric = vec![Quadric::default(); nv];
    let mut fnormal = Vec::with_capacity(nf);
    let mut refn = vec![DVec3::ZERO; nv];
    let mut face_alive = vec![true; nf];
    for (f, t) in mesh.triangles.iter().enumerate() {
        let [a, b, c] = [pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]];
        let n = (b - a).cross(c - a);
        let l = n.length();
        if t[0] == t[1] || t[1] == t[2] || t[0] == t[2] {
            face_alive[f] = false;
        }
        let area = 0.5 * l;
        let nn = if l > 0.0 { n / l } else { DVec3::ZERO };
        fnormal.push(nn);
        let k = Quadric::plane(nn, -nn.dot(a), area, area);
        for &w in t {
            quadric[w as usize].add(&k);
            refn[w as usize] += 0.5 * n;
        }
    }
    // Degenerate (repeated-index) input faces are dropped from adjacency.
    for (f, t) in mesh.triangles.iter().enumerate() {
        if !face_alive[f] {
            for &w in t {
                vfaces[w as usize].retain(|&g| g as usize != f);
            }
        }
    }
    let mut alive_faces = face_alive.iter().filter(|&&a| a).count();
    // Boundary edges, non-manifold edges: per vertex, count faces per neighbour.
    let mut fixed: Vec<bool> = (0..nv)
        .map(|i| opts.protected.get(i).copied().unwrap_or(false))
        .collect();
    let mut boundary = vec![false; nv];
    let mut locked = vec![false; nv];
    // (neighbour, faces on the edge, first face, second face) and a union-find over
    // the vertex's faces (local indices) joined across its manifold edges: more than one
    // fan = a non-manifold vertex.
    let mut counts: Vec<(u32, u32, u32, u32)> = Vec::new();
    let mut fan: Vec<usize> = Vec::new();
    fn root(fan: &mut [usize], mut i: usize) -> usize {
        while fan[i] != i {
            fan[i] = fan[fan[i]];
            i = fan[i];
        }
        i
    }
    for u in 0..nv {
        counts.clear();
        for (k, &f) in vfaces[u].iter().enumerate() {
            for &w in &mesh.triangles[f as usize] {
                if w as usize != u {
                    match counts.iter_mut().find(|c| c.0 == w) {
                        Some(c) => {
                            if c.1 == 1 {
                                c.3 = k as u32;
                            }
                            c.1 += 1;
                        }
                        None => counts.push((w, 1, k as u32, u32::MAX)),
                    }
                }
            }
        }
        fan.clear();
        fan.extend(0..vfaces[u].len());
        for &(_, c, a, b) in &counts {
            if c == 2 {
                let (ra, rb) = (root(&mut fan, a as usize), root(&mut fan, b as usize));
                fan[ra.max(rb)] = ra.min(rb);
            }
        }
        let fans = (0..fan.len()).filter(|&i| fan[i] == i).count();
        if fans > 1 {
            locked[u] = true;
        }
        let mut nbound = 0;
        for &(w, c, k, _) in &counts {
            let f = vfaces[u][k as usize];
            if c == 1 {
                nbound += 1;
                boundary[u] = true;
                // Penalty plane for edge (u, w), added once (from the lower index).
                if (u as u32) < w {
                    let (a, b) = (pos[u], pos[w as usize]);
                    let e = b - a;
                    let m = e.cross(fnormal[f as usize]);
                    let ml = m.length();
                    if ml > 0.0 {
                        let m = m / ml;
                        let k = Quadric::plane(
                            m,
                            -m.dot(a),
                            opts.boundary_weight * e.length_squared(),
                            0.0,
                        );
                        quadric[u].add(&k);
                        quadric[w as usize].add(&k);
                    }
                }
            } else if c > 2 {
                // The edge and all its faces stay as they are.
                for &g in &vfaces[u] {
                    let t = mesh.triangles[g as usize];
                    if t.contains(&w) {
                        for x in t {
                            locked[x as usize] = true;
                        }
                    }
                }
            }
        }
        if nbound > 2 {
            locked[u] = true;
        }
    }
    for i in 0..nv {
        if locked[i] {
            stats.locked_vertices += 1;
            fixed[i] = true;
        }
        if opts.lock_boundary && boundary[i] {
            fixed[i] = true;
        }
    }
    let alive: Vec<bool> = vfaces.iter().map(|l| !l.is_empty()).collect();
    let mut st = State {
        pos,
        tris: mesh.triangles.clone(),
        face_alive,
        vfaces,
        quadric,
        alive,
        boundary,
        fixed,
        queue: Queue::default(),
        opts,
        cos_max: opts.max_normal_change_deg.to_radians().cos(),
        nb_u: Vec::with_capacity(32),
        nb_v: Vec::with_capacity(32),
        refn,
        cos_ref: opts.max_deviation_deg.to_radians().cos(),
    };
    let max_err2 = opts.max_error_mm * opts.max_error_mm;
    let mut stop = StopReason::Exhausted;
    'passes: for _pass in 0..=opts.max_passes {
        if alive_faces <= target {
            stop = StopReason::Target;
            break;
        }
        stats.passes += 1;
        st.fill_heap();
        let mut progressed = false;
        while let Some((queued, u, v)) = st.queue.pop() {
            if alive_faces <= target {
                stop = StopReason::Target;
                break 'passes;
            }
            if !st.alive[u as usize] || !st.alive[v as usize] {
                continue;
            }
            // Keep the fixed end if any, else the lower index.
            let (keep, gone) = if st.fixed[v as usize] { (v, u) } else { (u, v) };
            let (p, cost) = st.placement(u, v);
            if Queue::key(cost, u, v) != Queue::key(queued, u, v) {
                continue; // stale: the edge's current cost was queued when it changed
            }
            if cost > max_err2 {
                stop = StopReason::MaxError;
                break 'passes;
            }
            match st.check(keep, gone, p) {
                Ok(()) => {
                    alive_faces -= st.collapse(keep, gone, p);
                    stats.collapses += 1;
                    stats.max_error_mm = stats.max_error_mm.max(cost.sqrt());
                    progressed = true;
                }
                Err(Refusal::Link) => stats.rejected_link += 1,
                Err(Refusal::Flip) => stats.rejected_flip += 1,
                Err(Refusal::Quality) => stats.rejected_quality += 1,
                Err(Refusal::Protected) => stats.rejected_protected += 1,
            }
        }
        if alive_faces <= target {
            stop = StopReason::Target;
            break;
        }
        if !progressed {
            break;
        }
    }
    stats.stop = stop;
    let out = build_output(mesh, &st);
    stats.faces_after = out.num_faces();
    stats.vertices_after = out.num_vertices();
    (out, stats)
}

fn build_output(mesh: &Mesh, st: &State) -> Mesh {
    let nv = st.pos.len();
    let mut map = vec![u32::MAX; nv];
    let mut used = vec![false; nv];
    for (f, t) in st.tris.iter().enumerate() {
        if st.face_alive[f] {
            for &w in t {
                used[w as usize] = true;
            }
        }
    }
    let mut positions = Vec::new();
    let mut old_of_new = Vec::new();
    for i in 0..nv {
        if used[i] {
            map[i] = positions.len() as u32;
            positions.push(Vec3::new(
                st.pos[i].x as f32,
                st.pos[i].y as f32,
                st.pos[i].z as f32,
            ));
            old_of_new.push(i);
        }
    }
    let kept_faces: Vec<usize> = (0..st.tris.len()).filter(|&f| st.face_alive[f]).collect();
    let triangles = kept_faces
        .iter()
        .map(|&f| {
            let t = st.tris[f];
            [map[t[0] as usize], map[t[1] as usize], map[t[2] as usize]]
        })
        .collect();
    fn pick(a: &Attribute, idx: &[usize]) -> Attribute {
        match a {
            Attribute::F32(v) => Attribute::F32(idx.iter().map(|&i| v[i]).collect()),
            Attribute::I32(v) => Attribute::I32(idx.iter().map(|&i| v[i]).collect()),
            Attribute::Vec3(v) => Attribute::Vec3(idx.iter().map(|&i| v[i]).collect()),
        }
    }
    let point_data = mesh
        .point_data
        .iter()
        .filter(|(_, a)| a.len() == nv)
        .map(|(n, a)| (n.clone(), pick(a, &old_of_new)))
        .collect();
    let cell_data = mesh
        .cell_data
        .iter()
        .filter(|(_, a)| a.len() == st.tris.len())
        .map(|(n, a)| (n.clone(), pick(a, &kept_faces)))
        .collect();
    Mesh {
        positions,
        triangles,
        point_data,
        cell_data,
    }
}
