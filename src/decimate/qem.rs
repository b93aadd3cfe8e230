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
//! 3. Every edge has an id and sits once in an addressable 8-ary min-heap keyed by
//!    `Q(x)/W` (W = summed face area in `Q`, so the key is the area-weighted mean squared
//!    distance to the merged original planes, in mm²; ties to the lower edge id, edges
//!    numbered in (lower, higher) vertex order). When a collapse changes an edge's cost
//!    the edge moves in place; edges that die or merge into another are taken out; a
//!    refused edge leaves the heap until one of its ends changes. (With
//!    [`QemDriver::Passes`] large surfaces are collapsed in sorted passes instead, with
//!    the same checks: [`passes`].)
//! 4. The cheapest edge is collapsed unless one of the checks below refuses it; the
//!    kept vertex is the lower index one (or the protected one) and moves to `x`.
//!
//! # Data layout
//!
//! The loop is bound by cache misses (the cheapest edge is anywhere in the mesh), so:
//! vertex → faces and vertex → (neighbour, edge id) lists live in two pools (CSR with a
//! little slack; a list that outgrows its block moves to the pool's end, nothing is
//! allocated per vertex); what the checks read of a vertex (position, merged area
//! normal, list spans, flags) is one 64-byte line; the neighbourhood of a candidate is
//! prefetched before its checks and the quadrics and heap slots of the edges to requeue
//! before their costs are computed.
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
//!   With [`QemOptions::lock_boundary`] every boundary vertex is locked too, and no
//!   collapse joins two boundary vertices by a new edge (a locked rim can be shared with
//!   another mesh, which may hold that edge already).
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

use crate::mesh::Mesh;
use crate::metrics::voxel::Lattice;
use crate::union_find::UnionFind;
use glam::{DVec3, Vec3};

pub mod passes;
pub mod regions;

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
    /// interfaces cut along their rim): the boundary loops come out bit-identical, and no
    /// collapse creates an edge between two boundary vertices (the rim's other side may
    /// hold that edge: a multi-label patch would otherwise give its label a non-manifold
    /// edge). Default false (boundaries are kept by the penalty quadrics but may be
    /// simplified).
    pub lock_boundary: bool,
    /// Maximum number of heap rebuilds after it runs dry (retrying refused edges whose
    /// neighbourhood changed). Default 3.
    pub max_passes: usize,
    /// Meshes of more than twice this many faces are decimated region-parallel (see
    /// [`regions`]): split into spatial regions of about this many faces, each
    /// decimated on its own with its border frozen, then one global pass. 0 = always
    /// one global run. The output does not depend on the thread count. Default 32768.
    pub region_faces: usize,
    /// After the collapses, move every free vertex along its normal to centre the
    /// signed distances of its faces' samples on the input (chord balancing,
    /// [`super::balance`]): about half a chord sag outside convex parts. Pays on smooth
    /// input (smoothed sphere / vessel tree: two-sided Hausdorff 0.101 → 0.083 / 0.126 →
    /// 0.093 mm); on a raw marching-cubes staircase it chases the steps (added distance
    /// to the truth 0.064 → 0.186 mm on the sphere), hence off by default here and on in
    /// the pipeline when the surface was smoothed. Protected, boundary and non-manifold
    /// vertices stay. Default false.
    pub balance: bool,
    /// Keep every voxel centre of this lattice on its side: a collapse (and a balancing
    /// move) that would put a centre on the other side of the surface is refused
    /// ([`Lattice::edit_moves_a_centre`] on the faces around the edge before and after).
    /// For surfaces that already agree with their mask (the voxel-consistent smoothing's
    /// output), so the decimated surface agrees as well. Default `None`.
    pub voxel_lattice: Option<Lattice>,
    /// How surfaces of more than 2 × `region_faces` faces are decimated: region-parallel
    /// with the heap driver, in one run of batched passes ([`passes`]) with the pass
    /// driver. Smaller surfaces (and `region_faces` 0) always take one heap run.
    /// Default [`QemDriver::Heap`].
    pub driver: QemDriver,
}

/// The collapse order of [`decimate_qem`] (see [`QemOptions::driver`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QemDriver {
    /// Strict cost order from an addressable heap, every changed edge re-ranked at once;
    /// region-parallel on large surfaces.
    #[default]
    Heap,
    /// Passes in the manner of meshoptimizer's simplifier ([`passes`] module docs): the
    /// candidates under a pass's cost bound visited in memory order, each vertex in at
    /// most one collapse per pass, the changed edges re-costed between passes, in one run
    /// over the whole surface (instead of the regions).
    Passes,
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
            region_faces: 32768,
            balance: false,
            voxel_lattice: None,
            driver: QemDriver::default(),
        }
    }
}

impl QemOptions {
    /// These options with an empty `protected` list (without copying it).
    pub(crate) fn without_protected(&self) -> QemOptions {
        QemOptions {
            protected: Vec::new(),
            ..*self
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
    /// Candidates refused because a voxel centre would change side
    /// ([`QemOptions::voxel_lattice`]).
    pub rejected_voxel: usize,
    /// Vertices locked because the input is non-manifold there (edge with > 2 faces,
    /// > 2 boundary edges, or more than one fan of faces).
    pub locked_vertices: usize,
    /// Heap passes run (1 + rebuilds) in the global run.
    pub passes: usize,
    /// Regions decimated in parallel before the global run, both phases (0 = none).
    pub regions: usize,
    /// The chord balancing after the collapses (all zero when off).
    pub balance: super::balance::BalanceStats,
}

impl QemStats {
    /// Counts a refused candidate.
    fn refused(&mut self, r: Refusal) {
        match r {
            Refusal::Link => self.rejected_link += 1,
            Refusal::Flip => self.rejected_flip += 1,
            Refusal::Quality => self.rejected_quality += 1,
            Refusal::Protected => self.rejected_protected += 1,
            Refusal::Voxel => self.rejected_voxel += 1,
        }
    }

    /// Adds the collapse and refusal counts of `s` (and takes the larger error): the
    /// statistics of several runs (regions, interface patches) as one.
    pub fn add_counts(&mut self, s: &QemStats) {
        self.collapses += s.collapses;
        self.max_error_mm = self.max_error_mm.max(s.max_error_mm);
        self.rejected_link += s.rejected_link;
        self.rejected_flip += s.rejected_flip;
        self.rejected_quality += s.rejected_quality;
        self.rejected_protected += s.rejected_protected;
        self.rejected_voxel += s.rejected_voxel;
    }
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

const NONE: u32 = u32::MAX;

/// Hints the CPU to fetch `x`'s cache line (a no-op off x86-64). The collapse loop is
/// bound by cache misses on data scattered over the mesh; fetching the next candidate's
/// data while the current one is processed overlaps them.
#[inline(always)]
fn prefetch<T>(x: &T) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch never faults and does not change memory; `x` is a valid reference.
    unsafe {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        _mm_prefetch::<_MM_HINT_T0>(x as *const T as *const i8);
    }
    #[cfg(not(target_arch = "x86_64"))]
    let _ = x;
}

/// A vertex's list in a [`Pool`]: `data[start .. start + cap]` is its block, the first
/// `len` items are used.
#[derive(Debug, Clone, Copy, Default)]
struct Span {
    start: u32,
    len: u32,
    cap: u32,
}

/// Per-vertex lists in one pool (CSR with slack). A list that outgrows its block moves
/// to the end of the pool (its old block is abandoned), so growing never touches other
/// lists and nothing is allocated per vertex.
struct Pool<T: Copy> {
    data: Vec<T>,
}

impl<T: Copy + PartialEq> Pool<T> {
    /// Empty lists with room for `sizes[v] + slack` items each.
    fn with_sizes(sizes: &[u32], slack: u32, fill: T) -> (Self, Vec<Span>) {
        let mut spans = Vec::with_capacity(sizes.len());
        let mut total = 0usize;
        for &s in sizes {
            spans.push(Span {
                start: u32::try_from(total).expect("adjacency pool beyond 2^32 entries"),
                len: 0,
                cap: s + slack,
            });
            total += (s + slack) as usize;
        }
        // Room for the lists that will move (about one per collapse).
        let mut data = Vec::with_capacity(total + total / 2);
        data.resize(total, fill);
        (Pool { data }, spans)
    }
    #[inline]
    fn get(&self, s: Span) -> &[T] {
        &self.data[s.start as usize..(s.start + s.len) as usize]
    }
    /// Makes room for `extra` more items in list `s`.
    fn reserve(&mut self, s: &mut Span, extra: u32) {
        let need = s.len + extra;
        if need <= s.cap {
            return;
        }
        let cap = need + need / 2 + 2;
        let old = s.start as usize;
        let new = self.data.len();
        let fill = self.data[old];
        self.data.resize(new + cap as usize, fill);
        self.data.copy_within(old..old + s.len as usize, new);
        s.start = u32::try_from(new).expect("adjacency pool beyond 2^32 entries");
        s.cap = cap;
    }
    /// Appends (moves the list when full).
    #[inline]
    fn push(&mut self, s: &mut Span, x: T) {
        if s.len == s.cap {
            self.reserve(s, 1);
        }
        self.data[(s.start + s.len) as usize] = x;
        s.len += 1;
    }
    /// Removes the first item equal to `x` (order not kept).
    #[inline]
    fn remove(&mut self, s: &mut Span, x: T) {
        let l = &mut self.data[s.start as usize..(s.start + s.len) as usize];
        if let Some(i) = l.iter().position(|&y| y == x) {
            l[i] = l[l.len() - 1];
            s.len -= 1;
        }
    }
}

/// What the collapse loop reads of a vertex, in one cache line.
#[derive(Debug, Clone, Copy, Default)]
#[repr(align(64))]
struct Vert {
    pos: DVec3,
    /// Area vector (Σ area·normal) of the original faces merged into the vertex.
    refn: Vec3,
    /// Live faces (in `State::fpool`).
    faces: Span,
    /// Live edges as (neighbour, edge id) (in `State::epool`).
    edges: Span,
    /// Protected by the caller or locked (non-manifold input): never moved or removed.
    fixed: bool,
    boundary: bool,
    /// On the border of a region of the parallel driver: in no collapse at all (its
    /// neighbourhood is only partly in the region).
    frozen: bool,
}

/// Addressable min-priority queue of edges: an 8-ary min-heap of packed `u128` keys
/// `(cost as f64 bits, edge id)` (non-negative f64 bit patterns order like the values;
/// ties go to the lower edge id, deterministically) and the heap position of every edge,
/// so an edge whose cost changes is moved in place and a dead or refused edge is taken
/// out: the heap holds each live candidate once and a pop is always current.
#[derive(Default)]
struct Queue {
    heap: Vec<u128>,
    /// Heap index of each edge, `NONE` when not queued.
    at: Vec<u32>,
}

impl Queue {
    const D: usize = 8;
    #[inline]
    fn key(cost: f64, e: u32) -> u128 {
        let c = if cost > 0.0 { cost } else { 0.0 }; // also maps −0 and NaN to +0
        ((c.to_bits() as u128) << 64) | e as u128
    }
    #[inline]
    fn edge(k: u128) -> u32 {
        k as u32
    }
    #[inline]
    fn place(&mut self, i: usize, k: u128) {
        self.heap[i] = k;
        self.at[Self::edge(k) as usize] = i as u32;
    }
    fn sift_up(&mut self, mut i: usize, k: u128) -> usize {
        while i > 0 {
            let p = (i - 1) / Self::D;
            let pk = self.heap[p];
            if pk <= k {
                break;
            }
            self.place(i, pk);
            i = p;
        }
        self.place(i, k);
        i
    }
    fn sift_down(&mut self, mut i: usize, k: u128) {
        let n = self.heap.len();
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
            self.place(i, bk);
            i = best;
        }
        self.place(i, k);
    }
    /// Queues edge `e` at `cost`, or moves it there if already queued.
    fn set(&mut self, e: u32, cost: f64) {
        let k = Self::key(cost, e);
        let i = self.at[e as usize];
        if i == NONE {
            self.heap.push(k);
            let n = self.heap.len() - 1;
            self.sift_up(n, k);
        } else {
            let old = self.heap[i as usize];
            if k < old {
                self.sift_up(i as usize, k);
            } else if k > old {
                self.sift_down(i as usize, k);
            }
        }
    }
    /// Takes edge `e` out of the queue (no-op when not queued).
    fn remove(&mut self, e: u32) {
        let i = self.at[e as usize];
        if i == NONE {
            return;
        }
        self.at[e as usize] = NONE;
        let last = self.heap.pop().expect("queued edge in an empty heap");
        let i = i as usize;
        if i < self.heap.len() {
            let old = self.heap[i];
            if last < old {
                self.sift_up(i, last);
            } else {
                self.sift_down(i, last);
            }
        }
    }
    /// The edge on top, if any.
    fn peek(&self) -> Option<u32> {
        self.heap.first().map(|&k| Self::edge(k))
    }
    /// Cost of the cheapest queued edge.
    fn peek_cost(&self) -> Option<f64> {
        self.heap.first().map(|&k| f64::from_bits((k >> 64) as u64))
    }
    /// Pops `(cost, edge)`.
    fn pop(&mut self) -> Option<(f64, u32)> {
        let last = self.heap.pop()?;
        let top = if self.heap.is_empty() {
            last
        } else {
            let top = self.heap[0];
            self.sift_down(0, last);
            top
        };
        self.at[Self::edge(top) as usize] = NONE;
        Some((f64::from_bits((top >> 64) as u64), Self::edge(top)))
    }
    /// Replaces the content by `keys` (heapified in linear time).
    fn rebuild(&mut self, keys: Vec<u128>) {
        for &k in &self.heap {
            self.at[Self::edge(k) as usize] = NONE;
        }
        self.heap = keys;
        let n = self.heap.len();
        if n > 1 {
            for i in (0..=(n - 2) / Self::D).rev() {
                let k = self.heap[i];
                self.sift_down(i, k);
            }
        }
        for (i, &k) in self.heap.iter().enumerate() {
            self.at[Self::edge(k) as usize] = i as u32;
        }
    }
}

struct State<'a> {
    verts: Vec<Vert>,
    tris: Vec<[u32; 3]>,
    face_alive: Vec<bool>,
    fpool: Pool<u32>,
    epool: Pool<[u32; 2]>,
    /// Edge id → its ends (lower index first); `[NONE, NONE]` once dead.
    edges: Vec<[u32; 2]>,
    quadric: Vec<Quadric>,
    queue: Queue,
    opts: &'a QemOptions,
    cos_max: f64,
    cos_ref: f64,
    /// Reused buffer of (edge, cost) for the requeue after a collapse.
    scratch: Vec<(u32, f64)>,
    /// Live faces.
    alive: usize,
    /// The heap holds every live candidate (filled, not run dry since).
    filled: bool,
    /// A collapse happened since the last fill.
    progressed: bool,
    /// Heap fills so far.
    passes_run: usize,
    /// The vertex each removed vertex was collapsed into (`NONE` while alive): followed
    /// to its end, it tells which output vertex stands for an input vertex.
    merged_into: Vec<u32>,
    /// The pass driver's state (empty with the heap driver).
    batch: passes::Batch,
}

/// Buffers of [`State::moves_a_centre`] (faces before / after, crossings), reused per
/// thread.
#[derive(Default)]
struct VoxelScratch {
    old: Vec<([u32; 3], [DVec3; 3])>,
    new: Vec<([u32; 3], [DVec3; 3])>,
    crossings: Vec<(u32, f32)>,
}

thread_local! {
    static VOXEL_SCRATCH: std::cell::RefCell<VoxelScratch> = Default::default();
}

enum Refusal {
    Link,
    Flip,
    Quality,
    Protected,
    Voxel,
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
        let (pu, pv) = (self.verts[ui].pos, self.verts[vi].pos);
        match (self.verts[ui].fixed, self.verts[vi].fixed) {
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

    /// Prefetches what the next candidate (the current top of the queue) will read first.
    fn prefetch_next(&self) {
        if let Some(n) = self.queue.peek() {
            let [a, b] = self.edges[n as usize];
            if a != NONE {
                for x in [a as usize, b as usize] {
                    prefetch(&self.quadric[x]);
                    prefetch(&self.quadric[x].w);
                    prefetch(&self.verts[x]);
                }
            }
        }
    }

    /// (Re)queues every live edge of `u` at its current cost (edges between two fixed
    /// vertices are never candidates).
    fn requeue_edges(&mut self, u: u32) {
        let span = self.verts[u as usize].edges;
        let (fixed_u, frozen_u) = (self.verts[u as usize].fixed, self.verts[u as usize].frozen);
        // Loads first (quadrics, heap slots), all in flight together; then the costs;
        // then the heap moves.
        for &[w, e] in self.epool.get(span) {
            let q = &self.quadric[w as usize];
            prefetch(q);
            prefetch(&q.w);
            prefetch(&self.queue.at[e as usize]);
        }
        for &[_, e] in self.epool.get(span) {
            let i = self.queue.at[e as usize];
            if i != NONE {
                prefetch(&self.queue.heap[i as usize]);
            }
        }
        let mut costs = std::mem::take(&mut self.scratch);
        costs.clear();
        for &[w, e] in self.epool.get(span) {
            let vw = &self.verts[w as usize];
            if (fixed_u && vw.fixed) || frozen_u || vw.frozen {
                continue;
            }
            let [a, b] = self.edges[e as usize];
            costs.push((e, self.placement(a, b).1));
        }
        for &(e, cost) in &costs {
            self.queue.set(e, cost);
        }
        self.scratch = costs;
    }

    /// Checks a collapse of (u, v) into u at p.
    fn check(&self, u: u32, v: u32, p: DVec3) -> Result<(), Refusal> {
        let (ui, vi) = (u as usize, v as usize);
        let (vu, vv) = (&self.verts[ui], &self.verts[vi]);
        if (vv.fixed && vu.fixed) || vu.frozen || vv.frozen {
            return Err(Refusal::Protected);
        }
        // Issue the scattered loads of the neighbourhood at once (faces, ring vertices,
        // their quadrics for the requeue after a collapse) instead of one miss at a time.
        for x in [vu, vv] {
            for &f in self.fpool.get(x.faces) {
                prefetch(&self.tris[f as usize]);
            }
            for &[w, e] in self.epool.get(x.edges) {
                prefetch(&self.verts[w as usize]);
                prefetch(&self.edges[e as usize]);
            }
        }
        // Opposite vertices of the faces on the edge.
        let mut opp = [u32::MAX; 2];
        let mut n_edge_faces = 0;
        for &f in self.fpool.get(vu.faces) {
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
        if n_edge_faces == 2 && vu.boundary && vv.boundary {
            return Err(Refusal::Link); // would pinch the boundary
        }
        // Link condition: the common neighbours are exactly the opposite vertices.
        // With a locked rim (the rim may be shared with other meshes, as the interface
        // patches of `decimate::shared` are), a collapse into a rim vertex may not join it
        // to another rim vertex by a new edge: that edge could already exist in the mesh
        // on the other side of the rim, which would then hold it four times.
        let rim_guard = self.opts.lock_boundary && vu.boundary;
        let nb_u = self.epool.get(vu.edges);
        let mut common = 0;
        for &[w, _] in self.epool.get(vv.edges) {
            if w == u {
                continue;
            }
            if nb_u.iter().any(|&[x, _]| x == w) {
                if !opp[..n_edge_faces].contains(&w) {
                    return Err(Refusal::Link);
                }
                common += 1;
            } else if rim_guard && self.verts[w as usize].boundary {
                return Err(Refusal::Link);
            }
        }
        if common != n_edge_faces {
            return Err(Refusal::Link);
        }
        if n_edge_faces == 2 {
            // Tetrahedron case: a face (x, a, b) with x ∈ {u, v} would be duplicated.
            let (a, b) = (opp[0], opp[1]);
            for x in [vu, vv] {
                for &f in self.fpool.get(x.faces) {
                    let t = self.tris[f as usize];
                    if t.contains(&a) && t.contains(&b) {
                        return Err(Refusal::Link);
                    }
                }
            }
        } else {
            // Isolated triangle: both other edges of the face are boundary too.
            let a = opp[0];
            let count = |x: &Vert| {
                self.fpool
                    .get(x.faces)
                    .iter()
                    .filter(|&&f| self.tris[f as usize].contains(&a))
                    .count()
            };
            if count(vu) == 1 && count(vv) == 1 {
                return Err(Refusal::Link);
            }
        }
        // Flip and quality on the surviving faces.
        let r_uv = vu.refn + vv.refn;
        for &(x, y) in &[(ui, vi), (vi, ui)] {
            for &f in self.fpool.get(self.verts[x].faces) {
                let t = self.tris[f as usize];
                if t.contains(&(y as u32)) {
                    continue;
                }
                let c = [
                    self.verts[t[0] as usize].pos,
                    self.verts[t[1] as usize].pos,
                    self.verts[t[2] as usize].pos,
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
                let mut r = r_uv;
                for &w in &t {
                    let w = w as usize;
                    if w != x {
                        r += self.verts[w].refn;
                    }
                }
                let r = r.as_dvec3();
                if n1.dot(r) < self.cos_ref * l1 * r.length() {
                    return Err(Refusal::Flip);
                }
                let q1 = quality(d[0], d[1], d[2], l1);
                if q1 < self.opts.min_quality && q1 < quality(c[0], c[1], c[2], l0) {
                    return Err(Refusal::Quality);
                }
            }
        }
        if let Some(lattice) = &self.opts.voxel_lattice {
            if self.moves_a_centre(lattice, u, v, p) {
                return Err(Refusal::Voxel);
            }
        }
        Ok(())
    }

    /// True when collapsing v into u at p would put a voxel centre of `lattice` on the
    /// other side: the faces around the edge before and after share their outline, so
    /// [`Lattice::edit_moves_a_centre`] decides it.
    fn moves_a_centre(&self, lattice: &Lattice, u: u32, v: u32, p: DVec3) -> bool {
        VOXEL_SCRATCH.with_borrow_mut(|sc| self.moves_a_centre_with(lattice, u, v, p, sc))
    }

    fn moves_a_centre_with(
        &self,
        lattice: &Lattice,
        u: u32,
        v: u32,
        p: DVec3,
        sc: &mut VoxelScratch,
    ) -> bool {
        sc.old.clear();
        sc.new.clear();
        let pos = |w: u32| self.verts[w as usize].pos;
        for (x, y) in [(u, v), (v, u)] {
            for &f in self.fpool.get(self.verts[x as usize].faces) {
                let t = self.tris[f as usize];
                let on_edge = t.contains(&y);
                if x == v && on_edge {
                    continue; // listed with u
                }
                sc.old.push((t, t.map(pos)));
                if !on_edge {
                    let nt = t.map(|w| if w == x { u } else { w });
                    let np = t.map(|w| if w == x { p } else { pos(w) });
                    sc.new.push((nt, np));
                }
            }
        }
        lattice.edit_moves_a_centre(&sc.old, &sc.new, &mut sc.crossings)
    }

    /// Collapses v into u at p (edge `e` = (u, v), already out of the queue, the checks
    /// passed); returns the number of faces removed.
    fn collapse(&mut self, u: u32, v: u32, e: u32, p: DVec3) -> usize {
        let (ui, vi) = (u as usize, v as usize);
        // Faces: those on the edge die, the others of v move to u.
        let vspan = self.verts[vi].faces;
        let mut uspan = self.verts[ui].faces;
        self.fpool.reserve(&mut uspan, vspan.len);
        let mut removed = 0;
        for i in 0..vspan.len {
            let f = self.fpool.data[(vspan.start + i) as usize];
            let t = &mut self.tris[f as usize];
            if t.contains(&u) {
                self.face_alive[f as usize] = false;
                removed += 1;
                let t = *t;
                for &w in &t {
                    if w == u {
                        self.fpool.remove(&mut uspan, f);
                    } else if w != v {
                        let mut ws = self.verts[w as usize].faces;
                        self.fpool.remove(&mut ws, f);
                        self.verts[w as usize].faces = ws;
                    }
                }
            } else {
                for w in t.iter_mut() {
                    if *w == v {
                        *w = u;
                    }
                }
                self.fpool.push(&mut uspan, f);
            }
        }
        self.verts[ui].faces = uspan;
        // Edges: (u, v) dies; (v, w) dies when (u, w) exists (w opposite the edge, by
        // the link condition the only common neighbours), else it becomes (u, w).
        self.edges[e as usize] = [NONE, NONE];
        self.forget(e);
        let vspan = self.verts[vi].edges;
        for &[w, _] in self.epool.get(vspan) {
            prefetch(&self.epool.data[self.verts[w as usize].edges.start as usize]);
        }
        let mut uspan = self.verts[ui].edges;
        self.epool.remove(&mut uspan, [v, e]);
        let u_old = uspan.len;
        self.epool.reserve(&mut uspan, vspan.len);
        for i in 0..vspan.len {
            let [w, g] = self.epool.data[(vspan.start + i) as usize];
            if g == e {
                continue;
            }
            let wi = w as usize;
            let shared = self.epool.data[uspan.start as usize..(uspan.start + u_old) as usize]
                .iter()
                .any(|&[x, _]| x == w);
            let mut ws = self.verts[wi].edges;
            if shared {
                self.forget(g);
                self.edges[g as usize] = [NONE, NONE];
                self.epool.remove(&mut ws, [v, g]);
                self.verts[wi].edges = ws;
            } else {
                let l = &mut self.epool.data[ws.start as usize..(ws.start + ws.len) as usize];
                if let Some(slot) = l.iter_mut().find(|x| x[1] == g) {
                    slot[0] = u;
                }
                self.edges[g as usize] = [u.min(w), u.max(w)];
                self.epool.push(&mut uspan, [w, g]);
            }
        }
        self.verts[ui].edges = uspan;
        let gone = self.verts[vi];
        self.verts[vi].faces.len = 0;
        self.verts[vi].edges.len = 0;
        let vu = &mut self.verts[ui];
        vu.pos = p;
        vu.boundary |= gone.boundary;
        vu.refn += gone.refn;
        let qv = self.quadric[vi];
        self.quadric[ui].add(&qv);
        self.merged_into[vi] = u;
        if self.batch.on {
            self.batch.dirty.push(u);
        } else {
            self.requeue_edges(u);
        }
        removed
    }

    /// Takes a dead edge out of the candidates.
    fn forget(&mut self, e: u32) {
        if self.batch.on {
            self.batch.cost[e as usize] = f64::INFINITY;
        } else {
            self.queue.remove(e);
        }
    }

    /// Queues every live candidate edge at its current cost (costs in parallel).
    fn fill_heap(&mut self) {
        use rayon::prelude::*;
        let this = &*self;
        let keys: Vec<u128> = (0..self.edges.len() as u32)
            .into_par_iter()
            .filter_map(|e| {
                let [a, b] = this.edges[e as usize];
                if a == NONE {
                    return None;
                }
                let (va, vb) = (&this.verts[a as usize], &this.verts[b as usize]);
                if (va.fixed && vb.fixed) || va.frozen || vb.frozen {
                    return None;
                }
                Some(Queue::key(this.placement(a, b).1, e))
            })
            .collect();
        self.queue.rebuild(keys);
    }
}

/// Decimates `mesh` by quadric edge collapse; see the module docs for the contract.
///
/// Returns the decimated mesh (unused vertices dropped, attributes carried) and what was
/// done. Deterministic: the same input and options give the same output.
pub fn decimate_qem(mesh: &Mesh, opts: &QemOptions) -> (Mesh, QemStats) {
    let (out, stats, _) = decimate_qem_mapped(mesh, opts);
    (out, stats)
}

/// [`decimate_qem`], also returning for every input vertex the output vertex it was
/// collapsed into (itself, moved, when it survived; `u32::MAX` for an input vertex no
/// face used). Every input vertex `v` with a face ends in a vertex `map[v]` whose faces
/// cover the part of the input `v` was merged into, which is what
/// [`crate::metrics::decimation_hausdorff`] uses to bound its distance queries.
pub fn decimate_qem_mapped(mesh: &Mesh, opts: &QemOptions) -> (Mesh, QemStats, Vec<u32>) {
    let (mut out, mut stats, map) = decimate_collapses(mesh, opts);
    if opts.balance && stats.collapses > 0 {
        // Protected vertices are never collapsed away: each is its own output vertex.
        let mut fixed = vec![false; out.num_vertices()];
        for (v, _) in opts.protected.iter().enumerate().filter(|(_, &p)| p) {
            if let Some(&o) = map.get(v).filter(|&&o| o != NONE) {
                fixed[o as usize] = true;
            }
        }
        stats.balance = super::balance::balance_to_input(
            mesh,
            &mut out,
            &fixed,
            opts.max_normal_change_deg,
            opts.voxel_lattice.as_ref(),
        );
    }
    (out, stats, map)
}

/// The collapses of [`decimate_qem`] (region-parallel or one run), before balancing, and
/// the output vertex of every input vertex.
fn decimate_collapses(mesh: &Mesh, opts: &QemOptions) -> (Mesh, QemStats, Vec<u32>) {
    let nf = mesh.num_faces();
    let target = super::face_target(nf, opts.reduction, opts.target_faces);
    // (A reduction too small for the region phase to do anything goes the single way.)
    // Large surfaces go region-parallel with the heap driver, in one pass-structured run
    // with the pass driver; the rest in one heap run.
    let large = opts.region_faces > 0 && nf > 2 * opts.region_faces;
    let passes = large && opts.driver == QemDriver::Passes;
    if large && !passes && (target as f64) * regions::REGION_KEEP < nf as f64 {
        return regions::decimate_in_regions(mesh, opts, target);
    }
    let fixed = (0..mesh.num_vertices())
        .map(|i| opts.protected.get(i).copied().unwrap_or(false))
        .collect();
    let start = Start {
        fixed,
        frozen: Vec::new(),
        carry: None,
        is_cut: None,
        passes,
    };
    let (st, mut stats) = run(mesh, opts, target, start);
    let (out, ends) = build_output(mesh, &st);
    stats.faces_after = out.num_faces();
    stats.vertices_after = out.num_vertices();
    (out, stats, ends)
}

/// Per-vertex quadrics and merged area vectors a run starts from instead of computing
/// them from the mesh's faces (the parallel driver's global pass).
struct Carry {
    quadric: Vec<Quadric>,
    refn: Vec<DVec3>,
}

/// What a run starts from besides the mesh and the options.
struct Start<'c> {
    /// Vertices never moved or removed (the caller's protected ones; locked non-manifold
    /// vertices are added by the run).
    fixed: Vec<bool>,
    /// Vertices in no collapse at all (region borders); empty = none.
    frozen: Vec<bool>,
    /// Quadrics (boundary penalties included) and area vectors to start from.
    carry: Option<Carry>,
    /// Boundary edges of `mesh` that are cuts between regions, not boundaries of the
    /// surface: no penalty plane for them.
    is_cut: Option<&'c (dyn Fn(u32, u32) -> bool + Sync)>,
    /// Collapse in passes ([`passes`]) instead of in strict heap order.
    passes: bool,
}

/// One decimation run on `mesh` down to `target` faces; returns the final state (for
/// [`build_output`] or the parallel driver) and the statistics (output counts unset).
fn run<'a>(
    mesh: &Mesh,
    opts: &'a QemOptions,
    target: usize,
    start: Start,
) -> (State<'a>, QemStats) {
    let (mut st, mut stats) = setup(mesh, opts, target, start);
    stats.stop = match st.drive(target, f64::INFINITY, &mut stats) {
        Halt::Target => StopReason::Target,
        Halt::MaxError => StopReason::MaxError,
        Halt::Exhausted | Halt::Cap => StopReason::Exhausted,
    };
    (st, stats)
}

/// Builds the decimation state of `mesh` (adjacency, quadrics, classification; the heap
/// is filled by the first [`State::drive`]) and the statistics so far.
fn setup<'a>(
    mesh: &Mesh,
    opts: &'a QemOptions,
    target: usize,
    start: Start,
) -> (State<'a>, QemStats) {
    let nv = mesh.num_vertices();
    let nf = mesh.num_faces();
    let mut stats = QemStats {
        faces_before: nf,
        vertices_before: nv,
        target_faces: target,
        ..Default::default()
    };
    let pos: Vec<DVec3> = mesh.positions.iter().map(|p| p.as_dvec3()).collect();
    // Degenerate (repeated-index) input faces are dropped from the adjacency.
    let face_alive: Vec<bool> = mesh
        .triangles
        .iter()
        .map(|t| t[0] != t[1] && t[1] != t[2] && t[0] != t[2])
        .collect();
    // Vertex → faces (counting pass for exact sizes, a little slack for growth).
    let mut deg = vec![0u32; nv];
    for (f, t) in mesh.triangles.iter().enumerate() {
        if face_alive[f] {
            for &w in t {
                deg[w as usize] += 1;
            }
        }
    }
    let (mut fpool, mut fspan) = Pool::with_sizes(&deg, 4, 0u32);
    for (f, t) in mesh.triangles.iter().enumerate() {
        if face_alive[f] {
            for &w in t {
                fpool.push(&mut fspan[w as usize], f as u32);
            }
        }
    }
    // Face quadrics (unless carried in; then the boundary penalties are in them too).
    let penalties = start.carry.is_none();
    let mut fnormal = Vec::new();
    let (mut quadric, refn) = match start.carry {
        Some(c) => (c.quadric, c.refn),
        None => {
            let mut quadric = vec![Quadric::default(); nv];
            let mut refn = vec![DVec3::ZERO; nv];
            fnormal.reserve(nf);
            for t in &mesh.triangles {
                let [a, b, c] = [pos[t[0] as usize], pos[t[1] as usize], pos[t[2] as usize]];
                let n = (b - a).cross(c - a);
                let l = n.length();
                let area = 0.5 * l;
                let nn = if l > 0.0 { n / l } else { DVec3::ZERO };
                fnormal.push(nn);
                let k = Quadric::plane(nn, -nn.dot(a), area, area);
                for &w in t {
                    quadric[w as usize].add(&k);
                    refn[w as usize] += 0.5 * n;
                }
            }
            (quadric, refn)
        }
    };
    let is_cut = |u: u32, w: u32| start.is_cut.is_some_and(|f| f(u, w));
    let start_passes = start.passes;
    let alive = face_alive.iter().filter(|&&a| a).count();
    // Boundary edges, non-manifold edges: per vertex, count faces per neighbour.
    let mut fixed = start.fixed;
    fixed.resize(nv, false);
    let frozen = |i: usize| start.frozen.get(i).copied().unwrap_or(false);
    let mut boundary = vec![false; nv];
    let mut locked = vec![false; nv];
    // Neighbours of every vertex, sorted (CSR), and the id of each edge to a higher
    // neighbour (ids in (lower, higher) order).
    let mut nstart = Vec::with_capacity(nv + 1);
    let mut nbrs: Vec<u32> = Vec::with_capacity(3 * nf + nv);
    // (neighbour, faces on the edge, first face, second face) and a union-find over
    // the vertex's faces (local indices) joined across its manifold edges: more than one
    // fan = a non-manifold vertex.
    let mut counts: Vec<(u32, u32, u32, u32)> = Vec::new();
    let mut fan = UnionFind::default();
    for u in 0..nv {
        counts.clear();
        let fl = fpool.get(fspan[u]);
        for (k, &f) in fl.iter().enumerate() {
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
        nstart.push(nbrs.len());
        let first = nbrs.len();
        nbrs.extend(counts.iter().map(|c| c.0));
        nbrs[first..].sort_unstable();
        fan.reset(fl.len());
        for &(_, c, a, b) in &counts {
            if c == 2 {
                fan.union_min(a as usize, b as usize);
            }
        }
        let fans = fan.sets();
        if fans > 1 {
            locked[u] = true;
        }
        let mut nbound = 0;
        for &(w, c, k, _) in &counts {
            let f = fl[k as usize];
            if c == 1 {
                nbound += 1;
                boundary[u] = true;
                // Penalty plane for edge (u, w), added once (from the lower index).
                if penalties && (u as u32) < w && !is_cut(u as u32, w) {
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
                for &g in fl {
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
    nstart.push(nbrs.len());
    for i in 0..nv {
        if locked[i] {
            stats.locked_vertices += 1;
            fixed[i] = true;
        }
        if opts.lock_boundary && boundary[i] {
            fixed[i] = true;
        }
    }
    // Edge ids: (u, w), u < w, numbered in that lexicographic order; every vertex lists
    // (neighbour, id) for all its edges.
    let mut upper_id = vec![NONE; nbrs.len()];
    let mut edges: Vec<[u32; 2]> = Vec::with_capacity(nbrs.len() / 2);
    for u in 0..nv {
        for i in nstart[u]..nstart[u + 1] {
            let w = nbrs[i];
            if w as usize > u {
                upper_id[i] = edges.len() as u32;
                edges.push([u as u32, w]);
            }
        }
    }
    let ndeg: Vec<u32> = (0..nv)
        .map(|u| (nstart[u + 1] - nstart[u]) as u32)
        .collect();
    let (mut epool, mut espan) = Pool::with_sizes(&ndeg, 4, [NONE, NONE]);
    for u in 0..nv {
        for i in nstart[u]..nstart[u + 1] {
            let w = nbrs[i];
            let id = if w as usize > u {
                upper_id[i]
            } else {
                let wn = &nbrs[nstart[w as usize]..nstart[w as usize + 1]];
                let j = wn.binary_search(&(u as u32)).expect("symmetric adjacency");
                upper_id[nstart[w as usize] + j]
            };
            epool.push(&mut espan[u], [w, id]);
        }
    }
    drop((nbrs, nstart, upper_id));
    let verts = (0..nv)
        .map(|i| Vert {
            pos: pos[i],
            refn: refn[i].as_vec3(),
            faces: fspan[i],
            edges: espan[i],
            fixed: fixed[i] || frozen(i),
            boundary: boundary[i],
            frozen: frozen(i),
        })
        .collect();
    drop((pos, refn, fspan, espan, fixed, boundary));
    let ne = edges.len();
    let st = State {
        verts,
        tris: mesh.triangles.clone(),
        face_alive,
        fpool,
        epool,
        edges,
        quadric,
        queue: Queue {
            heap: Vec::new(),
            at: vec![NONE; ne],
        },
        opts,
        cos_max: opts.max_normal_change_deg.to_radians().cos(),
        cos_ref: opts.max_deviation_deg.to_radians().cos(),
        scratch: Vec::with_capacity(32),
        alive,
        filled: false,
        progressed: false,
        passes_run: 0,
        merged_into: vec![NONE; nv],
        batch: passes::Batch::new(start_passes, nv, ne),
    };
    (st, stats)
}

/// Why [`State::drive`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Halt {
    /// At or below the face target.
    Target,
    /// The next collapse would exceed `max_error_mm` (final).
    MaxError,
    /// The cheapest candidate costs more than the cap (resumable).
    Cap,
    /// No candidate passes the checks, after the allowed heap rebuilds (final).
    Exhausted,
}

impl State<'_> {
    /// Starts a fill of the candidates (the heap, or the pass driver's costs): false when
    /// `max_passes` rebuilds are used up.
    fn refill(&mut self, stats: &mut QemStats) -> bool {
        if self.passes_run > self.opts.max_passes {
            return false;
        }
        stats.passes += 1;
        self.passes_run += 1;
        if self.batch.on {
            self.fill_costs();
        } else {
            self.fill_heap();
        }
        self.filled = true;
        self.progressed = false;
        true
    }

    /// The collapse edge (u, v) stands for: (kept vertex, removed vertex, position, cost).
    /// The fixed end is kept if any, else the lower index; with a voxel lattice the
    /// position is the one that is written (f32), or rounding could carry the surface
    /// over a centre the check just missed.
    fn collapse_of(&self, u: u32, v: u32) -> (u32, u32, DVec3, f64) {
        let (keep, gone) = if self.verts[v as usize].fixed {
            (v, u)
        } else {
            (u, v)
        };
        let (p, cost) = self.placement(u, v);
        let p = if self.opts.voxel_lattice.is_some() {
            p.as_vec3().as_dvec3()
        } else {
            p
        };
        (keep, gone, p, cost)
    }

    /// Collapses in cost order until the face target, the error bound, a candidate
    /// costing more than `cap` (mm², left queued: a later call resumes there), or no
    /// candidate is left. The heap is filled on the first call and rebuilt (up to
    /// `max_passes` times) when it runs dry after progress.
    fn drive(&mut self, target: usize, cap: f64, stats: &mut QemStats) -> Halt {
        if self.batch.on {
            return self.drive_passes(target, cap, stats);
        }
        let max_err2 = self.opts.max_error_mm * self.opts.max_error_mm;
        loop {
            if self.alive <= target {
                return Halt::Target;
            }
            if !self.filled && !self.refill(stats) {
                return Halt::Exhausted;
            }
            while let Some((queued, e)) = self.queue.pop() {
                let [u, v] = self.edges[e as usize];
                self.prefetch_next();
                let (keep, gone, p, cost) = self.collapse_of(u, v);
                if Queue::key(cost, e) != Queue::key(queued, e) {
                    // Lazy update: the cost changed since the edge was queued without a
                    // requeue (seen on the shared multi-label route); queue it at its
                    // current cost and take the next one.
                    self.queue.set(e, cost);
                    continue;
                }
                if cost > max_err2 {
                    return Halt::MaxError;
                }
                if cost > cap {
                    self.queue.set(e, cost);
                    return Halt::Cap;
                }
                match self.check(keep, gone, p) {
                    Ok(()) => {
                        self.alive -= self.collapse(keep, gone, e, p);
                        stats.collapses += 1;
                        stats.max_error_mm = stats.max_error_mm.max(cost.sqrt());
                        self.progressed = true;
                        if self.alive <= target {
                            return Halt::Target;
                        }
                    }
                    Err(r) => stats.refused(r),
                }
            }
            self.filled = false;
            if !self.progressed {
                return Halt::Exhausted;
            }
        }
    }
}

/// The output mesh of a finished run (unused vertices dropped, attributes carried) and,
/// per vertex of `mesh`, the output vertex it ended in (`NONE` for a vertex no face used).
fn build_output(mesh: &Mesh, st: &State) -> (Mesh, Vec<u32>) {
    let nv = st.verts.len();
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
                st.verts[i].pos.x as f32,
                st.verts[i].pos.y as f32,
                st.verts[i].pos.z as f32,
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
    let (point_data, cell_data) = mesh.attributes_at(&old_of_new, &kept_faces);
    let out = Mesh {
        positions,
        triangles,
        point_data,
        cell_data,
    };
    let ends = follow_merges(&st.merged_into, &map);
    (out, ends)
}

/// For every vertex, `map` of the vertex it was finally merged into (itself when it
/// survived): follows the `merged_into` links (`NONE` = alive) to their end, compressing
/// the paths as it goes.
fn follow_merges(merged_into: &[u32], map: &[u32]) -> Vec<u32> {
    let mut root = merged_into.to_vec();
    let mut path = Vec::new();
    for i in 0..root.len() {
        let mut r = i as u32;
        while root[r as usize] != NONE {
            path.push(r);
            r = root[r as usize];
        }
        for &p in &path {
            if p != r {
                root[p as usize] = r;
            }
        }
        path.clear();
    }
    (0..root.len())
        .map(|i| {
            let r = if root[i] == NONE { i } else { root[i] as usize };
            map[r]
        })
        .collect()
}

/// `second[first[v]]` for every `v` (`NONE` stays `NONE`).
fn compose(first: &[u32], second: &[u32]) -> Vec<u32> {
    first
        .iter()
        .map(|&x| if x == NONE { NONE } else { second[x as usize] })
        .collect()
}
