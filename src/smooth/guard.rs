//! The distance-aware guard: no vertex moves closer to a neighbouring structure than it is
//! allowed to, at a cost per vertex and iteration that does not depend on the number of
//! neighbours.
//!
//! # Constraint (Mönch et al.)
//!
//! Vertex `i` starts at distance `d_i⁰` from the surfaces it is guarded against; it may
//! end no closer than `a_i = min(m_i, D⁰ + margin)`, `D⁰` the smallest `d_i⁰` of the run
//! and `m_i` the smallest start distance in `i`'s neighbourhood (below): a part already
//! inside the margin keeps its distance, a part further away may come to the margin
//! above the closest approach, and the closest approach never shrinks.
//!
//! # Neighbourhood
//!
//! `m_i` is the smallest `d_j⁰` over the vertices `j` within [`NEIGHBOURHOOD_RINGS`]
//! (an option: [`super::DistanceAware::rings`]) mesh rings of `i` whose nearest guarded
//! face has the same label as `i`'s, relayed through such vertices only
//! ([`Guard::localise`]); with 0 rings `m_i = d_i⁰`, the strict per-vertex rule. Why: an
//! extracted surface facing a neighbour is a voxel staircase, its outer corners a voxel
//! closer to the neighbour than its inner corners. Under the per-vertex rule the inner
//! corners may not move in at all while the outer ones retreat freely, so smoothing
//! pulls the whole facing side back: on two-spheres (true gap 2 mm) the per-vertex rule
//! left the facing sides 0.29–0.32 mm inside the truth (separate route) and 0.49–0.51
//! mm (shared route, whose label-only staircase starts 1.0 mm apart), against 0.22 and
//! 0.20–0.25 mm with 2 rings, which equals the run without any guard. The neighbourhood
//! of a staircase step is its voxel's worth of the same surface, so what may shrink is a
//! quantisation step of the data, never the closest approach `D⁰`, and never a vertex's
//! distance below that of a vertex of the same surface a voxel away.
//!
//! # Method: cached nearest points with split slack, checked exactly at the end
//!
//! 1. Once per run every vertex that may matter gets its exact nearest point `q_i` on the
//!    guarded surfaces within the reach `max(D⁰ + margin, 2·margin) + 2·b` (`b` the largest
//!    displacement a vertex may make, from the voxel band when it is on; beyond the reach
//!    nothing can come within the allowed distance), from one [`FaceGrid`] of all guarded
//!    faces (a uniform grid of cells, faces tagged with their label; one query per vertex
//!    whatever the number of labels).
//! 2. Every smoothing step then keeps vertex `i` in the half-space
//!    `(x − q_i)·u_i ≥ t_i`, `u_i` the unit direction from `q_i` to `p_i⁰`, with
//!    `t_i = (d_i⁰ + a_i) / 2`: each of two facing surfaces may use half of the slack
//!    `d_i⁰ − a_i`, so two approaching planar patches end at least `a_i` apart. This is a
//!    projection, O(1) per vertex and step, no query.
//! 3. After smoothing the guarded vertices' distances are measured exactly on the final
//!    surfaces (a [`FaceGrid`] of the final positions); a vertex that ended closer than
//!    `a_i` (the half-space is a linearisation: a curved neighbour, or one that moved more
//!    than its half) is moved back towards its start by bisection on exact distances.
//!    A vertex too close even at its start met a surface that moved more than its share
//!    (the rule need not guard the other side against it: a touching label's junction is
//!    tested at each vertex's own start); on surfaces that move with the vertices (the
//!    complex) the offending face's corners then go back to their starts as well. The
//!    run reports how many were moved and how many are still too close.
//!
//! Which surfaces vertex `i` is guarded against is a [`GuardRule`]: on separate label
//! meshes, every other label; on a multi-label complex (`smooth::shared`), every label
//! its labels do not touch, and also a touching label where it is across a gap rather
//! than around the junction line they share: the label `c` is guarded unless a vertex
//! holding both `c` and one of `i`'s labels lies within [`JUNCTION_FACTOR`] ×
//! (`margin` + the largest motion) of `i`'s start (a sulcus between two labels that touch
//! at its bottom is guarded along its walls, not at the fundus where they meet). The
//! test is made once, at the start position, so the set of guarded surfaces does not
//! change during the run. Faces are looked up in cells that list the labels they hold,
//! so a query skips the cells of the vertex's own label without reading their faces.
//!
//! # Contract
//!
//! - Units mm, world frame of the mesh. `margin ≥ 0`.
//! - Exact distances (point–triangle, f64); the cache is exact at the start, the
//!   half-space an approximation checked at the end (step 3), so the final guarantee is
//!   exact: every guarded vertex ends at least `a_i` from the final neighbour surfaces
//!   (up to the bisection's 2⁻¹⁰ resolution), except vertices the bisection could not
//!   bring back (counted in [`GuardStats::unresolved`]).

use crate::metrics::closest_point_on_triangle;
use glam::DVec3;
use rayon::prelude::*;
use std::collections::{BTreeSet, HashMap};

/// A touching label is guarded against when its junction with the vertex's labels is
/// further than this factor times `margin + motion` from the vertex's start (module docs).
pub const JUNCTION_FACTOR: f64 = 2.0;

/// Rings of the neighbourhood a guarded vertex's allowed distance is taken from
/// ([`Guard::localise`]; module docs, "Neighbourhood"): the default of
/// [`super::DistanceAware::rings`], [`super::shared::SharedConstraint::distance_rings`]
/// and the pipeline's `distance_rings`. Measured on two-spheres (Hausdorff to the truth
/// of the two labels, mm): shared route 0 rings 0.505 / 0.491, 1 ring 0.386 / 0.384,
/// 2 rings 0.252 / 0.200, 3 and 4 the same as 2; separate route 0.286 / 0.319 → 0.216 /
/// 0.219 from 1 ring on (the figures without any guard).
pub const NEIGHBOURHOOD_RINGS: usize = 2;

/// The nearest guarded face point of a query.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Hit {
    pub distance: f64,
    pub point: DVec3,
    pub label: u16,
    /// The triangle's index in the grid's list.
    pub face: u32,
}

/// A running best distance widened by a relative 10⁻⁹ (and 10⁻¹² mm): what the nearest
/// searches prune must be farther than this, so rounding in the cell and sphere bounds
/// never drops a face exactly as near as the best (ties go to the smallest index).
fn tie_slack(bound: f64) -> f64 {
    bound * (1.0 + 1e-9) + 1e-12
}

/// Triangles in a uniform grid of cubic cells (each triangle in the cell of its
/// centroid), tagged with a label.
pub(crate) struct FaceGrid {
    tris: Vec<[DVec3; 3]>,
    centre: Vec<DVec3>,
    radius: Vec<f64>,
    label: Vec<u16>,
    lo: DVec3,
    cell: f64,
    dims: [usize; 3],
    /// CSR over the cells: `start[c]..start[c + 1]` indexes `order`.
    start: Vec<u32>,
    order: Vec<u32>,
    /// Per cell, the [`label_bit`]s of its faces' labels, as a tag: [`EMPTY_CELL`], the
    /// one label of all its faces (below 2¹⁶), or `MIXED_CELL + j` for the mask
    /// `mixed[j]` (a query skips the cells holding no label it accepts without reading
    /// their faces: most cells hold only the vertex's own label). Four bytes a cell
    /// rather than a 16-byte mask: the grid has up to 2²⁴ cells, few of them mixed.
    cell_label: Vec<u32>,
    /// The label masks of the mixed cells.
    mixed: Vec<u128>,
    /// Per block of [`SKIP_BLOCK`]³ cells, the [`label_bit`]s of its faces: a query skips
    /// a block holding no label it accepts without reading its cells. The cell tags of a
    /// query's cube (thousands of cells, most empty or of the vertex's own label) lie
    /// scattered over a table that does not fit in cache; the block masks (1/64 as many)
    /// do, and most of a cube's blocks are skipped whole.
    block_mask: Vec<u128>,
    /// Blocks along x, y, z.
    block_dims: [usize; 3],
    /// Per label bit, how many distinct labels of the grid map to it.
    bit_labels: [u32; 128],
    /// Largest triangle radius (centroid to corner).
    rmax: f64,
    /// Every label of the grid is below 128: no two share a [`label_bit`].
    distinct_bits: bool,
}

impl FaceGrid {
    /// A grid over `tris` with `label[f]` per triangle and cells of about `cell` mm
    /// (coarsened so the grid has at most 2²⁴ cells).
    pub fn new(tris: Vec<[DVec3; 3]>, label: Vec<u16>, cell: f64) -> Self {
        let (centre, radius): (Vec<DVec3>, Vec<f64>) = tris
            .par_iter()
            .with_min_len(4096)
            .map(|t| {
                let c = (t[0] + t[1] + t[2]) / 3.0;
                (c, t.iter().map(|v| (*v - c).length()).fold(0.0, f64::max))
            })
            .unzip();
        let rmax = radius.par_iter().cloned().reduce(|| 0.0, f64::max);
        let Cells {
            lo,
            cell,
            dims,
            start,
            order,
        } = Cells::bucket(&centre, cell);
        let n = dims[0] * dims[1] * dims[2];
        let faces_of = |c: usize| &order[start[c] as usize..start[c + 1] as usize];
        let mut cell_label: Vec<u32> = (0..n)
            .into_par_iter()
            .with_min_len(4096)
            .map(|c| match faces_of(c).first() {
                None => EMPTY_CELL,
                Some(&f0) => {
                    let l = label[f0 as usize];
                    if faces_of(c).iter().all(|&f| label[f as usize] == l) {
                        l as u32
                    } else {
                        MIXED_CELL
                    }
                }
            })
            .collect();
        let mut mixed = Vec::new();
        for (c, t) in cell_label.iter_mut().enumerate() {
            if *t == MIXED_CELL {
                *t = MIXED_CELL + mixed.len() as u32;
                mixed.push(
                    faces_of(c)
                        .iter()
                        .fold(0u128, |m, &f| m | label_bit(label[f as usize])),
                );
            }
        }
        let block_dims = dims.map(|d| d.div_ceil(SKIP_BLOCK));
        let mut block_mask = vec![0u128; block_dims[0] * block_dims[1] * block_dims[2]];
        for (c, &t) in cell_label.iter().enumerate() {
            let bits = match t {
                EMPTY_CELL => continue,
                t if t >= MIXED_CELL => mixed[(t - MIXED_CELL) as usize],
                l => label_bit(l as u16),
            };
            let (x, y, z) = (
                c % dims[0],
                (c / dims[0]) % dims[1],
                c / (dims[0] * dims[1]),
            );
            let b = x / SKIP_BLOCK
                + block_dims[0] * (y / SKIP_BLOCK + block_dims[1] * (z / SKIP_BLOCK));
            block_mask[b] |= bits;
        }
        let mut distinct: Vec<u16> = label.clone();
        distinct.par_sort_unstable();
        distinct.dedup();
        let max_label = distinct.last().copied().unwrap_or(0);
        let mut bit_labels = [0u32; 128];
        for l in distinct {
            bit_labels[l as usize % 128] += 1;
        }
        FaceGrid {
            distinct_bits: max_label < 128,
            cell_label,
            mixed,
            block_mask,
            block_dims,
            bit_labels,
            tris,
            centre,
            radius,
            label,
            lo,
            cell,
            dims,
            start,
            order,
            rmax,
        }
    }

    /// Number of triangles.
    pub fn len(&self) -> usize {
        self.tris.len()
    }

    /// The mask of every label but `own` (all bits when another label shares its bit).
    pub fn mask_except(&self, own: u16) -> u128 {
        if self.distinct_bits && own >= 128 {
            // `own` is not in the grid: every face is accepted.
            u128::MAX
        } else if self.bit_labels[own as usize % 128] > 1 {
            u128::MAX
        } else {
            !label_bit(own)
        }
    }

    /// Chebyshev radius in cells of the cells a query within `reach` may read.
    fn cells_within(&self, reach: f64) -> i64 {
        ((reach + self.rmax) / self.cell).ceil() as i64 + 1
    }

    /// Per block of [`PRESENCE_BLOCK`]³ cells, the label bits of the faces a query from a
    /// cell of the block within `reach` may read: a query whose accepted bits miss it has
    /// no hit, and answers without a search. The block masks (the bits of the faces whose
    /// centre lies in the block) dilated separably by `⌈k / PRESENCE_BLOCK⌉` blocks, `k` =
    /// [`FaceGrid::cells_within`]: the cells within `k` of any cell of a block lie in
    /// the blocks within that radius, so the test is conservative, never wrong. Blocks,
    /// not cells, so the masks (16 bytes each) take 1/8 of a per-cell array.
    pub fn presence(&self, reach: f64) -> Presence {
        let s = PRESENCE_BLOCK;
        let k = (self.cells_within(reach).max(0) as usize).div_ceil(s);
        let [nx, ny, nz] = self.dims;
        let bd = [nx.div_ceil(s), ny.div_ceil(s), nz.div_ceil(s)];
        let (bx, by, bz) = (bd[0], bd[1], bd[2]);
        // Block masks, one z-layer of blocks per task.
        let mut a = vec![0u128; bx * by * bz];
        a.par_chunks_mut(bx * by)
            .enumerate()
            .for_each(|(zb, layer)| {
                for z in zb * s..((zb + 1) * s).min(nz) {
                    for y in 0..ny {
                        for x in 0..nx {
                            let c = x + nx * (y + ny * z);
                            let (fs, fe) = (self.start[c] as usize, self.start[c + 1] as usize);
                            let m = &mut layer[x / s + bx * (y / s)];
                            for &f in &self.order[fs..fe] {
                                *m |= label_bit(self.label[f as usize]);
                            }
                        }
                    }
                }
            });
        let mut b = vec![0u128; a.len()];
        // Along x (rows contiguous), then y, then z: b[c] = OR of a over the window.
        let dilate = |src: &[u128], dst: &mut [u128], stride: usize, len: usize| {
            dst.par_iter_mut()
                .enumerate()
                .with_min_len(4096)
                .for_each(|(c, out)| {
                    let t = (c / stride) % len;
                    let lo = t.saturating_sub(k);
                    let hi = (t + k).min(len - 1);
                    let base = c - t * stride;
                    let mut m = 0u128;
                    for s in lo..=hi {
                        m |= src[base + s * stride];
                    }
                    *out = m;
                });
        };
        dilate(&a, &mut b, 1, bx);
        dilate(&b, &mut a, bx, by);
        dilate(&a, &mut b, bx * by, bz);
        Presence {
            reach,
            dims: bd,
            mask: b,
        }
    }

    /// The block of `p` in a [`Presence`] of this grid, when `p` lies inside the grid's
    /// box.
    fn block_of(&self, p: DVec3, bd: [usize; 3]) -> Option<usize> {
        let k = ((p - self.lo) / self.cell).floor();
        let d = self.dims;
        if k.x < 0.0 || k.y < 0.0 || k.z < 0.0 {
            return None;
        }
        let (x, y, z) = (k.x as usize, k.y as usize, k.z as usize);
        let s = PRESENCE_BLOCK;
        (x < d[0] && y < d[1] && z < d[2]).then(|| x / s + bd[0] * (y / s + bd[1] * (z / s)))
    }

    /// The nearest point within `reach` of `p` on a triangle whose label `accept`s;
    /// `mask` holds at least the [`label_bit`]s of the accepted labels, `presence` (of
    /// this grid, for a reach ≥ `reach`) lets a query with nothing accepted nearby answer
    /// at once. When no two labels of the grid share a bit, `mask` must hold exactly the
    /// accepted labels' bits: the faces are then filtered by bit, `accept` is not called.
    /// Of equally near faces the one of smallest index is returned, so the answer does
    /// not depend on the cell size (the searches prune only what is strictly farther).
    pub fn nearest(
        &self,
        p: DVec3,
        reach: f64,
        accept: &dyn Fn(u16) -> bool,
        mask: u128,
        presence: Option<&Presence>,
    ) -> Option<Hit> {
        if self.tris.is_empty() || reach.is_nan() || reach <= 0.0 || mask == 0 {
            return None;
        }
        if let Some(pr) = presence {
            let blk = self.block_of(p, pr.dims);
            if pr.reach >= reach && blk.is_some_and(|b| pr.mask[b] & mask == 0) {
                return None;
            }
        }
        // Cells in shells of growing Chebyshev radius around p's cell; a shell at radius r
        // is at least (r − 1)·cell from p, and a face is at most rmax from its cell, so the
        // search stops once (r − 1)·cell − rmax reaches the best distance so far.
        let k = ((p - self.lo) / self.cell).floor();
        let centre = [k.x as i64, k.y as i64, k.z as i64];
        let d = self.dims.map(|x| x as i64);
        let max_r = self.cells_within(reach);
        let mut best: Option<Hit> = None;
        let mut bound = reach;
        // With at most one label per bit the mask is the rule: no call per face.
        let exact = self.distinct_bits;
        for r in 0..=max_r {
            if (r - 1) as f64 * self.cell - self.rmax > tie_slack(bound) {
                break;
            }
            let zlo = (centre[2] - r).max(0);
            let zhi = (centre[2] + r).min(d[2] - 1);
            for z in zlo..=zhi {
                let ylo = (centre[1] - r).max(0);
                let yhi = (centre[1] + r).min(d[1] - 1);
                for y in ylo..=yhi {
                    let on_face = (z - centre[2]).abs() == r || (y - centre[1]).abs() == r;
                    let (xlo, xhi) = ((centre[0] - r).max(0), (centre[0] + r).min(d[0] - 1));
                    // The blocks of this row of cells.
                    let bs = SKIP_BLOCK as i64;
                    let row_blocks =
                        self.block_dims[0] as i64 * (y / bs + self.block_dims[1] as i64 * (z / bs));
                    let block_bits = |x: i64| self.block_mask[(row_blocks + x / bs) as usize];
                    let mut visit = |x: i64| {
                        let c = (x + d[0] * (y + d[1] * z)) as usize;
                        let bits = match self.cell_label[c] {
                            EMPTY_CELL => 0,
                            t if t >= MIXED_CELL => self.mixed[(t - MIXED_CELL) as usize],
                            l => label_bit(l as u16),
                        };
                        if bits & mask == 0 {
                            return;
                        }
                        // The cell's box, grown by the largest triangle radius, against
                        // the running best (Euclidean: the shells are cubes).
                        let lo = self.lo + DVec3::new(x as f64, y as f64, z as f64) * self.cell;
                        let gap = (lo - p)
                            .max(p - (lo + DVec3::splat(self.cell)))
                            .max(DVec3::ZERO);
                        let reach = tie_slack(bound) + self.rmax;
                        if gap.length_squared() > reach * reach {
                            return;
                        }
                        self.scan_cell(c, p, accept, mask, exact, &mut bound, &mut best);
                    };
                    if on_face {
                        // On the shell's z/y faces every x, a block of nothing accepted
                        // skipped whole.
                        let mut x = xlo;
                        while x <= xhi {
                            if block_bits(x) & mask == 0 {
                                x = (x / bs + 1) * bs;
                                continue;
                            }
                            visit(x);
                            x += 1;
                        }
                    } else {
                        // Otherwise only the two x ends (one at r = 0).
                        let ends = [centre[0] - r, centre[0] + r];
                        for &x in &ends[..if r == 0 { 1 } else { 2 }] {
                            if x >= 0 && x < d[0] && block_bits(x) & mask != 0 {
                                visit(x);
                            }
                        }
                    }
                }
            }
        }
        best
    }

    /// The faces of cell `c` against the running best (see [`FaceGrid::nearest`]).
    #[allow(clippy::too_many_arguments)]
    fn scan_cell(
        &self,
        c: usize,
        p: DVec3,
        accept: &dyn Fn(u16) -> bool,
        mask: u128,
        exact: bool,
        bound: &mut f64,
        best: &mut Option<Hit>,
    ) {
        let (s, e) = (self.start[c] as usize, self.start[c + 1] as usize);
        for &f in &self.order[s..e] {
            let f = f as usize;
            let l = self.label[f];
            // The label bit first (exact when no two labels share a bit), then the face's
            // bounding sphere (squared: no root), then the label rule.
            if label_bit(l) & mask == 0 {
                continue;
            }
            let r = tie_slack(*bound) + self.radius[f];
            if (p - self.centre[f]).length_squared() > r * r {
                continue;
            }
            if !exact && !accept(l) {
                continue;
            }
            let [x, y, w] = self.tris[f];
            let q = closest_point_on_triangle(p, x, y, w);
            let dd = (q - p).length();
            // Equally near faces: the smallest index, whatever the cells' order.
            if dd < *bound || (dd == *bound && best.is_some_and(|b| (f as u32) < b.face)) {
                *bound = dd;
                *best = Some(Hit {
                    distance: dd,
                    point: q,
                    label: l,
                    face: f as u32,
                });
            }
        }
    }
}

/// Points bucketed in a uniform grid of cubic cells over their bounding box: the layout
/// of [`FaceGrid`] and [`PointGrid`].
struct Cells {
    lo: DVec3,
    /// Cell size, mm (coarsened so the grid has at most 2²⁴ cells).
    cell: f64,
    dims: [usize; 3],
    /// CSR over the cells: `start[c]..start[c + 1]` indexes `order`.
    start: Vec<u32>,
    /// Point indices, cell by cell.
    order: Vec<u32>,
}

impl Cells {
    fn bucket(points: &[DVec3], cell: f64) -> Cells {
        let inf = (DVec3::splat(f64::INFINITY), DVec3::splat(f64::NEG_INFINITY));
        let (mut lo, mut hi) = points
            .par_iter()
            .with_min_len(4096)
            .fold(|| inf, |(l, h), c| (l.min(*c), h.max(*c)))
            .reduce(|| inf, |(l, h), (a, b)| (l.min(a), h.max(b)));
        if points.is_empty() {
            lo = DVec3::ZERO;
            hi = DVec3::ZERO;
        }
        let ext = (hi - lo).max(DVec3::splat(1e-9));
        let mut cell = cell.max(1e-6);
        while (ext.x / cell + 1.0) * (ext.y / cell + 1.0) * (ext.z / cell + 1.0)
            > (1u64 << 24) as f64
        {
            cell *= 1.5;
        }
        let dims = [0, 1, 2].map(|a| (ext[a] / cell).floor() as usize + 1);
        let key = |c: DVec3| -> usize {
            let k = ((c - lo) / cell).floor();
            let i = [0, 1, 2].map(|a| (k[a].max(0.0) as usize).min(dims[a] - 1));
            i[0] + dims[0] * (i[1] + dims[1] * i[2])
        };
        let n = dims[0] * dims[1] * dims[2];
        let keys: Vec<u32> = points.par_iter().map(|c| key(*c) as u32).collect();
        let mut start = vec![0u32; n + 1];
        for &k in &keys {
            start[k as usize + 1] += 1;
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut order = vec![0u32; keys.len()];
        for (f, &k) in keys.iter().enumerate() {
            order[fill[k as usize] as usize] = f as u32;
            fill[k as usize] += 1;
        }
        Cells {
            lo,
            cell,
            dims,
            start,
            order,
        }
    }
}

/// The bit of label `l` in the label masks (`l mod 128`: exact for labels below 128,
/// conservative above, where labels share bits).
pub(crate) fn label_bit(l: u16) -> u128 {
    1u128 << (l as u32 % 128)
}

/// A short list of labels per vertex, as CSR (one allocation, not one per vertex). Used
/// for the labels of the faces around each vertex of a multi-label complex, and for the
/// touching labels that have a junction with a vertex's labels within the junction reach
/// ([`GuardRule::complex`]; the others of its group's touching labels are guarded across
/// a gap): a few labels at most vertices, none at most. (That guarded list itself, nearly
/// every touching label at every background vertex, took 898 MB of the 5.8 GB heap peak
/// on the 121-label atlas-large.)
pub(crate) struct VertexLabels {
    start: Vec<u32>,
    labels: Vec<u16>,
}

impl VertexLabels {
    fn new(per_vertex: Vec<Vec<u16>>) -> VertexLabels {
        let total = per_vertex.iter().map(Vec::len).sum();
        let mut start = Vec::with_capacity(per_vertex.len() + 1);
        let mut labels = Vec::with_capacity(total);
        start.push(0);
        for v in per_vertex {
            labels.extend_from_slice(&v);
            start.push(labels.len() as u32);
        }
        VertexLabels { start, labels }
    }

    /// From CSR arrays: vertex `i`'s labels are `labels[start[i]..start[i + 1]]`.
    pub(crate) fn from_csr(start: Vec<u32>, labels: Vec<u16>) -> VertexLabels {
        assert!(
            start.first() == Some(&0) && start.last().copied() == Some(labels.len() as u32),
            "CSR offsets must span the labels"
        );
        VertexLabels { start, labels }
    }

    /// Number of vertices.
    pub(crate) fn len(&self) -> usize {
        self.start.len() - 1
    }

    /// Vertex `i`'s labels.
    pub(crate) fn of(&self, i: usize) -> &[u16] {
        &self.labels[self.start[i] as usize..self.start[i + 1] as usize]
    }

    /// Every vertex's labels, in vertex order.
    pub(crate) fn iter(&self) -> impl Iterator<Item = &[u16]> + '_ {
        self.start
            .windows(2)
            .map(|w| &self.labels[w[0] as usize..w[1] as usize])
    }

    /// All labels of all vertices.
    fn all(&self) -> &[u16] {
        &self.labels
    }
}

/// A [`FaceGrid`]'s label bits dilated by a reach ([`FaceGrid::presence`]).
pub(crate) struct Presence {
    reach: f64,
    /// Blocks along x, y, z.
    dims: [usize; 3],
    mask: Vec<u128>,
}

/// Edge of a [`Presence`] block, in grid cells.
const PRESENCE_BLOCK: usize = 2;

/// [`Guard::verify`] moves the vertices found too close back at most this many times.
pub const FIX_ROUNDS: usize = 3;

/// [`Guard::build`] bounds the reach from every this-many-th guarded vertex.
const SAMPLE_STRIDE: usize = 64;

/// Edge of a [`FaceGrid`] skip block, in cells.
const SKIP_BLOCK: usize = 4;

/// [`FaceGrid`] cell tag: no face.
const EMPTY_CELL: u32 = u32::MAX;
/// [`FaceGrid`] cell tags from here (below [`EMPTY_CELL`]): faces of more than one label,
/// the mask in `mixed[tag - MIXED_CELL]` (at most 2²⁴ cells: they fit).
const MIXED_CELL: u32 = 1 << 16;

/// Which surfaces each vertex is guarded against (module docs).
pub(crate) enum GuardRule {
    /// Separate label meshes: vertex `i` of label `own[i]` against every other label.
    AllOthers { own: Vec<u16> },
    /// A multi-label complex: vertex `i` holds the labels of its group's set (0 =
    /// background); it is guarded against labels it does not hold, touching ones only
    /// away from their junction with its labels.
    Complex {
        /// Per vertex, its group (`u32::MAX`: not guarded, i.e. not on the background).
        group: Vec<u32>,
        tables: Vec<GroupTable>,
        /// Per vertex, the touching labels whose junction with its labels is within the
        /// junction reach of its start position; it is guarded against the group's other
        /// touching labels.
        near: VertexLabels,
    },
}

/// What one distinct label set is guarded against.
pub(crate) struct GroupTable {
    set: Vec<u16>,
    /// `far[c]`: label `c` touches none of the set's labels (always guarded).
    far: Vec<bool>,
    /// Labels outside the set that touch one of its labels.
    touch: Vec<u16>,
    /// The bits of the `far` labels.
    far_mask: u128,
    /// The bits of the `far` labels below 128 (the exact mask on a grid whose labels are
    /// all below 128, [`FaceGrid::nearest`]).
    far_mask_low: u128,
}

/// Points with a payload in a dense grid of cubic cells of a query radius: a query reads
/// 27 cells whatever the number of points. The junction points of every label pair
/// (vertices holding two non-zero labels, tagged with their pair), and the moved
/// vertices of [`Guard::verify`].
pub(crate) struct PointGrid<T> {
    lo: DVec3,
    cell: f64,
    dims: [usize; 3],
    /// CSR over the cells: `start[c]..start[c + 1]` indexes `at` and `payload`, sorted
    /// by payload within a cell.
    start: Vec<u32>,
    at: Vec<DVec3>,
    payload: Vec<T>,
}

impl<T: Copy + Ord> PointGrid<T> {
    fn new(points: Vec<(DVec3, T)>, cell: f64) -> Self {
        let at: Vec<DVec3> = points.iter().map(|x| x.0).collect();
        let c = Cells::bucket(&at, cell);
        let mut order = c.order;
        // Equal payloads next to each other in a cell: a query skips a run of points whose
        // payload it has already found (a junction cell holds hundreds of points of a few
        // pairs).
        for w in c.start.windows(2) {
            order[w[0] as usize..w[1] as usize].sort_by_key(|&i| points[i as usize].1);
        }
        PointGrid {
            lo: c.lo,
            cell: c.cell,
            dims: c.dims,
            at: order.iter().map(|&i| points[i as usize].0).collect(),
            payload: order.iter().map(|&i| points[i as usize].1).collect(),
            start: c.start,
        }
    }

    /// Calls `f(payload, points)` for every run of points of one payload in the cells
    /// that may hold a point within `r` (≤ the cell size) of `p`; `f` tests the distance
    /// of the points it needs (a payload may come in several runs, one per cell).
    fn for_each_run_near(&self, p: DVec3, r: f64, mut f: impl FnMut(T, &[DVec3])) {
        if self.at.is_empty() {
            return;
        }
        let a = ((p - DVec3::splat(r) - self.lo) / self.cell).floor();
        let b = ((p + DVec3::splat(r) - self.lo) / self.cell).floor();
        let d = self.dims.map(|x| x as i64);
        let lo = [a.x as i64, a.y as i64, a.z as i64];
        let hi = [b.x as i64, b.y as i64, b.z as i64];
        for z in lo[2].max(0)..=hi[2].min(d[2] - 1) {
            for y in lo[1].max(0)..=hi[1].min(d[1] - 1) {
                for x in lo[0].max(0)..=hi[0].min(d[0] - 1) {
                    let c = (x + d[0] * (y + d[1] * z)) as usize;
                    let (mut s, e) = (self.start[c] as usize, self.start[c + 1] as usize);
                    while s < e {
                        let t = self.payload[s];
                        let run = s + self.payload[s..e].partition_point(|&u| u == t);
                        f(t, &self.at[s..run]);
                        s = run;
                    }
                }
            }
        }
    }
}

/// Whether a point of `pts` lies within `r` of `p`.
fn any_within(pts: &[DVec3], p: DVec3, r: f64) -> bool {
    pts.iter().any(|q| (*q - p).length_squared() <= r * r)
}

impl GuardRule {
    /// The complex rule from the per-vertex label sets and the touching pairs (junction
    /// points are the vertices holding two non-zero labels), with a junction reach of
    /// `junction_reach` mm.
    pub fn complex(
        p: &[DVec3],
        sets: &VertexLabels,
        touching: BTreeSet<(u16, u16)>,
        junction_reach: f64,
    ) -> Self {
        let max_label = sets.all().iter().copied().max().unwrap_or(0) as usize;
        let touches = |a: u16, c: u16| a == c || touching.contains(&(a.min(c), a.max(c)));
        let all: Vec<u16> = {
            let mut v: Vec<u16> = sets.all().iter().copied().filter(|&l| l != 0).collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        let mut index: HashMap<&[u16], u32> = HashMap::new();
        let mut tables: Vec<GroupTable> = Vec::new();
        let mut group = vec![u32::MAX; sets.len()];
        let mut junction_points: Vec<(DVec3, (u16, u16))> = Vec::new();
        for (i, s) in sets.iter().enumerate() {
            // The sets are sorted: the background, if held, comes first.
            let has_background = s.first() == Some(&0);
            let nz = &s[has_background as usize..];
            for x in 0..nz.len() {
                for y in x + 1..nz.len() {
                    junction_points.push((p[i], (nz[x].min(nz[y]), nz[x].max(nz[y]))));
                }
            }
            if !has_background {
                continue;
            }
            let g = *index.entry(s).or_insert_with(|| {
                let mut far = vec![false; max_label + 1];
                let mut touch = Vec::new();
                let mut far_mask = 0u128;
                let mut far_mask_low = 0u128;
                for &c in &all {
                    if s.contains(&c) {
                        continue;
                    }
                    if nz.iter().any(|&a| touches(a, c)) {
                        touch.push(c);
                    } else {
                        far[c as usize] = true;
                        far_mask |= label_bit(c);
                        if c < 128 {
                            far_mask_low |= label_bit(c);
                        }
                    }
                }
                tables.push(GroupTable {
                    set: s.to_vec(),
                    far,
                    touch,
                    far_mask,
                    far_mask_low,
                });
                (tables.len() - 1) as u32
            });
            group[i] = g;
        }
        let junctions = PointGrid::new(junction_points, junction_reach.max(1e-6));
        // Per vertex, the touching labels with a junction with one of the vertex's labels
        // within the reach (the junction test at the start position, made once); the
        // others are guarded across a gap.
        let near: Vec<Vec<u16>> = (0..sets.len())
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                let g = group[i];
                if g == u32::MAX {
                    return Vec::new();
                }
                let t = &tables[g as usize];
                if t.touch.is_empty() {
                    return Vec::new();
                }
                let mut near: Vec<u16> = Vec::new();
                junctions.for_each_run_near(p[i], junction_reach, |(x, y), pts| {
                    let other = if t.set.contains(&x) && x != 0 {
                        y
                    } else if t.set.contains(&y) && y != 0 {
                        x
                    } else {
                        return;
                    };
                    if !near.contains(&other) && any_within(pts, p[i], junction_reach) {
                        near.push(other);
                    }
                });
                near
            })
            .collect();
        GuardRule::Complex {
            group,
            tables,
            near: VertexLabels::new(near),
        }
    }

    /// Per vertex at `p`, the distance to its nearest guarded point on `grid` when it is
    /// within `reach` (`INFINITY` otherwise, and for a vertex the rule does not guard):
    /// one query per vertex, no start distance, slack or reach derived from it.
    pub fn distances_within(&self, grid: &FaceGrid, p: &[DVec3], reach: f64) -> Vec<f64> {
        let pres = grid.presence(reach);
        (0..p.len())
            .into_par_iter()
            .with_min_len(256)
            .map(|i| {
                if !self.guarded(i) {
                    return f64::INFINITY;
                }
                self.nearest(grid, Some(&pres), i, p[i], reach)
                    .map_or(f64::INFINITY, |h| h.distance)
            })
            .collect()
    }

    /// True when vertex `i` may be guarded at all.
    fn guarded(&self, i: usize) -> bool {
        match self {
            GuardRule::AllOthers { .. } => true,
            // Only vertices facing the background can approach another structure across
            // a gap; interface vertices are shared.
            GuardRule::Complex { group, .. } => group[i] != u32::MAX,
        }
    }

    /// Vertex `i`'s nearest guarded point at `p` within `reach` (`presence`: see
    /// [`FaceGrid::nearest`]).
    fn nearest(
        &self,
        grid: &FaceGrid,
        presence: Option<&Presence>,
        i: usize,
        p: DVec3,
        reach: f64,
    ) -> Option<Hit> {
        match self {
            GuardRule::AllOthers { own } => {
                let me = own[i];
                grid.nearest(p, reach, &|l| l != me, grid.mask_except(me), presence)
            }
            GuardRule::Complex {
                group,
                tables,
                near,
            } => {
                let g = group[i];
                if g == u32::MAX {
                    return None;
                }
                let t = &tables[g as usize];
                // The touching labels guarded across a gap: those without a junction
                // near the vertex.
                let near = near.of(i);
                let across = || t.touch.iter().copied().filter(|c| !near.contains(c));
                let far = &t.far;
                // On a grid of labels below 128 the mask is exact (labels above are not
                // in it); otherwise conservative, and `accept` decides.
                let mask = if grid.distinct_bits {
                    across()
                        .filter(|&c| c < 128)
                        .fold(t.far_mask_low, |m, c| m | label_bit(c))
                } else {
                    across().fold(t.far_mask, |m, c| m | label_bit(c))
                };
                grid.nearest(
                    p,
                    reach,
                    &|c| {
                        far.get(c as usize).copied().unwrap_or(false)
                            || (t.touch.contains(&c) && !near.contains(&c))
                    },
                    mask,
                    presence,
                )
            }
        }
    }
}

/// Where [`Guard::verify`] takes the guarded faces from.
pub(crate) enum GridSource<'g> {
    /// Surfaces that did not move in the run (other labels' meshes).
    Fixed(&'g FaceGrid),
    /// Surfaces that moved with the vertices (the complex's own faces): rebuilt from the
    /// current positions, with the vertex ids of each grid face (`corners(face)`, the
    /// face's index in the grid's list), so that a vertex too close even at its start is
    /// fixed by moving the offending face's corners back too.
    Rebuild {
        grid: &'g dyn Fn(&[DVec3]) -> FaceGrid,
        corners: &'g (dyn Fn(u32) -> [u32; 3] + Sync),
    },
}

/// What the guard did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct GuardStats {
    /// Vertices with a guarded surface within reach.
    pub guarded_vertices: usize,
    /// Smallest start distance `D⁰`, mm (`None`: nothing within reach).
    pub min_distance_before: Option<f64>,
    /// Smallest final distance of the guarded vertices, mm.
    pub min_distance_after: Option<f64>,
    /// Steps the half-space shortened.
    pub clamps: usize,
    /// Vertices the exact final check moved back.
    pub corrected: usize,
    /// Vertices still closer than allowed after the correction.
    pub unresolved: usize,
}

/// The guard of one smoothing run (module docs).
pub(crate) struct Guard {
    rule: GuardRule,
    margin: f64,
    reach: f64,
    /// Per vertex: start distance (`INFINITY` when nothing is within reach).
    pub d0: Vec<f64>,
    /// Per vertex: its slot in `allowed`, `q`, `u` (`u32::MAX` when `d0` is infinite:
    /// most vertices of a multi-label complex are not guarded, so the per-slot data,
    /// 56 bytes, is kept for the guarded ones only).
    slot: Vec<u32>,
    /// Per slot: allowed final distance.
    allowed: Vec<f64>,
    /// Per slot: nearest point and unit direction from it to the vertex.
    q: Vec<DVec3>,
    u: Vec<DVec3>,
    /// Per slot: the nearest face (its index in the build's grid), and how many faces
    /// that grid had. [`Guard::verify`] bounds a vertex's query by its distance to that
    /// face now, on a grid of the same faces in the same order.
    face: Vec<u32>,
    /// Per slot: the label of the nearest guarded face at the build.
    hit_label: Vec<u16>,
    faces_at_build: usize,
    /// Per vertex: distance at the end (after [`Guard::verify`]; `INFINITY` when not
    /// guarded or nothing within reach).
    pub final_d: Vec<f64>,
    pub stats: GuardStats,
}

impl Guard {
    /// Builds the guard of vertices at `p` against `grid` (faces of the guarded surfaces at
    /// their start positions) under `rule`; `motion` is the largest displacement a vertex
    /// may make in the run (mm; `INFINITY` when unbounded).
    pub fn build(grid: &FaceGrid, rule: GuardRule, p: &[DVec3], margin: f64, motion: f64) -> Guard {
        let m = margin.max(0.0);
        // What can come within the margin lies within `first = margin + 2·motion`; D⁰ is
        // the smallest distance within it, and the full reach `max(D⁰ + first, 2·margin)`.
        // The vertices the rule may guard only are queried (hits are 48 bytes each).
        let first = (m + 2.0 * motion).max(1e-9);
        let reach_of = |dmin: f64| (dmin + m + 2.0 * motion).max(2.0 * m);
        let cand: Vec<u32> = (0..p.len() as u32)
            .filter(|&i| rule.guarded(i as usize))
            .collect();
        let query = |i: u32, pres: &Presence, r: f64| {
            rule.nearest(grid, Some(pres), i as usize, p[i as usize], r)
        };
        // One query per vertex, not one within `first` and then again within the reach
        // for the vertices without a hit (most of them): the reach is bounded from a
        // sample's smallest distance (an upper bound of D⁰), every vertex is queried
        // within that bound and the hits beyond the true reach dropped. The nearest hit
        // within a reach does not depend on a larger reach searched, so the result is
        // that of the two passes.
        let pres_first = grid.presence(first);
        let sample = cand
            .par_iter()
            .step_by(SAMPLE_STRIDE)
            .filter_map(|&i| query(i, &pres_first, first))
            .map(|h| h.distance)
            .reduce(|| f64::INFINITY, f64::min);
        let mut hits: Vec<Option<Hit>> = if sample.is_finite() {
            drop(pres_first);
            let bound = reach_of(sample);
            let pres = grid.presence(bound);
            cand.par_iter()
                .with_min_len(256)
                .map(|&i| query(i, &pres, bound))
                .collect()
        } else {
            // No sampled hit: within `first` first, as D⁰ may be nothing at all.
            let mut hits: Vec<Option<Hit>> = cand
                .par_iter()
                .with_min_len(256)
                .map(|&i| query(i, &pres_first, first))
                .collect();
            drop(pres_first);
            let dmin = hits
                .iter()
                .flatten()
                .map(|h| h.distance)
                .fold(f64::INFINITY, f64::min);
            if dmin.is_finite() && reach_of(dmin) > first {
                let (r, pres) = (reach_of(dmin), grid.presence(reach_of(dmin)));
                hits.par_iter_mut()
                    .zip(&cand)
                    .with_min_len(256)
                    .filter(|(h, _)| h.is_none())
                    .for_each(|(h, &i)| *h = query(i, &pres, r));
            }
            hits
        };
        let dmin = hits
            .iter()
            .flatten()
            .map(|h| h.distance)
            .fold(f64::INFINITY, f64::min);
        let reach = if dmin.is_finite() {
            reach_of(dmin)
        } else {
            first
        };
        for h in hits.iter_mut() {
            if h.is_some_and(|h| h.distance >= reach) {
                *h = None;
            }
        }
        let n = p.len();
        let mut d0 = vec![f64::INFINITY; n];
        let mut slot = vec![u32::MAX; n];
        let guarded = hits.iter().flatten().count();
        let mut q = Vec::with_capacity(guarded);
        let mut u = Vec::with_capacity(guarded);
        let mut allowed = Vec::with_capacity(guarded);
        let mut face = Vec::with_capacity(guarded);
        let mut hit_label = Vec::with_capacity(guarded);
        for (h, &i) in hits.iter().zip(&cand) {
            if let Some(h) = h {
                let i = i as usize;
                d0[i] = h.distance;
                slot[i] = q.len() as u32;
                face.push(h.face);
                hit_label.push(h.label);
                q.push(h.point);
                u.push((p[i] - h.point).normalize_or_zero());
                allowed.push(h.distance.min(dmin + m));
            }
        }
        Guard {
            rule,
            margin: m,
            reach,
            d0,
            slot,
            allowed,
            q,
            u,
            face,
            hit_label,
            faces_at_build: grid.tris.len(),
            final_d: vec![f64::INFINITY; n],
            stats: GuardStats {
                guarded_vertices: guarded,
                min_distance_before: dmin.is_finite().then_some(dmin),
                ..Default::default()
            },
        }
    }

    /// Takes each guarded vertex's allowed distance from its neighbourhood rather than
    /// from itself (module docs, "Neighbourhood"): `a_i = min(m_i, D⁰ + margin)`, with
    /// `m_i` the smallest start distance over the vertices within `rings` rings of `i`
    /// (through `adj`, the smoothing's one-rings: on a complex a junction vertex's ring is
    /// its junction line, a fixed vertex's is empty) that are guarded against the same label as
    /// `i` (their nearest guarded face carries it), relayed through such vertices only.
    /// On a complex, `labels` (each vertex's labels) restricts the rings further to
    /// vertices that hold every non-background label of `i` (a relation that chains, so
    /// relays stay valid): a label's closest approach then never shrinks below its own
    /// start, not only the run's. `rings = 0` keeps the per-vertex rule
    /// `a_i = min(d_i⁰, D⁰ + margin)`. Never below `D⁰`, never above `d_i⁰`.
    pub fn localise(
        &mut self,
        adj: &super::Adjacency,
        rings: usize,
        labels: Option<&VertexLabels>,
    ) {
        let Some(dmin) = self.stats.min_distance_before else {
            return;
        };
        if rings == 0 || self.allowed.is_empty() {
            return;
        }
        let slot = &self.slot;
        let label = &self.hit_label;
        // Slot → vertex, for the passes.
        let mut vertex = vec![0u32; self.allowed.len()];
        for (i, &s) in slot.iter().enumerate() {
            if s != u32::MAX {
                vertex[s as usize] = i as u32;
            }
        }
        // Vertex j may relay to vertex i: it holds every non-background label of i.
        let holds = |i: usize, j: usize| {
            labels.is_none_or(|s| {
                let lj = s.of(j);
                s.of(i).iter().all(|l| *l == 0 || lj.contains(l))
            })
        };
        let mut m: Vec<f64> = vertex.iter().map(|&i| self.d0[i as usize]).collect();
        for _ in 0..rings {
            let prev = &m;
            m = vertex
                .par_iter()
                .enumerate()
                .with_min_len(1024)
                .map(|(k, &i)| {
                    let mut best = prev[k];
                    for &j in adj.of(i as usize) {
                        let sj = slot[j as usize];
                        if sj != u32::MAX
                            && label[sj as usize] == label[k]
                            && holds(i as usize, j as usize)
                        {
                            best = best.min(prev[sj as usize]);
                        }
                    }
                    best
                })
                .collect();
        }
        for (a, mk) in self.allowed.iter_mut().zip(m) {
            *a = mk.min(dmin + self.margin);
        }
    }

    /// The radius within which [`Guard::verify`] queries vertex `i` at `x` on `g`: the
    /// reach, or less when the face nearest at the build is nearer than the reach now. That
    /// face is one the rule accepts for `i`, so the nearest accepted face lies within its
    /// distance, and the bounded query returns the same distance as one within the reach
    /// (the cost falls with the cube of the radius). Only on a grid of the build's faces
    /// in the build's order (the guarded surfaces, fixed or at their current positions).
    fn seeded_reach(&self, g: &FaceGrid, i: usize, x: DVec3) -> f64 {
        let k = self.slot[i];
        if k == u32::MAX || g.tris.len() != self.faces_at_build {
            return self.reach;
        }
        let [a, b, c] = g.tris[self.face[k as usize] as usize];
        let u = (closest_point_on_triangle(x, a, b, c) - x).length();
        // Strictly beyond it (a hit must be nearer than the radius).
        (u * (1.0 + 1e-9) + 1e-12).min(self.reach)
    }

    /// Vertex `i`'s allowed final distance (`INFINITY` when it is not guarded).
    pub fn allowed(&self, i: usize) -> f64 {
        match self.slot[i] {
            u32::MAX => f64::INFINITY,
            s => self.allowed[s as usize],
        }
    }

    /// Vertex `i`'s unit direction towards its nearest guarded point and the weight of
    /// motion along it, `clamp((d − m)/m, 0, 1)`; `None` (no damping) when there is none
    /// within `2·margin`. Read per step rather than tabled for every vertex (32 bytes a
    /// vertex: 400 MB on atlas-large's complex, most of it for unguarded vertices).
    #[inline]
    pub fn toward_at(&self, i: usize) -> Option<(DVec3, f64)> {
        let m = self.margin;
        let d = self.d0[i];
        if m <= 0.0 || d.is_nan() || d >= 2.0 * m {
            None
        } else {
            // d is finite here: the vertex has a slot.
            Some((
                -self.u[self.slot[i] as usize],
                ((d - m) / m).clamp(0.0, 1.0),
            ))
        }
    }

    /// `cand` projected into vertex `i`'s half-space (module docs, step 2).
    pub fn project(&mut self, i: usize, cand: DVec3) -> DVec3 {
        let d = self.d0[i];
        if !d.is_finite() {
            return cand;
        }
        let k = self.slot[i] as usize;
        let t = 0.5 * (d + self.allowed[k]);
        let u = self.u[k];
        let s = (cand - self.q[k]).dot(u);
        if s >= t || u == DVec3::ZERO {
            cand
        } else {
            self.stats.clamps += 1;
            cand + (t - s) * u
        }
    }

    /// The reach of its queries, mm: the smallest start distance found plus margin +
    /// 2·motion (at least twice the margin).
    pub(crate) fn reach(&self) -> f64 {
        self.reach
    }

    /// The exact final check (module docs, step 3) of the final positions `p` (vertex `i`
    /// started at `orig[i]`), the guarded faces coming from `faces` (a grid of the
    /// surfaces that do not move, or one rebuilt from the current positions).
    ///
    /// Measure, move the vertices found too close back by bisection, measure again, up
    /// to [`FIX_ROUNDS`] times; the last measurement is of the final positions, so
    /// [`Guard::final_d`] and [`GuardStats::unresolved`] say what the output holds. A
    /// measurement after a fix queries only the vertices whose distance it may have
    /// changed: those that moved, and on rebuilt surfaces those within the reach plus a
    /// face's diameter of a moved vertex's old or new position (every other vertex sees
    /// the same faces within its reach as before).
    pub fn verify(&mut self, faces: GridSource, orig: &[DVec3], p: &mut [DVec3]) {
        // A vertex that moved by δ_i while no guarded surface moved more than δ_max keeps
        // at least d_i⁰ − δ_i − δ_max: only the others need an exact query.
        let moved_by: Vec<f64> = (0..p.len()).map(|i| (p[i] - orig[i]).length()).collect();
        let dmax = match faces {
            GridSource::Fixed(_) => 0.0,
            GridSource::Rebuild { .. } => moved_by.iter().cloned().fold(0.0, f64::max),
        };
        let candidates: Vec<usize> = (0..p.len())
            .filter(|&i| {
                self.d0[i].is_finite()
                    && self.d0[i] - moved_by[i] - dmax < self.allowed(i) + self.margin
            })
            .collect();
        drop(moved_by);
        let mut moved = vec![false; p.len()];
        let reach = self.reach;
        // The vertices to measure this round, and the positions (before, after) of the
        // ones the last fix moved, with the largest face radius before it.
        let mut stale: Vec<usize> = candidates.clone();
        let mut changed: Vec<(DVec3, DVec3)> = Vec::new();
        let mut rmax_before = 0.0f64;
        for round in 0..=FIX_ROUNDS {
            let rebuilt;
            let g: &FaceGrid = match &faces {
                GridSource::Fixed(g) => g,
                GridSource::Rebuild { grid, .. } => {
                    rebuilt = grid(p);
                    &rebuilt
                }
            };
            if round > 0 {
                stale = match &faces {
                    // The guarded faces did not move: only the moved vertices' distances
                    // changed (they are marked).
                    GridSource::Fixed(_) => candidates
                        .iter()
                        .copied()
                        .filter(|&i| self.final_d[i].is_nan())
                        .collect(),
                    GridSource::Rebuild { .. } => {
                        // A vertex's distance d (exact within the reach) can change only
                        // if a moved face was within d before (its nearest may have moved
                        // away) or comes within d now: a moved corner then lies within
                        // d + a face diameter (2·rmax) of the vertex, at its old or new
                        // position. d is the last measurement (the reach when nothing was
                        // within it, or for a vertex the fix moved, marked NaN).
                        let grow = 2.0 * rmax_before.max(g.rmax);
                        let r = reach + grow;
                        let ends: Vec<(DVec3, ())> = changed
                            .iter()
                            .flat_map(|&(a, b)| [(a, ()), (b, ())])
                            .collect();
                        let near = PointGrid::new(ends, r);
                        let final_d = &self.final_d;
                        candidates
                            .par_iter()
                            .copied()
                            .filter(|&i| {
                                let d = final_d[i];
                                let ri = if d.is_nan() { r } else { d.min(reach) + grow };
                                let mut hit = false;
                                near.for_each_run_near(p[i], ri, |_, pts| {
                                    hit = hit || any_within(pts, p[i], ri)
                                });
                                hit
                            })
                            .collect()
                    }
                };
            }
            rmax_before = g.rmax;
            let pres = g.presence(reach);
            let dist: Vec<f64> = stale
                .par_iter()
                .map(|&i| {
                    let r = self.seeded_reach(g, i, p[i]);
                    self.rule
                        .nearest(g, Some(&pres), i, p[i], r)
                        .map_or(f64::INFINITY, |h| h.distance)
                })
                .collect();
            for (&i, d) in stale.iter().zip(dist) {
                self.final_d[i] = d;
            }
            let bad: Vec<usize> = candidates
                .iter()
                .copied()
                .filter(|&i| self.final_d[i] < self.allowed(i) * (1.0 - 1e-9))
                .collect();
            self.stats.unresolved = bad.len();
            if bad.is_empty() || round == FIX_ROUNDS {
                break;
            }
            // Bisection between the start and the current position, on exact distances to
            // the current surfaces. A vertex too close even at its start has met a surface
            // that moved more than its share of the slack: on surfaces that moved with the
            // vertices, the offending face's corners go back to their starts as well (the
            // start geometry kept the distance; later rounds re-measure what that moved).
            let corners = match &faces {
                GridSource::Rebuild { corners, .. } => Some(*corners),
                GridSource::Fixed(_) => None,
            };
            let fixes: Vec<(usize, DVec3)> = bad
                .par_iter()
                .flat_map_iter(|&i| {
                    let a = self.allowed(i);
                    let nearest = |x: DVec3| self.rule.nearest(g, Some(&pres), i, x, a);
                    let ok = |x: DVec3| nearest(x).is_none_or(|h| h.distance >= a);
                    if let Some(h) = nearest(orig[i]).filter(|h| h.distance < a) {
                        let mut out = vec![(i, orig[i])];
                        if let Some(c) = corners {
                            out.extend(c(h.face).map(|v| (v as usize, orig[v as usize])));
                        }
                        return out;
                    }
                    let (mut lo, mut hi) = (0.0, 1.0);
                    for _ in 0..10 {
                        let mid = 0.5 * (lo + hi);
                        if ok(orig[i] + mid * (p[i] - orig[i])) {
                            lo = mid;
                        } else {
                            hi = mid;
                        }
                    }
                    vec![(i, orig[i] + lo * (p[i] - orig[i]))]
                })
                .collect();
            changed.clear();
            for (i, x) in fixes {
                if x != p[i] {
                    changed.push((p[i], x));
                    // Marks the vertex for the next measurement on fixed surfaces.
                    self.final_d[i] = f64::NAN;
                    p[i] = x;
                    moved[i] = true;
                }
            }
            if changed.is_empty() {
                break;
            }
        }
        self.stats.min_distance_after = candidates
            .iter()
            .map(|&i| self.final_d[i])
            .filter(|d| d.is_finite())
            .fold(None, |acc: Option<f64>, d| {
                Some(acc.map_or(d, |a| a.min(d)))
            });
        self.stats.corrected = moved.iter().filter(|&&m| m).count();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The nearest accepted face point by brute force over every face.
    fn brute(grid: &FaceGrid, p: DVec3, reach: f64, accept: &dyn Fn(u16) -> bool) -> f64 {
        grid.tris
            .iter()
            .zip(&grid.label)
            .filter(|(_, &l)| accept(l))
            .map(|(t, _)| (closest_point_on_triangle(p, t[0], t[1], t[2]) - p).length())
            .filter(|&d| d < reach)
            .fold(f64::INFINITY, f64::min)
    }

    /// A strip (label 1) between two planes, label 2 at z = 0 and label 3 at z = 3:
    /// columns 0–3 rise from 1.0 to 1.45 mm above the first (nearest to label 2),
    /// columns 4–7 lie 1.0 mm below the second (nearest to label 3). `localise` takes
    /// each vertex's allowed distance from its rings, among vertices guarded against the
    /// same label only (column 3 does not take column 4's 1.0 to another label), never
    /// below the closest approach nor above its own start distance.
    #[test]
    fn localise_takes_the_rings_minimum_per_label() {
        let z = [1.0, 1.2, 1.4, 1.45, 2.0, 2.0, 2.0, 2.0];
        let mut p = Vec::new();
        for y in 0..2 {
            for (x, &zx) in z.iter().enumerate() {
                p.push(DVec3::new(x as f64, y as f64, zx));
            }
        }
        let mut tris: Vec<[u32; 3]> = Vec::new();
        for x in 0..7u32 {
            tris.push([x, x + 1, x + 9]);
            tris.push([x, x + 9, x + 8]);
        }
        let mesh = crate::mesh::Mesh {
            positions: p.iter().map(|q| q.as_vec3()).collect(),
            triangles: tris,
            ..Default::default()
        };
        let adj = super::super::Adjacency::new(&mesh);
        let plane = |h: f64| {
            let c = [(-5.0, -5.0), (12.0, -5.0), (12.0, 6.0), (-5.0, 6.0)]
                .map(|(x, y)| DVec3::new(x, y, h));
            [[c[0], c[1], c[2]], [c[0], c[2], c[3]]]
        };
        let mut faces = plane(0.0).to_vec();
        faces.extend(plane(3.0));
        let grid = FaceGrid::new(faces, vec![2, 2, 3, 3], 1.0);
        let build = || {
            Guard::build(
                &grid,
                GuardRule::AllOthers {
                    own: vec![1; p.len()],
                },
                &p,
                1.0,
                0.25,
            )
        };
        let allowed = |g: &Guard| (0..8).map(|x| g.allowed(x)).collect::<Vec<f64>>();
        let near = |a: &[f64], b: &[f64]| a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-9);
        let per_vertex = allowed(&build());
        assert!(
            near(&per_vertex, &[1.0, 1.2, 1.4, 1.45, 1.0, 1.0, 1.0, 1.0]),
            "{per_vertex:?}"
        );
        let mut g = build();
        g.localise(&adj, 0, None);
        assert_eq!(allowed(&g), per_vertex);
        for (rings, want) in [
            (1, [1.0, 1.0, 1.2, 1.4, 1.0, 1.0, 1.0, 1.0]),
            (2, [1.0, 1.0, 1.0, 1.2, 1.0, 1.0, 1.0, 1.0]),
            (5, [1.0; 8]),
        ] {
            let mut g = build();
            g.localise(&adj, rings, None);
            let a = allowed(&g);
            assert!(near(&a, &want), "{rings} rings: {a:?}");
            // The other row: the same column, the same allowed distance.
            for x in 0..8 {
                assert_eq!(g.allowed(x), g.allowed(x + 8));
            }
        }
    }

    /// Two parallel 8 × 8 vertex plates 1 mm apart (labels 1 and 2), half the vertices of
    /// each pushed towards the other by different amounts, as a smoothing that broke
    /// the half-spaces would: after `verify` on surfaces rebuilt from the positions,
    /// `final_d` is the exact distance of the output (a fresh query on the final
    /// surfaces, although rounds after the first re-measure only part of the vertices),
    /// `unresolved` counts the vertices still closer than allowed, and no vertex is
    /// closer than allowed unless counted.
    #[test]
    fn verify_measures_the_output() {
        let n = 8usize;
        let mut p = Vec::new();
        let mut own = Vec::new();
        let mut tris: Vec<[u32; 3]> = Vec::new();
        for (l, z) in [(1u16, 0.0), (2u16, 1.0)] {
            let base = p.len() as u32;
            for y in 0..n {
                for x in 0..n {
                    p.push(DVec3::new(x as f64 * 0.5, y as f64 * 0.5, z));
                    own.push(l);
                }
            }
            for y in 0..n - 1 {
                for x in 0..n - 1 {
                    let v = base + (x + n * y) as u32;
                    tris.push([v, v + 1, v + n as u32 + 1]);
                    tris.push([v, v + n as u32 + 1, v + n as u32]);
                }
            }
        }
        let faces = |q: &[DVec3]| {
            let t: Vec<[DVec3; 3]> = tris.iter().map(|t| t.map(|v| q[v as usize])).collect();
            let l: Vec<u16> = tris.iter().map(|t| own[t[0] as usize]).collect();
            FaceGrid::new(t, l, 0.5)
        };
        let orig = p.clone();
        let mut g = Guard::build(
            &faces(&orig),
            GuardRule::AllOthers { own: own.clone() },
            &orig,
            0.5,
            0.5,
        );
        assert_eq!(g.stats.min_distance_before, Some(1.0));
        let mut next = crate::test_rng::unit_stream(7);
        for (x, &l) in p.iter_mut().zip(&own) {
            // Half the vertices stay: their distance changes only through the fixes of
            // the others.
            if next() < 0.5 {
                let towards = if l == 1 { 1.0 } else { -1.0 };
                x.z += towards * 0.45 * next();
            }
        }
        let corners = |f: u32| tris[f as usize];
        g.verify(
            GridSource::Rebuild {
                grid: &faces,
                corners: &corners,
            },
            &orig,
            &mut p,
        );
        assert!(g.stats.corrected > 0, "the pushes must have needed fixing");
        assert!(g.stats.corrected < p.len(), "some vertices need no fix");
        let fin = faces(&p);
        let mut closer = 0;
        for (i, &x) in p.iter().enumerate() {
            let fresh = g
                .rule
                .nearest(&fin, None, i, x, g.reach)
                .map_or(f64::INFINITY, |h| h.distance);
            assert_eq!(g.final_d[i], fresh, "vertex {i}");
            if fresh < g.allowed(i) * (1.0 - 1e-9) {
                closer += 1;
            }
        }
        assert_eq!(g.stats.unresolved, closer);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(48))]

        /// The grid's answer (cell shells, skip blocks, presence) is the brute-force
        /// nearest accepted face within the reach, for labels below and above 128 (where
        /// labels share mask bits and the rule decides).
        #[test]
        fn nearest_is_the_brute_force_nearest(
            seed in any::<u64>(),
            faces in 1usize..400,
            labels in 1u16..6,
            high in any::<bool>(),
            cell in 0.3f64..3.0,
            reach in 0.2f64..12.0,
        ) {
            let mut next = crate::test_rng::unit_stream(seed);
            let base = if high { 126 } else { 1 };
            // Small triangles over a 30 mm box, one in ten large.
            let tris = crate::test_rng::triangle_soup(&mut next, faces, 30.0, 1.0, 6.0, 0.1);
            let lab: Vec<u16> = (0..faces)
                .map(|_| base + (next() * labels as f64) as u16 % labels)
                .collect();
            let grid = FaceGrid::new(tris, lab, cell);
            let pres = grid.presence(reach);
            for q in 0..40 {
                let p = DVec3::new(next(), next(), next()) * 36.0 - 3.0;
                let own = base + (q % labels as usize) as u16;
                let accept = |l: u16| l != own;
                let got = grid.nearest(p, reach, &accept, grid.mask_except(own), Some(&pres));
                let want = brute(&grid, p, reach, &accept);
                match got {
                    None => prop_assert!(want.is_infinite(), "missed a face at {want}"),
                    Some(h) => {
                        prop_assert!((h.distance - want).abs() <= 1e-12, "{} vs {want}", h.distance);
                        prop_assert!(accept(h.label));
                    }
                }
            }
        }

        /// On a voxel-lattice surface, where many faces are equally near a query, the
        /// answer (face, point, distance) is the same whatever the cell size: ties go to
        /// the smallest face index.
        #[test]
        fn nearest_does_not_depend_on_the_cell(
            seed in any::<u64>(),
            a in 0.3f64..3.0,
            b in 0.3f64..3.0,
            reach in 0.5f64..6.0,
        ) {
            let mut next = crate::test_rng::unit_stream(seed);
            // The two triangles of every unit square of the planes z = 0 and x = 0 over
            // a 12 mm patch, labels 1 and 2, queried from lattice and half-lattice points.
            let mut tris = Vec::new();
            let mut lab = Vec::new();
            for i in 0..12 {
                for j in 0..12 {
                    let (x, y) = (i as f64, j as f64);
                    let q = |u: f64, v: f64, w: f64| DVec3::new(u, v, w);
                    tris.push([q(x, y, 0.0), q(x + 1.0, y, 0.0), q(x + 1.0, y + 1.0, 0.0)]);
                    tris.push([q(x, y, 0.0), q(x + 1.0, y + 1.0, 0.0), q(x, y + 1.0, 0.0)]);
                    tris.push([q(0.0, x, y), q(0.0, x + 1.0, y), q(0.0, x + 1.0, y + 1.0)]);
                    tris.push([q(0.0, x, y), q(0.0, x + 1.0, y + 1.0), q(0.0, x, y + 1.0)]);
                    lab.extend([1, 1, 2, 2]);
                }
            }
            let ga = FaceGrid::new(tris.clone(), lab.clone(), a);
            let gb = FaceGrid::new(tris, lab, b);
            for _ in 0..40 {
                let p = DVec3::new(
                    (next() * 24.0).floor() * 0.5,
                    (next() * 24.0).floor() * 0.5,
                    (next() * 8.0).floor() * 0.5,
                );
                let accept = |l: u16| l != 3;
                let x = ga.nearest(p, reach, &accept, ga.mask_except(3), None);
                let y = gb.nearest(p, reach, &accept, gb.mask_except(3), None);
                prop_assert_eq!(x, y, "at {:?}", p);
            }
        }
    }
}
