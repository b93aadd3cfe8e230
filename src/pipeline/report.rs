//! The case report (DESIGN.md contract): `input`, `config` (the effective options),
//! `grid`, `timings_s` per stage and `surfaces[]`, one entry per label with what was
//! measured on the final surface and what every stage reported.

use super::extract::{Extracted, ExtractedSurface};
use super::input::Input;
use super::options::RunOptions;
use super::remesh_stage::RemeshReport;
use super::Timings;
use crate::components::ComponentReport;
use crate::decimate::DecimationStats;
use crate::error::{Error, Result};
use crate::extract::precise_marching_cubes::PmcStats;
use crate::io;
use crate::mesh::Mesh;
use crate::metrics;
use crate::phantom::Phantom;
use crate::poly_mesh::PolyMesh;
use crate::smooth::SmoothStats;
use rayon::prelude::*;
use serde::Serialize;
use std::path::Path;
use std::time::Instant;

/// Accuracy against a phantom's analytic truth.
#[derive(Debug, Clone, Serialize)]
pub struct TruthReport {
    /// Exact volume of the shape, mm³.
    pub exact_volume_mm3: f64,
    /// (mesh volume − exact) / exact.
    pub volume_rel_error: f64,
    /// Distance from the mesh to the true surface (|SDF| at mesh samples), mm.
    pub mesh_to_truth_mm: metrics::DistanceStats,
    /// Distance from true-surface samples to the mesh, mm.
    pub truth_to_mesh_mm: metrics::DistanceStats,
    /// Two-sided Hausdorff distance, mm.
    pub hausdorff_mm: f64,
}

/// One extracted surface and what was measured on it.
#[derive(Debug, Clone, Serialize)]
pub struct SurfaceReport {
    /// Label value (1 for a thresholded or iso surface).
    pub label: u16,
    /// Label name.
    pub name: String,
    /// File the surface was written to (the block file for `.vtm`).
    pub file: Option<String>,
    /// Vertex count.
    pub vertices: usize,
    /// Triangle count.
    pub faces: usize,
    /// Voxels of the label.
    pub voxel_count: usize,
    /// Volume of those voxels, mm³: count × voxel volume (slice by slice on a
    /// rectilinear k axis).
    pub voxel_volume_mm3: f64,
    /// Enclosed volume of the mesh (signed tetrahedra), mm³.
    pub volume_mm3: f64,
    /// Surface area, mm².
    pub area_mm2: f64,
    /// No boundary edge.
    pub closed: bool,
    /// No non-manifold edge or vertex, consistent winding.
    pub manifold: bool,
    /// Euler characteristic.
    pub euler: i64,
    /// Full topology counts.
    pub topology: metrics::Topology,
    /// Accuracy against the analytic truth (phantom input only).
    pub truth: Option<TruthReport>,
    /// Connected components kept and dropped (when `keep` is not `all`).
    pub components: Option<ComponentReport>,
    /// What smoothing measured (when it ran).
    pub smoothing: Option<SmoothStats>,
    /// What decimation measured (when it ran).
    pub decimation: Option<DecimationStats>,
    /// Two-sided Hausdorff distance between the extracted and the final surface, mm,
    /// from the vertices of each to the other surface (when smoothing or decimation ran).
    pub hausdorff_to_extracted_mm: Option<f64>,
    /// The remeshed surface (`--remesh tubes`); the fields above describe the triangle
    /// surface it was built from.
    pub remesh: Option<RemeshReport>,
    /// What precise marching cubes did (method `pmc`).
    pub pmc: Option<PmcStats>,
}

/// The case report (DESIGN.md contract).
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// medsurf version.
    pub medsurf_version: String,
    /// Input as given.
    pub input: String,
    /// Loader details.
    pub input_details: serde_json::Value,
    /// Grid of the input (dims, spacing, origin, direction columns; LPS mm).
    pub grid: serde_json::Value,
    /// Effective configuration.
    pub config: RunOptions,
    /// Output file.
    pub output: Option<String>,
    /// Seconds per stage.
    pub timings_s: serde_json::Map<String, serde_json::Value>,
    /// Seconds per phase of the stages that have phases (the shared route's `smooth` and
    /// `decimate`), by stage.
    pub phase_timings_s: serde_json::Map<String, serde_json::Value>,
    /// One entry per surface.
    pub surfaces: Vec<SurfaceReport>,
    /// What the stages chose that the user should know (the loader's own are in
    /// `input_details.warnings`).
    pub warnings: Vec<String>,
}

/// The grid as JSON (for reports and `info`).
pub fn grid_json(g: &crate::volume::Grid) -> serde_json::Value {
    let d = g.direction.to_cols_array_2d();
    let mut j = serde_json::json!({
        "dims": g.dims,
        "spacing_mm": g.spacing,
        "origin_lps_mm": g.origin.to_array(),
        "direction_columns": d,
        "slice_normal": g.slice_normal().to_array(),
        "slice_spacing_mm": g.slice_spacing(),
        "voxel_volume_mm3": g.voxel_volume(),
        "frame": "LPS",
    });
    if let Some(t) = g.slice_positions {
        // A rectilinear k axis: spacing_mm[2] and the volume above are the means.
        j["slice_axis"] = "rectilinear".into();
        j["slice_positions_mm"] = t.offsets().into();
    } else {
        j["slice_axis"] = "uniform".into();
    }
    j
}

/// Measures a surface (and its truth error when the input is a phantom).
pub fn measure(
    label: u16,
    name: &str,
    mesh: &Mesh,
    voxel_count: usize,
    voxel_volume_mm3: f64,
    phantom: Option<&Phantom>,
) -> SurfaceReport {
    let topo = metrics::topology(mesh);
    let volume = metrics::enclosed_volume(mesh);
    let truth = phantom.filter(|p| p.labels().contains(&label)).map(|p| {
        let exact = p.exact_volume(label);
        let (m2t, t2m) = metrics::truth_distances(p, label, mesh);
        TruthReport {
            exact_volume_mm3: exact,
            volume_rel_error: (volume - exact) / exact,
            hausdorff_mm: m2t.max.max(t2m.max),
            mesh_to_truth_mm: m2t,
            truth_to_mesh_mm: t2m,
        }
    });
    SurfaceReport {
        label,
        name: name.to_string(),
        file: None,
        vertices: mesh.num_vertices(),
        faces: mesh.num_faces(),
        voxel_count,
        voxel_volume_mm3,
        volume_mm3: volume,
        area_mm2: metrics::area(mesh),
        closed: topo.closed(),
        manifold: topo.manifold(),
        euler: topo.euler,
        topology: topo,
        truth,
        components: None,
        smoothing: None,
        decimation: None,
        hausdorff_to_extracted_mm: None,
        remesh: None,
        pmc: None,
    }
}

/// The measure stage: every final surface measured (in parallel), with what each stage
/// recorded, the file it went to and its remeshing report.
pub(super) fn measure_surfaces(
    input: &Input,
    ex: &Extracted,
    files: Vec<Option<String>>,
    remeshed: Option<&[(PolyMesh, RemeshReport)]>,
    opts: &RunOptions,
    timings: &mut Timings,
) -> Vec<SurfaceReport> {
    let t = Instant::now();
    let steps = timings.start("measure", ex.surfaces.len(), "surfaces");
    let ph = if opts.measure_truth {
        input.phantom.as_ref()
    } else {
        None
    };
    let surfaces = ex
        .surfaces
        .par_iter()
        .zip(files)
        .enumerate()
        .map(|(i, (x, f))| {
            let mut r = measure(
                x.label,
                &x.name,
                &x.mesh,
                x.voxel_count,
                x.voxel_volume_mm3,
                ph,
            );
            with_stage_reports(&mut r, x);
            r.file = f;
            r.remesh = remeshed.map(|v| v[i].1.clone());
            steps.step();
            r
        })
        .collect();
    timings.add("measure", t);
    surfaces
}

/// Copies what the stages recorded on `x` into its report row.
fn with_stage_reports(r: &mut SurfaceReport, x: &ExtractedSurface) {
    r.components = x.components.clone();
    r.smoothing = x.smoothing.clone();
    r.decimation = x.decimation.clone();
    r.hausdorff_to_extracted_mm = x.hausdorff_to_extracted_mm;
    r.pmc = x.pmc.clone();
}

impl Report {
    /// The report of a run of `input` with `opts` written to `output`.
    pub(super) fn new(
        input: &Input,
        output: Option<&Path>,
        opts: &RunOptions,
        timings: &Timings,
        surfaces: Vec<SurfaceReport>,
        warnings: Vec<String>,
    ) -> Report {
        Report {
            medsurf_version: env!("CARGO_PKG_VERSION").to_string(),
            input: input.source.clone(),
            input_details: input.details.clone(),
            grid: grid_json(input.image.grid()),
            config: opts.clone(),
            output: output.map(|o| o.display().to_string()),
            timings_s: timings.to_json(),
            phase_timings_s: timings.phases_json(),
            surfaces,
            warnings,
        }
    }
}

/// Writes a report as pretty JSON, atomically.
pub fn write_report(path: &Path, report: &Report) -> Result<()> {
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() && !parent.exists() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
    }
    let text = serde_json::to_string_pretty(report).expect("report serialises");
    io::atomic::write_atomic(path, |w| {
        use std::io::Write;
        w.write_all(text.as_bytes())?;
        w.write_all(b"\n")
    })
}
