//! Smoothing a multi-label complex whose touching labels share their interfaces.
//!
//! The input is the face soup of a [`crate::shared_surface::SharedSurface`]: every
//! interface face once, with the two labels it separates (`[inside, outside]`, the face
//! counter-clockwise seen from `outside`, 0 = background). Each vertex is moved ONCE for
//! every label that holds it, so touching labels stay gap- and overlap-free by
//! construction, and every label's surface keeps its connectivity (closed and 2-manifold
//! stays so).
//!
//! # Method
//!
//! - The base smoothers of [`crate::smooth`] run unchanged on the complex, with one
//!   change of the one-ring (as VTK's windowed sinc treats non-manifold edges as feature
//!   edges): a vertex on a *junction edge* (an edge held by more than two faces, where
//!   three or more labels meet) is smoothed only along the junction line, with its
//!   junction-edge neighbours; a vertex where the junction lines branch or end (not
//!   exactly two junction neighbours) is fixed.
//! - Staircase-aware weights and bounds are resolved on the whole complex (`o_f` does not
//!   depend on a face's orientation).
//! - Distance-aware: the clinical distances are between labels that do NOT touch (a
//!   tumour and a vessel that both lie in the liver); touching labels share their
//!   interface and have distance 0 by construction. A vertex holding the labels `L(i)` is
//!   guarded against the surfaces of every label `c ∉ L(i)` that does not touch some
//!   non-background label of `L(i)`; the weight of motion towards the nearest such
//!   surface falls to 0 within the margin and the guard of [`crate::smooth`] re-checks
//!   every move.
//! - Volume correction, per label: label `l` gets an offset `t_l` (background `t_0 = 0`);
//!   a non-junction vertex on the interface `(a, b)` moves by `(t_a − t_b)·n_i` along its
//!   area normal pointing from `a` into `b`. The volumes are linear in `t` to first order
//!   with the (symmetric, interface-area) Jacobian `∂V_a/∂t_a = area(a)`,
//!   `∂V_a/∂t_b = −area(a|b)`, solved by up to four Newton steps, each a sparse
//!   conjugate-gradient solve (one unknown per label, one entry per touching pair).
//!   Junction vertices are not moved by it. Bounds and the distance guard are re-applied.

use super::constraint::{Constraint, StaircaseAware};
use super::guard::{FaceGrid, GridSource, Guard, GuardRule, VertexLabels};
use super::{hc, laplace, taubin, windowed_sinc, Adjacency, Ctx, Method};
use crate::mesh::Mesh;
use glam::{DVec3, Vec3};
use rayon::prelude::*;
use std::collections::{BTreeMap, BTreeSet};

/// What constrains a smoothing run on a complex. `Default` is unconstrained.
#[derive(Debug, Clone)]
pub struct SharedConstraint {
    /// Distance-aware safety margin, mm (see the module docs); `None` = off.
    pub distance_margin_mm: Option<f64>,
    /// Distance-aware: rings of the neighbourhood whose closest start distance a vertex
    /// may come to ([`super::DistanceAware::rings`]). Default
    /// [`super::guard::NEIGHBOURHOOD_RINGS`].
    pub distance_rings: usize,
    /// Staircase-aware constraint.
    pub staircase: Option<StaircaseAware>,
    /// Extra per-vertex weights in [0, 1] (multiplied in).
    pub weights: Option<Vec<f64>>,
    /// Voxel-consistency constraint (every label's surface checked and repaired).
    pub voxel: Option<super::VoxelConsistency>,
    /// Where the per-label volume correction moves the interfaces.
    pub correction_weights: super::CorrectionWeights,
}

impl Default for SharedConstraint {
    fn default() -> Self {
        SharedConstraint {
            distance_margin_mm: None,
            distance_rings: super::guard::NEIGHBOURHOOD_RINGS,
            staircase: None,
            weights: None,
            voxel: None,
            correction_weights: Default::default(),
        }
    }
}

/// Per-label volume correction of [`smooth_complex`].
#[derive(Debug, Clone, PartialEq, Default)]
pub enum LabelVolumes {
    /// None.
    Off,
    /// Restore every label's volume before smoothing.
    #[default]
    ToOriginal,
    /// Bring each listed label to this volume (mm³); unlisted labels keep theirs.
    ToValues(Vec<(u16, f64)>),
}

/// One label's measurements.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LabelSmoothStats {
    /// The label.
    pub label: u16,
    /// Enclosed volume before, mm³.
    pub volume_before: f64,
    /// Enclosed volume after, mm³.
    pub volume_after: f64,
    /// Distance-aware: minimum distance from this label's surface to the labels it does
    /// not touch, before / after, mm (`None` when off or there is no such label).
    pub min_distance_before: Option<f64>,
    /// See `min_distance_before`.
    pub min_distance_after: Option<f64>,
}

/// What a run on a complex measured.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct ComplexSmoothStats {
    /// Method name.
    pub method: String,
    /// Iterations run.
    pub iterations: usize,
    /// Largest displacement, mm.
    pub max_displacement_mm: f64,
    /// Mean displacement, mm.
    pub mean_displacement_mm: f64,
    /// Vertices on junction lines (smoothed along the line only).
    pub junction_vertices: usize,
    /// Vertices where junction lines branch or end (fixed).
    pub fixed_vertices: usize,
    /// Moves shortened by the distance guard.
    pub guard_clamps: usize,
    /// What the distance guard did (`None` when off).
    pub guard: Option<super::GuardStats>,
    /// Staircase-aware: fraction of vertices on staircases.
    pub staircase_share: Option<f64>,
    /// Vertices whose displacement sits at one of its bounds at the end.
    pub bounded_vertices: usize,
    /// Voxel consistency: what the repair did (over every label's surface).
    pub voxel_repair: Option<super::RepairStats>,
    /// Per label.
    pub labels: Vec<LabelSmoothStats>,
}

/// Signed volume of every label from the complex (face `[inside, outside]` adds its
/// signed tetrahedron to `inside` and subtracts it from `outside`), about `centre`.
pub fn label_volumes(
    tris: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    p: &[DVec3],
    centre: DVec3,
) -> BTreeMap<u16, f64> {
    // Chunks of a fixed size in parallel, each summing its faces' signed tetrahedra per
    // label in face order (a chunk holds a few patches: a short list, searched from its
    // last entry), the chunks' sums then added per label in chunk order: the same sums
    // for any number of threads, no per-face buffer (atlas-large, 23 M faces: 0.27 s a
    // call with a serial pass over a 184 MB buffer of terms, ten calls a run).
    const CHUNK: usize = 1 << 16;
    let partial: Vec<Vec<(u16, f64)>> = tris
        .par_chunks(CHUNK)
        .zip(face_labels.par_chunks(CHUNK))
        .map(|(ts, fls)| {
            let mut sums: Vec<(u16, f64)> = Vec::new();
            let mut add = |l: u16, x: f64| match sums.iter_mut().rev().find(|(m, _)| *m == l) {
                Some(e) => e.1 += x,
                None => sums.push((l, x)),
            };
            for (t, l) in ts.iter().zip(fls) {
                let [a, b, c] = t.map(|i| p[i as usize] - centre);
                let s = a.dot(b.cross(c)) / 6.0;
                if l[0] != 0 {
                    add(l[0], s);
                }
                if l[1] != 0 {
                    add(l[1], -s);
                }
            }
            sums
        })
        .collect();
    let mut sum = vec![0.0f64; 1 << 16];
    let mut seen = vec![false; 1 << 16];
    for (l, x) in partial.into_iter().flatten() {
        sum[l as usize] += x;
        seen[l as usize] = true;
    }
    (1..1usize << 16)
        .filter(|&l| seen[l])
        .map(|l| (l as u16, sum[l]))
        .collect()
}

/// The complex's one-ring with junction vertices restricted to their junction lines;
/// returns it with the junction flags and the fixed flags.
///
/// A junction edge is one held by 3+ faces; a vertex's faces list neighbour `b` once per
/// face holding the edge to `b`, so the vertex → faces table alone gives both the one-ring
/// (the distinct neighbours) and the junction lines (neighbours listed 3+ times), the
/// vertices in parallel blocks: no sort of every edge key, no list per vertex, no copy of
/// the triangles (atlas-large, 23 M faces: 2.3 s with a sort of the 69 M edge keys and a
/// list per vertex; with the voxel band's boxes in parallel, the `setup` phase went from
/// 4.3 to 3.2 s).
fn complex_adjacency(n: usize, tris: &[[u32; 3]]) -> (Adjacency, Vec<bool>, Vec<bool>) {
    let (at, faces) = crate::metrics::vertex_face_table(n, tris);
    // Blocks of vertices in parallel, joined in vertex order.
    const BLOCK: usize = 4096;
    /// A block's one-rings (concatenated), their lengths, junction and fixed flags.
    struct RingBlock {
        out: Vec<u32>,
        lens: Vec<u32>,
        junction: Vec<bool>,
        fixed: Vec<bool>,
    }
    let blocks: Vec<RingBlock> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|k| {
            let (v0, v1) = (k * BLOCK, ((k + 1) * BLOCK).min(n));
            let mut out = Vec::with_capacity((at[v1] - at[v0]) as usize);
            let mut lens = Vec::with_capacity(v1 - v0);
            let mut junction = Vec::with_capacity(v1 - v0);
            let mut fixed = Vec::with_capacity(v1 - v0);
            let (mut ring, mut line): (Vec<u32>, Vec<u32>) = (Vec::new(), Vec::new());
            for v in v0..v1 {
                ring.clear();
                for &f in &faces[at[v] as usize..at[v + 1] as usize] {
                    ring.extend(
                        tris[f as usize]
                            .iter()
                            .copied()
                            .filter(|&w| w as usize != v),
                    );
                }
                ring.sort_unstable();
                let from = out.len();
                line.clear();
                for run in ring.chunk_by(|a, b| a == b) {
                    out.push(run[0]);
                    if run.len() > 2 {
                        line.push(run[0]);
                    }
                }
                let j = !line.is_empty();
                let f = j && line.len() != 2;
                if f {
                    // No neighbours: the Laplacian is zero.
                    out.truncate(from);
                } else if j {
                    out.truncate(from);
                    out.extend_from_slice(&line);
                }
                lens.push((out.len() - from) as u32);
                junction.push(j);
                fixed.push(f);
            }
            RingBlock {
                out,
                lens,
                junction,
                fixed,
            }
        })
        .collect();
    drop(faces);
    let total: usize = blocks.iter().map(|b| b.out.len()).sum();
    let mut offsets = Vec::with_capacity(n + 1);
    let mut neighbours = Vec::with_capacity(total);
    let mut junction = Vec::with_capacity(n);
    let mut fixed = Vec::with_capacity(n);
    offsets.push(0);
    for b in blocks {
        for l in b.lens {
            offsets.push(offsets.last().copied().unwrap_or(0) + l as usize);
        }
        neighbours.extend_from_slice(&b.out);
        junction.extend_from_slice(&b.junction);
        fixed.extend_from_slice(&b.fixed);
    }
    (
        Adjacency {
            offsets,
            neighbours,
        },
        junction,
        fixed,
    )
}

/// Sorted label set of every vertex (labels of its incident faces, background included).
/// A vertex → faces table by counting sort, then each vertex's set gathered from its
/// faces into one CSR array: no allocation per vertex (a vector per vertex took 0.2 s
/// on the 1.7 M vertices of atlas-like for each of the run's calls: the guard's, the
/// statistics' and, without a guard run, the protected set's).
fn vertex_label_sets(n: usize, tris: &[[u32; 3]], face_labels: &[[u16; 2]]) -> VertexLabels {
    let (at, faces) = crate::metrics::vertex_face_table(n, tris);
    // Blocks of vertices in parallel, each a CSR of its own, then joined in vertex order
    // (the same table as one sequential pass).
    const BLOCK: usize = 1 << 16;
    let blocks: Vec<(Vec<u32>, Vec<u16>)> = (0..n.div_ceil(BLOCK))
        .into_par_iter()
        .map(|b| {
            let vs = b * BLOCK..((b + 1) * BLOCK).min(n);
            let mut ends = Vec::with_capacity(vs.len());
            let mut labels: Vec<u16> = Vec::with_capacity(vs.len() * 3);
            for v in vs {
                let from = labels.len();
                for &f in &faces[at[v] as usize..at[v + 1] as usize] {
                    for &l in &face_labels[f as usize] {
                        if !labels[from..].contains(&l) {
                            labels.push(l);
                        }
                    }
                }
                labels[from..].sort_unstable();
                ends.push(labels.len() as u32);
            }
            (ends, labels)
        })
        .collect();
    drop((at, faces));
    let total: usize = blocks.iter().map(|(_, l)| l.len()).sum();
    let mut start = Vec::with_capacity(n + 1);
    let mut labels: Vec<u16> = Vec::with_capacity(total);
    start.push(0u32);
    for (ends, ls) in blocks {
        let base = labels.len() as u32;
        start.extend(ends.iter().map(|&e| base + e));
        labels.extend_from_slice(&ls);
    }
    VertexLabels::from_csr(start, labels)
}

/// Solves the symmetric positive definite system `A x = b` with `A = diag + Σ off`
/// (`entries` = `(r, c, value)` with `r < c`, mirrored, sorted by `(r, c)` so the products
/// are summed in a fixed order) by conjugate gradients with a Jacobi preconditioner: the
/// label-adjacency Jacobian of the volume correction is sparse (a label touches a few
/// others), so a case with thousands of labels costs what its interfaces cost. `None`
/// when it does not converge.
fn solve_sparse(diag: &[f64], entries: &[(usize, usize, f64)], b: &[f64]) -> Option<Vec<f64>> {
    let n = b.len();
    let mul = |x: &[f64]| -> Vec<f64> {
        let mut y: Vec<f64> = diag.iter().zip(x).map(|(d, v)| d * v).collect();
        for &(r, c, v) in entries {
            y[r] += v * x[c];
            y[c] += v * x[r];
        }
        y
    };
    let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
    let pre: Vec<f64> = diag
        .iter()
        .map(|&d| if d > 0.0 { 1.0 / d } else { 1.0 })
        .collect();
    let mut x = vec![0.0; n];
    let mut r = b.to_vec();
    let bn = dot(b, b).sqrt();
    if bn == 0.0 {
        return Some(x);
    }
    let mut z: Vec<f64> = r.iter().zip(&pre).map(|(a, p)| a * p).collect();
    let mut d = z.clone();
    let mut rz = dot(&r, &z);
    for _ in 0..(4 * n + 100) {
        let ad = mul(&d);
        let dad = dot(&d, &ad);
        if dad <= 0.0 || !dad.is_finite() {
            return None;
        }
        let alpha = rz / dad;
        for i in 0..n {
            x[i] += alpha * d[i];
            r[i] -= alpha * ad[i];
        }
        if dot(&r, &r).sqrt() <= 1e-12 * bn {
            return Some(x);
        }
        z = r.iter().zip(&pre).map(|(a, p)| a * p).collect();
        let rz2 = dot(&r, &z);
        let beta = rz2 / rz;
        rz = rz2;
        for i in 0..n {
            d[i] = z[i] + beta * d[i];
        }
    }
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Per-label volume correction (module docs).
fn correct_volumes(
    ctx: &mut Ctx,
    p: &mut [DVec3],
    face_labels: &[[u16; 2]],
    junction: &[bool],
    targets: &BTreeMap<u16, f64>,
    centre: DVec3,
    weights: super::CorrectionWeights,
) {
    let labels: Vec<u16> = targets.keys().copied().collect();
    let k = labels.len();
    if k == 0 {
        return;
    }
    // Label → unknown (u32::MAX: no target, e.g. the background).
    let mut slot = vec![u32::MAX; 1 << 16];
    for (i, &l) in labels.iter().enumerate() {
        slot[l as usize] = i as u32;
    }
    // Per vertex the interface pair (lower label, higher label) of its last face: fixed by
    // the topology, so its unknowns and its Jacobian entry are looked up once.
    let mut pair = vec![[0u16; 2]; p.len()];
    for (t, fl) in ctx.tris.iter().zip(face_labels) {
        for &v in t {
            pair[v as usize] = [fl[0].min(fl[1]), fl[0].max(fl[1])];
        }
    }
    // The unknowns of each vertex's pair (u32::MAX: none), 8 bytes a vertex.
    let ends: Vec<[u32; 2]> = pair
        .par_iter()
        .with_min_len(4096)
        .map(|&[lo, hi]| [slot[lo as usize], slot[hi as usize]])
        .collect();
    drop(pair);
    let unknowns = |e: [u32; 2]| e.map(|s| (s != u32::MAX).then_some(s as usize));
    // The off-diagonal entries (l, h), l < h, of the vertices with both ends unknown, in
    // (l, h) order; `entry[i]` indexes them.
    let mut keys: Vec<(usize, usize)> = ends
        .iter()
        .filter_map(|&e| {
            let [l, h] = unknowns(e);
            Some((l?, h?))
        })
        .map(|(l, h)| (l.min(h), l.max(h)))
        .collect();
    keys.sort_unstable();
    keys.dedup();
    let entry: Vec<u32> = ends
        .par_iter()
        .with_min_len(4096)
        .map(|&e| match unknowns(e) {
            [Some(l), Some(h)] => keys.partition_point(|&x| x < (l.min(h), l.max(h))) as u32,
            _ => u32::MAX,
        })
        .collect();
    // Area normal per vertex, from the lower label into the higher one: the faces' terms
    // in parallel, summed per vertex in face order (a sequential pass's sums). Into
    // buffers allocated once for every iteration: fresh ones per call were page faults,
    // most of this function's time on atlas-large (8.7 M faces: 210 MB of terms).
    let mut term = vec![DVec3::ZERO; ctx.tris.len()];
    let mut nrm = vec![DVec3::ZERO; p.len()];
    let tris = ctx.tris;
    let area_normals = |p: &[DVec3], term: &mut [DVec3], nrm: &mut [DVec3]| {
        term.par_iter_mut()
            .zip(tris)
            .zip(face_labels)
            .with_min_len(4096)
            .for_each(|((d, t), fl)| {
                let [a, b, c] = t.map(|v| p[v as usize]);
                let cr = (b - a).cross(c - a);
                let area = 0.5 * cr.length();
                // Face normal points from inside (fl[0]) to outside (fl[1]).
                let sgn = if fl[0] <= fl[1] { 1.0 } else { -1.0 };
                *d = (sgn * area / 3.0) * cr.normalize_or_zero();
            });
        nrm.par_iter_mut()
            .with_min_len(4096)
            .for_each(|x| *x = DVec3::ZERO);
        for (t, d) in tris.iter().zip(term.iter()) {
            for &v in t {
                nrm[v as usize] += *d;
            }
        }
    };
    // Displacement weights: how far smoothing moved each vertex across its interface.
    let w: Vec<f64> = match weights {
        super::CorrectionWeights::Uniform => vec![1.0; p.len()],
        super::CorrectionWeights::Displacement => {
            area_normals(p, &mut term, &mut nrm);
            let d: Vec<f64> = (0..p.len())
                .map(|i| (p[i] - ctx.orig[i]).dot(nrm[i].normalize_or_zero()))
                .collect();
            let mut w: Vec<f64> = super::volume_correction::low_pass(&ctx.adj, d)
                .into_iter()
                .map(f64::abs)
                .collect();
            let mean = w.iter().sum::<f64>() / w.len().max(1) as f64;
            let floor = if mean > 0.0 { 0.05 * mean } else { 1.0 };
            w.iter_mut().for_each(|x| *x += floor);
            w
        }
    };
    let mut moves = vec![DVec3::ZERO; p.len()];
    // Vertices the correction never moves: junctions and the ones without weight.
    let skip: Vec<bool> = (0..p.len())
        .map(|i| junction[i] || ctx.res.w[i] <= 0.0)
        .collect();
    for _ in 0..4 {
        let vols = label_volumes(ctx.tris, face_labels, p, centre);
        let rhs: Vec<f64> = labels
            .iter()
            .map(|l| targets[l] - vols.get(l).copied().unwrap_or(0.0))
            .collect();
        let worst = labels
            .iter()
            .zip(&rhs)
            .map(|(l, r)| (r / targets[l].abs().max(1e-12)).abs())
            .fold(0.0, f64::max);
        if worst < 1e-7 {
            break;
        }
        area_normals(p, &mut term, &mut nrm);
        let mut diag = vec![0.0; k];
        let mut off = vec![0.0; keys.len()];
        let mut used = vec![false; keys.len()];
        for i in 0..p.len() {
            if junction[i] {
                continue;
            }
            let a = nrm[i].length() * w[i];
            let [sl, sh] = unknowns(ends[i]);
            if let Some(h) = sh {
                diag[h] += a;
            }
            if let Some(l) = sl {
                diag[l] += a;
            }
            if let Some(&e) = entry.get(i).filter(|&&e| e != u32::MAX) {
                off[e as usize] -= a;
                used[e as usize] = true;
            }
        }
        let entries: Vec<(usize, usize, f64)> = keys
            .iter()
            .zip(&off)
            .zip(&used)
            .filter(|(_, &u)| u)
            .map(|((&(r, c), &v), _)| (r, c, v))
            .collect();
        let trace: f64 = diag.iter().sum();
        for d in &mut diag {
            *d += 1e-9 * trace.max(1e-300);
        }
        let Some(t) = solve_sparse(&diag, &entries, &rhs) else {
            break;
        };
        // The bounded moves in parallel (into `moves`, allocated once), then the guard's
        // projections in vertex order (it counts its clamps).
        let moves_of = |i: usize, res: &crate::smooth::constraint::Resolved| {
            let [sl, sh] = unknowns(ends[i]);
            let tl = sl.map_or(0.0, |s| t[s]);
            let th = sh.map_or(0.0, |s| t[s]);
            let n = nrm[i].normalize_or_zero();
            // Growing `hi` (t_hi > 0) pushes the interface towards `lo`, i.e. along −n.
            let cand = p[i] + ((tl - th) * w[i]) * n;
            res.bound(i, ctx.orig[i], cand)
        };
        {
            let res = &ctx.res;
            moves
                .par_iter_mut()
                .enumerate()
                .with_min_len(4096)
                .filter(|(i, _)| !skip[*i])
                .for_each(|(i, m)| *m = moves_of(i, res));
        }
        for i in 0..p.len() {
            if skip[i] {
                continue;
            }
            let prev = p[i];
            p[i] = ctx.res.guard(i, ctx.orig[i], prev, moves[i]);
        }
    }
}

/// Every label's closed surface in the complex, wound outwards for it (the faces where
/// it is `outside` reversed), in face order, with its reference classification at the
/// extracted positions `orig`: the surfaces the voxel repair checks. One pass over the
/// faces sorts them into the labels' lists ([`crate::shared_surface::faces_by_label`]);
/// the labels' crossings are found in parallel.
fn checked_surfaces(
    labels: &[u16],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    grid: &crate::volume::Grid,
    orig: &[DVec3],
) -> Vec<super::voxel_band::CheckedSurface<'static>> {
    let faces = crate::shared_surface::faces_by_label(face_labels, labels);
    let tris: Vec<Vec<[u32; 3]>> = labels
        .par_iter()
        .zip(faces)
        .map(|(&l, fs)| {
            fs.iter()
                .map(|&f| {
                    let t = triangles[f as usize];
                    if face_labels[f as usize][0] == l {
                        t
                    } else {
                        [t[0], t[2], t[1]]
                    }
                })
                .collect()
        })
        .collect();
    let orig_index = super::voxel_band::to_index(grid, orig);
    tris.into_par_iter()
        .map(|t| {
            super::voxel_band::CheckedSurface::new(
                std::borrow::Cow::Owned(t),
                &orig_index,
                grid.dims,
            )
        })
        .collect()
}

/// The complex's faces that face the background (`[l, 0]`), tagged with `l`: the guarded
/// surfaces of the module docs (the distance between two structures across a gap is
/// attained on their background faces). Found once per run; [`BackgroundFaces::grid`]
/// puts them, at any positions, in a [`FaceGrid`].
struct BackgroundFaces {
    /// Face indices in the complex, in face order (the guard's face ids).
    faces: Vec<u32>,
    /// `l` of each.
    labels: Vec<u16>,
}

impl BackgroundFaces {
    fn new(face_labels: &[[u16; 2]]) -> Self {
        // The indices first (4 bytes a face, not the 72 of its corners), then indexed
        // gathers: the verification builds a grid of the same faces up to 4 times
        // (atlas-large, 9.8 M faces: 0.75 s a grid through a filtered gather of corners).
        let faces: Vec<u32> = (0..face_labels.len() as u32)
            .into_par_iter()
            .with_min_len(4096)
            .filter(|&f| {
                let fl = face_labels[f as usize];
                fl[1] == 0 && fl[0] != 0
            })
            .collect();
        let labels = faces
            .par_iter()
            .with_min_len(4096)
            .map(|&f| face_labels[f as usize][0])
            .collect();
        BackgroundFaces { faces, labels }
    }

    /// The faces at positions `p` in a [`FaceGrid`] of cells of about `cell` mm.
    fn grid(&self, p: &[DVec3], triangles: &[[u32; 3]], cell: f64) -> FaceGrid {
        let tris: Vec<[DVec3; 3]> = self
            .faces
            .par_iter()
            .with_min_len(4096)
            .map(|&f| triangles[f as usize].map(|v| p[v as usize]))
            .collect();
        FaceGrid::new(tris, self.labels.clone(), cell)
    }
}

/// The distance guard of the module docs on the complex at positions `p`.
fn complex_guard(
    p: &[DVec3],
    triangles: &[[u32; 3]],
    background: &BackgroundFaces,
    sets: &VertexLabels,
    touching: BTreeSet<(u16, u16)>,
    margin: f64,
    motion: f64,
) -> (Guard, f64) {
    let cell = (0.5 * (margin + motion)).clamp(0.5, 4.0);
    let grid = background.grid(p, triangles, cell);
    let junction_reach = super::guard::JUNCTION_FACTOR * (margin + motion);
    let rule = GuardRule::complex(p, sets, touching, junction_reach);
    (Guard::build(&grid, rule, p, margin, motion), cell)
}

/// Labels in the complex and the touching pairs `(min, max)` (both non-zero).
fn labels_and_touching(face_labels: &[[u16; 2]]) -> (Vec<u16>, BTreeSet<(u16, u16)>) {
    let mut seen = vec![false; 1 << 16];
    let mut touching = BTreeSet::new();
    // A patch's faces mostly come one after another: a pair is inserted when it changes.
    let mut last = None;
    for fl in face_labels {
        seen[fl[0] as usize] = true;
        seen[fl[1] as usize] = true;
        if fl[0] != 0 && fl[1] != 0 {
            let pair = (fl[0].min(fl[1]), fl[0].max(fl[1]));
            if last != Some(pair) {
                touching.insert(pair);
                last = Some(pair);
            }
        }
    }
    let labels = (1..1usize << 16)
        .filter(|&l| seen[l])
        .map(|l| l as u16)
        .collect();
    (labels, touching)
}

/// Per vertex, the distance to the surfaces it must keep its distance from (the
/// distance-aware rule of the module docs), exact up to `reach_mm` and `INFINITY`
/// beyond (and for a vertex with none). The pipeline protects the vertices within the
/// margin from decimation with it.
pub fn nontouching_distances(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    reach_mm: f64,
) -> Vec<f64> {
    let p: Vec<DVec3> = positions.iter().map(|q| q.as_dvec3()).collect();
    let (_, touching) = labels_and_touching(face_labels);
    let sets = vertex_label_sets(p.len(), triangles, face_labels);
    // The smoothing guard's grid and rule with margin 0 and a motion of half the reach
    // (junction reach = the reach), but one query within the reach per vertex: only
    // whether a vertex lies within it is asked, not how far the closest approach is.
    // Only distances are returned, which do not depend on the grid's cell: cells of twice
    // the reach, so a query reads a few cells of a few hundred faces rather than hundreds
    // of mostly empty ones (the guard's 0.5 mm cells: 1.09 s of queries on atlas-like,
    // 0.74 s with 2 mm cells, same distances).
    let (margin, motion) = (0.0, 0.5 * reach_mm);
    let cell = (2.0 * reach_mm).clamp(0.5, 4.0);
    let grid = BackgroundFaces::new(face_labels).grid(&p, triangles, cell);
    let rule = GuardRule::complex(
        &p,
        &sets,
        touching,
        super::guard::JUNCTION_FACTOR * (margin + motion),
    );
    drop(sets);
    // Slightly beyond the reach: a distance equal to it is within.
    let d = rule.distances_within(&grid, &p, reach_mm * (1.0 + 1e-9) + 1e-12);
    d.into_iter()
        .map(|d| if d <= reach_mm { d } else { f64::INFINITY })
        .collect()
}

/// Smooths the complex `positions`/`triangles`/`face_labels` (module docs); returns the new
/// positions (same count and order) and the measurements.
pub fn smooth_complex(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    method: &Method,
    volumes: &LabelVolumes,
    constraint: &SharedConstraint,
) -> (Vec<Vec3>, ComplexSmoothStats) {
    let out = smooth_complex_with(
        positions,
        triangles,
        face_labels,
        method,
        volumes,
        constraint,
        &|_| {},
    );
    (out.positions, out.stats)
}

/// What [`smooth_complex_with`] returns.
#[derive(Debug, Clone)]
pub struct SmoothedComplex {
    /// The new positions (same count and order as the input's).
    pub positions: Vec<Vec3>,
    /// The measurements.
    pub stats: ComplexSmoothStats,
    /// With the distance guard on, per vertex the distance of its final position to the
    /// surfaces the guard holds it from (the guard's exact final measurement, mm): exact
    /// wherever it is below the margin, `INFINITY` for a vertex known to be no closer
    /// than the margin (or guarded against nothing). `None` when the guard was off. The
    /// pipeline protects the vertices within the margin from decimation with it, so the
    /// two stages keep the same pairs apart without measuring the distances twice.
    pub guard_distances: Option<Vec<f64>>,
}

/// [`smooth_complex`], telling `phase` the name of each phase as it starts (`setup`, `guard`,
/// `smooth`, `volume`, `voxel repair`, `verify`), for a progress display.
pub fn smooth_complex_with(
    positions: &[Vec3],
    triangles: &[[u32; 3]],
    face_labels: &[[u16; 2]],
    method: &Method,
    volumes: &LabelVolumes,
    constraint: &SharedConstraint,
    phase: &dyn Fn(&'static str),
) -> SmoothedComplex {
    assert_eq!(
        triangles.len(),
        face_labels.len(),
        "one label pair per face"
    );
    phase("setup");
    let n = positions.len();
    let orig: Vec<DVec3> = positions
        .par_iter()
        .with_min_len(4096)
        .map(|q| q.as_dvec3())
        .collect();
    let centre = if n == 0 {
        DVec3::ZERO
    } else {
        orig.iter().copied().sum::<DVec3>() / n as f64
    };
    let volume_before = label_volumes(triangles, face_labels, &orig, centre);
    let (adj, junction, fixed) = complex_adjacency(n, triangles);
    // The constraint reads the mesh for the staircase detection only: no copy of the
    // complex otherwise (atlas-large: 23 M faces, 0.2 s and 400 MB).
    let all = match constraint.staircase {
        Some(_) => Mesh {
            positions: positions.to_vec(),
            triangles: triangles.to_vec(),
            ..Default::default()
        },
        None => Mesh::default(),
    };
    let mut weights = constraint.weights.clone().unwrap_or_else(|| vec![1.0; n]);
    assert_eq!(weights.len(), n, "one weight per vertex");
    for (w, &f) in weights.iter_mut().zip(&fixed) {
        if f {
            *w = 0.0;
        }
    }
    let c = Constraint {
        staircase: constraint.staircase.clone(),
        weights: Some(weights),
        voxel: constraint.voxel.clone(),
        ..Default::default()
    };
    let mut res = c.resolve(&all, &adj, &orig);
    drop(all);

    // Distance-aware. The per-vertex label sets are made again for the statistics at the
    // end rather than held through the smoothing.
    let (labels, touching) = labels_and_touching(face_labels);
    let mut guard_cell = None;
    let mut background = None;
    if let Some(margin) = constraint.distance_margin_mm {
        phase("guard");
        let sets = vertex_label_sets(n, triangles, face_labels);
        let bg = background.insert(BackgroundFaces::new(face_labels));
        let (mut guard, cell) = complex_guard(
            &orig,
            triangles,
            bg,
            &sets,
            touching.clone(),
            margin,
            res.motion,
        );
        guard.localise(&adj, constraint.distance_rings, Some(&sets));
        guard_cell = Some(cell);
        res.set_guard(guard);
    }

    let mut ctx = Ctx {
        tris: triangles,
        adj,
        orig: &orig,
        res,
    };
    let mut p = orig.clone();
    phase("smooth");
    let iterations = match method {
        Method::None => 0,
        Method::Laplace(o) => laplace::run(&mut ctx, &mut p, o),
        Method::Taubin(o) => taubin::run(&mut ctx, &mut p, o),
        Method::Hc(o) => hc::run(&mut ctx, &mut p, o),
        Method::WindowedSinc(o) => windowed_sinc::run(&mut ctx, &mut p, o, None).0,
    };
    let targets: BTreeMap<u16, f64> = match volumes {
        LabelVolumes::Off => BTreeMap::new(),
        LabelVolumes::ToOriginal => volume_before.clone(),
        LabelVolumes::ToValues(v) => {
            let mut t = volume_before.clone();
            for &(l, x) in v {
                if t.contains_key(&l) {
                    t.insert(l, x);
                }
            }
            t
        }
    };
    let correct = |ctx: &mut Ctx, p: &mut [DVec3]| {
        correct_volumes(
            ctx,
            p,
            face_labels,
            &junction,
            &targets,
            centre,
            constraint.correction_weights,
        )
    };
    if !targets.is_empty() {
        phase("volume");
    }
    correct(&mut ctx, &mut p);
    // Every label's surface with its reference classification, built once for both
    // repairs (the extracted positions do not change).
    let voxel = constraint.voxel.as_ref().filter(|v| v.repair);
    let checked = voxel
        .filter(|_| ctx.res.band.is_some())
        .map(|v| checked_surfaces(&labels, triangles, face_labels, &v.band.grid, &orig));
    let repair_once = |ctx: &mut Ctx, p: &mut Vec<DVec3>| {
        let (v, surfaces) = (voxel?, checked.as_ref()?);
        let mut band = ctx.res.band.take()?;
        let res = &mut ctx.res;
        let st = super::voxel_band::repair(
            &mut band,
            &v.band.grid,
            surfaces,
            &orig,
            p,
            |i, prev, cand| res.guard_quiet(i, orig[i], prev, cand),
        );
        ctx.res.band = Some(band);
        Some(st)
    };
    if voxel.is_some() {
        phase("voxel repair");
    }
    let mut voxel_repair = repair_once(&mut ctx, &mut p);
    // The repair's pushes move the volumes off their targets: correct once more inside
    // the band, then repair what that moved (as `smooth::smooth` does).
    if let Some(first) = voxel_repair {
        if !targets.is_empty() && first.pushed + first.tightened + first.pinned > 0 {
            correct(&mut ctx, &mut p);
            voxel_repair = repair_once(&mut ctx, &mut p).map(|second| first.then(second));
        }
    }
    drop(checked);
    if let (Some(cell), Some(g)) = (guard_cell, ctx.res.guard.as_mut()) {
        phase("verify");
        // The verification reads distances only, which do not depend on the grid's cell:
        // cells of half its reach (atlas-like, reach 3.8 mm: its first measurement of
        // 193 k vertices 0.91 s with the guard's 1.04 mm cells, 0.63 s with 2 mm).
        let cell = (0.5 * g.reach()).clamp(cell, 4.0);
        let background = background.as_ref().expect("made with the guard");
        let rebuild = |q: &[DVec3]| background.grid(q, triangles, cell);
        let corners = |k: u32| triangles[background.faces[k as usize] as usize];
        g.verify(
            GridSource::Rebuild {
                grid: &rebuild,
                corners: &corners,
            },
            &orig,
            &mut p,
        );
    }
    let guard_stats = ctx.res.guard_stats();
    let out: Vec<Vec3> = p
        .par_iter()
        .with_min_len(4096)
        .map(|q| q.as_vec3())
        .collect();
    let after: Vec<DVec3> = out
        .par_iter()
        .with_min_len(4096)
        .map(|q| q.as_dvec3())
        .collect();
    let disp: Vec<f64> = after
        .par_iter()
        .with_min_len(4096)
        .zip(&orig)
        .map(|(a, o)| (*a - *o).length())
        .collect();
    let volume_after = label_volumes(triangles, face_labels, &after, centre);

    // Per label: the smallest start and final distance of its guarded vertices.
    let mut md_before: BTreeMap<u16, f64> = BTreeMap::new();
    let mut md_after: BTreeMap<u16, f64> = BTreeMap::new();
    if let Some(g) = &ctx.res.guard {
        let sets = vertex_label_sets(n, triangles, face_labels);
        for (i, s) in sets.iter().enumerate() {
            for &l in s.iter().filter(|&&l| l != 0) {
                if g.d0[i].is_finite() {
                    let e = md_before.entry(l).or_insert(f64::INFINITY);
                    *e = e.min(g.d0[i]);
                }
                if g.final_d[i].is_finite() {
                    let e = md_after.entry(l).or_insert(f64::INFINITY);
                    *e = e.min(g.final_d[i]);
                }
            }
        }
    }
    let label_stats: Vec<LabelSmoothStats> = labels
        .iter()
        .map(|&l| LabelSmoothStats {
            label: l,
            volume_before: volume_before[&l],
            volume_after: volume_after.get(&l).copied().unwrap_or(0.0),
            min_distance_before: md_before.get(&l).copied(),
            min_distance_after: md_after.get(&l).copied(),
        })
        .collect();
    let stats = ComplexSmoothStats {
        method: method.name().to_string(),
        iterations,
        max_displacement_mm: disp.iter().cloned().fold(0.0, f64::max),
        mean_displacement_mm: disp.iter().sum::<f64>() / disp.len().max(1) as f64,
        junction_vertices: junction.iter().filter(|&&j| j).count(),
        fixed_vertices: fixed.iter().filter(|&&f| f).count(),
        guard_clamps: guard_stats.map_or(0, |g| g.clamps),
        guard: guard_stats,
        staircase_share: ctx.res.staircase_share,
        bounded_vertices: (0..after.len())
            .into_par_iter()
            .with_min_len(4096)
            .filter(|&i| ctx.res.at_bound(i, orig[i], after[i]))
            .count(),
        voxel_repair,
        labels: label_stats,
    };
    let guard_distances = ctx.res.guard.map(|g| g.final_d);
    SmoothedComplex {
        positions: out,
        stats,
        guard_distances,
    }
}
