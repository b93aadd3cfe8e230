//! Voxel consistency: the smoothed surface keeps every voxel centre on the side the mask
//! puts it.
//!
//! # Papers
//!
//! - R. T. Whitaker, "Reducing aliasing artifacts in iso-surfaces of binary volumes",
//!   IEEE Symposium on Volume Visualization 2000, pp. 23–32 — the smoothed surface is a
//!   deformable model constrained so that every sample of the binary volume stays on its
//!   side; and S. F. Gibson, "Constrained elastic surface nets", MICCAI 1998, LNCS 1496,
//!   pp. 888–898 — each surface-net vertex is relaxed but confined to its voxel cell (VTK's
//!   `vtkSurfaceNets3D` constraint box is this).
//! - V. Lempitsky, "Surface extraction from binary volumes with higher-order smoothness",
//!   CVPR 2010 — the same sign constraints on an implicit function.
//!
//! # Method
//!
//! Every vertex gets a box in index space (the lattice of the mask, i along the rows, k
//! the slice axis), read off its extracted position `u`, per axis:
//! - `u_a` half-integer (the vertex is the midpoint of a lattice edge or diagonal between
//!   two voxel centres, as marching cubes of a mask and the shared multi-label surface
//!   make it): between the two lattice planes, `[⌊u_a⌋ + inset, ⌈u_a⌉ − inset]`;
//! - `u_a` an integer (the vertex lies on a lattice plane through centres): `u_a ± lateral`;
//! - anything else (marching cubes of intensities, refined vertices inside a cell): the
//!   cell's slab `[⌊u_a⌋ + inset, ⌊u_a⌋ + 1 − inset]`.
//!
//! For marching cubes the box is Gibson's cell constraint turned to the edge: the vertex
//! may slide along its edge up to `inset` short of the two centres it separates, and
//! sideways by `lateral`. Because the box is in index space it follows the true slice
//! direction and spacing: on a grid with 3 mm slices a vertex on a slice edge may move
//! ±1.35 mm along the slice normal, enough for the staircase-aware smoothing to remove the
//! terraces; on 0.45 mm voxels it may move ±0.2 mm, so a thin vessel cannot be eroded.
//!
//! The box alone keeps centres on their side where the surface is smooth at the voxel
//! scale, but not always (a triangle whose corners slid sideways may pass over a centre).
//! The guarantee comes from [`repair`]: the smoothed surface is classified exactly
//! ([`crate::metrics::voxel`]); every vertex near a centre on the wrong side is put back
//! on its lattice edge (`lateral = 0`, where the marching-cubes topology keeps centres on
//! their side), then, if the centre is still wrong, at its extracted position; rounds
//! repeat with a growing radius until no centre is wrong or nothing is left to undo.
//!
//! # Contract
//!
//! - Units: `inset` and `lateral` in voxels (fractions of the spacing along each axis).
//! - Every vertex ends inside its box (the smoothers clamp to it last, before the distance
//!   guard, whose moves are convex combinations of points in the box).
//! - After [`repair`] every voxel centre is on its side, except where undoing every vertex
//!   within the last radius still leaves it (never seen on extracted surfaces: the
//!   extraction itself agrees everywhere); the count is reported.

use crate::metrics::voxel::{IndexMap, RowCrossings};
use crate::volume::Grid;
use glam::{DMat3, DVec3};
use rayon::prelude::*;

/// Options of the voxel-consistency constraint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VoxelBand {
    /// The lattice the surface was extracted on.
    pub grid: Grid,
    /// Distance a vertex keeps from the two voxel centres of its lattice edge, voxels.
    /// Default 0.05.
    pub inset: f64,
    /// Sideways freedom of a vertex on a lattice plane, voxels. Default 0.5 (the vertex
    /// may reach the mid-planes between its lattice line and the next).
    pub lateral: f64,
}

impl VoxelBand {
    /// The default [`VoxelBand::inset`], voxels.
    pub const INSET: f64 = 0.05;
    /// The default [`VoxelBand::lateral`], voxels.
    pub const LATERAL: f64 = 0.5;

    /// The constraint on `grid` with the default inset and lateral freedom.
    pub fn new(grid: Grid) -> Self {
        VoxelBand {
            grid,
            inset: Self::INSET,
            lateral: Self::LATERAL,
        }
    }
}

/// Resolved boxes (index space) of every vertex.
#[derive(Debug, Clone)]
pub(crate) struct Band {
    map: IndexMap,
    linear: DMat3,
    origin: DVec3,
    lo: Vec<DVec3>,
    hi: Vec<DVec3>,
}

/// Tolerance (voxels) when reading a coordinate as an integer or a half-integer.
const SNAP: f64 = 2e-3;

/// One axis of a vertex box.
fn axis_range(u: f64, inset: f64, lateral: f64) -> (f64, f64) {
    let fl = u.floor();
    let f = u - fl;
    if !(SNAP..=1.0 - SNAP).contains(&f) {
        let c = u.round();
        (c - lateral, c + lateral)
    } else {
        (fl + inset, fl + 1.0 - inset)
    }
}

impl Band {
    /// Boxes of the vertices at their extracted positions `orig` (world).
    pub fn new(v: &VoxelBand, orig: &[DVec3]) -> Band {
        let map = IndexMap::new(&v.grid);
        let (lo, hi): (Vec<DVec3>, Vec<DVec3>) = orig
            .par_iter()
            .with_min_len(4096)
            .map(|&p| {
                let u = map.to_index(p);
                let r = [0, 1, 2].map(|a| axis_range(u[a], v.inset, v.lateral));
                (
                    DVec3::new(r[0].0, r[1].0, r[2].0),
                    DVec3::new(r[0].1, r[1].1, r[2].1),
                )
            })
            .unzip();
        Band {
            map,
            linear: v.grid.linear(),
            origin: v.grid.origin,
            lo,
            hi,
        }
    }

    /// `q` moved into vertex `i`'s box.
    pub fn clamp(&self, i: usize, q: DVec3) -> DVec3 {
        let u = self.map.to_index(q);
        let c = u.clamp(self.lo[i], self.hi[i]);
        if c == u {
            q
        } else {
            self.origin + self.linear * c
        }
    }

    /// The largest distance (mm) any vertex may move inside its box: per vertex the
    /// farthest corner of its box from its extracted position `orig[i]`.
    pub fn max_motion(&self, orig: &[DVec3]) -> f64 {
        orig.par_iter()
            .with_min_len(4096)
            .enumerate()
            .map(|(i, &o)| {
                let u = self.map.to_index(o);
                let (a, b) = (self.lo[i] - u, self.hi[i] - u);
                let mut m = 0.0f64;
                for corner in 0..8 {
                    let e = DVec3::new(
                        if corner & 1 == 0 { a.x } else { b.x },
                        if corner & 2 == 0 { a.y } else { b.y },
                        if corner & 4 == 0 { a.z } else { b.z },
                    );
                    m = m.max((self.linear * e).length());
                }
                m
            })
            .reduce(|| 0.0, f64::max)
    }

    /// True when `q` lies on the boundary of vertex `i`'s box (within 1e-4 voxel).
    pub fn at_bound(&self, i: usize, q: DVec3) -> bool {
        let u = self.map.to_index(q);
        let e = 1e-4;
        (0..3).any(|a| u[a] <= self.lo[i][a] + e || u[a] >= self.hi[i][a] - e)
    }

    /// Narrows vertex `i`'s box to its lattice line (no sideways freedom; `orig` its
    /// extracted position) and returns `q` clamped to it.
    pub fn tighten(&mut self, i: usize, orig: DVec3, q: DVec3) -> DVec3 {
        let u0 = self.map.to_index(orig);
        for a in 0..3 {
            let f = u0[a] - u0[a].floor();
            if !(SNAP..=1.0 - SNAP).contains(&f) {
                self.lo[i][a] = u0[a];
                self.hi[i][a] = u0[a];
            }
        }
        self.clamp(i, q)
    }

    /// Narrows vertex `i`'s box to its extracted position.
    pub fn pin(&mut self, i: usize, orig: DVec3) {
        let u0 = self.map.to_index(orig);
        self.lo[i] = u0;
        self.hi[i] = u0;
    }
}

/// What [`repair`] did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct RepairStats {
    /// Boundary voxel centres of the extraction (centres with a 6-neighbour on the other
    /// side; for marching cubes and the shared surface: of the mask).
    pub boundary_centres: usize,
    /// Share of them on their side after the repair (`1 − wrong_after / boundary`).
    pub voxel_agreement: f64,
    /// Centres on the wrong side before the repair (over all surfaces checked).
    pub wrong_before: usize,
    /// Centres still on the wrong side after it.
    pub wrong_after: usize,
    /// Vertex moves of the local pushes (a vertex counts once per round).
    pub pushed: usize,
    /// Vertices put back on their lattice edge.
    pub tightened: usize,
    /// Vertices put back at their extracted position.
    pub pinned: usize,
    /// Rounds run.
    pub rounds: usize,
}

impl RepairStats {
    /// `self` followed by `later` (a second repair of the same surfaces): the first's
    /// start, the later's end, the work of both.
    pub fn then(self, later: RepairStats) -> RepairStats {
        RepairStats {
            boundary_centres: self.boundary_centres,
            voxel_agreement: later.voxel_agreement,
            wrong_before: self.wrong_before,
            wrong_after: later.wrong_after,
            pushed: self.pushed + later.pushed,
            tightened: self.tightened + later.tightened,
            pinned: self.pinned + later.pinned,
            rounds: self.rounds + later.rounds,
        }
    }
}

/// One surface to check: its triangles (indices into the shared positions) and how its
/// extraction classified the centres (the reference: for marching cubes and the shared
/// surface it is the mask after component filtering, exactly).
pub(crate) struct CheckedSurface<'a> {
    pub triangles: std::borrow::Cow<'a, [[u32; 3]]>,
    pub reference: RowCrossings,
    /// Index box of the extracted surface, padded by one voxel.
    pub region: ([usize; 3], [usize; 3]),
}

impl<'a> CheckedSurface<'a> {
    /// The surface `triangles` with its reference classification at the extracted
    /// positions `orig_index` (index space).
    pub fn new(
        triangles: std::borrow::Cow<'a, [[u32; 3]]>,
        orig_index: &[DVec3],
        dims: [usize; 3],
    ) -> Self {
        let reference = RowCrossings::from_index_positions(&triangles, orig_index, dims);
        let mut lo = DVec3::splat(f64::INFINITY);
        let mut hi = DVec3::splat(f64::NEG_INFINITY);
        for t in triangles.iter() {
            for &v in t {
                lo = lo.min(orig_index[v as usize]);
                hi = hi.max(orig_index[v as usize]);
            }
        }
        let c = |x: f64, a: usize| x.max(0.0).min(dims[a] as f64 - 1.0) as usize;
        let region = if lo.is_finite() {
            (
                [0, 1, 2].map(|a| c(lo[a].floor() - 1.0, a)),
                [0, 1, 2].map(|a| c(hi[a].ceil() + 1.0, a)),
            )
        } else {
            ([0; 3], [0; 3])
        };
        CheckedSurface {
            triangles,
            reference,
            region,
        }
    }
}

/// Index-space positions.
pub(crate) fn to_index(grid: &Grid, p: &[DVec3]) -> Vec<DVec3> {
    let map = IndexMap::new(grid);
    p.iter().map(|&q| map.to_index(q)).collect()
}

/// The centres each surface classifies differently than its reference, kept per surface
/// with the positions they were found at, so that after a round of moves only the
/// surfaces with a moved vertex are classified again (a repair round moves a few hundred
/// vertices of a few labels; classifying all 121 labels of an atlas took 0.1 s a round).
struct Wrong {
    /// Positions at the last classification.
    at: Vec<DVec3>,
    /// Per surface, its wrong centres there.
    per: Vec<Vec<[u32; 3]>>,
}

impl Wrong {
    /// Every surface classified at `p`.
    fn new(grid: &Grid, surfaces: &[CheckedSurface], p: &[DVec3]) -> Self {
        let u = to_index(grid, p);
        let per = surfaces
            .iter()
            .map(|s| {
                RowCrossings::from_index_positions(&s.triangles, &u, grid.dims)
                    .differences(&s.reference)
            })
            .collect();
        Wrong {
            at: p.to_vec(),
            per,
        }
    }

    /// Classifies again, at `p`, the surfaces with a vertex that moved since the last
    /// classification; the others' crossings, hence their wrong centres, are unchanged.
    fn update(&mut self, grid: &Grid, surfaces: &[CheckedSurface], p: &[DVec3]) {
        let moved: Vec<bool> = p.par_iter().zip(&self.at).map(|(a, b)| a != b).collect();
        let dirty: Vec<bool> = surfaces
            .par_iter()
            .map(|s| s.triangles.iter().flatten().any(|&v| moved[v as usize]))
            .collect();
        if !dirty.contains(&true) {
            return;
        }
        let u = to_index(grid, p);
        for (k, s) in surfaces.iter().enumerate().filter(|(k, _)| dirty[*k]) {
            self.per[k] = RowCrossings::from_index_positions(&s.triangles, &u, grid.dims)
                .differences(&s.reference);
        }
        self.at.copy_from_slice(p);
    }

    /// All wrong centres: `(surface, centre, inside by the reference)`, sorted.
    fn all(&self, surfaces: &[CheckedSurface]) -> Vec<(usize, [u32; 3], bool)> {
        let mut all: Vec<(usize, [u32; 3], bool)> = self
            .per
            .iter()
            .enumerate()
            .flat_map(|(k, cs)| {
                cs.iter().map(move |&c| {
                    let want =
                        surfaces[k]
                            .reference
                            .inside(c[0] as usize, c[1] as usize, c[2] as usize);
                    (k, c, want)
                })
            })
            .collect();
        all.sort_unstable();
        all
    }
}

/// Rounds of local pushes before the fallback to the lattice edges.
const PUSH_ROUNDS: usize = 4;

/// Repairs the positions `p` (vertex `i` extracted at `orig[i]`) so that every surface
/// keeps the centres on the side of its reference (module docs). `guard(i, prev, cand)`
/// returns the point the distance guard allows on the way from `prev` to `cand`.
///
/// First up to [`PUSH_ROUNDS`] rounds of local pushes: for a centre on the wrong side, the
/// nearest point of the surface near it is found, and the vertices within 1.5 voxels of
/// the centre are moved along that face's normal by the centre's distance plus a tenth of
/// a voxel, tapered linearly with their distance to the centre (a small smooth bump, the
/// least change that puts the centre back). Then the fallback rounds: tighten to the
/// lattice edge, then pin to the extracted position, with a growing radius.
pub(crate) fn repair(
    band: &mut Band,
    grid: &Grid,
    surfaces: &[CheckedSurface],
    orig: &[DVec3],
    p: &mut [DVec3],
    mut guard: impl FnMut(usize, DVec3, DVec3) -> DVec3,
) -> RepairStats {
    let mut st = RepairStats {
        boundary_centres: surfaces
            .iter()
            .map(|s| s.reference.boundary_count(s.region))
            .sum(),
        voxel_agreement: 1.0,
        ..Default::default()
    };
    let mut classified = Wrong::new(grid, surfaces, p);
    let mut wrong = classified.all(surfaces);
    st.wrong_before = wrong.len();
    if wrong.is_empty() {
        return st;
    }
    // Vertices by the lattice cell of their extracted position: (cell key, vertex) sorted
    // by key, vertices ascending within a cell (16 bytes a vertex, no map of vectors).
    let map = IndexMap::new(grid);
    let key = |c: [i64; 3]| -> Option<u64> {
        let ok = (0..3).all(|a| c[a] >= -1 && c[a] <= grid.dims[a] as i64 && c[a] + 1 < 1 << 21);
        // Extracted positions lie within a voxel of the grid: offset by one, 21 bits each.
        ok.then(|| ((c[2] + 1) as u64) << 42 | ((c[1] + 1) as u64) << 21 | (c[0] + 1) as u64)
    };
    // In parallel: the pairs are distinct (one per vertex), so the order is the same.
    let mut cells: Vec<(u64, u32)> = orig
        .par_iter()
        .with_min_len(4096)
        .enumerate()
        .filter_map(|(i, &o)| {
            let u = map.to_index(o);
            key([u.x.floor() as i64, u.y.floor() as i64, u.z.floor() as i64]).map(|k| (k, i as u32))
        })
        .collect();
    cells.par_sort_unstable();
    let near = |c: [u32; 3], reach: i64, f: &mut dyn FnMut(usize)| {
        let c = [c[0] as i64, c[1] as i64, c[2] as i64];
        for dz in -reach..reach {
            for dy in -reach..reach {
                for dx in -reach..reach {
                    let Some(k) = key([c[0] + dx, c[1] + dy, c[2] + dz]) else {
                        continue;
                    };
                    let s = cells.partition_point(|e| e.0 < k);
                    for &(_, v) in cells[s..].iter().take_while(|e| e.0 == k) {
                        f(v as usize);
                    }
                }
            }
        }
    };
    let min_spacing = grid.spacing.iter().cloned().fold(f64::INFINITY, f64::min);
    let linear = grid.linear();
    for round in 0..PUSH_ROUNDS {
        st.rounds = round + 1;
        // The vertices around each wrong centre, and the faces holding them.
        let cands: Vec<Vec<usize>> = wrong
            .iter()
            .map(|&(_, c, _)| {
                let mut v = Vec::new();
                near(c, 2, &mut |x| v.push(x));
                v
            })
            .collect();
        let vf = VertexFaces::of(surfaces, p.len(), cands.iter().flatten().copied());
        let mut shift = vec![DVec3::ZERO; 0];
        shift.resize(p.len(), DVec3::ZERO);
        let mut touched = Vec::new();
        for (&(k, c, want_inside), cand_v) in wrong.iter().zip(&cands) {
            let cw = grid.origin + linear * DVec3::new(c[0] as f64, c[1] as f64, c[2] as f64);
            // Nearest point of surface k among the faces of the vertices around c.
            let mut best: Option<(f64, DVec3)> = None;
            for &v in cand_v {
                for &(sk, f) in vf.of_vertex(v) {
                    if sk as usize != k {
                        continue;
                    }
                    let t = surfaces[k].triangles[f as usize];
                    let [a, b, d] = t.map(|i| p[i as usize]);
                    let q = crate::metrics::closest_point_on_triangle(cw, a, b, d);
                    let dist = (q - cw).length();
                    if best.is_none_or(|(bd, _)| dist < bd) {
                        let n = (b - a).cross(d - a).normalize_or_zero();
                        best = Some((dist, n));
                    }
                }
            }
            let Some((dist, n)) = best else { continue };
            if n == DVec3::ZERO {
                continue;
            }
            // Outward normal n: a centre that must be inside needs the surface pushed out
            // past it (+n), one that must be outside needs it pulled in (−n).
            let amount = dist + 0.1 * min_spacing;
            let dir = if want_inside { n } else { -n };
            let radius = 1.5 * min_spacing;
            for &v in cand_v {
                let r = (p[v] - cw).length();
                if r < radius {
                    let w = 1.0 - r / radius;
                    shift[v] += (amount * w) * dir;
                    touched.push(v);
                }
            }
        }
        touched.sort_unstable();
        touched.dedup();
        for &v in &touched {
            let prev = p[v];
            let cand = band.clamp(v, prev + shift[v]);
            p[v] = guard(v, prev, cand);
        }
        st.pushed += touched.len();
        classified.update(grid, surfaces, p);
        wrong = classified.all(surfaces);
        if wrong.is_empty() {
            break;
        }
    }
    if !wrong.is_empty() {
        let mut centres: Vec<[u32; 3]> = wrong.iter().map(|w| w.1).collect();
        centres.sort_unstable();
        centres.dedup();
        fallback(
            band,
            grid,
            surfaces,
            orig,
            p,
            &mut guard,
            &near,
            centres,
            &mut classified,
            &mut st,
        );
        classified.update(grid, surfaces, p);
        wrong = classified.all(surfaces);
    }
    st.wrong_after = wrong.len();
    if st.boundary_centres > 0 {
        st.voxel_agreement = 1.0 - st.wrong_after as f64 / st.boundary_centres as f64;
    }
    st
}

/// For some vertices, the `(surface, face)` pairs of the faces holding them, in surface
/// then face order (faces wound as that surface sees them). Only the vertices a repair
/// round looks at: one scan of the faces, no table over every vertex's faces (on a
/// 121-label atlas that table was 160 MB).
struct VertexFaces {
    /// Per vertex of the surfaces, its slot, `u32::MAX` when not asked for.
    slot: Vec<u32>,
    start: Vec<u32>,
    items: Vec<(u32, u32)>,
}

impl VertexFaces {
    fn of(surfaces: &[CheckedSurface], n: usize, vertices: impl Iterator<Item = usize>) -> Self {
        let mut slot = vec![u32::MAX; n];
        let mut slots = 0u32;
        for v in vertices {
            if slot[v] == u32::MAX {
                slot[v] = slots;
                slots += 1;
            }
        }
        // The (slot, surface, face) of every asked vertex's faces, found in parallel and
        // collected in surface then face order, then grouped by slot with a stable sort:
        // the order one sequential pass would give. Few faces hold an asked vertex; the
        // scan over every surface's faces is the cost.
        let slot_ref = &slot;
        let mut hits: Vec<(u32, u32, u32)> = surfaces
            .par_iter()
            .enumerate()
            .flat_map_iter(|(k, s)| {
                s.triangles
                    .par_iter()
                    .with_min_len(1 << 14)
                    .enumerate()
                    .flat_map_iter(|(f, t)| {
                        t.iter().filter_map(move |&v| {
                            slot_ref
                                .get(v as usize)
                                .filter(|&&j| j != u32::MAX)
                                .map(|&j| (j, k as u32, f as u32))
                        })
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        hits.par_sort_by_key(|h| h.0);
        let mut start = vec![0u32; slots as usize + 1];
        for h in &hits {
            start[h.0 as usize + 1] += 1;
        }
        for i in 0..slots as usize {
            start[i + 1] += start[i];
        }
        let items = hits.into_iter().map(|(_, k, f)| (k, f)).collect();
        VertexFaces { slot, start, items }
    }

    /// The faces of vertex `v` (none when it was not asked for).
    fn of_vertex(&self, v: usize) -> &[(u32, u32)] {
        match self.slot.get(v) {
            Some(&k) if k != u32::MAX => {
                &self.items[self.start[k as usize] as usize..self.start[k as usize + 1] as usize]
            }
            _ => &[],
        }
    }
}

/// Calls the callback with every vertex whose extracted position lies within `reach`
/// lattice cells of a voxel centre.
type NearVertices<'a> = dyn Fn([u32; 3], i64, &mut dyn FnMut(usize)) + 'a;

/// The fallback rounds of [`repair`]: tighten, then pin, with a growing radius.
#[allow(clippy::too_many_arguments)]
fn fallback(
    band: &mut Band,
    grid: &Grid,
    surfaces: &[CheckedSurface],
    orig: &[DVec3],
    p: &mut [DVec3],
    guard: &mut impl FnMut(usize, DVec3, DVec3) -> DVec3,
    near: &NearVertices,
    mut wrong: Vec<[u32; 3]>,
    classified: &mut Wrong,
    st: &mut RepairStats,
) {
    let mut state = vec![0u8; p.len()]; // 0 free, 1 tightened, 2 pinned
    for round in 0..6 {
        st.rounds += 1;
        // Rounds 0–1 tighten within 1 and 2 cells, later rounds pin within 1..4.
        let (pin, reach) = if round < 2 {
            (false, 1 + round as i64)
        } else {
            (true, round as i64 - 1)
        };
        let mut changed = false;
        for &c in &wrong {
            near(c, reach, &mut |v| {
                let want = if pin { 2 } else { 1 };
                if state[v] >= want {
                    return;
                }
                let prev = p[v];
                let cand = if pin {
                    band.pin(v, orig[v]);
                    st.pinned += 1;
                    orig[v]
                } else {
                    st.tightened += 1;
                    band.tighten(v, orig[v], prev)
                };
                p[v] = guard(v, prev, cand);
                state[v] = want;
                changed = true;
            });
        }
        if !changed && round >= 2 {
            break;
        }
        classified.update(grid, surfaces, p);
        let w = classified.all(surfaces);
        if w.is_empty() {
            break;
        }
        wrong = w.into_iter().map(|x| x.1).collect();
        wrong.sort_unstable();
        wrong.dedup();
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::marching_cubes::{marching_cubes, McOptions};
    use crate::volume::Volume;
    use std::borrow::Cow;

    type Faces = Vec<[u32; 3]>;

    /// Two balls' marching-cubes surfaces on one grid, in one position array.
    fn two_balls() -> (Grid, Faces, Faces, Vec<DVec3>) {
        let n = 30;
        let g = Grid::new([n, n, n], [1.0, 1.0, 1.5], DVec3::ZERO);
        let mut v = Volume::<u8>::zeros(g);
        for k in 0..n {
            for j in 0..n {
                for i in 0..n {
                    let x = DVec3::new(i as f64, j as f64, k as f64 * 1.5);
                    for c in [DVec3::new(8.0, 8.0, 12.0), DVec3::new(20.0, 20.0, 30.0)] {
                        if (x - c).length() <= 5.5 {
                            v.data[[i, j, k]] = 1;
                        }
                    }
                }
            }
        }
        let mesh = marching_cubes(&v, &McOptions::default());
        let p: Vec<DVec3> = mesh.positions.iter().map(|q| q.as_dvec3()).collect();
        // Split the faces by ball (the balls are far apart).
        let (a, b): (Faces, Faces) = mesh
            .triangles
            .iter()
            .partition(|t| p[t[0] as usize].x < 14.0);
        (g, a, b, p)
    }

    /// After moves of one surface's vertices, the incremental classification equals a
    /// classification from scratch (it fails when a moved surface is not re-classified,
    /// or an unmoved one is wrongly changed).
    #[test]
    fn update_equals_a_fresh_classification() {
        let (g, a, b, orig) = two_balls();
        assert!(!a.is_empty() && !b.is_empty());
        let u = to_index(&g, &orig);
        let surfaces = vec![
            CheckedSurface::new(Cow::Owned(a.clone()), &u, g.dims),
            CheckedSurface::new(Cow::Owned(b), &u, g.dims),
        ];
        let mut p = orig.clone();
        let mut w = Wrong::new(&g, &surfaces, &p);
        assert!(
            w.all(&surfaces).is_empty(),
            "the extraction agrees with itself"
        );
        let mut next = crate::test_rng::unit_stream(7);
        let verts: Vec<usize> = {
            let mut v: Vec<usize> = a.iter().flatten().map(|&i| i as usize).collect();
            v.sort_unstable();
            v.dedup();
            v
        };
        for round in 0..3 {
            // Shrink a random third of ball A's vertices towards its centre by up to 1.2.
            for &i in &verts {
                if next() < 0.33 {
                    let c = DVec3::new(8.0, 8.0, 12.0);
                    let d = (p[i] - c).normalize_or_zero();
                    p[i] -= (1.2 * next()) * d;
                }
            }
            w.update(&g, &surfaces, &p);
            let got = w.all(&surfaces);
            let fresh = Wrong::new(&g, &surfaces, &p).all(&surfaces);
            assert!(
                !fresh.is_empty(),
                "round {round}: the moves put centres outside"
            );
            assert!(fresh.iter().all(|e| e.0 == 0), "only ball A moved");
            assert_eq!(got, fresh, "round {round}");
        }
    }
}
