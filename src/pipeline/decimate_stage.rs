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
use crate::decimate::balance::BalanceStats;
use crate::decimate::{
    decimate_qem, decimate_schroeder, DecimationStats, QemOptions, SchroederOptions,
};
use crate::error::{Error, Result};
use crate::metrics;
use crate::shared_surface::SharedSurface;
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

/// QEM's options for this run, with `protected` vertices and a face target.
pub(super) fn qem_options(
    opts: &RunOptions,
    protected: Vec<bool>,
    target_faces: Option<usize>,
) -> QemOptions {
    let mut q = QemOptions {
        protected,
        target_faces,
        ..Default::default()
    };
    q.reduction = reduction(opts).unwrap_or(q.reduction);
    q.max_error_mm = opts.max_error_mm.unwrap_or(q.max_error_mm);
    q.region_faces = opts.qem_region_faces.unwrap_or(q.region_faces);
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
/// (none when the constraint is off or there is one label).
fn protected_vertices(ex: &Extracted, opts: &RunOptions) -> Vec<Vec<bool>> {
    let multi = ex.surfaces.len() > 1;
    (0..ex.surfaces.len())
        .map(|i| match (opts.distance_aware, multi) {
            (Some(margin), true) => {
                let others: Vec<metrics::TriangleIndex> = ex
                    .surfaces
                    .iter()
                    .enumerate()
                    .filter(|(j, _)| *j != i)
                    .map(|(_, s)| metrics::TriangleIndex::new(&s.mesh))
                    .collect();
                ex.surfaces[i]
                    .mesh
                    .positions
                    .par_iter()
                    .map(|p| others.iter().any(|o| o.distance(p.as_dvec3()) <= margin))
                    .collect()
            }
            _ => Vec::new(),
        })
        .collect()
}

/// Decimates every surface of `ex` on its own (in parallel), in place.
pub(super) fn decimate_surfaces(ex: &mut Extracted, opts: &RunOptions, timings: &mut Timings) {
    let t = Instant::now();
    let protected = protected_vertices(ex, opts);
    ex.surfaces
        .par_iter_mut()
        .zip(protected)
        .for_each(|(s, protected)| {
            let (m, stats) = match opts.decimator {
                Decimator::Qem => {
                    let q = qem_options(opts, protected, opts.target_faces);
                    let (m, st) = decimate_qem(&s.mesh, &q);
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
        });
    timings.add("decimate", t);
}

/// Decimates the shared surface `sh` once per interface patch (QEM, junction lines
/// fixed), recording each label's statistics. A per-label `target_faces` becomes one
/// target for the whole surface.
pub(super) fn decimate_shared(
    sh: &mut SharedSurface,
    ex: &mut Extracted,
    opts: &RunOptions,
    timings: &mut Timings,
) {
    use crate::decimate::shared::decimate_complex;
    use crate::smooth::shared::nontouching_distances;
    let t = Instant::now();
    let protected: Vec<bool> = match opts.distance_aware {
        Some(margin) => nontouching_distances(&sh.positions, &sh.triangles, &sh.face_labels)
            .into_iter()
            .map(|d| d <= margin)
            .collect(),
        None => Vec::new(),
    };
    let label_faces: usize = ex.surfaces.iter().map(|s| s.mesh.num_faces()).sum();
    // A per-label face target as a target for the complex (whose faces are counted
    // once although two labels hold each interface face).
    let target_faces = opts.target_faces.map(|tf| {
        (tf as f64 * ex.surfaces.len() as f64 * sh.num_faces() as f64 / label_faces.max(1) as f64)
            .round() as usize
    });
    let q = qem_options(opts, protected, target_faces);
    let before: Vec<usize> = ex.surfaces.iter().map(|s| s.mesh.num_faces()).collect();
    let (d, st) = decimate_complex(&sh.positions, &sh.triangles, &sh.face_labels, &q);
    sh.positions = d.positions;
    sh.triangles = d.triangles;
    sh.face_labels = d.face_labels;
    for (s, fb) in ex.surfaces.iter_mut().zip(before) {
        let fa = sh
            .face_labels
            .iter()
            .filter(|l| l[0] == s.label || l[1] == s.label)
            .count();
        s.decimation = Some(DecimationStats::Qem(crate::decimate::QemStats {
            faces_before: fb,
            faces_after: fa,
            target_faces: q.target_faces.unwrap_or(0),
            max_error_mm: st.max_error_mm,
            collapses: st.per_patch.iter().map(|(_, x)| x.collapses).sum(),
            // The balancing of the interface patches this label holds.
            balance: st
                .per_patch
                .iter()
                .filter(|(pair, _)| pair.contains(&s.label))
                .fold(Default::default(), |acc: BalanceStats, (_, x)| {
                    BalanceStats {
                        moved: acc.moved + x.balance.moved,
                        undone: acc.undone + x.balance.undone,
                        max_shift_mm: acc.max_shift_mm.max(x.balance.max_shift_mm),
                    }
                }),
            ..Default::default()
        }));
    }
    timings.add("decimate", t);
}
