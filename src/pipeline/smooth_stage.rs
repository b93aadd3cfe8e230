//! The smoothing stage ([`crate::smooth`]): the base smoother the options name, with the
//! constraints (distance-aware between labels, staircase-aware on thick slices, volume
//! correction), per label or once on the shared multi-label surface.
//!
//! Per label, distance-aware smoothing runs the labels one after another, each against
//! the current (already smoothed) surfaces of the others, so the guard holds between the
//! final surfaces. On the shared route every shared vertex moves once for all its labels
//! (`smooth::shared`).

use super::extract::Extracted;
use super::options::{RunOptions, SmoothChoice};
use super::Timings;
use crate::mesh::Mesh;
use crate::shared_surface::SharedSurface;
use crate::smooth::{self as smoothing, SmoothStats};
use crate::volume::Grid;
use std::time::Instant;

/// The base smoother chosen by the options (its own defaults where the options say
/// nothing).
pub(super) fn smooth_method(opts: &RunOptions) -> smoothing::Method {
    use smoothing::Method as M;
    match opts.smooth {
        SmoothChoice::None => M::None,
        SmoothChoice::Laplace => {
            let mut o = smoothing::LaplaceOptions::default();
            o.iterations = opts.iterations.unwrap_or(o.iterations);
            M::Laplace(o)
        }
        SmoothChoice::Taubin => {
            let mut o = smoothing::TaubinOptions::default();
            o.iterations = opts.iterations.unwrap_or(o.iterations);
            o.pass_band = opts.pass_band.unwrap_or(o.pass_band);
            M::Taubin(o)
        }
        SmoothChoice::Hc => {
            let mut o = smoothing::HcOptions::default();
            o.iterations = opts.iterations.unwrap_or(o.iterations);
            M::Hc(o)
        }
        SmoothChoice::Sinc => {
            let mut o = smoothing::SincOptions::default();
            o.iterations = opts.iterations.unwrap_or(o.iterations);
            o.pass_band = opts.pass_band.unwrap_or(o.pass_band);
            M::WindowedSinc(o)
        }
    }
}

/// The base smoother on the shared surface: `shared_iterations` / `shared_pass_band`
/// where the options give them.
pub(super) fn shared_smooth_method(opts: &RunOptions) -> smoothing::Method {
    let shared_opts = RunOptions {
        iterations: opts.shared_iterations.or(opts.iterations),
        pass_band: opts.shared_pass_band.or(opts.pass_band),
        ..opts.clone()
    };
    smooth_method(&shared_opts)
}

/// True when the staircase-aware constraint is on: as asked, or automatically when the
/// slice spacing exceeds 1.5× the in-plane spacing.
pub(super) fn staircase_on(grid: &Grid, opts: &RunOptions) -> bool {
    let in_plane = grid.spacing[0].max(grid.spacing[1]);
    opts.staircase_aware
        .unwrap_or(grid.slice_spacing() > 1.5 * in_plane)
}

/// The warning of a staircase-aware run on a rectilinear slice axis (slices at their
/// measured, unevenly spaced positions), pushed onto `ex.warnings`: the constraint takes
/// one bound along the slice normal, half the smallest step, everywhere.
pub(super) fn warn_uneven_staircase(ex: &mut Extracted, grid: &Grid, opts: &RunOptions) {
    if let (true, Some(t)) = (staircase_on(grid, opts), grid.slice_positions) {
        let (lo, hi) = t.step_range();
        ex.warnings.push(format!(
            "staircase-aware smoothing on unevenly spaced slices (steps {lo:.4}..{hi:.4} mm): \
             the bound along the slice normal is half the smallest step, {:.4} mm, everywhere",
            0.5 * grid.min_slice_spacing()
        ));
    }
}

/// Smooths every surface of `ex` on its own, in place, recording its statistics.
pub(super) fn smooth_surfaces(
    ex: &mut Extracted,
    grid: &Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) {
    use smoothing::{Constraint, DistanceAware, SmoothOptions, StaircaseAware, VolumeCorrection};
    let t = Instant::now();
    let steps = timings.start("smooth", ex.surfaces.len(), "labels");
    let multi = ex.surfaces.len() > 1;
    let method = smooth_method(opts);
    let staircase = staircase_on(grid, opts);
    for i in 0..ex.surfaces.len() {
        let mesh = std::mem::take(&mut ex.surfaces[i].mesh);
        let volume_correction = if opts.volume_correction {
            VolumeCorrection::ToValue(ex.surfaces[i].voxel_volume_mm3)
        } else {
            VolumeCorrection::Off
        };
        let sopts = SmoothOptions {
            method: method.clone(),
            volume_correction,
            correction_weights: opts.volume_correction_weights,
            shape_bias: opts.shape_bias.then(smoothing::ShapeBias::default),
        };
        let (smoothed, stats) = {
            let neighbours: Vec<&Mesh> = ex
                .surfaces
                .iter()
                .enumerate()
                .filter(|(j, _)| *j != i)
                .map(|(_, s)| &s.mesh)
                .collect();
            let mut c = Constraint::default();
            if let (Some(margin), true) = (opts.distance_aware, multi) {
                let mut d = DistanceAware::new(neighbours);
                d.margin_mm = margin;
                d.rings = opts.distance_rings;
                c.distance = Some(d);
            }
            if staircase {
                c.staircase = Some(StaircaseAware::from_grid(grid));
            }
            if opts.voxel_consistency {
                c.voxel = Some(smoothing::VoxelConsistency::new(*grid));
            }
            smoothing::smooth(&mesh, &sopts, &c)
        };
        ex.surfaces[i].mesh = smoothed;
        ex.surfaces[i].smoothing = Some(stats);
        steps.step();
    }
    timings.add("smooth", t);
}

/// Smooths the shared surface `sh` once for all labels of `ex` (junction lines along
/// themselves, per-label volume correction, distance guard against the labels a
/// vertex's labels do not touch), recording each label's statistics. Returns the
/// guard's final distances per complex vertex (`SmoothedComplex::guard_distances`).
pub(super) fn smooth_shared(
    sh: &mut SharedSurface,
    ex: &mut Extracted,
    grid: &Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Option<Vec<f64>> {
    use smoothing::shared::{smooth_complex_with, LabelVolumes, SharedConstraint};
    let t = Instant::now();
    let steps = timings.start("smooth", 0, "");
    let method = shared_smooth_method(opts);
    let volumes = if opts.volume_correction {
        LabelVolumes::ToValues(
            ex.surfaces
                .iter()
                .map(|s| (s.label, s.voxel_volume_mm3))
                .collect(),
        )
    } else {
        LabelVolumes::Off
    };
    let c = SharedConstraint {
        distance_margin_mm: opts.distance_aware,
        distance_rings: opts.distance_rings,
        staircase: staircase_on(grid, opts).then(|| smoothing::StaircaseAware::from_grid(grid)),
        weights: None,
        voxel: opts
            .voxel_consistency
            .then(|| smoothing::VoxelConsistency::new(*grid)),
        correction_weights: opts.volume_correction_weights,
    };
    let out = smooth_complex_with(
        &sh.positions,
        &sh.triangles,
        &sh.face_labels,
        &method,
        &volumes,
        &c,
        &|phase| steps.phase(phase),
    );
    let st = out.stats;
    sh.positions = out.positions;
    for s in &mut ex.surfaces {
        let l = st.labels.iter().find(|x| x.label == s.label);
        s.smoothing = Some(SmoothStats {
            method: st.method.clone(),
            iterations: st.iterations,
            max_displacement_mm: st.max_displacement_mm,
            mean_displacement_mm: st.mean_displacement_mm,
            volume_before: l.map_or(0.0, |x| x.volume_before),
            volume_after: l.map_or(0.0, |x| x.volume_after),
            min_distance_before: l.and_then(|x| x.min_distance_before),
            min_distance_after: l.and_then(|x| x.min_distance_after),
            guard_clamps: st.guard_clamps,
            guard: st.guard,
            staircase_share: st.staircase_share,
            bounded_vertices: st.bounded_vertices,
            shape_bias: None,
            volume_correction: None,
            voxel_repair: st.voxel_repair,
        });
    }
    timings.add("smooth", t);
    out.guard_distances
}
