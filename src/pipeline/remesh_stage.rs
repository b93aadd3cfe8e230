//! Pipeline stage `--remesh tubes`: quad-dominant tube/junction remeshing of each
//! surface after smoothing and decimation ([`crate::remesh::assemble::remesh_tubes`]),
//! its report entry and its writers. Kept apart from the rest of the pipeline so the
//! stage is called from one place in [`super::run`].
//!
//! Contract: one [`PolyMesh`] per surface, from the surface's binary mask (rebuilt from
//! the input as extraction built it: label, threshold window or iso, then the component
//! filter) and its final triangle mesh, per connected component. A component that
//! cannot be remeshed keeps its triangles and the reason is reported; none is dropped. `.vtp` and `.vtm` keep the
//! polygons (cell arrays `region`, `cell_type`, `label`); `.vtk` and `.stl` get them
//! fan-triangulated (those writers take triangles).

use super::{ExtractedSurface, Format, Input, RunOptions, Timings};
use crate::components::{self, ComponentOptions, KeepRule};
use crate::error::{Error, Result};
use crate::io::{self, vtk::VtkWriteOptions, Image};
use crate::mesh::{Attribute, Mesh};
use crate::poly_mesh::PolyMesh;
use crate::remesh::assemble::{remesh_tubes, triangulate, TubeMeshOptions, TubeMeshReport};
use crate::volume::Volume;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

/// Remeshing after smoothing/decimation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Remesh {
    /// Keep the triangle surface.
    #[default]
    None,
    /// Tube/junction quad-dominant remeshing of vessel trees.
    Tubes,
}

/// Report entry of a remeshed surface.
#[derive(Debug, Clone, Serialize)]
pub struct RemeshReport {
    /// Faces of the remeshed surface.
    pub faces: usize,
    /// Quads among them.
    pub quads: usize,
    /// quads / faces.
    pub quad_share: f64,
    /// No boundary edge.
    pub closed: bool,
    /// 2-manifold.
    pub manifold: bool,
    /// Consistent winding.
    pub oriented: bool,
    /// Tubes, junctions, caps meshed.
    pub tubes: usize,
    /// Junctions meshed.
    pub junctions: usize,
    /// Caps meshed.
    pub caps: usize,
    /// Why the triangle surface was kept, if it was.
    pub fallback: Option<String>,
    /// Junctions that kept their smoothed triangles instead of the quad layout, and why.
    pub junction_fallbacks: Vec<String>,
    /// Components that kept their triangles (the others were remeshed), and why.
    pub component_fallbacks: Vec<String>,
    /// Two-sided Hausdorff distance of the remeshed surface (fan-triangulated) to the
    /// analytic truth, mm (phantom input with truth measurement only).
    pub hausdorff_to_truth_mm: Option<f64>,
    /// Mean distance of the remeshed surface's sample points to the analytic truth, mm
    /// (phantom input with truth measurement only).
    pub mesh_to_truth_mean_mm: Option<f64>,
    /// Mean distance of the truth's surface samples to the remeshed surface, mm.
    pub truth_to_mesh_mean_mm: Option<f64>,
}

impl From<&TubeMeshReport> for RemeshReport {
    fn from(r: &TubeMeshReport) -> Self {
        RemeshReport {
            faces: r.faces,
            quads: r.quads,
            quad_share: r.quad_share(),
            closed: r.closed,
            manifold: r.manifold,
            oriented: r.oriented,
            tubes: r.tubes,
            junctions: r.junctions,
            caps: r.caps,
            fallback: r.fallback.clone(),
            junction_fallbacks: r.junction_fallbacks.clone(),
            component_fallbacks: r.component_fallbacks.clone(),
            hausdorff_to_truth_mm: None,
            mesh_to_truth_mean_mm: None,
            truth_to_mesh_mean_mm: None,
        }
    }
}

/// Refuses `--remesh tubes` on a rectilinear slice axis (slices kept at their measured,
/// unevenly spaced positions): the skeleton and the distance transform step through a
/// uniform grid. The error names `--resample-slices`, which makes the axis uniform.
pub(super) fn check_uniform_slices(input: &Input, opts: &RunOptions) -> Result<()> {
    if let (Remesh::Tubes, Some(t)) = (opts.remesh, input.image.grid().slice_positions) {
        let (lo, hi) = t.step_range();
        return Err(Error::Usage(format!(
            "{}: --remesh tubes needs evenly spaced slices (its skeleton and distance \
             transform step through a uniform grid), and this series keeps its slices at their \
             measured positions (steps {lo:.4}..{hi:.4} mm); resample them first with \
             --resample-slices MM",
            input.source
        )));
    }
    Ok(())
}

/// The binary mask a surface was extracted from.
fn surface_mask(input: &Input, s: &ExtractedSurface, opts: &RunOptions) -> Volume<u8> {
    let mut mask = match (&input.image, opts.iso, opts.threshold) {
        (img, Some(iso), _) => super::threshold_mask(img, iso, None),
        (img, None, Some(t)) => super::threshold_mask(img, t.lo, t.hi),
        (Image::Labels(l), None, None) => l.mask_of(s.label),
        (img, None, None) => super::threshold_mask(img, 0.5, None),
    };
    if opts.keep != KeepRule::All {
        let copts = ComponentOptions {
            connectivity: opts.connectivity,
            keep: opts.keep,
        };
        components::filter_mask_in_place(&mut mask, &copts);
    }
    mask
}

/// The remesher's options: its defaults, with the run's overrides.
fn tube_mesh_options(opts: &RunOptions) -> TubeMeshOptions {
    let mut t = TubeMeshOptions::default();
    t.tubes.target_edge_mm = opts.remesh_edge_mm;
    if let Some(n) = opts.remesh_relax_iterations {
        t.relax.iterations = n;
    }
    t
}

/// Remeshes every surface when `opts.remesh` asks for it (`None` otherwise).
pub fn remesh_surfaces(
    input: &Input,
    surfaces: &[ExtractedSurface],
    opts: &RunOptions,
    timings: &mut Timings,
) -> Option<Vec<(PolyMesh, RemeshReport)>> {
    if opts.remesh == Remesh::None {
        return None;
    }
    let t = Instant::now();
    let steps = timings.start("remesh", surfaces.len(), "surfaces");
    let out = surfaces
        .iter()
        .map(|s| {
            let mask = surface_mask(input, s, opts);
            let (pm, r) = remesh_tubes(&mask, &s.mesh, &tube_mesh_options(opts));
            let mut rep = RemeshReport::from(&r);
            if let (true, Some(p)) = (opts.measure_truth, &input.phantom) {
                if p.labels().contains(&s.label) {
                    let (m2t, t2m) = super::truth_distances(p, s.label, &triangulate(&pm));
                    rep.hausdorff_to_truth_mm = Some(m2t.max.max(t2m.max));
                    rep.mesh_to_truth_mean_mm = Some(m2t.mean);
                    rep.truth_to_mesh_mean_mm = Some(t2m.mean);
                }
            }
            steps.step();
            (pm, rep)
        })
        .collect();
    timings.add("remesh", t);
    Some(out)
}

fn labelled(label: u16, pm: &PolyMesh) -> PolyMesh {
    let mut pm = pm.clone();
    pm.cell_data.retain(|(n, _)| n != "label");
    let nf = pm.num_faces();
    pm.cell_data
        .push(("label".into(), Attribute::I32(vec![label as i32; nf])));
    pm
}

/// Writes the remeshed surfaces (see the module docs); returns the file per surface.
pub fn write_remeshed(
    path: &Path,
    surfaces: &[ExtractedSurface],
    remeshed: &[(PolyMesh, RemeshReport)],
    opts: &RunOptions,
) -> Result<Vec<String>> {
    let fmt = Format::from_path(path)?;
    if opts.interfaces {
        return Err(Error::Usage(
            "--interfaces and --remesh tubes exclude each other".into(),
        ));
    }
    if let Some(parent) = path.parent() {
        if !parent.as_os_str().is_empty() && !parent.exists() {
            std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
        }
    }
    let vopts = VtkWriteOptions {
        space: opts.space,
        compress: opts.compress,
    };
    let polys: Vec<PolyMesh> = surfaces
        .iter()
        .zip(remeshed)
        .map(|(s, (pm, _))| labelled(s.label, pm))
        .collect();
    if fmt == Format::Vtm {
        // The multiblock index and triangle blocks, then each block rewritten with its
        // polygons.
        let blocks: Vec<(String, Mesh)> = surfaces
            .iter()
            .zip(&polys)
            .map(|(s, pm)| (s.name.clone(), triangulate(pm)))
            .collect();
        io::vtk::write_vtm(path, &blocks, &vopts)?;
        let names: Vec<&str> = surfaces.iter().map(|s| s.name.as_str()).collect();
        let dir = path.parent().unwrap_or(Path::new(""));
        let files: Vec<String> = io::vtk::vtm_block_files(path, &names)
            .iter()
            .map(|f| dir.join(f).display().to_string())
            .collect();
        for (f, pm) in files.iter().zip(&polys) {
            io::vtk::write_poly_vtp(Path::new(f), pm, &vopts)?;
        }
        return Ok(files);
    }
    let mut all = PolyMesh::default();
    for pm in &polys {
        all.append(pm);
    }
    match fmt {
        Format::Vtp => io::vtk::write_poly_vtp(path, &all, &vopts)?,
        Format::Vtk => io::vtk::write_legacy(path, &triangulate(&all), &vopts)?,
        Format::Stl => io::stl::write_stl(path, &triangulate(&all), opts.space)?,
        Format::Vtm => unreachable!(),
    }
    Ok(vec![path.display().to_string(); surfaces.len()])
}
