//! Constraint layer and smoothing (`smooth::*`).
//!
//! # Papers
//!
//! - G. Taubin, "A signal processing approach to fair surface design", SIGGRAPH 1995,
//!   pp. 351–358 (λ/μ smoothing, pass-band `k_PB = 1/λ + 1/μ`).
//! - G. Taubin, T. Zhang, G. Golub, "Optimal surface smoothing as filter design",
//!   ECCV 1996, LNCS 1064, pp. 283–292 (windowed sinc low-pass filter in Chebyshev form).
//! - J. Vollmer, R. Mencl, H. Müller, "Improved Laplacian smoothing of noisy surface
//!   meshes", Computer Graphics Forum 18(3) (Eurographics 1999), pp. 131–138 (HC).
//! - M. Desbrun, M. Meyer, P. Schröder, A. H. Barr, "Implicit fairing of irregular meshes
//!   using diffusion and curvature flow", SIGGRAPH 1999 (cotangent weights).
//! - T. Mönch, S. Adler, B. Preim, "Staircase-aware smoothing of medical surface meshes",
//!   Eurographics Workshop on Visual Computing for Biology and Medicine (VCBM) 2010,
//!   pp. 83–90 — and T. Mönch, M. Neugebauer, B. Preim, "Optimization of vascular
//!   surface models for computational fluid dynamics and rapid prototyping", 2011; the
//!   distance-aware constraint follows T. Mönch, C. Kubisch, K. Lawonn, R. Westermann,
//!   B. Preim, "Visually guided mesh smoothing for medical applications", VCBM 2012 and
//!   Mönch et al.'s context-aware smoothing ("Context-aware mesh smoothing for
//!   biomedical applications", Computers & Graphics 35(4), 2011, pp. 755–767). The
//!   issue names them "Mönch et al. 2010" (distance-aware) and "2011" (staircase-aware).
//!
//! # API (what the integrator calls)
//!
//! ```text
//! pub fn smooth(mesh: &Mesh, opts: &SmoothOptions, constraint: &Constraint) -> (Mesh, SmoothStats)
//! SmoothOptions { method: Method, volume_correction: VolumeCorrection,
//!                 correction_weights: CorrectionWeights, shape_bias: Option<ShapeBias> }
//! Method::{None, Laplace(LaplaceOptions), Taubin(TaubinOptions), Hc(HcOptions),
//!          WindowedSinc(SincOptions)}
//! Constraint { distance: Option<DistanceAware>, staircase: Option<StaircaseAware>,
//!              weights: Option<Vec<f64>>, max_displacement_mm: Option<f64> }
//! DistanceAware { neighbours: Vec<&Mesh>, margin_mm, rings }   // other labels' surfaces
//! StaircaseAware::from_grid(&grid) / StaircaseAware { slice_normal, slice_spacing, .. }
//! VolumeCorrection::{Off, ToOriginal, ToValue(mm³)}
//! ```
//!
//! `SmoothOptions::surgical_planning(spacing)` is the preset the pipeline's default
//! `surgical-planning` uses (see `docs/smooth.md`).
//!
//! # Contract
//!
//! - Units millimetres, frame world LPS, as [`Mesh`]. Everything is computed in `f64` on
//!   the mm positions; no normalisation into a unit cube (the umbrella operator with
//!   uniform weights is scale invariant, so VTK's normalisation only changes rounding;
//!   in mm the filter acts on the true geometry, unlike smoothing in voxel-index space,
//!   which on anisotropic grids weights directions by the voxel aspect).
//! - Connectivity is never changed: same triangles, same vertex count and order, same
//!   attributes (copied). Closed stays closed, manifold stays manifold.
//! - Every vertex `i` moves as `p_i ← p_i + w_i·(S(p)_i − p_i)` per step, with
//!   `w_i ∈ [0, 1]` from the constraint (1 without one), then its displacement from the
//!   ORIGINAL position is clamped to its bound (isotropic and/or along a direction).
//!   For the windowed sinc (a one-shot polynomial filter) the weight and bound are
//!   applied to the filtered result.
//! - Distance-aware: no vertex ends (or passes, at any iteration) closer to a given
//!   neighbour surface than `min(m_i, D⁰ + margin)`, where `m_i` is the smallest
//!   original distance within [`DistanceAware::rings`] mesh rings of it (its own with 0
//!   rings; [`guard`], "Neighbourhood") and `D⁰` the original minimum over the mesh; the
//!   final positions are checked exactly (a vertex that ends too close is moved back by
//!   bisection).
//! - Volume correction (optional) moves all vertices along their area-weighted normals
//!   by one common offset, solved by Newton steps, then re-applies the bounds.
//!
//! # Departures from the papers
//!
//! - Distance-aware: Mönch's weight is a smooth function of the distance; here the weight
//!   is 0 within `margin_mm` of a neighbour, rising linearly to 1 at `2·margin_mm`, and it
//!   damps only the component of a step TOWARDS the vertex's nearest neighbour point
//!   (motion away, and along the neighbour, is free), plus the hard per-iteration distance
//!   guard above. Damping every direction froze the surfaces where they are closest, so
//!   the marching-cubes bulge of half a voxel stayed exactly where the safety margin is
//!   measured (two spheres 2.0 mm apart kept the raw 1.41 mm gap).
//! - Staircase-aware: staircase vertices are detected as in Mönch 2011 (spread of
//!   `o_f = 1 − |n_f·n|` over incident faces); the weight decays linearly with the
//!   Dijkstra edge-path distance to a floor; the displacement along n is bounded by
//!   half the slice spacing (the step height is the slice spacing).
//! - Cotangent weights are clamped to be non-negative and normalised (a convex
//!   combination), so a step never overshoots the one-ring.

pub mod constraint;
pub mod guard;
pub mod hc;
pub mod laplace;
pub mod shape_bias;
pub mod shared;
pub mod taubin;
pub mod volume_correction;
pub mod voxel_band;
pub mod windowed_sinc;

pub use constraint::{Constraint, DistanceAware, NeighbourGrid, StaircaseAware, VoxelConsistency};
pub use guard::GuardStats;
pub use hc::HcOptions;
pub use laplace::{LaplaceOptions, LaplaceWeights};
pub use shape_bias::{ShapeBias, ShapeBiasStats};
pub use taubin::TaubinOptions;
pub use volume_correction::{CorrectionStats, CorrectionWeights, VolumeCorrection};
pub use voxel_band::{RepairStats, VoxelBand};
pub use windowed_sinc::SincOptions;

use crate::mesh::Mesh;
use crate::metrics::enclosed_volume;
use glam::{DVec3, Vec3};

/// Which base smoother runs.
#[derive(Debug, Clone, PartialEq)]
pub enum Method {
    /// No smoothing (the `raw` preset); constraints and volume correction still apply.
    None,
    /// Laplace (umbrella or cotangent).
    Laplace(LaplaceOptions),
    /// Taubin λ/μ.
    Taubin(TaubinOptions),
    /// Laplace + HC correction (Vollmer et al. 1999).
    Hc(HcOptions),
    /// Windowed sinc (Taubin, Zhang & Golub 1996).
    WindowedSinc(SincOptions),
}

impl Method {
    /// Short name (for reports).
    pub fn name(&self) -> &'static str {
        match self {
            Method::None => "none",
            Method::Laplace(_) => "laplace",
            Method::Taubin(_) => "taubin",
            Method::Hc(_) => "hc",
            Method::WindowedSinc(_) => "sinc",
        }
    }
}

/// Options of [`smooth`].
#[derive(Debug, Clone, PartialEq)]
pub struct SmoothOptions {
    /// Base smoother. Default: windowed sinc with its defaults.
    pub method: Method,
    /// Volume correction after smoothing. Default: restore the original volume.
    pub volume_correction: VolumeCorrection,
    /// Where the volume correction moves the surface. Default:
    /// [`CorrectionWeights::Uniform`].
    pub correction_weights: CorrectionWeights,
    /// Shape-bias removal after the windowed sinc filter ([`shape_bias`]); ignored by the
    /// other smoothers and when the staircase-aware constraint is on. Default: off (the
    /// `surgical-planning` preset turns it on).
    pub shape_bias: Option<ShapeBias>,
}

impl Default for SmoothOptions {
    fn default() -> Self {
        SmoothOptions {
            method: Method::WindowedSinc(SincOptions::default()),
            volume_correction: VolumeCorrection::ToOriginal,
            correction_weights: CorrectionWeights::default(),
            shape_bias: None,
        }
    }
}

impl SmoothOptions {
    /// The smoothing of the `surgical-planning` preset: windowed sinc with pass band
    /// 0.001 and 30 terms (stronger than Slicer's 0.01 / 20, which leaves the thick-slice
    /// terraces) with its shape bias taken out ([`shape_bias`]), then volume correction
    /// to `volume_target` (mm³; pass the label's voxel count × voxel volume, the
    /// unbiased estimate for a binary mask) or, without
    /// one, to the input mesh's volume. Combine with [`StaircaseAware`] on anisotropic
    /// grids and [`DistanceAware`] in multi-label cases.
    pub fn surgical_planning(volume_target: Option<f64>) -> Self {
        SmoothOptions {
            method: Method::WindowedSinc(SincOptions {
                pass_band: 0.001,
                iterations: 30,
            }),
            volume_correction: match volume_target {
                Some(v) => VolumeCorrection::ToValue(v),
                None => VolumeCorrection::ToOriginal,
            },
            correction_weights: CorrectionWeights::default(),
            shape_bias: Some(ShapeBias::default()),
        }
    }
}

/// What a smoothing run measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct SmoothStats {
    /// Method name.
    pub method: String,
    /// Iterations run (Chebyshev terms for the sinc filter).
    pub iterations: usize,
    /// Largest vertex displacement from the original position, mm.
    pub max_displacement_mm: f64,
    /// Mean vertex displacement, mm.
    pub mean_displacement_mm: f64,
    /// Enclosed volume before, mm³.
    pub volume_before: f64,
    /// Enclosed volume after, mm³.
    pub volume_after: f64,
    /// Distance-aware: minimum vertex distance to the neighbours before, mm.
    pub min_distance_before: Option<f64>,
    /// Distance-aware: minimum vertex distance to the neighbours after, mm.
    pub min_distance_after: Option<f64>,
    /// Distance-aware: number of vertex moves shortened by the distance guard.
    pub guard_clamps: usize,
    /// Distance-aware: what the guard did (`None` when off).
    pub guard: Option<GuardStats>,
    /// Staircase-aware: fraction of vertices detected on staircases.
    pub staircase_share: Option<f64>,
    /// Number of vertices whose displacement hit their bound at the end.
    pub bounded_vertices: usize,
    /// What the shape-bias removal did (when it ran).
    pub shape_bias: Option<ShapeBiasStats>,
    /// What the volume correction did (when on).
    pub volume_correction: Option<CorrectionStats>,
    /// Voxel consistency: what the repair did (when on with a mask).
    pub voxel_repair: Option<RepairStats>,
}

/// One-ring adjacency in CSR form (sorted neighbours per vertex).
#[derive(Debug, Clone)]
pub struct Adjacency {
    /// `offsets[i]..offsets[i+1]` indexes `neighbours` for vertex i.
    pub offsets: Vec<usize>,
    /// Neighbour vertex indices.
    pub neighbours: Vec<u32>,
}

impl Adjacency {
    /// Builds the one-ring of every vertex from the triangles (counting sort into one
    /// buffer, then sort and dedup per vertex; no per-vertex allocation).
    pub fn new(mesh: &Mesh) -> Self {
        let n = mesh.num_vertices();
        let mut start = vec![0usize; n + 1];
        for t in &mesh.triangles {
            for &v in t {
                start[v as usize + 1] += 2;
            }
        }
        for i in 0..n {
            start[i + 1] += start[i];
        }
        let mut fill = start.clone();
        let mut raw = vec![0u32; start[n]];
        for t in &mesh.triangles {
            for e in 0..3 {
                let (a, b) = (t[e], t[(e + 1) % 3]);
                raw[fill[a as usize]] = b;
                fill[a as usize] += 1;
                raw[fill[b as usize]] = a;
                fill[b as usize] += 1;
            }
        }
        let mut offsets = Vec::with_capacity(n + 1);
        offsets.push(0);
        let mut w = 0usize;
        for i in 0..n {
            let seg = &mut raw[start[i]..start[i + 1]];
            seg.sort_unstable();
            let mut last = None;
            for k in start[i]..start[i + 1] {
                let v = raw[k];
                if last != Some(v) {
                    raw[w] = v;
                    w += 1;
                    last = Some(v);
                }
            }
            offsets.push(w);
        }
        raw.truncate(w);
        Adjacency {
            offsets,
            neighbours: raw,
        }
    }

    /// Neighbours of vertex `i`.
    pub fn of(&self, i: usize) -> &[u32] {
        &self.neighbours[self.offsets[i]..self.offsets[i + 1]]
    }

    /// Position of `j` in `i`'s neighbour list.
    pub fn slot(&self, i: usize, j: u32) -> Option<usize> {
        self.of(i)
            .binary_search(&j)
            .ok()
            .map(|s| s + self.offsets[i])
    }
}

/// Positions in f64.
pub fn positions_f64(mesh: &Mesh) -> Vec<DVec3> {
    mesh.positions.iter().map(|p| p.as_dvec3()).collect()
}

/// Unit normal of triangle `t` at positions `p` (zero when degenerate).
pub fn face_normal(t: &[u32; 3], p: &[DVec3]) -> DVec3 {
    let [a, b, c] = t.map(|v| p[v as usize]);
    (b - a).cross(c - a).normalize_or_zero()
}

/// Unit face normals (zero for degenerate faces).
pub fn face_normals(tris: &[[u32; 3]], p: &[DVec3]) -> Vec<DVec3> {
    use rayon::prelude::*;
    tris.par_iter()
        .with_min_len(4096)
        .map(|t| face_normal(t, p))
        .collect()
}

/// Area-weighted unit vertex normals.
pub fn vertex_normals(tris: &[[u32; 3]], p: &[DVec3]) -> Vec<DVec3> {
    let mut n = vec![DVec3::ZERO; p.len()];
    for t in tris {
        let [a, b, c] = t.map(|v| p[v as usize]);
        let fnrm = (b - a).cross(c - a);
        for &v in t {
            n[v as usize] += fnrm;
        }
    }
    n.iter_mut().for_each(|v| *v = v.normalize_or_zero());
    n
}

/// Enclosed volume of positions `p` with triangles `tris` (signed tetrahedra), mm³.
pub fn volume_of(tris: &[[u32; 3]], p: &[DVec3]) -> f64 {
    tris.iter()
        .map(|t| {
            let [a, b, c] = t.map(|v| p[v as usize]);
            a.dot(b.cross(c))
        })
        .sum::<f64>()
        / 6.0
}

/// Faces whose normal points against the mean normal of their edge-adjacent faces
/// (dot < 0): "inverted with respect to the neighbourhood". Used by the tests; 0 on a
/// well-formed closed surface.
pub fn inverted_faces(mesh: &Mesh) -> usize {
    let p = positions_f64(mesh);
    let fnrm = face_normals(&mesh.triangles, &p);
    let em = crate::mesh::EdgeMap::new(mesh);
    let mut acc = vec![DVec3::ZERO; mesh.num_faces()];
    for faces in em.edges.values() {
        for &(f, _) in faces {
            for &(g, _) in faces {
                if f != g {
                    acc[f as usize] += fnrm[g as usize];
                }
            }
        }
    }
    fnrm.iter()
        .zip(&acc)
        .filter(|(n, a)| n.dot(**a) < 0.0)
        .count()
}

/// Faces whose normal after smoothing points against their normal before (dot < 0).
pub fn flipped_faces(before: &Mesh, after: &Mesh) -> usize {
    let a = face_normals(&before.triangles, &positions_f64(before));
    let b = face_normals(&after.triangles, &positions_f64(after));
    a.iter().zip(&b).filter(|(x, y)| x.dot(**y) < 0.0).count()
}

/// The per-run state every smoother works on: original positions, resolved weights and
/// bounds, the distance guard.
pub(crate) struct Ctx<'a> {
    pub tris: &'a [[u32; 3]],
    pub adj: Adjacency,
    /// The positions before smoothing (borrowed: the caller keeps them for its own
    /// statistics, and one f64 copy of a 13 M-vertex complex is 300 MB).
    pub orig: &'a [DVec3],
    pub res: constraint::Resolved<'a>,
}

impl Ctx<'_> {
    /// Blends a smoothing step `cand` into `cur` with the weights, bounds it, and guards
    /// distances.
    pub fn apply(&mut self, cur: &mut [DVec3], cand: &[DVec3]) {
        for i in 0..cur.len() {
            if self.res.w[i] <= 0.0 {
                continue;
            }
            let target = self.res.weighted_step(i, cur[i], cand[i]);
            let b = self.res.bound(i, self.orig[i], target);
            let prev = cur[i];
            cur[i] = self.res.guard(i, self.orig[i], prev, b);
        }
    }
}

/// Smooths `mesh` with `opts.method` under `constraint`; returns the new mesh
/// (same connectivity and attributes) and what was measured.
pub fn smooth(mesh: &Mesh, opts: &SmoothOptions, constraint: &Constraint) -> (Mesh, SmoothStats) {
    let orig = positions_f64(mesh);
    let volume_before = enclosed_volume(mesh);
    let adj = Adjacency::new(mesh);
    let res = constraint.resolve(mesh, &adj, &orig);
    let mut ctx = Ctx {
        tris: &mesh.triangles,
        adj,
        orig: &orig,
        res,
    };
    let mut p = orig.clone();
    // Off on thick-slice grids: there the removed terraces are the low frequencies.
    let bias = opts
        .shape_bias
        .as_ref()
        .filter(|_| constraint.staircase.is_none());
    let mut shape_bias = None;
    let iterations = match &opts.method {
        Method::None => 0,
        Method::Laplace(o) => laplace::run(&mut ctx, &mut p, o),
        Method::Taubin(o) => taubin::run(&mut ctx, &mut p, o),
        Method::Hc(o) => hc::run(&mut ctx, &mut p, o),
        Method::WindowedSinc(o) => {
            let (n, st) = windowed_sinc::run(&mut ctx, &mut p, o, bias);
            shape_bias = st;
            n
        }
    };
    let target = match opts.volume_correction {
        VolumeCorrection::Off => None,
        VolumeCorrection::ToOriginal => Some(volume_before),
        VolumeCorrection::ToValue(v) => Some(v),
    };
    let mut volume_correction =
        target.map(|v| volume_correction::correct(&mut ctx, &mut p, v, opts.correction_weights));
    let mut voxel_repair = repair_voxels(&mut ctx, constraint, &mesh.triangles, &mut p);
    // The repair's pushes move the volume off its target (−0.16 % on two-spheres' larger
    // ball): correct once more inside the band, then repair what that moved.
    if let (Some(v), Some(first)) = (target, voxel_repair) {
        if first.pushed + first.tightened + first.pinned > 0 {
            let again = volume_correction::correct(&mut ctx, &mut p, v, opts.correction_weights);
            volume_correction = volume_correction.map(|c| CorrectionStats {
                after_mm3: again.after_mm3,
                max_shift_mm: c.max_shift_mm.max(again.max_shift_mm),
                ..c
            });
            voxel_repair = repair_voxels(&mut ctx, constraint, &mesh.triangles, &mut p)
                .map(|second| first.then(second));
        }
    }
    ctx.res.verify(&orig, &mut p);
    let guard = ctx.res.guard_stats();
    let mut out = mesh.clone();
    out.positions = p
        .iter()
        .map(|q| Vec3::new(q.x as f32, q.y as f32, q.z as f32))
        .collect();
    let disp: Vec<f64> = out
        .positions
        .iter()
        .zip(&orig)
        .map(|(q, o)| (q.as_dvec3() - *o).length())
        .collect();
    let n = disp.len().max(1) as f64;
    let after = positions_f64(&out);
    let stats = SmoothStats {
        method: opts.method.name().to_string(),
        iterations,
        max_displacement_mm: disp.iter().cloned().fold(0.0, f64::max),
        mean_displacement_mm: disp.iter().sum::<f64>() / n,
        volume_before,
        volume_after: enclosed_volume(&out),
        min_distance_before: ctx.res.min_distance_before(),
        min_distance_after: guard.and_then(|g| g.min_distance_after),
        guard_clamps: guard.map_or(0, |g| g.clamps),
        guard,
        staircase_share: ctx.res.staircase_share,
        bounded_vertices: (0..after.len())
            .filter(|&i| ctx.res.at_bound(i, orig[i], after[i]))
            .count(),
        shape_bias,
        volume_correction,
        voxel_repair,
    };
    (out, stats)
}

/// The voxel-consistency repair of a single surface (when the constraint asks for it).
fn repair_voxels(
    ctx: &mut Ctx,
    constraint: &Constraint,
    tris: &[[u32; 3]],
    p: &mut [DVec3],
) -> Option<RepairStats> {
    let v = constraint.voxel.as_ref().filter(|v| v.repair)?;
    let mut band = ctx.res.band.take()?;
    let grid = &v.band.grid;
    let surfaces = [voxel_band::CheckedSurface::new(
        std::borrow::Cow::Borrowed(tris),
        &voxel_band::to_index(grid, ctx.orig),
        grid.dims,
    )];
    let orig = ctx.orig;
    let res = &mut ctx.res;
    let st = voxel_band::repair(&mut band, grid, &surfaces, orig, p, |i, prev, cand| {
        res.guard_quiet(i, orig[i], prev, cand)
    });
    ctx.res.band = Some(band);
    Some(st)
}
