//! The pipeline: the only place that chains stages.
//!
//! ```text
//! validate ─> load ─> extract (labels, components) ─> smooth ─> decimate ─> remesh ─> write ─> measure ─> report
//! ```
//!
//! [`run`] loads the input and hands it to [`run_loaded`], which reads as that list: it
//! checks the options ([`RunOptions::validate`], the one place they are checked) and the
//! output, extracts one surface per label on the route the input and options pick
//! ([`extract_all`]: iso, SEG masks, per label, or the shared multi-label surface),
//! smooths and decimates them ([`post_process`]), remeshes vessel trees when asked,
//! writes them, measures them and returns the [`Report`], whose JSON form is the
//! contract in DESIGN.md (`input`, `config`, `timings_s`, `surfaces[]`). Every stage is
//! timed; a caller can follow the stages through [`Progress`].
//!
//! One file per concern: [`options`] (and [`presets`]), [`input`], the extraction routes
//! ([`extract`], [`shared`]), the post-processing stages ([`smooth_stage`],
//! [`decimate_stage`], `remesh_stage`), [`write`] and [`report`]. The stages themselves
//! live in their own modules (`extract`, `components`, `smooth`, `decimate`, `remesh`,
//! `metrics`); this module only configures and chains them. The library never prints
//! or exits: errors are returned, progress goes to the caller's [`Progress`].

pub mod decimate_stage;
pub mod extract;
pub mod input;
pub mod options;
pub mod presets;
pub mod progress;
mod remesh_stage;
pub mod report;
pub mod shared;
pub mod smooth_stage;
pub mod write;

pub use crate::metrics::truth_distances;
pub use extract::{extract_all, threshold_mask, Extracted, ExtractedSurface};
pub use input::{is_dicom_source, load_input, load_input_with, Input};
pub use options::{
    Decimator, LabelSelection, Method, MultiLabel, RunOptions, SmoothChoice, Threshold,
};
pub use presets::{load_preset, DEFAULT_PRESET, PRESETS};
pub use progress::{Progress, Steps, Timings};
pub use remesh_stage::{Remesh, RemeshReport};
pub use report::{grid_json, measure, write_report, Report, SurfaceReport, TruthReport};
pub use shared::labels_touch;
pub use write::{write_surfaces, Format};

use crate::error::Result;
use crate::mesh::Mesh;
use crate::metrics;
use crate::shared_surface::SharedSurface;
use crate::volume::Grid;
use rayon::prelude::*;
use std::path::Path;
use std::time::Instant;

/// Runs a whole case: load, then [`run_loaded`]. The report is also written to
/// `report_path` when given.
pub fn run(
    source: &str,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
) -> Result<Report> {
    run_with(source, output, report_path, opts, Timings::default())
}

/// [`run`] with `timings` to start from (e.g. [`Timings::with_progress`], so a caller
/// sees the stages finish).
pub fn run_with(
    source: &str,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
    mut timings: Timings,
) -> Result<Report> {
    check(output, opts)?;
    let t = Instant::now();
    let input = load_input_with(source, &opts.dicom_read_options())?;
    timings.add("load", t);
    timings.check_cancelled()?;
    run_loaded(&input, output, report_path, opts, timings)
}

/// The checks before any work: the options' ranges and that the output can take them.
fn check(output: Option<&Path>, opts: &RunOptions) -> Result<()> {
    opts.validate()?;
    if let Some(o) = output {
        write::check_output(o, opts)?;
    }
    Ok(())
}

/// [`run`] after the load: `input` as [`load_input`] gave it (a caller may have edited
/// it, e.g. renamed labels), `timings` holding the load stage. The stages in order:
pub fn run_loaded(
    input: &Input,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
    timings: Timings,
) -> Result<Report> {
    Ok(run_loaded_surfaces(input, output, report_path, opts, timings)?.report)
}

/// What a run made: the report, and the surfaces it describes (in the report's order).
#[derive(Debug, Clone)]
pub struct RunOutput {
    /// The report (as [`run_loaded`] returns it).
    pub report: Report,
    /// One surface per label (world LPS mm), after smoothing and decimation.
    pub surfaces: Vec<ExtractedSurface>,
    /// The remeshed surfaces (quad-dominant polygons) when `remesh` ran; what was
    /// written then, instead of `surfaces`.
    pub remeshed: Option<Vec<(crate::poly_mesh::PolyMesh, RemeshReport)>>,
}

/// [`run_loaded`], also handing the surfaces back (the Python package's `extract`).
/// Between stages the run stops with [`crate::error::Error::Interrupted`] when the
/// caller's [`Progress::cancelled`] says so; nothing is written after that.
pub fn run_loaded_surfaces(
    input: &Input,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
    mut timings: Timings,
) -> Result<RunOutput> {
    check(output, opts)?;
    remesh_stage::check_uniform_slices(input, opts)?;
    timings.check_cancelled()?;
    let mut ex = extract_all(input, opts, &mut timings)?;
    timings.check_cancelled()?;
    post_process(&mut ex, input.image.grid(), opts, &mut timings)?;
    timings.check_cancelled()?;
    let remeshed = remesh_stage::remesh_surfaces(input, &ex.surfaces, opts, &mut timings);
    timings.check_cancelled()?;
    let files = match output {
        Some(o) => write_stage(o, &ex, remeshed.as_deref(), opts, &mut timings)?,
        None => vec![None; ex.surfaces.len()],
    };
    let surfaces =
        report::measure_surfaces(input, &ex, files, remeshed.as_deref(), opts, &mut timings);
    let report = Report::new(input, output, opts, &timings, surfaces, ex.warnings.clone());
    if let Some(rp) = report_path {
        write_report(rp, &report)?;
    }
    Ok(RunOutput {
        report,
        surfaces: ex.surfaces,
        remeshed,
    })
}

/// The write stage: the remeshed surfaces when there are, else the triangle surfaces;
/// the file of each surface.
fn write_stage(
    output: &Path,
    ex: &Extracted,
    remeshed: Option<&[(crate::poly_mesh::PolyMesh, RemeshReport)]>,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Result<Vec<Option<String>>> {
    let t = Instant::now();
    let _steps = timings.start("write", 0, "");
    let files = match remeshed {
        Some(r) => remesh_stage::write_remeshed(output, &ex.surfaces, r, opts)?,
        None => write_surfaces(output, &ex.surfaces, ex.shared.as_ref(), opts)?,
    };
    timings.add("write", t);
    Ok(files.into_iter().map(Some).collect())
}

/// Smoothing (with its constraints) and decimation, in place: per surface, or once on the
/// shared multi-label surface (whose label meshes are then rebuilt, so touching labels
/// keep sharing their interface bit for bit). When either ran, every surface gets its
/// `hausdorff_to_extracted_mm`.
///
/// Errors when the options ask for what the route cannot do (Schroeder on the shared
/// surface) rather than doing something else.
pub fn post_process(
    ex: &mut Extracted,
    grid: &Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Result<()> {
    let (smoothing, decimating) = (opts.smoothing(), opts.decimating());
    let decimating_shared = ex.shared.is_some() && opts.decimating_shared();
    if !smoothing && !decimating && !decimating_shared {
        return Ok(());
    }
    decimate_stage::check_shared_decimator(ex, opts)?;
    if smoothing {
        smooth_stage::warn_uneven_staircase(ex, grid, opts);
    }
    // The extracted meshes, for the measurement only: geometry, no attributes (the
    // measurement reads none). On the shared route they are the complex's label meshes,
    // so only the complex's positions are kept (the faces are the complex's until the
    // decimation hands its old ones back) and the meshes are rebuilt for the
    // measurement: the smoothing's peak need not hold 121 label meshes (1 GB at 512 ×
    // 512 × 400, against 160 MB of positions).
    let faces: Vec<usize> = ex.surfaces.iter().map(|s| s.mesh.num_faces()).collect();
    let positions_before = ex.shared.as_ref().map(|sh| sh.positions.clone());
    let mut originals: Vec<Mesh> = Vec::new();
    if positions_before.is_some() {
        for s in &mut ex.surfaces {
            s.mesh = Mesh::default();
        }
    } else {
        originals = ex
            .surfaces
            .iter()
            .map(|s| Mesh {
                positions: s.mesh.positions.clone(),
                triangles: s.mesh.triangles.clone(),
                ..Default::default()
            })
            .collect();
    }
    // Where decimation put every extracted vertex (QEM only), for the measurement.
    let mut maps: Vec<Option<Vec<u32>>> = vec![None; ex.surfaces.len()];
    if let (Some(mut sh), Some(positions_before)) = (ex.shared.take(), positions_before) {
        let guard_distances = smoothing
            .then(|| smooth_stage::smooth_shared(&mut sh, ex, grid, opts, timings))
            .flatten();
        let mut moved = decimating_shared.then(|| {
            decimate_stage::decimate_shared(
                &mut sh,
                ex,
                &faces,
                guard_distances,
                grid,
                opts,
                timings,
            )
        });
        let wanted: Vec<u16> = ex.surfaces.iter().map(|s| s.label).collect();
        let meshes = sh.label_meshes_of(&wanted);
        for (i, (s, (mesh, after))) in ex.surfaces.iter_mut().zip(meshes).enumerate() {
            s.mesh = mesh;
            if let Some(m) = &moved {
                maps[i] = Some(m.label_map(i, &after));
            }
        }
        // The extracted label meshes again: the complex before smoothing and decimation
        // (extraction built them from it with the same call). Without a decimation its
        // faces are lent and given back.
        let lent = moved.is_none();
        let before = match moved.as_mut() {
            Some(m) => SharedSurface {
                positions: positions_before,
                triangles: std::mem::take(&mut m.triangles_before),
                face_labels: std::mem::take(&mut m.face_labels_before),
            },
            None => SharedSurface {
                positions: positions_before,
                triangles: std::mem::take(&mut sh.triangles),
                face_labels: std::mem::take(&mut sh.face_labels),
            },
        };
        drop(moved);
        originals = before
            .label_meshes_of(&wanted)
            .into_iter()
            .map(|(m, _)| m)
            .collect();
        if lent {
            sh.triangles = before.triangles;
            sh.face_labels = before.face_labels;
        }
        ex.shared = Some(sh);
    } else {
        if smoothing {
            smooth_stage::smooth_surfaces(ex, grid, opts, timings);
        }
        if decimating {
            maps = decimate_stage::decimate_surfaces(ex, grid, opts, timings);
        }
    }
    hausdorff_to_originals(ex, &originals, &maps, timings);
    Ok(())
}

/// `hausdorff_to_extracted_mm` of every surface against its extracted original; where a
/// decimation map is given (QEM), through it (`metrics::decimation_hausdorff`: the same
/// vertex-sampled value, found with bounded queries).
fn hausdorff_to_originals(
    ex: &mut Extracted,
    originals: &[Mesh],
    maps: &[Option<Vec<u32>>],
    timings: &mut Timings,
) {
    let t = Instant::now();
    let steps = timings.start("measure", ex.surfaces.len(), "surfaces");
    ex.surfaces
        .par_iter_mut()
        .zip(originals.par_iter())
        .zip(maps.par_iter())
        .for_each(|((s, o), map)| {
            s.hausdorff_to_extracted_mm = Some(match map {
                Some(map) => metrics::decimation_hausdorff(o, &s.mesh, map),
                None => metrics::vertex_hausdorff(&s.mesh, o),
            });
            steps.step();
        });
    timings.add("measure", t);
}
