//! The constraint layer: context → per-vertex weight `w ∈ [0, 1]` and displacement
//! bounds (see the module docs of [`crate::smooth`] for the contract).

use super::voxel_band::{Band, VoxelBand};
use super::{face_normals, Adjacency};
use crate::mesh::{Mesh, Surface};
use crate::metrics::TriangleIndex;
use crate::volume::Grid;
use glam::DVec3;
use rayon::prelude::*;
use std::cmp::Reverse;
use std::collections::BinaryHeap;

/// Distance-aware constraint (Mönch et al.): keep the distance to neighbouring
/// structures.
#[derive(Debug, Clone)]
pub struct DistanceAware<'a> {
    /// Surfaces of the neighbouring structures (other labels), world LPS mm.
    pub neighbours: Vec<&'a Mesh>,
    /// Safety margin, mm: w = 0 within it of a neighbour, rising linearly to 1 at twice
    /// it. Default 1.0 mm (the CLI's `--distance-aware` without a value).
    pub margin_mm: f64,
}

impl<'a> DistanceAware<'a> {
    /// The constraint against `neighbours` with the default margin.
    pub fn new(neighbours: Vec<&'a Mesh>) -> Self {
        DistanceAware {
            neighbours,
            margin_mm: 1.0,
        }
    }
}

/// Staircase-aware constraint (Mönch et al.): smooth where the slice stacking made
/// steps, bound the motion along the slice normal.
#[derive(Debug, Clone, PartialEq)]
pub struct StaircaseAware {
    /// Unit slice normal, world (from [`Grid::slice_normal`]).
    pub slice_normal: DVec3,
    /// Slice spacing along the normal, mm ([`Grid::slice_spacing`]).
    pub slice_spacing: f64,
    /// A vertex is on a staircase when `max − min` of `o_f = 1 − |n_f·n|` over its
    /// incident faces exceeds this. Default 0.5.
    pub threshold: f64,
    /// Edge-path distance (mm) over which w decays linearly from 1 to the floor.
    /// Default: 6 × the slice spacing (measured on the R 40 thick-slice spheres: shorter
    /// decays leave the terraces' flat tops and raise the normal error).
    pub decay_mm: f64,
    /// Weight far from staircases. Default 0.9 (a floor below ~0.8 leaves terrace tops
    /// unsmoothed: mean normal angle > 3° on the thick-slice sphere).
    pub floor: f64,
    /// Bound of the displacement along the normal as a fraction of the slice spacing.
    /// Default 0.5 (half the step height).
    pub bound_fraction: f64,
}

impl StaircaseAware {
    /// Defaults for a slice normal and spacing.
    pub fn new(slice_normal: DVec3, slice_spacing: f64) -> Self {
        StaircaseAware {
            slice_normal: slice_normal.normalize(),
            slice_spacing,
            threshold: 0.5,
            decay_mm: 6.0 * slice_spacing,
            floor: 0.9,
            bound_fraction: 0.5,
        }
    }

    /// Defaults from a grid's slice geometry.
    pub fn from_grid(grid: &Grid) -> Self {
        Self::new(grid.slice_normal(), grid.slice_spacing())
    }

    /// Defaults from a surface's recorded slice geometry.
    pub fn from_surface(s: &Surface) -> Self {
        Self::new(s.slice_normal, s.slice_spacing)
    }
}

/// Voxel-consistency constraint (see [`super::voxel_band`]): every vertex stays in the
/// band of the lattice element it was extracted on and, with `repair`, the smoothed
/// surface is repaired until it classifies every voxel centre as the extraction did.
#[derive(Debug, Clone, PartialEq)]
pub struct VoxelConsistency {
    /// The band.
    pub band: VoxelBand,
    /// Run the exact check and repair after smoothing. Default true.
    pub repair: bool,
}

impl VoxelConsistency {
    /// The constraint on `grid` with its defaults.
    pub fn new(grid: Grid) -> Self {
        VoxelConsistency {
            band: VoxelBand::new(grid),
            repair: true,
        }
    }
}

/// Everything that constrains a smoothing run. `Default` is unconstrained.
#[derive(Debug, Clone, Default)]
pub struct Constraint<'a> {
    /// Distance-aware constraint.
    pub distance: Option<DistanceAware<'a>>,
    /// Staircase-aware constraint.
    pub staircase: Option<StaircaseAware>,
    /// Voxel-consistency constraint.
    pub voxel: Option<VoxelConsistency>,
    /// Extra per-vertex weights in [0, 1] (multiplied in), e.g. protected vertices = 0.
    pub weights: Option<Vec<f64>>,
    /// Isotropic displacement bound for every vertex, mm.
    pub max_displacement_mm: Option<f64>,
}

/// Per-vertex staircase detection: `o_f` spread over incident faces > threshold.
pub fn staircase_vertices(mesh: &Mesh, p: &[DVec3], n: DVec3, threshold: f64) -> Vec<bool> {
    let fnrm = face_normals(&mesh.triangles, p);
    let mut lo = vec![f64::INFINITY; p.len()];
    let mut hi = vec![f64::NEG_INFINITY; p.len()];
    for (t, fn_) in mesh.triangles.iter().zip(&fnrm) {
        let o = 1.0 - fn_.dot(n).abs();
        for &v in t {
            lo[v as usize] = lo[v as usize].min(o);
            hi[v as usize] = hi[v as usize].max(o);
        }
    }
    lo.iter().zip(&hi).map(|(l, h)| h - l > threshold).collect()
}

/// Dijkstra edge-path distance (mm) from the `seeds`, up to `cutoff` (INFINITY beyond).
pub fn edge_path_distance(adj: &Adjacency, p: &[DVec3], seeds: &[bool], cutoff: f64) -> Vec<f64> {
    let mut d = vec![f64::INFINITY; p.len()];
    let mut heap = BinaryHeap::new();
    for (i, &s) in seeds.iter().enumerate() {
        if s {
            d[i] = 0.0;
            heap.push(Reverse((0u64, i as u32)));
        }
    }
    while let Some(Reverse((dk, i))) = heap.pop() {
        let di = f64::from_bits(dk);
        let i = i as usize;
        if di > d[i] {
            continue;
        }
        for &j in adj.of(i) {
            let nd = di + (p[j as usize] - p[i]).length();
            if nd < d[j as usize] && nd <= cutoff {
                d[j as usize] = nd;
                // Non-negative f64 bit patterns order like the values.
                heap.push(Reverse((nd.to_bits(), j)));
            }
        }
    }
    d
}

pub(crate) struct Guard {
    indices: Vec<TriangleIndex>,
    /// Per vertex, the group whose index set it is guarded against (`u32::MAX`: none);
    /// per group, the indices. `None`: every vertex against every index.
    groups: Option<(Vec<u32>, Vec<Vec<usize>>)>,
    /// Original distances, exact below `reach` and `reach` (a lower bound) above it.
    d0: Vec<f64>,
    allowed: Vec<f64>,
}

impl Guard {
    /// The indices vertex `i` is guarded against.
    fn set_of(&self, i: usize) -> &[usize] {
        match &self.groups {
            None => &[],
            Some((g, sets)) => sets.get(g[i] as usize).map_or(&[], |s| s.as_slice()),
        }
    }

    /// Vertex `i`'s nearest point from `q` on the surfaces it is guarded against when
    /// closer than `reach`.
    fn nearest_within(&self, i: usize, q: DVec3, reach: f64) -> Option<(f64, DVec3)> {
        let mut r = reach;
        let mut best = None;
        let mut visit = |k: usize| {
            if let Some(n) = self.indices[k].nearest_within(q, r) {
                r = n.distance;
                best = Some((n.distance, n.point));
            }
        };
        match &self.groups {
            None => (0..self.indices.len()).for_each(&mut visit),
            Some(_) => self.set_of(i).iter().for_each(|&k| visit(k)),
        }
        best
    }

    /// `min(d_i(q), reach)`: vertex `i`'s distance from `q` to its guarded surfaces, exact
    /// below `reach`.
    fn dist_within(&self, i: usize, q: DVec3, reach: f64) -> f64 {
        self.nearest_within(i, q, reach).map_or(reach, |n| n.0)
    }

    /// The smallest distance over the vertices at `p`, with a shared shrinking reach (far
    /// vertices then cost one empty range query each).
    fn min_over(&self, p: &[DVec3]) -> f64 {
        use std::sync::atomic::{AtomicU64, Ordering};
        // Seed with one vertex's exact distance so no query starts unbounded.
        let seed = (0..p.len())
            .find(|&i| self.groups.is_none() || !self.set_of(i).is_empty())
            .map_or(f64::INFINITY, |i| {
                let ks: Vec<usize> = match &self.groups {
                    None => (0..self.indices.len()).collect(),
                    Some(_) => self.set_of(i).to_vec(),
                };
                ks.iter()
                    .map(|&k| self.indices[k].distance(p[i]))
                    .fold(f64::INFINITY, f64::min)
            });
        let best = AtomicU64::new(seed.to_bits());
        (0..p.len()).into_par_iter().for_each(|i| {
            let r = f64::from_bits(best.load(Ordering::Relaxed));
            if let Some((d, _)) = self.nearest_within(i, p[i], r) {
                // Non-negative f64 bit patterns order like the values.
                best.fetch_min(d.to_bits(), Ordering::Relaxed);
            }
        });
        f64::from_bits(best.into_inner())
    }

    /// Builds the guard: `D⁰` exactly first, then every `d_i⁰` exactly below
    /// `max(D⁰ + margin, 2·margin)` — beyond it neither the weight (1 from 2·margin) nor the
    /// allowed distance (`min(d_i⁰, D⁰ + margin)`) depends on the exact value, and the slack
    /// test only needs a lower bound.
    fn build(
        indices: Vec<TriangleIndex>,
        groups: Option<(Vec<u32>, Vec<Vec<usize>>)>,
        p: &[DVec3],
        margin_mm: f64,
    ) -> Guard {
        let mut g = Guard {
            indices,
            groups,
            d0: Vec::new(),
            allowed: Vec::new(),
        };
        let m = margin_mm.max(0.0);
        let dmin = g.min_over(p);
        let reach = if dmin.is_finite() {
            (dmin + m).max(2.0 * m) * (1.0 + 1e-9) + 1e-9
        } else {
            f64::INFINITY
        };
        g.d0 = (0..p.len())
            .into_par_iter()
            .map(|i| {
                let unguarded = g.groups.is_some() && g.set_of(i).is_empty();
                if unguarded || !reach.is_finite() {
                    f64::INFINITY
                } else {
                    g.dist_within(i, p[i], reach)
                }
            })
            .collect();
        g.allowed = g.d0.iter().map(|&d| d.min(dmin + m)).collect();
        g
    }

    /// Original distance of every vertex (`INFINITY` when unguarded; values at or beyond
    /// `max(D⁰ + margin, 2·margin)` are that bound).
    pub(crate) fn distances(&self) -> &[f64] {
        &self.d0
    }

    /// Per vertex: the unit direction towards its nearest neighbour point (zero when none
    /// within `2·margin`) and the distance-aware weight of motion along it,
    /// `clamp((d − m)/m, 0, 1)`.
    pub(crate) fn toward(&self, p: &[DVec3], margin_mm: f64) -> Vec<(DVec3, f64)> {
        let m = margin_mm.max(0.0);
        (0..p.len())
            .into_par_iter()
            .map(|i| {
                if m <= 0.0 {
                    return (DVec3::ZERO, 1.0);
                }
                match self.nearest_within(i, p[i], 2.0 * m) {
                    None => (DVec3::ZERO, 1.0),
                    Some((d, q)) => (
                        (q - p[i]).normalize_or_zero(),
                        ((d - m) / m).clamp(0.0, 1.0),
                    ),
                }
            })
            .collect()
    }

    /// A guard for vertices `p` where vertex `i` keeps its distance to the surfaces
    /// `sets[groups[i]]` of `indices` (`groups[i] == u32::MAX`: unguarded), with the rule
    /// of the module docs: allowed distance `min(d_i⁰, D⁰ + margin)`, `D⁰` the minimum
    /// over the guarded vertices.
    pub(crate) fn grouped(
        indices: Vec<TriangleIndex>,
        groups: Vec<u32>,
        sets: Vec<Vec<usize>>,
        p: &[DVec3],
        margin_mm: f64,
    ) -> Guard {
        Guard::build(indices, Some((groups, sets)), p, margin_mm)
    }
}

/// A constraint resolved on one mesh.
pub(crate) struct Resolved {
    pub w: Vec<f64>,
    /// Distance-aware: per vertex, the direction towards the nearest neighbour and the
    /// weight of motion towards it (motion away is not damped).
    pub toward: Option<Vec<(DVec3, f64)>>,
    iso: Option<f64>,
    dir: Option<(DVec3, f64)>,
    pub(crate) band: Option<Band>,
    guard: Option<Guard>,
    pub guard_clamps: usize,
    pub staircase_share: Option<f64>,
}

impl Resolved {
    /// Clamps the displacement `q − o` to vertex i's bounds.
    pub fn bound(&self, i: usize, o: DVec3, q: DVec3) -> DVec3 {
        let mut d = q - o;
        if let Some((n, b)) = self.dir {
            let a = d.dot(n);
            d += (a.clamp(-b, b) - a) * n;
        }
        if let Some(r) = self.iso {
            let l = d.length();
            if l > r {
                d *= r / l;
            }
        }
        match &self.band {
            Some(b) => b.clamp(i, o + d),
            None => o + d,
        }
    }

    /// True when vertex i's displacement sits at one of its bounds.
    pub fn at_bound(&self, i: usize, o: DVec3, q: DVec3) -> bool {
        let d = q - o;
        let eps = 1e-4;
        self.dir.is_some_and(|(n, b)| d.dot(n).abs() >= b - eps)
            || self.iso.is_some_and(|r| d.length() >= r - eps)
            || self.band.as_ref().is_some_and(|b| b.at_bound(i, q))
    }

    /// The distance guard of vertex `i` on the way from `prev` to `cand` (see
    /// [`Resolved::guard`]), without counting: for the voxel repair.
    pub(crate) fn guard_quiet(&mut self, i: usize, orig: DVec3, prev: DVec3, cand: DVec3) -> DVec3 {
        let before = self.guard_clamps;
        let q = self.guard(i, orig, prev, cand);
        self.guard_clamps = before;
        q
    }

    /// Distance guard: returns `cand` if it keeps vertex i at least its allowed distance
    /// from every neighbour, else the furthest point towards it from `prev` that does
    /// (bisection; `prev` is valid by induction).
    pub fn guard(&mut self, i: usize, orig: DVec3, prev: DVec3, cand: DVec3) -> DVec3 {
        let Some(g) = &self.guard else { return cand };
        // Triangle inequality: d(cand) ≥ d0 − |cand − orig|, so only moves longer than
        // the slack can violate; those are checked exactly.
        if (cand - orig).length() < g.d0[i] - g.allowed[i] {
            return cand;
        }
        let allowed = g.allowed[i];
        if g.dist_within(i, cand, allowed) >= allowed {
            return cand;
        }
        self.guard_clamps += 1;
        let (mut lo, mut hi) = (0.0, 1.0);
        for _ in 0..10 {
            let mid = 0.5 * (lo + hi);
            if g.dist_within(i, prev + mid * (cand - prev), allowed) >= allowed {
                lo = mid;
            } else {
                hi = mid;
            }
        }
        prev + lo * (cand - prev)
    }

    /// Installs a distance guard built elsewhere (the multi-label complex's) with its
    /// directional weights for `margin_mm`.
    pub(crate) fn set_guard(&mut self, guard: Guard, p: &[DVec3], margin_mm: f64) {
        self.toward = Some(guard.toward(p, margin_mm));
        self.guard = Some(guard);
    }

    /// The weighted step of vertex `i` from `cur` towards `cand`: the scalar weight, then
    /// the distance-aware weight on the component towards the nearest neighbour.
    pub fn weighted_step(&self, i: usize, cur: DVec3, cand: DVec3) -> DVec3 {
        let mut step = self.w[i] * (cand - cur);
        if let Some(t) = &self.toward {
            let (u, wd) = t[i];
            let a = step.dot(u);
            if a > 0.0 {
                step -= (1.0 - wd) * a * u;
            }
        }
        cur + step
    }

    pub fn min_distance_before(&self) -> Option<f64> {
        self.guard
            .as_ref()
            .map(|g| g.d0.iter().cloned().fold(f64::INFINITY, f64::min))
    }

    pub fn min_distance_of(&self, p: &[DVec3]) -> Option<f64> {
        self.guard.as_ref().map(|g| g.min_over(p))
    }
}

impl Constraint<'_> {
    pub(crate) fn resolve(&self, mesh: &Mesh, adj: &Adjacency, p: &[DVec3]) -> Resolved {
        let n = p.len();
        let mut w = match &self.weights {
            Some(u) => {
                assert_eq!(u.len(), n, "one weight per vertex");
                u.iter().map(|x| x.clamp(0.0, 1.0)).collect()
            }
            None => vec![1.0; n],
        };
        let mut dir = None;
        let mut staircase_share = None;
        if let Some(s) = &self.staircase {
            let nrm = s.slice_normal.normalize();
            let seeds = staircase_vertices(mesh, p, nrm, s.threshold);
            staircase_share = Some(seeds.iter().filter(|&&b| b).count() as f64 / n.max(1) as f64);
            let d = edge_path_distance(adj, p, &seeds, s.decay_mm);
            for (wi, di) in w.iter_mut().zip(&d) {
                let ws = if di.is_finite() && s.decay_mm > 0.0 {
                    (1.0 - di / s.decay_mm).max(s.floor)
                } else if *di == 0.0 {
                    1.0
                } else {
                    s.floor
                };
                *wi *= ws.clamp(0.0, 1.0);
            }
            dir = Some((nrm, s.bound_fraction * s.slice_spacing));
        }
        let mut guard = None;
        let mut toward = None;
        if let Some(da) = &self.distance {
            let indices: Vec<TriangleIndex> = da
                .neighbours
                .iter()
                .filter(|m| m.num_faces() > 0)
                .map(|m| TriangleIndex::new(m))
                .collect();
            if !indices.is_empty() {
                let m = da.margin_mm.max(0.0);
                let g = Guard::build(indices, None, p, m);
                toward = Some(g.toward(p, m));
                guard = Some(g);
            }
        }
        Resolved {
            w,
            toward,
            iso: self.max_displacement_mm,
            dir,
            band: self.voxel.as_ref().map(|v| Band::new(&v.band, p)),
            guard,
            guard_clamps: 0,
            staircase_share,
        }
    }
}
