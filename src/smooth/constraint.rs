//! The constraint layer: context → per-vertex weight `w ∈ [0, 1]` and displacement
//! bounds (see the module docs of [`crate::smooth`] for the contract).

use super::guard::{FaceGrid, GridSource, Guard, GuardRule, GuardStats};
use super::voxel_band::{Band, VoxelBand};
use super::{face_normal, Adjacency};
use crate::mesh::{Mesh, Surface};
use crate::volume::Grid;
use glam::DVec3;
use rayon::prelude::*;

/// Distance-aware constraint (Mönch et al.): keep the distance to neighbouring
/// structures (see [`super::guard`]).
#[derive(Debug, Clone)]
pub struct DistanceAware<'a> {
    /// Surfaces of the neighbouring structures (other labels), world LPS mm.
    pub neighbours: Vec<&'a Mesh>,
    /// Safety margin, mm: w = 0 within it of a neighbour, rising linearly to 1 at twice
    /// it. Default 1.0 mm (the CLI's `--distance-aware` without a value).
    pub margin_mm: f64,
    /// Instead of `neighbours`: every label's surface in one prebuilt grid and the label
    /// of the surface being smoothed (its own faces in the grid are skipped). Many labels
    /// then share one grid instead of each building one of all the others.
    pub shared: Option<(&'a NeighbourGrid, u16)>,
    /// A vertex may come as close to a neighbour as the closest vertex within this many
    /// rings of it was at the start (guarded against the same label), not only as close
    /// as it was itself: the steps of a voxel staircase facing a neighbour are at
    /// distances a voxel apart, and the per-vertex rule (`0`) keeps the far ones from
    /// moving in. The run's closest approach never shrinks either way
    /// ([`super::guard::Guard::localise`]). Default [`super::guard::NEIGHBOURHOOD_RINGS`].
    pub rings: usize,
}

impl<'a> DistanceAware<'a> {
    /// The constraint against `neighbours` with the default margin.
    pub fn new(neighbours: Vec<&'a Mesh>) -> Self {
        DistanceAware {
            neighbours,
            margin_mm: 1.0,
            shared: None,
            rings: super::guard::NEIGHBOURHOOD_RINGS,
        }
    }

    /// The constraint against every other label of `grid`, for the surface of `label`.
    pub fn in_grid(grid: &'a NeighbourGrid, label: u16) -> Self {
        DistanceAware {
            neighbours: Vec::new(),
            margin_mm: 1.0,
            shared: Some((grid, label)),
            rings: super::guard::NEIGHBOURHOOD_RINGS,
        }
    }
}

/// The surfaces of several labels in one grid, for [`DistanceAware::in_grid`].
pub struct NeighbourGrid {
    pub(crate) grid: FaceGrid,
}

impl std::fmt::Debug for NeighbourGrid {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "NeighbourGrid({} faces)", self.grid.len())
    }
}

impl NeighbourGrid {
    /// The grid of `surfaces` (mesh, label), cells of about `cell_mm`.
    pub fn new(surfaces: &[(&Mesh, u16)], cell_mm: f64) -> Self {
        let mut tris = Vec::new();
        let mut labels = Vec::new();
        for (m, l) in surfaces {
            for f in 0..m.num_faces() {
                tris.push(m.tri(f));
                labels.push(*l);
            }
        }
        NeighbourGrid {
            grid: FaceGrid::new(tris, labels, cell_mm),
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

    /// Defaults from a grid's slice geometry. On a rectilinear k axis (unevenly spaced
    /// slices) the smallest step, so the bound is nowhere looser than half the local step
    /// (per-vertex: [`Grid::slice_spacing_at`] of [`Grid::to_index`]).
    pub fn from_grid(grid: &Grid) -> Self {
        Self::new(grid.slice_normal(), grid.min_slice_spacing())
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
    // Per face its obliqueness in parallel (no table of normals: 24 bytes a face on a
    // 10 M-face complex); the per-vertex extremes (order-free) after.
    let obl: Vec<f64> = mesh
        .triangles
        .par_iter()
        .with_min_len(4096)
        .map(|t| 1.0 - face_normal(t, p).dot(n).abs())
        .collect();
    let mut lo = vec![f64::INFINITY; p.len()];
    let mut hi = vec![f64::NEG_INFINITY; p.len()];
    for (t, &o) in mesh.triangles.iter().zip(&obl) {
        for &v in t {
            lo[v as usize] = lo[v as usize].min(o);
            hi[v as usize] = hi[v as usize].max(o);
        }
    }
    lo.iter().zip(&hi).map(|(l, h)| h - l > threshold).collect()
}

/// Edge-path distance (mm) from the `seeds`, up to `cutoff` (INFINITY beyond): per
/// vertex the smallest sum of edge lengths along a path from a seed, summed from the seed
/// outwards, among the paths whose sum stays within `cutoff`.
///
/// Label-correcting in parallel rounds (Bellman–Ford over a frontier): each round relaxes
/// the edges of the vertices whose distance fell in the round before, with an atomic
/// minimum, until none falls. Floating-point addition of a non-negative length is monotone
/// and never decreases a sum, so the values are the unique fixed point of
/// `d[j] = min_i (d[i] + |p_j − p_i|)`, the same bits Dijkstra's algorithm gives (the
/// single-threaded heap it replaces: 3 s of atlas-large's smoothing setup, where the
/// staircase decay of 9 mm spans most of the 4 M-vertex complex), in whatever order the
/// threads relax.
pub fn edge_path_distance(adj: &Adjacency, p: &[DVec3], seeds: &[bool], cutoff: f64) -> Vec<f64> {
    use std::sync::atomic::{AtomicU32, AtomicU64, Ordering::Relaxed};
    let n = p.len();
    let d: Vec<AtomicU64> = (0..n)
        .into_par_iter()
        .map(|i| AtomicU64::new(if seeds[i] { 0.0f64 } else { f64::INFINITY }.to_bits()))
        .collect();
    // The round in which a vertex last joined the frontier (each joins a round once).
    let joined: Vec<AtomicU32> = (0..n).into_par_iter().map(|_| AtomicU32::new(0)).collect();
    let mut frontier: Vec<u32> = (0..n as u32)
        .into_par_iter()
        .filter(|&i| seeds[i as usize])
        .collect();
    let mut round = 0u32;
    while !frontier.is_empty() {
        round += 1;
        let (d, joined) = (&d, &joined);
        frontier = frontier
            .par_iter()
            .with_min_len(256)
            .flat_map_iter(|&i| {
                let i = i as usize;
                let di = f64::from_bits(d[i].load(Relaxed));
                adj.of(i).iter().filter_map(move |&j| {
                    let nd = di + (p[j as usize] - p[i]).length();
                    // Non-negative f64 bit patterns order like the values.
                    let fell = nd <= cutoff
                        && nd < f64::from_bits(d[j as usize].fetch_min(nd.to_bits(), Relaxed));
                    (fell && joined[j as usize].swap(round, Relaxed) != round).then_some(j)
                })
            })
            .collect();
    }
    d.into_iter()
        .map(|x| f64::from_bits(x.into_inner()))
        .collect()
}

/// A constraint resolved on one mesh.
pub(crate) struct Resolved<'a> {
    pub w: Vec<f64>,
    iso: Option<f64>,
    dir: Option<(DVec3, f64)>,
    pub(crate) band: Option<Band>,
    /// Shape-bias removal's concave-crease vertices: per vertex, the outward normal; such a
    /// vertex may only move inwards along it (`smooth::shape_bias`); set by the windowed
    /// sinc run.
    pub(crate) creases: Option<super::shape_bias::Creases>,
    pub(crate) guard: Option<Guard>,
    /// The neighbours' grid the guard was built on (single-mesh runs against other
    /// meshes; `None` for the complex, whose guard checks its own moved faces).
    neighbour_grid: Option<NeighbourSource<'a>>,
    /// Largest displacement a vertex may make in the run, mm.
    pub(crate) motion: f64,
    pub staircase_share: Option<f64>,
}

impl Resolved<'_> {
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
        if let Some(n) = self.creases.as_ref().and_then(|c| c[i]) {
            d = super::shape_bias::clamp_outward(d, n);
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

    /// The distance guard of vertex `i` on the way from `prev` to `cand`, for the voxel
    /// repair (counted like any other step).
    pub(crate) fn guard_quiet(&mut self, i: usize, orig: DVec3, prev: DVec3, cand: DVec3) -> DVec3 {
        self.guard(i, orig, prev, cand)
    }

    /// Distance guard: `cand` projected into vertex `i`'s half-space (see
    /// [`super::guard`]); the exact check comes after the run ([`Resolved::verify`]).
    pub fn guard(&mut self, i: usize, _orig: DVec3, _prev: DVec3, cand: DVec3) -> DVec3 {
        match &mut self.guard {
            Some(g) => g.project(i, cand),
            None => cand,
        }
    }

    /// Installs a distance guard built elsewhere (the multi-label complex's).
    pub(crate) fn set_guard(&mut self, guard: Guard) {
        self.guard = Some(guard);
    }

    /// The exact final check of a single-mesh run against its fixed neighbours.
    pub(crate) fn verify(&mut self, orig: &[DVec3], p: &mut [DVec3]) {
        let (Some(g), Some(src)) = (&mut self.guard, &self.neighbour_grid) else {
            return;
        };
        let grid = match src {
            NeighbourSource::Owned(f) => f,
            NeighbourSource::Shared(n) => &n.grid,
        };
        // SAFETY of the borrow: `grid` is a shared reference independent of `g`.
        g.verify(GridSource::Fixed(grid), orig, p);
    }

    /// What the guard did (`None` when off).
    pub fn guard_stats(&self) -> Option<GuardStats> {
        self.guard.as_ref().map(|g| g.stats)
    }

    /// The weighted step of vertex `i` from `cur` towards `cand`: the scalar weight, then
    /// the distance-aware weight on the component towards the nearest neighbour.
    pub fn weighted_step(&self, i: usize, cur: DVec3, cand: DVec3) -> DVec3 {
        let mut step = self.w[i] * (cand - cur);
        // Distance-aware: the component towards the nearest neighbour is damped (motion
        // away is not).
        if let Some((u, wd)) = self.guard.as_ref().and_then(|g| g.toward_at(i)) {
            let a = step.dot(u);
            if a > 0.0 {
                step -= (1.0 - wd) * a * u;
            }
        }
        cur + step
    }

    /// Start minimum distance to the guarded surfaces.
    pub fn min_distance_before(&self) -> Option<f64> {
        self.guard
            .as_ref()
            .and_then(|g| g.stats.min_distance_before)
    }
}

/// Where a single-mesh guard's neighbour faces live.
pub(crate) enum NeighbourSource<'a> {
    Owned(Box<FaceGrid>),
    Shared(&'a NeighbourGrid),
}

/// Largest displacement a vertex may make in the run (mm): the voxel band's largest box
/// reach; without a band 5 mm, or the isotropic bound when smaller.
fn motion_bound(c: &Constraint, band: Option<&Band>, p: &[DVec3]) -> f64 {
    let band = band.map(|b| b.max_motion(p));
    let iso = c.max_displacement_mm;
    match (band, iso) {
        (Some(b), Some(i)) => b.min(i),
        (Some(b), None) => b,
        (None, Some(i)) => i.min(5.0),
        (None, None) => 5.0,
    }
}

impl<'a> Constraint<'a> {
    pub(crate) fn resolve(&self, mesh: &Mesh, adj: &Adjacency, p: &[DVec3]) -> Resolved<'a> {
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
        let band = self.voxel.as_ref().map(|v| Band::new(&v.band, p));
        let motion = motion_bound(self, band.as_ref(), p);
        let mut guard = None;
        let mut neighbour_grid = None;
        if let Some(da) = &self.distance {
            let m = da.margin_mm.max(0.0);
            let cell = (0.5 * (m + motion)).clamp(0.5, 4.0);
            let (src, own) = match da.shared {
                Some((g, label)) => (NeighbourSource::Shared(g), label),
                None => {
                    let mut tris = Vec::new();
                    for n in &da.neighbours {
                        for f in 0..n.num_faces() {
                            tris.push(n.tri(f));
                        }
                    }
                    let labels = vec![1u16; tris.len()];
                    (
                        NeighbourSource::Owned(Box::new(FaceGrid::new(tris, labels, cell))),
                        0,
                    )
                }
            };
            let grid = match &src {
                NeighbourSource::Owned(f) => f,
                NeighbourSource::Shared(n) => &n.grid,
            };
            if grid.len() > 0 {
                let rule = GuardRule::AllOthers {
                    own: vec![own; p.len()],
                };
                let mut g = Guard::build(grid, rule, p, m, motion);
                g.localise(adj, da.rings, None);
                guard = Some(g);
                neighbour_grid = Some(src);
            }
        }
        Resolved {
            w,
            iso: self.max_displacement_mm,
            dir,
            band,
            creases: None,
            motion,
            guard,
            neighbour_grid,
            staircase_share,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::marching_cubes::{marching_cubes, McOptions};

    /// The single-threaded Dijkstra the parallel rounds replaced.
    fn dijkstra(adj: &Adjacency, p: &[DVec3], seeds: &[bool], cutoff: f64) -> Vec<f64> {
        use std::cmp::Reverse;
        use std::collections::BinaryHeap;
        let mut d = vec![f64::INFINITY; p.len()];
        let mut heap = BinaryHeap::new();
        for (i, &s) in seeds.iter().enumerate() {
            if s {
                d[i] = 0.0;
                heap.push(Reverse((0u64, i as u32)));
            }
        }
        while let Some(Reverse((dk, i))) = heap.pop() {
            let (di, i) = (f64::from_bits(dk), i as usize);
            if di > d[i] {
                continue;
            }
            for &j in adj.of(i) {
                let nd = di + (p[j as usize] - p[i]).length();
                if nd < d[j as usize] && nd <= cutoff {
                    d[j as usize] = nd;
                    heap.push(Reverse((nd.to_bits(), j)));
                }
            }
        }
        d
    }

    /// Bit for bit Dijkstra's distances, for sparse and dense seeds and cutoffs from a
    /// fraction of an edge to beyond the whole surface (the vessel tree's many branches
    /// give paths of many lengths to the same vertex).
    #[test]
    fn edge_path_distance_is_dijkstras() {
        let lm = crate::phantom::load("vessel-tree").unwrap().voxelise();
        let label = lm.label_counts()[0].0;
        let m = marching_cubes(&lm.mask_of(label), &McOptions::default());
        let p: Vec<DVec3> = m.positions.iter().map(|q| q.as_dvec3()).collect();
        let adj = Adjacency::new(&m);
        for (every, cutoff) in [(997, 0.1), (997, 3.0), (31, 2.0), (3, 9.0), (20011, 1e9)] {
            let seeds: Vec<bool> = (0..p.len())
                .map(|i| (i * 2654435761) % every == 0)
                .collect();
            let got = edge_path_distance(&adj, &p, &seeds, cutoff);
            let want = dijkstra(&adj, &p, &seeds, cutoff);
            let differ = got
                .iter()
                .zip(&want)
                .filter(|(a, b)| a.to_bits() != b.to_bits())
                .count();
            assert_eq!(differ, 0, "seeds 1 in {every}, cutoff {cutoff}");
            if cutoff >= 1.0 {
                assert!(want.iter().any(|d| d.is_finite() && *d > 0.0));
            }
        }
    }
}
