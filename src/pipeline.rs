//! The pipeline: the only place that chains stages.
//!
//! `load → (threshold) → select labels → extract per label → measure → write → report`.
//! Each stage is timed; the effective configuration and every measurement go into the
//! [`Report`], whose JSON form is the contract in DESIGN.md (`input`, `config`,
//! `timings_s`, `surfaces[]`).
//!
//! Smoothing, component filtering and decimation are not stages yet; `run` therefore
//! writes the raw extraction (the `raw` preset).

use crate::components::{self, ComponentOptions, ComponentReport, Connectivity, KeepRule};
use crate::decimate::balance::BalanceStats;
use crate::decimate::{
    decimate_qem, decimate_schroeder, DecimationStats, QemOptions, SchroederOptions,
};
use crate::error::{Error, Result};
use crate::extract::cuberille::{cuberille, CuberilleOptions};
use crate::extract::marching_cubes::{marching_cubes, McOptions};
use crate::extract::mask_field::gaussian_mask_field;
use crate::extract::precise_marching_cubes::{precise_marching_cubes, PmcOptions, PmcStats};
use crate::io::vtk::VtkWriteOptions;
use crate::io::{self, Image, Space};
use crate::mesh::{Attribute, Mesh};
use crate::metrics;
use crate::phantom::{self, Phantom};
use crate::shared_surface::SharedSurface;
use crate::smooth::{self as smoothing, SmoothStats};
use crate::volume::{LabelMap, Volume};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;
use std::time::Instant;

mod remesh_stage;
pub use remesh_stage::{Remesh, RemeshReport};

/// Surface extraction method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Method {
    /// Exposed voxel faces; exact voxel volume.
    Cuberille,
    /// Topologically consistent marching cubes.
    #[default]
    Mc,
    /// Precise marching cubes: marching cubes refined until every triangle is within
    /// `pmc_epsilon` voxel of the trilinear isosurface; masks are first Gaussian-filtered
    /// (`pmc_sigma_mm`).
    Pmc,
}

/// Which labels to extract. Written as `"all"` or a list `[1, 3]` in presets and reports.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(try_from = "LabelsRepr", into = "LabelsRepr")]
pub enum LabelSelection {
    /// Every non-zero label present.
    #[default]
    All,
    /// These labels (each must be present).
    List(Vec<u16>),
}

#[derive(Serialize, Deserialize)]
#[serde(untagged)]
enum LabelsRepr {
    Word(String),
    List(Vec<u16>),
}

impl TryFrom<LabelsRepr> for LabelSelection {
    type Error = String;
    fn try_from(r: LabelsRepr) -> std::result::Result<Self, String> {
        match r {
            LabelsRepr::Word(w) if w == "all" => Ok(LabelSelection::All),
            LabelsRepr::Word(w) => Err(format!(
                "labels = \"{w}\": expected \"all\" or a list of labels"
            )),
            LabelsRepr::List(v) if !v.is_empty() && v.iter().all(|&l| l > 0) => {
                Ok(LabelSelection::List(v))
            }
            LabelsRepr::List(_) => {
                Err("labels: expected a non-empty list of labels 1..65535".into())
            }
        }
    }
}

impl From<LabelSelection> for LabelsRepr {
    fn from(l: LabelSelection) -> Self {
        match l {
            LabelSelection::All => LabelsRepr::Word("all".into()),
            LabelSelection::List(v) => LabelsRepr::List(v),
        }
    }
}

/// The decimator, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum Decimator {
    /// Quadric edge collapse (Garland & Heckbert 1997).
    #[default]
    Qem,
    /// Vertex decimation (Schroeder, Zarge & Lorensen 1992).
    Schroeder,
}

/// The base smoother, by name.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum SmoothChoice {
    /// No smoothing.
    #[default]
    None,
    /// Laplace, uniform weights.
    Laplace,
    /// Taubin λ/μ.
    Taubin,
    /// Laplace + HC.
    Hc,
    /// Windowed sinc.
    Sinc,
}

/// How several labels are extracted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum MultiLabel {
    /// `shared` when the method is marching cubes and two selected labels touch
    /// (26-neighbourhood), else `separate`.
    #[default]
    Auto,
    /// One separating surface for all labels (`extract::multilabel`): touching labels
    /// share their interface vertices and faces; smoothing and decimation move them once.
    Shared,
    /// Each label extracted on its own by `method` (touching labels get two surfaces
    /// that may cross or leave gaps at the interface).
    Separate,
}

/// An intensity window `lo ≤ v ≤ hi` (`hi` open when absent) making a mask.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Threshold {
    /// Lower bound (inclusive).
    pub lo: f32,
    /// Upper bound (inclusive), none for open.
    pub hi: Option<f32>,
}

/// The effective configuration of a run; written into every report, read from presets
/// (TOML, every field optional: a missing field keeps its [`Default`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunOptions {
    /// Extractor.
    pub method: Method,
    /// Isovalue for scalar input: extract `{f = iso}` of the intensities (samples ≥ iso
    /// inside). `None` for label input (each label at 0.5 on its mask).
    pub iso: Option<f32>,
    /// Threshold window turning an intensity volume into a mask (label 1).
    pub threshold: Option<Threshold>,
    /// Labels to extract.
    pub labels: LabelSelection,
    /// DICOM SeriesInstanceUID to read when a folder holds several series.
    pub series_uid: Option<String>,
    /// Accept a gantry-tilted DICOM series (sheared grid) instead of refusing it.
    pub allow_tilt: bool,
    /// Frame of the written coordinates.
    pub space: Space,
    /// Connected-component filter per label: `all`, `largest`, `N` or `min=MM3`.
    #[serde(with = "keep_str")]
    pub keep: KeepRule,
    /// Voxel connectivity of the component filter (6, 18 or 26).
    pub connectivity: Connectivity,
    /// Several labels: `auto`, `shared` (shared interfaces) or `separate`.
    pub multilabel: MultiLabel,
    /// Also write the interface mesh (every shared face once, with `label_inside` /
    /// `label_outside` cell arrays) as a block `interfaces` of the `.vtm` output.
    pub interfaces: bool,
    /// Construction of the shared surface (`hybrid` or `dual-cells`, see
    /// `extract::multilabel`).
    pub shared_surface: crate::extract::multilabel::MultilabelMethod,
    /// Base smoother: `none`, `laplace`, `taubin`, `hc` or `sinc`.
    pub smooth: SmoothChoice,
    /// Smoothing iterations (Chebyshev terms for `sinc`); `None`: the smoother's default.
    pub iterations: Option<usize>,
    /// Pass band (`taubin`, `sinc`); `None`: the smoother's default.
    pub pass_band: Option<f64>,
    /// `iterations` on the shared multi-label surface; `None`: `iterations`. The hybrid
    /// shared surface is finer than marching cubes' (3×) but coarser than the dual cells,
    /// and the same filter rounds it differently, hence its own value (docs/smooth.md).
    pub shared_iterations: Option<usize>,
    /// `pass_band` on the shared multi-label surface; `None`: `pass_band`.
    pub shared_pass_band: Option<f64>,
    /// Restore the label's voxel volume (count × voxel volume) after smoothing.
    pub volume_correction: bool,
    /// Where the volume correction moves the surface: `displacement` (where smoothing
    /// moved it) or `uniform` (one offset everywhere).
    pub volume_correction_weights: smoothing::CorrectionWeights,
    /// Voxel-consistency constraint while smoothing (`smooth::voxel_band`): every vertex
    /// stays between the voxel centres around it and the result classifies every voxel
    /// centre as the extraction did.
    pub voxel_consistency: bool,
    /// Distance-aware constraint: safety margin in mm to the other labels (multi-label
    /// cases); `None` off.
    pub distance_aware: Option<f64>,
    /// Staircase-aware constraint: `Some(true)` on, `Some(false)` off, `None` automatic
    /// (on when the slice spacing exceeds 1.5× the in-plane spacing).
    pub staircase_aware: Option<bool>,
    /// Decimation: fraction of faces to remove (e.g. 0.9); `None` off unless
    /// `target_faces` or `max_error_mm` is set.
    pub decimate: Option<f64>,
    /// Decimation: faces to keep per label.
    pub target_faces: Option<usize>,
    /// Decimation: stop before the error would exceed this, mm.
    pub max_error_mm: Option<f64>,
    /// Decimation method.
    pub decimator: Decimator,
    /// QEM: region size of the region-parallel driver (`QemOptions::region_faces`;
    /// 0 = one global run); `None`: its default.
    pub qem_region_faces: Option<usize>,
    /// QEM: chord balancing of the output against its input (`QemOptions::balance`);
    /// `None`: on when the surface was smoothed, off on a raw extraction.
    pub qem_balance: Option<bool>,
    /// zlib-compress `.vtp` output.
    pub compress: bool,
    /// Also measure against the analytic truth when the input is a phantom.
    pub measure_truth: bool,
    /// Precise marching cubes: largest distance (voxels) of any triangle point to the
    /// trilinear isosurface.
    pub pmc_epsilon: f64,
    /// Precise marching cubes on masks/labels: σ (mm) of the Gaussian pre-filter that turns
    /// the mask into a smooth field (`extract::mask_field`); `None`: the finest voxel
    /// spacing.
    pub pmc_sigma_mm: Option<f64>,
    /// Remeshing after smoothing/decimation: `none` or `tubes` (vessel trees).
    pub remesh: Remesh,
    /// Remeshing (`tubes`): target edge length, mm; `None` = 2π·r_min / 8 (the
    /// [`crate::remesh::tubes::TubeOptions`] default).
    pub remesh_edge_mm: Option<f64>,
    /// Remeshing (`tubes`): tangential relaxation passes of the junction and cap
    /// vertices; `None` = the [`crate::remesh::relax::RelaxOptions`] default.
    pub remesh_relax_iterations: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            method: Method::Mc,
            iso: None,
            threshold: None,
            labels: LabelSelection::All,
            series_uid: None,
            allow_tilt: false,
            space: Space::Lps,
            keep: KeepRule::All,
            connectivity: Connectivity::Six,
            multilabel: MultiLabel::Auto,
            interfaces: false,
            shared_surface: Default::default(),
            smooth: SmoothChoice::None,
            iterations: None,
            pass_band: None,
            shared_iterations: None,
            shared_pass_band: None,
            volume_correction: false,
            volume_correction_weights: Default::default(),
            voxel_consistency: true,
            distance_aware: None,
            staircase_aware: None,
            decimate: None,
            target_faces: None,
            max_error_mm: None,
            decimator: Decimator::Qem,
            qem_region_faces: None,
            qem_balance: None,
            compress: true,
            measure_truth: true,
            pmc_epsilon: 0.01,
            pmc_sigma_mm: None,
            remesh: Remesh::None,
            remesh_edge_mm: None,
            remesh_relax_iterations: None,
        }
    }
}

/// True when `path` is a file with the DICOM Part 10 preamble (`DICM` at byte 128).
fn is_dicom_file(path: &Path) -> bool {
    use std::io::Read;
    let mut buf = [0u8; 132];
    std::fs::File::open(path)
        .and_then(|mut f| f.read_exact(&mut buf))
        .is_ok()
        && &buf[128..132] == b"DICM"
}

/// A loaded input: the image plus where it came from.
#[derive(Debug, Clone)]
pub struct Input {
    /// The image.
    pub image: Image,
    /// The input string as given (path or `phantom:NAME`).
    pub source: String,
    /// The phantom, when the input is one (for truth measurements).
    pub phantom: Option<Phantom>,
    /// Loader details (header fields) for reports and `info`.
    pub details: serde_json::Value,
    /// One mask per segment when a DICOM SEG's segments overlap (then `image` is their
    /// lossy union and [`extract_all`] extracts each mask on its own).
    pub masks: Option<Vec<io::dicom::SegMask>>,
}

/// Loads `INPUT`: a `.nii`/`.nii.gz` path, or `phantom:NAME` (a built-in phantom or a
/// phantom `.toml` path), voxelised on the fly.
///
/// `series_uid` picks one series when a DICOM folder holds several.
pub fn load_input(source: &str, series_uid: Option<&str>) -> Result<Input> {
    let dopts = io::dicom::DicomReadOptions {
        series_uid: series_uid.map(str::to_string),
        ..Default::default()
    };
    load_input_with(source, &dopts)
}

/// [`load_input`] with every DICOM reading option (series, tilt, spacing tolerance).
pub fn load_input_with(source: &str, dopts: &io::dicom::DicomReadOptions) -> Result<Input> {
    if let Some(name) = source.strip_prefix("phantom:") {
        let ph = phantom::load(name)?;
        let labels = ph.voxelise();
        let details = serde_json::json!({
            "kind": "phantom",
            "name": ph.name,
            "description": ph.description,
        });
        return Ok(Input {
            image: Image::Labels(labels),
            source: source.to_string(),
            phantom: Some(ph),
            details,
            masks: None,
        });
    }
    let path = Path::new(source);
    let lower = source.to_ascii_lowercase();
    let is_nifti = lower.ends_with(".nii") || lower.ends_with(".nii.gz");
    if path.is_dir() || (!is_nifti && is_dicom_file(path)) {
        let d = io::dicom::read_input(path, dopts)?;
        let (image, info) = (d.image, d.info);
        let mut details = serde_json::to_value(&info).unwrap_or_default();
        if let Some(o) = details.as_object_mut() {
            o.insert("format".into(), "dicom".into());
        }
        return Ok(Input {
            image,
            source: source.to_string(),
            phantom: None,
            details,
            masks: d.masks,
        });
    }
    if !is_nifti {
        if !path.exists() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
            ));
        }
        return Err(Error::Usage(format!(
            "{source}: unsupported input; expected a .nii/.nii.gz file, a DICOM file (SEG) or a folder of \
             DICOM slices, or phantom:NAME"
        )));
    }
    let (image, info) = io::nifti::read(path)?;
    let mut details = serde_json::to_value(&info).unwrap_or_default();
    if let Some(o) = details.as_object_mut() {
        o.insert("kind".into(), "nifti".into());
    }
    Ok(Input {
        image,
        source: source.to_string(),
        phantom: None,
        details,
        masks: None,
    })
}

/// Stage timings in seconds, in execution order.
#[derive(Debug, Clone, Default, Serialize)]
pub struct Timings(pub Vec<(String, f64)>);

impl Timings {
    /// Adds the time since `t` to `stage` (told to the stage observer, if any).
    pub fn add(&mut self, stage: &str, t: Instant) {
        STAGE_OBSERVER.with(|o| {
            if let Some(f) = o.borrow().as_ref() {
                f(stage)
            }
        });
        let s = t.elapsed().as_secs_f64();
        if let Some(e) = self.0.iter_mut().find(|(n, _)| n == stage) {
            e.1 += s;
        } else {
            self.0.push((stage.to_string(), s));
        }
    }
}

/// A stage observer (see [`with_stage_observer`]).
pub type StageObserver = Box<dyn Fn(&str)>;

thread_local! {
    static STAGE_OBSERVER: std::cell::RefCell<Option<StageObserver>> =
        const { std::cell::RefCell::new(None) };
}

/// Runs `f` with `observer` told the name of each stage as it finishes (on this thread:
/// the stages of one [`run`] are timed on the thread that called it). For progress
/// display in `batch`; the observer must be cheap.
pub fn with_stage_observer<R>(observer: StageObserver, f: impl FnOnce() -> R) -> R {
    let prev = STAGE_OBSERVER.with(|o| o.replace(Some(observer)));
    struct Restore(Option<Option<StageObserver>>);
    impl Drop for Restore {
        fn drop(&mut self) {
            let prev = self.0.take().flatten();
            STAGE_OBSERVER.with(|o| *o.borrow_mut() = prev);
        }
    }
    let _restore = Restore(Some(prev));
    f()
}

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
    /// Voxel count × voxel volume, mm³.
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
    /// One entry per surface.
    pub surfaces: Vec<SurfaceReport>,
}

/// One extracted surface.
#[derive(Debug, Clone)]
pub struct ExtractedSurface {
    /// Label value.
    pub label: u16,
    /// Label name.
    pub name: String,
    /// The surface.
    pub mesh: Mesh,
    /// Voxels of the label after component filtering.
    pub voxel_count: usize,
    /// What the component filter kept and dropped (when `keep` is not `all`).
    pub components: Option<ComponentReport>,
    /// Smoothing statistics, when it ran.
    pub smoothing: Option<SmoothStats>,
    /// Decimation statistics, when it ran.
    pub decimation: Option<DecimationStats>,
    /// Hausdorff distance extracted ↔ final, when a later stage changed the mesh.
    pub hausdorff_to_extracted_mm: Option<f64>,
    /// What precise marching cubes did (method `pmc`).
    pub pmc: Option<PmcStats>,
}

/// Result of [`extract_all`]: one mesh per label, with its report.
#[derive(Debug, Clone)]
pub struct Extracted {
    /// One per label.
    pub surfaces: Vec<ExtractedSurface>,
    /// Voxel volume, mm³.
    pub voxel_volume: f64,
    /// The shared multi-label surface when the labels were extracted together
    /// ([`MultiLabel::Shared`]); `surfaces[i].mesh` are its label meshes, rebuilt after
    /// every stage that moves it.
    pub shared: Option<SharedSurface>,
}

/// The grid as JSON (for reports and `info`).
pub fn grid_json(g: &crate::volume::Grid) -> serde_json::Value {
    let d = g.direction.to_cols_array_2d();
    serde_json::json!({
        "dims": g.dims,
        "spacing_mm": g.spacing,
        "origin_lps_mm": g.origin.to_array(),
        "direction_columns": d,
        "slice_normal": g.slice_normal().to_array(),
        "slice_spacing_mm": g.slice_spacing(),
        "voxel_volume_mm3": g.voxel_volume(),
        "frame": "LPS",
    })
}

fn select_labels(
    present: &[(u16, usize)],
    sel: &LabelSelection,
    source: &str,
) -> Result<Vec<(u16, usize)>> {
    match sel {
        LabelSelection::All => Ok(present.to_vec()),
        LabelSelection::List(ls) => ls
            .iter()
            .map(|l| {
                present
                    .iter()
                    .find(|(p, _)| p == l)
                    .copied()
                    .ok_or_else(|| {
                        let have: Vec<String> =
                            present.iter().map(|(p, _)| p.to_string()).collect();
                        Error::Usage(format!(
                            "{source}: label {l} is not present (labels present: {})",
                            have.join(",")
                        ))
                    })
            })
            .collect(),
    }
}

/// Extracts one surface per selected label (or one iso/threshold surface).
pub fn extract_all(input: &Input, opts: &RunOptions, timings: &mut Timings) -> Result<Extracted> {
    let grid = *input.image.grid();
    let voxel_volume = grid.voxel_volume();
    let src = &input.source;
    let mut surfaces = Vec::new();

    if opts.method == Method::Pmc {
        if !(opts.pmc_epsilon.is_finite() && opts.pmc_epsilon > 0.0) {
            return Err(Error::Usage(format!(
                "pmc_epsilon {}: expected a distance > 0 voxel",
                opts.pmc_epsilon
            )));
        }
        if let Some(s) = opts.pmc_sigma_mm.filter(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(Error::Usage(format!(
                "pmc_sigma_mm {s}: expected a Gaussian σ ≥ 0 mm"
            )));
        }
    }

    // Scalar route: an isosurface of the intensities.
    if let Some(iso) = opts.iso {
        if opts.threshold.is_some() {
            return Err(Error::Usage(
                "--iso and --threshold exclude each other".into(),
            ));
        }
        if !iso.is_finite() {
            return Err(Error::Usage(format!(
                "--iso {iso}: expected a finite value"
            )));
        }
        let t = Instant::now();
        let mut pmc = None;
        let (mesh, count) = match (&input.image, opts.method) {
            (img, Method::Pmc) => {
                let f32v = match img {
                    Image::Scalar(v) => v.clone(),
                    Image::Labels(l) => Volume::from_fortran_vec(
                        l.volume.grid,
                        l.volume
                            .as_fortran_slice()
                            .iter()
                            .map(|&x| x as f32)
                            .collect(),
                    ),
                };
                let count = f32v
                    .as_fortran_slice()
                    .iter()
                    .filter(|&&x| x >= iso)
                    .count();
                let (m, st) = precise_marching_cubes(&f32v, &pmc_options(opts, iso));
                pmc = Some(st);
                (m, count)
            }
            (Image::Scalar(v), Method::Mc) => (
                marching_cubes(v, &McOptions { iso }),
                v.as_fortran_slice().iter().filter(|&&x| x >= iso).count(),
            ),
            (Image::Labels(l), Method::Mc) => {
                let v = &l.volume;
                (
                    marching_cubes(v, &McOptions { iso }),
                    v.as_fortran_slice()
                        .iter()
                        .filter(|&&x| x as f32 >= iso)
                        .count(),
                )
            }
            (img, Method::Cuberille) => {
                let mask = threshold_mask(img, iso, None);
                let c = count_nonzero(&mask);
                (cuberille(&mask, &CuberilleOptions::default()), c)
            }
        };
        timings.add("extract", t);
        let (mesh, components) = match opts.keep {
            KeepRule::All => (mesh, None),
            keep => {
                let t = Instant::now();
                let (m, r) = components::filter_mesh(&mesh, &keep);
                timings.add("components", t);
                (m, Some(r))
            }
        };
        surfaces.push(ExtractedSurface {
            label: 1,
            name: format!("iso_{iso}"),
            mesh,
            voxel_count: count,
            components,
            smoothing: None,
            decimation: None,
            hausdorff_to_extracted_mm: None,
            pmc,
        });
        return finish(surfaces, voxel_volume, src);
    }

    // Overlapping DICOM SEG segments: one mask each, extracted on its own.
    if let (Some(masks), None) = (&input.masks, opts.threshold) {
        let present: Vec<(u16, usize)> = masks
            .iter()
            .map(|m| (m.info.number, count_nonzero(&m.mask)))
            .filter(|(_, c)| *c > 0)
            .collect();
        for (label, count) in select_labels(&present, &opts.labels, src)? {
            let m = masks
                .iter()
                .find(|m| m.info.number == label)
                .expect("selected from masks");
            let mut mask = m.mask.clone();
            let s = surface_of_mask(&mut mask, label, &m.info.label, count, opts, timings);
            surfaces.push(s);
        }
        return finish(surfaces, voxel_volume, src);
    }

    // Label route.
    let t = Instant::now();
    let owned;
    let labels: &LabelMap = match (&input.image, opts.threshold) {
        (img, Some(Threshold { lo, hi })) => {
            if !lo.is_finite() || hi.is_some_and(|h| !h.is_finite() || h < lo) {
                return Err(Error::Usage(format!(
                    "--threshold {lo}:{hi:?}: expected finite LO ≤ HI"
                )));
            }
            owned = LabelMap::new(threshold_as::<u16>(img, lo, hi));
            &owned
        }
        (Image::Labels(l), None) => l,
        (Image::Scalar(_), None) => {
            return Err(Error::Usage(format!(
                "{src}: the image holds intensities (float or scaled values), not labels; \
                 give --iso VALUE or --threshold LO[:HI]"
            )))
        }
    };
    let present = labels.label_counts();
    timings.add("labels", t);
    if present.is_empty() {
        return Err(Error::Empty(format!(
            "{src}: the segmentation is empty (no non-zero voxel)"
        )));
    }
    let chosen = select_labels(&present, &opts.labels, src)?;
    let shared = match opts.multilabel {
        MultiLabel::Separate => false,
        MultiLabel::Shared => chosen.len() > 1,
        MultiLabel::Auto => {
            chosen.len() > 1 && opts.method == Method::Mc && {
                let t = Instant::now();
                let ls: Vec<u16> = chosen.iter().map(|c| c.0).collect();
                let touch = labels_touch(labels, &ls);
                timings.add("labels", t);
                touch
            }
        }
    };
    if shared {
        return extract_shared(labels, &chosen, opts, timings, src, voxel_volume);
    }
    let mut mask = Volume::<u8>::zeros(grid);
    for (label, count) in chosen {
        let t = Instant::now();
        labels.mask_into(label, &mut mask);
        timings.add("labels", t);
        let name = labels.name_of(label);
        surfaces.push(surface_of_mask(
            &mut mask, label, &name, count, opts, timings,
        ));
    }
    finish(surfaces, voxel_volume, src)
}

/// True when two of `labels` are 26-neighbours somewhere in `map`.
pub fn labels_touch(map: &LabelMap, labels: &[u16]) -> bool {
    let mut sel = vec![false; 65536];
    for &l in labels {
        sel[l as usize] = true;
    }
    let [nx, ny, nz] = map.volume.grid.dims;
    let d = map.volume.as_fortran_slice();
    let at = |i: usize, j: usize, k: usize| d[i + nx * (j + ny * k)];
    // Half of the 26 offsets (the other half is the same pair seen from the other side).
    let mut offs = Vec::new();
    for dk in -1i64..=1 {
        for dj in -1i64..=1 {
            for di in -1i64..=1 {
                if (dk, dj, di) > (0, 0, 0) {
                    offs.push((di, dj, dk));
                }
            }
        }
    }
    (0..nz).into_par_iter().any(|k| {
        for j in 0..ny {
            for i in 0..nx {
                let a = at(i, j, k);
                if a == 0 || !sel[a as usize] {
                    continue;
                }
                for &(di, dj, dk) in &offs {
                    let (x, y, z) = (i as i64 + di, j as i64 + dj, k as i64 + dk);
                    if x < 0 || y < 0 || x >= nx as i64 || y >= ny as i64 || z >= nz as i64 {
                        continue;
                    }
                    let b = at(x as usize, y as usize, z as usize);
                    if b != a && b != 0 && sel[b as usize] {
                        return true;
                    }
                }
            }
        }
        false
    })
}

/// The shared route: component filtering per label on a copy of the map, then one
/// separating surface for all chosen labels.
fn extract_shared(
    labels: &LabelMap,
    chosen: &[(u16, usize)],
    opts: &RunOptions,
    timings: &mut Timings,
    src: &str,
    voxel_volume: f64,
) -> Result<Extracted> {
    use crate::extract::multilabel::{separating_surface, MultilabelOptions};
    let owned;
    let mut counts: Vec<(u16, usize, Option<ComponentReport>)> =
        chosen.iter().map(|&(l, c)| (l, c, None)).collect();
    let map = match opts.keep {
        KeepRule::All => labels,
        keep => {
            let t = Instant::now();
            let mut m = labels.clone();
            let mut mask = Volume::<u8>::zeros(m.volume.grid);
            for entry in &mut counts {
                m.mask_into(entry.0, &mut mask);
                let copts = ComponentOptions {
                    connectivity: opts.connectivity,
                    keep,
                };
                let r = components::filter_mask_in_place(&mut mask, &copts);
                let label = entry.0;
                m.volume
                    .data
                    .iter_mut()
                    .zip(mask.data.iter())
                    .for_each(|(v, &k)| {
                        if *v == label && k == 0 {
                            *v = 0;
                        }
                    });
                entry.1 = r.kept_count as usize;
                entry.2 = Some(r);
            }
            timings.add("components", t);
            owned = m;
            &owned
        }
    };
    let t = Instant::now();
    let ls: Vec<u16> = counts.iter().map(|c| c.0).collect();
    let shared = separating_surface(
        map,
        &ls,
        &MultilabelOptions {
            method: opts.shared_surface,
        },
    );
    timings.add("extract", t);
    let surfaces = counts
        .into_iter()
        .map(|(label, voxel_count, components)| ExtractedSurface {
            label,
            name: labels.name_of(label),
            mesh: shared.label_mesh(label).0,
            voxel_count,
            components,
            smoothing: None,
            decimation: None,
            hausdorff_to_extracted_mm: None,
            pmc: None,
        })
        .collect();
    let mut ex = finish(surfaces, voxel_volume, src)?;
    ex.shared = Some(shared);
    Ok(ex)
}

/// Component filter (when `keep` is not `all`) and extraction of one label's mask.
fn surface_of_mask(
    mask: &mut Volume<u8>,
    label: u16,
    name: &str,
    count: usize,
    opts: &RunOptions,
    timings: &mut Timings,
) -> ExtractedSurface {
    let (voxel_count, components) = match opts.keep {
        KeepRule::All => (count, None),
        keep => {
            let t = Instant::now();
            let copts = ComponentOptions {
                connectivity: opts.connectivity,
                keep,
            };
            let r = components::filter_mask_in_place(mask, &copts);
            timings.add("components", t);
            (r.kept_count as usize, Some(r))
        }
    };
    let t = Instant::now();
    let mut pmc = None;
    let mesh = match opts.method {
        Method::Cuberille => cuberille(mask, &CuberilleOptions::default()),
        Method::Mc => marching_cubes(mask, &McOptions::default()),
        Method::Pmc => {
            let sigma = opts.pmc_sigma_mm.unwrap_or_else(|| {
                mask.grid
                    .spacing
                    .iter()
                    .cloned()
                    .fold(f64::INFINITY, f64::min)
            });
            let field = gaussian_mask_field(mask, sigma);
            let (m, st) = precise_marching_cubes(&field, &pmc_options(opts, 0.5));
            pmc = Some(st);
            m
        }
    };
    timings.add("extract", t);
    ExtractedSurface {
        label,
        name: name.to_string(),
        mesh,
        voxel_count,
        components,
        smoothing: None,
        decimation: None,
        hausdorff_to_extracted_mm: None,
        pmc,
    }
}

/// The precise-marching-cubes options of a run at `iso`.
fn pmc_options(opts: &RunOptions, iso: f32) -> PmcOptions {
    PmcOptions {
        iso,
        epsilon: opts.pmc_epsilon,
        ..Default::default()
    }
}

fn finish(surfaces: Vec<ExtractedSurface>, voxel_volume: f64, src: &str) -> Result<Extracted> {
    if let Some(l) = surfaces
        .iter()
        .find(|s| s.mesh.num_faces() == 0)
        .map(|s| s.label)
    {
        return Err(Error::Empty(format!(
            "{src}: label {l} produced an empty surface"
        )));
    }
    Ok(Extracted {
        surfaces,
        voxel_volume,
        shared: None,
    })
}

fn count_nonzero(m: &Volume<u8>) -> usize {
    m.as_fortran_slice().iter().filter(|&&v| v != 0).count()
}

/// A mask of the samples in `[lo, hi]` (`hi` open when `None`).
pub fn threshold_mask(img: &Image, lo: f32, hi: Option<f32>) -> Volume<u8> {
    threshold_as(img, lo, hi)
}

/// The samples in `[lo, hi]` as 1, others 0, in the output type `O` (a `u8` mask or a
/// `u16` label map, built in one parallel pass without an intermediate copy).
fn threshold_as<O: From<bool> + Send>(img: &Image, lo: f32, hi: Option<f32>) -> Volume<O> {
    let hi = hi.unwrap_or(f32::INFINITY);
    let inside = |x: f32| O::from(x >= lo && x <= hi);
    let vals: Vec<O> = match img {
        Image::Scalar(v) => v
            .as_fortran_slice()
            .par_iter()
            .map(|&x| inside(x))
            .collect(),
        Image::Labels(l) => l
            .volume
            .as_fortran_slice()
            .par_iter()
            .map(|&x| inside(x as f32))
            .collect(),
    };
    Volume::from_fortran_vec(*img.grid(), vals)
}

/// Output format, from the file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    /// XML PolyData.
    Vtp,
    /// Legacy VTK 4.2 binary.
    Vtk,
    /// Binary STL.
    Stl,
    /// Multiblock: one `.vtp` per label.
    Vtm,
}

impl Format {
    /// Chooses the format from the output path's extension.
    pub fn from_path(p: &Path) -> Result<Format> {
        let ext = p
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase())
            .unwrap_or_default();
        match ext.as_str() {
            "vtp" => Ok(Format::Vtp),
            "vtk" => Ok(Format::Vtk),
            "stl" => Ok(Format::Stl),
            "vtm" => Ok(Format::Vtm),
            _ => Err(Error::Usage(format!(
                "{}: unknown output format; expected .vtp, .vtk, .stl or .vtm",
                p.display()
            ))),
        }
    }
}

/// Writes the surfaces: `.vtm` one block per label (plus a block `interfaces` with the
/// shared interface mesh when `opts.interfaces` and the labels were extracted together);
/// otherwise all labels in one mesh with a `label` cell array. Returns the file written
/// for each surface.
pub fn write_surfaces(
    path: &Path,
    surfaces: &[ExtractedSurface],
    shared: Option<&SharedSurface>,
    opts: &RunOptions,
) -> Result<Vec<String>> {
    let fmt = Format::from_path(path)?;
    if opts.interfaces && fmt != Format::Vtm {
        return Err(Error::Usage(format!(
            "{}: --interfaces writes the interface mesh as a block of a .vtm output; \
             give an output ending in .vtm",
            path.display()
        )));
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
    let labelled = |label: u16, m: &Mesh| {
        let mut m = m.clone();
        m.set_cell_data("label", Attribute::I32(vec![label as i32; m.num_faces()]));
        m
    };
    match fmt {
        Format::Vtm => {
            let mut blocks: Vec<(String, Mesh)> = surfaces
                .iter()
                .map(|s| (s.name.clone(), labelled(s.label, &s.mesh)))
                .collect();
            if let (true, Some(sh)) = (opts.interfaces, shared) {
                blocks.push(("interfaces".to_string(), sh.interface_mesh()));
            }
            io::vtk::write_vtm(path, &blocks, &vopts)?;
            let names: Vec<&str> = surfaces.iter().map(|s| s.name.as_str()).collect();
            let dir = path.parent().unwrap_or(Path::new(""));
            Ok(io::vtk::vtm_block_files(path, &names)
                .iter()
                .map(|f| dir.join(f).display().to_string())
                .collect())
        }
        _ => {
            let mut all = Mesh::default();
            for s in surfaces {
                all.append(&labelled(s.label, &s.mesh));
            }
            match fmt {
                Format::Vtp => io::vtk::write_vtp(path, &all, &vopts)?,
                Format::Vtk => io::vtk::write_legacy(path, &all, &vopts)?,
                Format::Stl => io::stl::write_stl(path, &all, opts.space)?,
                Format::Vtm => unreachable!(),
            }
            Ok(vec![path.display().to_string(); surfaces.len()])
        }
    }
}

/// Distances between a mesh and a phantom label's analytic surface, both ways:
/// mesh → truth is |SDF| at mesh samples; truth → mesh starts from true-surface samples
/// spaced half the smallest voxel spacing.
pub fn truth_distances(
    p: &Phantom,
    label: u16,
    mesh: &Mesh,
) -> (metrics::DistanceStats, metrics::DistanceStats) {
    // The painted region: where a later label is painted over this one, that part of its
    // shapes is not its truth (a label inside another, blobs painted over each other).
    let region = p.painted(label);
    let sdf = |q: glam::DVec3| region.sdf(q);
    let m2t = metrics::distance_to_sdf(mesh, &sdf);
    let spacing = p.grid.spacing.iter().cloned().fold(f64::INFINITY, f64::min) * 0.5;
    let t2m = metrics::distance_points_to_mesh(&p.painted_surface_samples(label, spacing), mesh);
    (m2t, t2m)
}

/// Measures a surface (and its truth error when the input is a phantom).
pub fn measure(
    label: u16,
    name: &str,
    mesh: &Mesh,
    voxel_count: usize,
    voxel_volume: f64,
    phantom: Option<&Phantom>,
) -> SurfaceReport {
    let topo = metrics::topology(mesh);
    let volume = metrics::enclosed_volume(mesh);
    let truth = phantom.filter(|p| p.labels().contains(&label)).map(|p| {
        let exact = p.exact_volume(label);
        let (m2t, t2m) = truth_distances(p, label, mesh);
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
        voxel_volume_mm3: voxel_count as f64 * voxel_volume,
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

/// Runs a whole case: load, extract, write (when `output` is given), measure, and
/// return the report. The report is also written to `report_path` when given.
pub fn run(
    source: &str,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
) -> Result<Report> {
    if let Some(o) = output {
        Format::from_path(o)?;
    }
    let mut timings = Timings::default();
    let t = Instant::now();
    let dopts = io::dicom::DicomReadOptions {
        series_uid: opts.series_uid.clone(),
        allow_tilt: opts.allow_tilt,
        ..Default::default()
    };
    let input = load_input_with(source, &dopts)?;
    timings.add("load", t);
    run_loaded(&input, output, report_path, opts, timings)
}

/// [`run`] after the load: `input` as [`load_input`] gave it (a caller may have edited
/// it, e.g. renamed labels), `timings` holding the load stage.
pub fn run_loaded(
    input: &Input,
    output: Option<&Path>,
    report_path: Option<&Path>,
    opts: &RunOptions,
    mut timings: Timings,
) -> Result<Report> {
    let source = input.source.as_str();
    if let Some(o) = output {
        Format::from_path(o)?;
    }
    if let Some(e) = opts.remesh_edge_mm {
        if !(e.is_finite() && e > 0.0) {
            return Err(Error::Usage(format!(
                "--remesh-edge {e}: expected a positive edge length in mm"
            )));
        }
    }
    let mut ex = extract_all(input, opts, &mut timings)?;
    post_process(&mut ex, input.image.grid(), opts, &mut timings);
    let remeshed = remesh_stage::remesh_surfaces(input, &ex.surfaces, opts, &mut timings);
    let files = match output {
        Some(o) => {
            let t = Instant::now();
            let f = match &remeshed {
                Some(r) => remesh_stage::write_remeshed(o, &ex.surfaces, r, opts)?,
                None => write_surfaces(o, &ex.surfaces, ex.shared.as_ref(), opts)?,
            };
            timings.add("write", t);
            f.into_iter().map(Some).collect()
        }
        None => vec![None; ex.surfaces.len()],
    };
    let t = Instant::now();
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
                ex.voxel_volume,
                ph,
            );
            r.file = f;
            r.components = x.components.clone();
            r.smoothing = x.smoothing.clone();
            r.decimation = x.decimation.clone();
            r.hausdorff_to_extracted_mm = x.hausdorff_to_extracted_mm;
            r.pmc = x.pmc.clone();
            r.remesh = remeshed.as_ref().map(|v| v[i].1.clone());
            r
        })
        .collect();
    timings.add("measure", t);
    let report = Report {
        medsurf_version: env!("CARGO_PKG_VERSION").to_string(),
        input: source.to_string(),
        input_details: input.details.clone(),
        grid: grid_json(input.image.grid()),
        config: opts.clone(),
        output: output.map(|o| o.display().to_string()),
        timings_s: timings
            .0
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::json!(v)))
            .collect(),
        surfaces,
    };
    if let Some(rp) = report_path {
        write_report(rp, &report)?;
    }
    Ok(report)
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

/// Built-in presets: `(name, TOML text)`. A preset sets any [`RunOptions`] field; flags on
/// the command line override it.
pub const PRESETS: &[(&str, &str)] = &[
    ("raw", include_str!("../presets/raw.toml")),
    (
        "surgical-planning",
        include_str!("../presets/surgical-planning.toml"),
    ),
    ("preview", include_str!("../presets/preview.toml")),
    ("vessels", include_str!("../presets/vessels.toml")),
];

/// The preset `run` uses when none is given (DESIGN.md).
pub const DEFAULT_PRESET: &str = "surgical-planning";

/// Loads a preset by built-in name or from a `.toml` path.
pub fn load_preset(name_or_path: &str) -> Result<RunOptions> {
    let (text, source) = match PRESETS.iter().find(|(n, _)| *n == name_or_path) {
        Some((_, t)) => (t.to_string(), format!("preset {name_or_path}")),
        None if name_or_path.ends_with(".toml") => (
            std::fs::read_to_string(name_or_path).map_err(|e| Error::io(name_or_path, e))?,
            name_or_path.to_string(),
        ),
        None => {
            let names: Vec<&str> = PRESETS.iter().map(|(n, _)| *n).collect();
            return Err(Error::Usage(format!(
                "--preset {name_or_path}: unknown preset; built-in presets: {} (or a .toml file)",
                names.join(", ")
            )));
        }
    };
    toml::from_str(&text).map_err(|e| Error::Usage(format!("{source}: {e}")))
}

/// `KeepRule` in presets and reports as its CLI syntax (`"largest"`, `"3"`, `"min=50"`).
mod keep_str {
    use crate::components::KeepRule;
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(k: &KeepRule, s: S) -> Result<S::Ok, S::Error> {
        s.collect_str(k)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<KeepRule, D::Error> {
        let text = String::deserialize(d)?;
        text.parse()
            .map_err(|e: crate::components::ParseKeepError| serde::de::Error::custom(e.0))
    }
}

/// Smoothing (with its constraints) and decimation, per surface, in place.
///
/// Distance-aware smoothing runs the labels one after another, each against the current
/// (already smoothed) surfaces of the others, so the guard holds between final surfaces.
/// Decimation protects the vertices inside the distance-aware margin.
pub fn post_process(
    ex: &mut Extracted,
    grid: &crate::volume::Grid,
    opts: &RunOptions,
    timings: &mut Timings,
) {
    use smoothing::{Constraint, DistanceAware, SmoothOptions, StaircaseAware, VolumeCorrection};
    let smoothing_on = opts.smooth != SmoothChoice::None || opts.volume_correction;
    let decimating =
        opts.decimate.is_some() || opts.target_faces.is_some() || opts.max_error_mm.is_some();
    if !smoothing_on && !decimating {
        return;
    }
    let originals: Vec<Mesh> = ex.surfaces.iter().map(|s| s.mesh.clone()).collect();
    let multi = ex.surfaces.len() > 1;
    let method = smooth_method(opts);
    let in_plane = grid.spacing[0].max(grid.spacing[1]);
    let staircase = opts
        .staircase_aware
        .unwrap_or(grid.slice_spacing() > 1.5 * in_plane);
    if ex.shared.is_some() {
        let shared_opts = RunOptions {
            iterations: opts.shared_iterations.or(opts.iterations),
            pass_band: opts.shared_pass_band.or(opts.pass_band),
            ..opts.clone()
        };
        let method = smooth_method(&shared_opts);
        post_process_shared(ex, grid, opts, method, staircase, timings);
        hausdorff_to_originals(ex, &originals, timings);
        return;
    }
    if smoothing_on {
        let t = Instant::now();
        for i in 0..ex.surfaces.len() {
            let mesh = std::mem::take(&mut ex.surfaces[i].mesh);
            let volume_correction = if opts.volume_correction {
                VolumeCorrection::ToValue(ex.surfaces[i].voxel_count as f64 * ex.voxel_volume)
            } else {
                VolumeCorrection::Off
            };
            let sopts = SmoothOptions {
                method: method.clone(),
                volume_correction,
                correction_weights: opts.volume_correction_weights,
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
        }
        timings.add("smooth", t);
    }
    if decimating {
        let t = Instant::now();
        let protected: Vec<Vec<bool>> = (0..ex.surfaces.len())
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
            .collect();
        ex.surfaces
            .par_iter_mut()
            .zip(protected)
            .for_each(|(s, protected)| {
                let reduction = match (opts.decimate, opts.target_faces) {
                    (Some(r), _) => Some(r),
                    (None, None) => Some(1.0),
                    (None, Some(_)) => None,
                };
                let max_error = opts.max_error_mm.unwrap_or(f64::INFINITY);
                let (m, stats) = match opts.decimator {
                    Decimator::Qem => {
                        let mut q = QemOptions {
                            protected,
                            target_faces: opts.target_faces,
                            max_error_mm: max_error,
                            ..Default::default()
                        };
                        q.reduction = reduction.unwrap_or(q.reduction);
                        q.region_faces = opts.qem_region_faces.unwrap_or(q.region_faces);
                        q.balance = opts.qem_balance.unwrap_or(smoothing_on);
                        let (m, st) = decimate_qem(&s.mesh, &q);
                        (m, DecimationStats::Qem(st))
                    }
                    Decimator::Schroeder => {
                        let mut q = SchroederOptions {
                            protected,
                            target_faces: opts.target_faces,
                            max_error_mm: max_error,
                            ..Default::default()
                        };
                        q.reduction = reduction.unwrap_or(q.reduction);
                        let (m, st) = decimate_schroeder(&s.mesh, &q);
                        (m, DecimationStats::Schroeder(st))
                    }
                };
                s.mesh = m;
                s.decimation = Some(stats);
            });
        timings.add("decimate", t);
    }
    hausdorff_to_originals(ex, &originals, timings);
}

/// `hausdorff_to_extracted_mm` of every surface against its extracted original.
fn hausdorff_to_originals(ex: &mut Extracted, originals: &[Mesh], timings: &mut Timings) {
    let t = Instant::now();
    ex.surfaces
        .par_iter_mut()
        .zip(originals.par_iter())
        .for_each(|(s, o)| s.hausdorff_to_extracted_mm = Some(vertex_hausdorff(&s.mesh, o)));
    timings.add("measure", t);
}

/// Vertex-sampled two-sided Hausdorff distance between `a` and `b` (exact point-to-
/// triangle distances from every vertex of each to the other surface): cheap enough for
/// million-triangle cases; dense-sample Hausdorff is `medsurf compare`'s job.
///
/// When `a` is `b` with moved vertices (same triangles: smoothing without decimation) the
/// result is the same maximum, found with few exact queries: the distance of vertex `i`
/// to the triangles around its own copy in the other mesh is an upper bound `u_i` (≤ the
/// vertex's displacement); vertices are then queried exactly in decreasing `u_i`, each
/// bounded by its `u_i`, until `u_i` falls to the largest exact distance found — no later
/// vertex can exceed it.
fn vertex_hausdorff(a: &Mesh, b: &Mesh) -> f64 {
    let pts = |m: &Mesh| m.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
    if a.triangles != b.triangles || a.positions.len() != b.positions.len() {
        let x = metrics::distance_points_to_mesh(&pts(a), b);
        let y = metrics::distance_points_to_mesh(&pts(b), a);
        return x.max.max(y.max);
    }
    if a.positions == b.positions {
        return 0.0;
    }
    // Vertex → incident faces (CSR), shared by both meshes.
    let n = a.positions.len();
    let mut start = vec![0u32; n + 1];
    for t in &a.triangles {
        for &v in t {
            start[v as usize + 1] += 1;
        }
    }
    for i in 0..n {
        start[i + 1] += start[i];
    }
    let mut fill = start.clone();
    let mut faces = vec![0u32; start[n] as usize];
    for (f, t) in a.triangles.iter().enumerate() {
        for &v in t {
            faces[fill[v as usize] as usize] = f as u32;
            fill[v as usize] += 1;
        }
    }
    let one_way = |from: &Mesh, to: &Mesh| -> f64 {
        let upper: Vec<(f64, u32)> = (0..n)
            .into_par_iter()
            .map(|i| {
                let p = from.positions[i].as_dvec3();
                let ring = &faces[start[i] as usize..start[i + 1] as usize];
                let u = ring
                    .iter()
                    .map(|&f| {
                        let [x, y, z] = to.tri(f as usize);
                        metrics::point_triangle_distance(p, x, y, z)
                    })
                    .fold(f64::INFINITY, f64::min);
                (if u.is_finite() { u } else { 0.0 }, i as u32)
            })
            .collect();
        let mut order = upper;
        order.par_sort_unstable_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        let index = metrics::TriangleIndex::new(to);
        let mut best = 0.0f64;
        // Exact queries in chunks of decreasing upper bound; stop once no bound can win.
        for chunk in order.chunks(4096) {
            if chunk[0].0 <= best {
                break;
            }
            let m = chunk
                .par_iter()
                .filter(|(u, _)| *u > best)
                .map(|&(u, i)| {
                    // A hair above the bound so the ring's own nearest point is found.
                    index.distance_within(
                        from.positions[i as usize].as_dvec3(),
                        u * (1.0 + 1e-9) + 1e-12,
                    )
                })
                .reduce(|| 0.0, f64::max);
            best = best.max(m);
        }
        best
    };
    one_way(a, b).max(one_way(b, a))
}

/// The base smoother chosen by the options.
fn smooth_method(opts: &RunOptions) -> smoothing::Method {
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

/// Smoothing and decimation of the shared multi-label surface: every shared vertex moves
/// once for all its labels (`smooth::shared`), every interface patch is decimated once
/// (`decimate::shared`); the label meshes are rebuilt from it.
fn post_process_shared(
    ex: &mut Extracted,
    grid: &crate::volume::Grid,
    opts: &RunOptions,
    method: smoothing::Method,
    staircase: bool,
    timings: &mut Timings,
) {
    use crate::decimate::shared::decimate_complex;
    use smoothing::shared::{
        nontouching_distances, smooth_complex, LabelVolumes, SharedConstraint,
    };
    let Some(mut sh) = ex.shared.take() else {
        return;
    };
    let smoothing_on = opts.smooth != SmoothChoice::None || opts.volume_correction;
    let decimating =
        opts.decimate.is_some() || opts.target_faces.is_some() || opts.max_error_mm.is_some();
    if smoothing_on {
        let t = Instant::now();
        let volumes = if opts.volume_correction {
            LabelVolumes::ToValues(
                ex.surfaces
                    .iter()
                    .map(|s| (s.label, s.voxel_count as f64 * ex.voxel_volume))
                    .collect(),
            )
        } else {
            LabelVolumes::Off
        };
        let c = SharedConstraint {
            distance_margin_mm: opts.distance_aware,
            staircase: staircase.then(|| smoothing::StaircaseAware::from_grid(grid)),
            weights: None,
            voxel: opts
                .voxel_consistency
                .then(|| smoothing::VoxelConsistency::new(*grid)),
            correction_weights: opts.volume_correction_weights,
        };
        let (p, st) = smooth_complex(
            &sh.positions,
            &sh.triangles,
            &sh.face_labels,
            &method,
            &volumes,
            &c,
        );
        sh.positions = p;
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
                volume_correction: None,
                voxel_repair: st.voxel_repair,
            });
        }
        timings.add("smooth", t);
    }
    if decimating {
        let t = Instant::now();
        let protected: Vec<bool> = match opts.distance_aware {
            Some(margin) => {
                nontouching_distances(&sh.positions, &sh.triangles, &sh.face_labels, margin)
                    .into_iter()
                    .map(|d| d <= margin)
                    .collect()
            }
            None => Vec::new(),
        };
        let label_faces: usize = ex.surfaces.iter().map(|s| s.mesh.num_faces()).sum();
        let mut q = QemOptions {
            protected,
            ..Default::default()
        };
        q.region_faces = opts.qem_region_faces.unwrap_or(q.region_faces);
        q.balance = opts.qem_balance.unwrap_or(smoothing_on);
        if let Some(r) = opts.decimate {
            q.reduction = r;
        } else if opts.target_faces.is_none() {
            q.reduction = 1.0;
        }
        // A per-label face target as a target for the complex (whose faces are counted
        // once although two labels hold each interface face).
        q.target_faces = opts.target_faces.map(|tf| {
            (tf as f64 * ex.surfaces.len() as f64 * sh.num_faces() as f64
                / label_faces.max(1) as f64)
                .round() as usize
        });
        if let Some(e) = opts.max_error_mm {
            q.max_error_mm = e;
        }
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
    for s in &mut ex.surfaces {
        s.mesh = sh.label_mesh(s.label).0;
    }
    ex.shared = Some(sh);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::extract::marching_cubes::{marching_cubes, McOptions};

    /// The bounded search gives exactly the brute-force two-sided vertex Hausdorff, for
    /// small noise everywhere and for a few vertices moved far (the maximum is then one of
    /// them, and it must be found, not bounded away).
    #[test]
    fn vertex_hausdorff_equals_brute_force() {
        let lm = crate::phantom::load("sphere").unwrap().voxelise();
        let label = lm.label_counts()[0].0;
        let a = marching_cubes(&lm.mask_of(label), &McOptions::default());
        let mut state = 99u64;
        let mut rnd = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 11) as f32 / (1u64 << 53) as f32 - 0.5
        };
        for big in [0usize, 3] {
            let mut b = a.clone();
            for p in b.positions.iter_mut() {
                *p += glam::Vec3::new(rnd(), rnd(), rnd()) * 0.2;
            }
            for k in 0..big {
                let i = (k * 7919 + 13) % b.positions.len();
                b.positions[i] += glam::Vec3::new(rnd(), rnd(), rnd()) * 6.0;
            }
            let pts = |m: &Mesh| m.positions.iter().map(|p| p.as_dvec3()).collect::<Vec<_>>();
            let x = metrics::distance_points_to_mesh(&pts(&a), &b).max;
            let y = metrics::distance_points_to_mesh(&pts(&b), &a).max;
            let want = x.max(y);
            let got = vertex_hausdorff(&a, &b);
            assert!(
                (got - want).abs() <= 1e-9 * want.max(1.0),
                "{big} far vertices: bounded {got} vs brute force {want}"
            );
        }
        assert_eq!(vertex_hausdorff(&a, &a), 0.0);
    }
}
