//! The decimation stage ([`crate::decimate`]): QEM or Schroeder per label, or QEM once
//! per interface patch of the shared multi-label surface with the patch outlines
//! (junction lines) fixed (`decimate::shared`).
//!
//! The decimator's options are built from the run's options in one place
//! ([`qem_options`], [`schroeder_options`]): the face budget (`decimate` ratio,
//! `target_faces`, `max_error_mm`, whichever stops first; an error bound alone removes
//! faces until the bound), the QEM region size and the chord balancing (on after
//! smoothing unless the options say otherwise). Vertices within the distance-aware margin
//! of another label are protected (never moved or removed).

use super::extract::Extracted;
use super::options::{Decimator, RunOptions};
use super::Timings;
use crate::decimate::{
    decimate_qem_mapped, decimate_schroeder, DecimationStats, QemOptions, SchroederOptions,
};
use crate::error::{Error, Result};
use crate::mesh::Mesh;
use crate::metrics;
use crate::metrics::voxel::Lattice;
use crate::shared_surface::SharedSurface;
use crate::volume::Grid;
use rayon::prelude::*;
use std::time::Instant;

/// The fraction of faces to remove: the `decimate` ratio; all (down to the error bound)
/// when only `max_error_mm` is given; `None` (the target decides) for `target_faces`.
fn reduction(opts: &RunOptions) -> Option<f64> {
    match (opts.decimate, opts.target_faces) {
        (Some(r), _) => Some(r),
        (None, None) => Some(1.0),
        (None, Some(_)) => None,
    }
}

/// QEM's options for this run, with `protected` vertices, a face target and the error
/// bound. After voxel-consistent smoothing on `grid` every collapse keeps the voxel
/// centres on their sides (`QemOptions::voxel_lattice`), so the decimated surface agrees
/// with the mask as the smoothed one does.
pub(super) fn qem_options(
    opts: &RunOptions,
    grid: &Grid,
    protected: Vec<bool>,
    target_faces: Option<usize>,
    max_error_mm: Option<f64>,
) -> QemOptions {
    let mut q = QemOptions {
        protected,
        target_faces,
        ..Default::default()
    };
    q.reduction = reduction(opts).unwrap_or(q.reduction);
    q.max_error_mm = max_error_mm.unwrap_or(q.max_error_mm);
    q.voxel_lattice = (opts.smoothing() && opts.voxel_consistency).then(|| Lattice::new(grid));
    q.region_faces = opts.qem_region_faces.unwrap_or(q.region_faces);
    q.driver = opts.qem_driver;
    q.balance = opts.qem_balance.unwrap_or(opts.smoothing());
    q
}

/// Schroeder's options for this run, with `protected` vertices.
pub(super) fn schroeder_options(opts: &RunOptions, protected: Vec<bool>) -> SchroederOptions {
    let mut q = SchroederOptions {
        protected,
        target_faces: opts.target_faces,
        ..Default::default()
    };
    q.reduction = reduction(opts).unwrap_or(q.reduction);
    q.max_error_mm = opts.max_error_mm.unwrap_or(q.max_error_mm);
    q
}

/// Refuses a decimator the shared multi-label route does not have (Schroeder): the
/// route decimates its interface patches with QEM only, and silently using QEM instead
/// would not be what was asked.
pub(super) fn check_shared_decimator(ex: &Extracted, opts: &RunOptions) -> Result<()> {
    if ex.shared.is_none() || !opts.decimating() || opts.decimator == Decimator::Qem {
        return Ok(());
    }
    let labels: Vec<String> = ex.surfaces.iter().map(|s| s.label.to_string()).collect();
    Err(Error::Usage(format!(
        "--decimator schroeder (option `decimator`): labels {} are extracted as one shared \
         surface (--multilabel {}), which only QEM decimates (per interface patch, junction \
         lines fixed); use --decimator qem, or --multilabel separate to decimate each label \
         on its own",
        labels.join(","),
        match opts.multilabel {
            super::MultiLabel::Shared => "shared",
            _ => "auto: they touch",
        }
    )))
}

/// Per label: the vertices within the distance-aware margin of another label's surface
/// (none when the constraint is off or there is one label); one index per label and
/// margin-bounded queries (`metrics::within_margin_of_others`).
fn protected_vertices(ex: &Extracted, opts: &RunOptions) -> Vec<Vec<bool>> {
    match (opts.distance_aware, ex.surfaces.len() > 1) {
        (Some(margin), true) => {
            let meshes: Vec<&Mesh> = ex.surfaces.iter().map(|s| &s.mesh).collect();
            metrics::within_margin_of_others(&meshes, margin)
        }
        _ => vec![Vec::new(); ex.surfaces.len()],
    }
}

/// Decimates every surface of `ex` on its own (in parallel), in place. Returns, per
/// surface, where decimation put every vertex of its input (QEM only; `None` for
/// Schroeder), for the measurement (`metrics::decimation_hausdorff`).
pub(super) fn decimate_surfaces(
    ex: &mut Extracted,
    grid: &Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Vec<Option<Vec<u32>>> {
    let t = Instant::now();
    let steps = timings.start("decimate", ex.surfaces.len(), "labels");
    let protected = protected_vertices(ex, opts);
    let mut maps: Vec<Option<Vec<u32>>> = vec![None; ex.surfaces.len()];
    ex.surfaces
        .par_iter_mut()
        .zip(protected)
        .zip(&mut maps)
        .for_each(|((s, protected), merged)| {
            let (m, stats) = match opts.decimator {
                Decimator::Qem => {
                    let q =
                        qem_options(opts, grid, protected, opts.target_faces, opts.max_error_mm);
                    let (m, st, map) = decimate_qem_mapped(&s.mesh, &q);
                    *merged = Some(map);
                    (m, DecimationStats::Qem(st))
                }
                Decimator::Schroeder => {
                    let q = schroeder_options(opts, protected);
                    let (m, st) = decimate_schroeder(&s.mesh, &q);
                    (m, DecimationStats::Schroeder(st))
                }
            };
            s.mesh = m;
            s.decimation = Some(stats);
            steps.step();
        });
    timings.add("decimate", t);
    maps
}

/// Where the shared route's decimation put every vertex of the label meshes, for the
/// measurement: per surface, the complex vertex of each label-mesh vertex before
/// decimation, and the complex's own collapse map.
pub(super) struct SharedVertexMap {
    before: Vec<Vec<u32>>,
    vertex_map: Vec<u32>,
    /// The complex's faces before decimation (the measurement rebuilds the extracted
    /// label meshes from them).
    pub(super) triangles_before: Vec<[u32; 3]>,
    /// Their label pairs.
    pub(super) face_labels_before: Vec<[u16; 2]>,
}

impl SharedVertexMap {
    /// Surface `i`'s map from its label mesh before decimation to the rebuilt one, whose
    /// vertices are the complex vertices `after` (as `SharedSurface::label_mesh` gives).
    pub(super) fn label_map(&self, i: usize, after: &[u32]) -> Vec<u32> {
        crate::decimate::shared::label_vertex_map(&self.before[i], &self.vertex_map, after)
    }
}

/// One label's decimation statistics on the shared route: the counts of the interface
/// patches it holds summed, its largest error, and why it stopped (`MaxError` when any
/// of its patches stopped at the bound, else `Exhausted` when any ran out of edges).
fn label_stats(
    label: u16,
    per_patch: &[([u16; 2], crate::decimate::QemStats)],
    [faces_before, faces_after]: [usize; 2],
    [vertices_before, vertices_after]: [usize; 2],
    q: &QemOptions,
) -> crate::decimate::QemStats {
    use crate::decimate::StopReason;
    let mut out = crate::decimate::QemStats {
        faces_before,
        faces_after,
        vertices_before,
        vertices_after,
        target_faces: q.target_faces.unwrap_or(0),
        ..Default::default()
    };
    for (_, x) in per_patch.iter().filter(|(pair, _)| pair.contains(&label)) {
        out.add_counts(x);
        out.locked_vertices += x.locked_vertices;
        out.passes = out.passes.max(x.passes);
        out.regions += x.regions;
        out.stop = match (out.stop, x.stop) {
            (StopReason::MaxError, _) | (_, StopReason::MaxError) => StopReason::MaxError,
            (StopReason::Exhausted, _) | (_, StopReason::Exhausted) => StopReason::Exhausted,
            _ => StopReason::Target,
        };
        let b = &x.balance;
        out.balance.moved += b.moved;
        out.balance.undone += b.undone;
        out.balance.undone_voxel += b.undone_voxel;
        out.balance.max_shift_mm = out.balance.max_shift_mm.max(b.max_shift_mm);
    }
    out
}

/// Decimates the shared surface `sh` once per interface patch (QEM, junction lines
/// fixed), recording each label's statistics: as the options' ratio / target / bound
/// say, or, when they ask for none, the coarsening to `shared_max_error_mm`. A
/// per-label `target_faces` becomes one target for the whole surface. Returns where
/// every label-mesh vertex went, and the faces the complex had before. `faces_before`:
/// each label mesh's face count before; `guard_distances`: the smoothing guard's final distances per complex vertex, when it
/// ran (the vertices within the margin are protected; without them they are measured).
pub(super) fn decimate_shared(
    sh: &mut SharedSurface,
    ex: &mut Extracted,
    faces_before: &[usize],
    guard_distances: Option<Vec<f64>>,
    grid: &Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) -> SharedVertexMap {
    use crate::decimate::shared::decimate_complex_with;
    use crate::smooth::shared::nontouching_distances;
    let t = Instant::now();
    let steps = timings.start("decimate", 0, "");
    steps.phase("protect");
    // The vertices within the margin of a surface they are kept from: the smoothing
    // guard measured them on the final positions (its rule: the same pairs as the
    // smoothing kept apart); without a guard run they are measured here.
    let protected: Vec<bool> = match (opts.distance_aware, guard_distances) {
        (Some(margin), Some(d)) if d.len() == sh.num_vertices() => {
            d.into_iter().map(|d| d <= margin).collect()
        }
        (Some(margin), _) => {
            nontouching_distances(&sh.positions, &sh.triangles, &sh.face_labels, margin)
                .into_iter()
                .map(|d| d <= margin)
                .collect()
        }
        (None, _) => Vec::new(),
    };
    let label_faces: usize = faces_before.iter().sum();
    // A per-label face target as a target for the complex (whose faces are counted
    // once although two labels hold each interface face).
    let target_faces = opts.target_faces.map(|tf| {
        (tf as f64 * ex.surfaces.len() as f64 * sh.num_faces() as f64 / label_faces.max(1) as f64)
            .round() as usize
    });
    let q = qem_options(
        opts,
        grid,
        protected,
        target_faces,
        opts.shared_error_bound(),
    );
    // Complex vertex of every label-mesh vertex before decimation (the label meshes were
    // built by `label_mesh` from this complex; smoothing moved, not renumbered).
    let wanted: Vec<u16> = ex.surfaces.iter().map(|s| s.label).collect();
    let backs: Vec<Vec<u32>> = sh.label_vertices_of(&wanted);
    steps.phase("collapse");
    let progress = |k: usize, n: usize| {
        if k == 0 {
            steps.restart(n, "patches");
        } else {
            steps.step();
        }
    };
    let (d, st) =
        decimate_complex_with(&sh.positions, &sh.triangles, &sh.face_labels, &q, &progress);
    let vertex_map = d.vertex_map;
    sh.positions = d.positions;
    let triangles_before = std::mem::replace(&mut sh.triangles, d.triangles);
    let face_labels_before = std::mem::replace(&mut sh.face_labels, d.face_labels);
    // Faces per label after (a face naming a label twice counts once), in one pass.
    let mut faces_after = vec![0usize; 1 << 16];
    for l in &sh.face_labels {
        faces_after[l[0] as usize] += 1;
        if l[1] != l[0] {
            faces_after[l[1] as usize] += 1;
        }
    }
    for ((s, &fb), back) in ex.surfaces.iter_mut().zip(faces_before).zip(&backs) {
        let fa = faces_after[s.label as usize];
        let mut after: Vec<u32> = back.iter().map(|&c| vertex_map[c as usize]).collect();
        after.sort_unstable();
        after.dedup();
        s.decimation = Some(DecimationStats::Qem(label_stats(
            s.label,
            &st.per_patch,
            [fb, fa],
            [back.len(), after.len()],
            &q,
        )));
    }
    timings.add("decimate", t);
    SharedVertexMap {
        before: backs,
        vertex_map,
        triangles_before,
        face_labels_before,
    }
}
