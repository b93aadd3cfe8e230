//! The options of a run ([`RunOptions`]) and the one place they are checked
//! ([`RunOptions::validate`]), whoever built them: CLI flags, a preset, a batch manifest's
//! overrides or a library caller.
//!
//! Every field is optional in a preset (TOML) and keeps its [`Default`] when missing; an
//! unknown field is an error naming it. Where a stage has an options struct of its own,
//! the run's default is read from that struct's `Default` (the one home of the value).

use crate::components::{Connectivity, KeepRule};
use crate::decimate::QemDriver;
use crate::error::{Error, Result};
use crate::extract::precise_marching_cubes::PmcOptions;
use crate::io::vtk::VtkWriteOptions;
use crate::io::Space;
use serde::{Deserialize, Serialize};

pub use super::remesh_stage::Remesh;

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
    /// DICOM: the volume (1-based, as `medsurf info` lists them) of a series split by
    /// EchoNumbers / TemporalPositionIdentifier / AcquisitionNumber.
    pub volume: Option<usize>,
    /// DICOM: accept gaps in the slice positions (missing slices) and keep the slices at
    /// their measured positions, instead of refusing the series.
    pub allow_gaps: bool,
    /// DICOM: resample the slice axis to this uniform step (mm) after reading. Needed by
    /// the stages that take a uniform slice axis (`remesh = "tubes"`) when the series'
    /// spacing varies.
    pub resample_slices_mm: Option<f64>,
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
    /// Smoothing iterations (Chebyshev terms for `sinc`), ≥ 1; `None`: the smoother's
    /// default.
    pub iterations: Option<usize>,
    /// Pass band (`taubin`, `sinc`), in (0, 2); `None`: the smoother's default.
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
    pub volume_correction_weights: crate::smooth::CorrectionWeights,
    /// Voxel-consistency constraint while smoothing (`smooth::voxel_band`): every vertex
    /// stays between the voxel centres around it and the result classifies every voxel
    /// centre as the extraction did.
    pub voxel_consistency: bool,
    /// Shape-bias removal after the windowed sinc filter (`smooth::shape_bias`): the
    /// filter's low-frequency normal displacement (a thin vessel's shrinkage, a filled
    /// crotch) is taken back and concave creases are not filled; off on thick-slice grids
    /// and for the other smoothers.
    pub shape_bias: bool,
    /// Distance-aware constraint: safety margin in mm (≥ 0) to the other labels
    /// (multi-label cases); `None` off.
    pub distance_aware: Option<f64>,
    /// Distance-aware: a vertex may come as close to a neighbour as the closest vertex
    /// within this many mesh rings of it was (0: as close as it was itself); the closest
    /// approach never shrinks (`smooth::guard`, "Neighbourhood"). Default 2.
    pub distance_rings: usize,
    /// Staircase-aware constraint: `Some(true)` on, `Some(false)` off, `None` automatic
    /// (on when the slice spacing exceeds 1.5× the in-plane spacing).
    pub staircase_aware: Option<bool>,
    /// Decimation: fraction of faces to remove, in (0, 1) (e.g. 0.9); `None` off unless
    /// `target_faces` or `max_error_mm` is set.
    pub decimate: Option<f64>,
    /// Decimation: faces to keep per label (≥ 4).
    pub target_faces: Option<usize>,
    /// Decimation: stop before the error would exceed this, mm (> 0).
    pub max_error_mm: Option<f64>,
    /// Coarsening of the smoothed shared multi-label surface when no decimation is asked
    /// for: QEM once per interface patch (junction lines fixed) until the collapse error
    /// `sqrt(Q/W)` would exceed this, mm (> 0), every voxel centre kept on its side when
    /// the voxel-consistency constraint is on. Removes the hybrid surface's excess faces
    /// on flat interfaces. `None` off; a `decimate` / `target_faces` / `max_error_mm`
    /// replaces it (the shared route then decimates as they say).
    pub shared_max_error_mm: Option<f64>,
    /// Decimation method.
    pub decimator: Decimator,
    /// QEM: region size of the region-parallel driver (`QemOptions::region_faces`;
    /// 0 = one global run); `None`: its default.
    pub qem_region_faces: Option<usize>,
    /// QEM: collapse order (`QemOptions::driver`): `heap` (strict cost order; region-
    /// parallel on large surfaces) or `passes` (batched passes in one run).
    pub qem_driver: QemDriver,
    /// QEM: chord balancing of the output against its input (`QemOptions::balance`);
    /// `None`: on when the surface was smoothed, off on a raw extraction.
    pub qem_balance: Option<bool>,
    /// zlib-compress `.vtp` output.
    pub compress: bool,
    /// Also measure against the analytic truth when the input is a phantom.
    pub measure_truth: bool,
    /// Precise marching cubes: largest distance (voxels, > 0) of any triangle point to
    /// the trilinear isosurface. Default: [`PmcOptions`]'s.
    pub pmc_epsilon: f64,
    /// Precise marching cubes on masks/labels: σ (mm, ≥ 0) of the Gaussian pre-filter
    /// that turns the mask into a smooth field (`extract::mask_field`); `None`: the
    /// finest voxel spacing.
    pub pmc_sigma_mm: Option<f64>,
    /// Remeshing after smoothing/decimation: `none` or `tubes` (vessel trees).
    pub remesh: Remesh,
    /// Remeshing (`tubes`): target edge length, mm (> 0); `None` = 2π·r_min / 8 (the
    /// [`crate::remesh::tubes::TubeOptions`] default).
    pub remesh_edge_mm: Option<f64>,
    /// Remeshing (`tubes`): tangential relaxation passes of the junction and cap
    /// vertices; `None` = the [`crate::remesh::relax::RelaxOptions`] default.
    pub remesh_relax_iterations: Option<usize>,
}

impl Default for RunOptions {
    fn default() -> Self {
        RunOptions {
            method: Method::default(),
            iso: None,
            threshold: None,
            labels: LabelSelection::default(),
            series_uid: None,
            allow_tilt: false,
            volume: None,
            allow_gaps: false,
            resample_slices_mm: None,
            space: Space::default(),
            keep: KeepRule::default(),
            connectivity: Connectivity::default(),
            multilabel: MultiLabel::default(),
            interfaces: false,
            shared_surface: Default::default(),
            smooth: SmoothChoice::default(),
            iterations: None,
            pass_band: None,
            shared_iterations: None,
            shared_pass_band: None,
            volume_correction: false,
            volume_correction_weights: Default::default(),
            voxel_consistency: true,
            shape_bias: true,
            distance_aware: None,
            distance_rings: crate::smooth::guard::NEIGHBOURHOOD_RINGS,
            staircase_aware: None,
            decimate: None,
            target_faces: None,
            max_error_mm: None,
            shared_max_error_mm: None,
            decimator: Decimator::default(),
            qem_region_faces: None,
            qem_driver: QemDriver::default(),
            qem_balance: None,
            compress: VtkWriteOptions::default().compress,
            measure_truth: true,
            pmc_epsilon: PmcOptions::default().epsilon,
            pmc_sigma_mm: None,
            remesh: Remesh::default(),
            remesh_edge_mm: None,
            remesh_relax_iterations: None,
        }
    }
}

/// The command line's spellings of [`RunOptions`] fields whose flag is named otherwise
/// (`--max-error` sets `max_error_mm`), accepted by [`RunOptions::with_overrides`].
pub const OPTION_ALIASES: &[(&str, &str)] = &[
    ("max_error", "max_error_mm"),
    ("pmc_sigma", "pmc_sigma_mm"),
    ("remesh_edge", "remesh_edge_mm"),
    ("remesh_relax", "remesh_relax_iterations"),
    ("series", "series_uid"),
    ("resample_slices", "resample_slices_mm"),
];

/// Largest `distance_rings` accepted (a ring is a voxel or less; beyond a few the rule is
/// the run's global closest approach plus the margin anyway).
pub const MAX_DISTANCE_RINGS: usize = 16;

/// A usage error naming the option as a flag and as a preset key.
fn bad(flag: &str, key: &str, value: impl std::fmt::Display, expected: &str) -> Error {
    Error::Usage(format!(
        "{flag} {value} (option `{key}`): expected {expected}"
    ))
}

impl RunOptions {
    /// Checks every option's range and the combinations that exclude each other: the
    /// one place options are checked, so flags, presets, batch overrides and library
    /// callers get the same errors ([`Error::Usage`], exit 2, naming the option and the
    /// value). [`super::run`] and [`super::run_loaded`] call it first; stages assume it
    /// (they assert, they do not clamp).
    pub fn validate(&self) -> Result<()> {
        if let Some(iso) = self.iso {
            if self.threshold.is_some() {
                return Err(Error::Usage(
                    "--iso and --threshold exclude each other (options `iso`, `threshold`)".into(),
                ));
            }
            if !iso.is_finite() {
                return Err(bad("--iso", "iso", iso, "a finite value"));
            }
        }
        if self.volume == Some(0) {
            return Err(bad(
                "--volume",
                "volume",
                0,
                "a volume number ≥ 1 (as `medsurf info` lists them)",
            ));
        }
        if let Some(s) = self
            .resample_slices_mm
            .filter(|s| !(s.is_finite() && *s > 0.0))
        {
            return Err(bad(
                "--resample-slices",
                "resample_slices_mm",
                s,
                "a slice step > 0 mm",
            ));
        }
        if let Some(Threshold { lo, hi }) = self.threshold {
            if !lo.is_finite() || hi.is_some_and(|h| !h.is_finite() || h < lo) {
                let v = match hi {
                    Some(h) => format!("{lo}:{h}"),
                    None => format!("{lo}"),
                };
                return Err(bad("--threshold", "threshold", v, "finite LO ≤ HI"));
            }
        }
        match self.keep {
            KeepRule::N(0) => {
                return Err(bad("--keep", "keep", 0, "N ≥ 1 (0 would drop everything)"))
            }
            KeepRule::MinVolume(v) if !(v.is_finite() && v >= 0.0) => {
                return Err(bad(
                    "--keep",
                    "keep",
                    format!("min={v}"),
                    "a volume ≥ 0 mm³",
                ))
            }
            _ => {}
        }
        for (flag, key, n) in [
            ("--iterations", "iterations", self.iterations),
            ("--iterations", "shared_iterations", self.shared_iterations),
        ] {
            if n == Some(0) {
                return Err(bad(
                    flag,
                    key,
                    0,
                    "at least 1 (`--smooth none` smooths nothing)",
                ));
            }
        }
        for (key, p) in [
            ("pass_band", self.pass_band),
            ("shared_pass_band", self.shared_pass_band),
        ] {
            if let Some(p) = p.filter(|p| !(*p > 0.0 && *p < 2.0)) {
                return Err(bad("--pass-band", key, p, "a value in (0, 2)"));
            }
        }
        if let Some(m) = self
            .distance_aware
            .filter(|m| !(m.is_finite() && *m >= 0.0))
        {
            return Err(bad(
                "--distance-aware=",
                "distance_aware",
                m,
                "a margin ≥ 0 mm",
            ));
        }
        if self.distance_rings > MAX_DISTANCE_RINGS {
            return Err(bad(
                "--distance-rings",
                "distance_rings",
                self.distance_rings,
                &format!("at most {MAX_DISTANCE_RINGS} rings"),
            ));
        }
        if let Some(r) = self.decimate.filter(|r| !(*r > 0.0 && *r < 1.0)) {
            return Err(bad(
                "--decimate",
                "decimate",
                r,
                "a fraction of faces to remove in (0, 1)",
            ));
        }
        if let Some(n) = self.target_faces.filter(|&n| n < 4) {
            return Err(bad("--target-faces", "target_faces", n, "at least 4"));
        }
        if let Some(e) = self.max_error_mm.filter(|e| !(e.is_finite() && *e > 0.0)) {
            return Err(bad("--max-error", "max_error_mm", e, "a distance > 0 mm"));
        }
        if let Some(e) = self
            .shared_max_error_mm
            .filter(|e| !(e.is_finite() && *e > 0.0))
        {
            return Err(bad(
                "--max-error",
                "shared_max_error_mm",
                e,
                "a distance > 0 mm",
            ));
        }
        if !(self.pmc_epsilon.is_finite() && self.pmc_epsilon > 0.0) {
            return Err(bad(
                "--pmc-epsilon",
                "pmc_epsilon",
                self.pmc_epsilon,
                "a distance > 0 voxel",
            ));
        }
        if let Some(s) = self.pmc_sigma_mm.filter(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(bad("--pmc-sigma", "pmc_sigma_mm", s, "a Gaussian σ ≥ 0 mm"));
        }
        if let Some(e) = self.remesh_edge_mm.filter(|e| !(e.is_finite() && *e > 0.0)) {
            return Err(bad(
                "--remesh-edge",
                "remesh_edge_mm",
                e,
                "a positive edge length in mm",
            ));
        }
        if self.remesh != Remesh::None && self.interfaces {
            return Err(Error::Usage(
                "--interfaces and --remesh tubes exclude each other (options `interfaces`, \
                 `remesh`)"
                    .into(),
            ));
        }
        Ok(())
    }

    /// These options with `overrides` applied on top, by the rules of the command line's
    /// flags over a preset: the one way a library caller, a batch manifest's `overrides`
    /// and the Python package change a preset, so all of them agree with `medsurf run`.
    ///
    /// Keys are [`RunOptions`] field names (the preset keys); the CLI's spellings where
    /// they differ are accepted too (`max_error`, `pmc_sigma`, `remesh_edge`,
    /// `remesh_relax`, `series`, `resample_slices`). As on the command line, a new
    /// `smooth` drops the preset's `shared_iterations` / `shared_pass_band` (they belong to
    /// the preset's smoother) and `smooth = "none"` turns the volume correction off; a new
    /// `iterations` / `pass_band` replaces the shared ones too; each unless the overrides
    /// set those keys themselves. An unknown key or a value of the wrong type is an
    /// [`Error::Usage`] naming the key; ranges are [`RunOptions::validate`]'s.
    pub fn with_overrides(
        &self,
        overrides: &serde_json::Map<String, serde_json::Value>,
    ) -> Result<RunOptions> {
        let mut v = serde_json::to_value(self).expect("options serialise");
        let obj = v.as_object_mut().expect("options are an object");
        let mut given = serde_json::Map::new();
        for (key, val) in overrides {
            let field = OPTION_ALIASES
                .iter()
                .find(|(alias, _)| alias == key)
                .map_or(key.as_str(), |(_, f)| f);
            if !obj.contains_key(field) {
                let mut names: Vec<&str> = obj.keys().map(String::as_str).collect();
                names.sort_unstable();
                return Err(Error::Usage(format!(
                    "unknown option `{key}`; expected one of: {}",
                    names.join(", ")
                )));
            }
            if given.insert(field.to_string(), val.clone()).is_some() {
                return Err(Error::Usage(format!(
                    "option `{field}` given twice (as `{key}` and under its other name)"
                )));
            }
        }
        let set = |k: &str| given.contains_key(k);
        let mut implied = Vec::new();
        if set("smooth") {
            implied.extend(["shared_iterations", "shared_pass_band"].map(|k| (k, None)));
            if given["smooth"] == "none" {
                implied.push(("volume_correction", Some(false)));
            }
        }
        if set("iterations") {
            implied.push(("shared_iterations", None));
        }
        if set("pass_band") {
            implied.push(("shared_pass_band", None));
        }
        if set("decimate") || set("target_faces") || set("max_error_mm") {
            implied.push(("shared_max_error_mm", None));
        }
        for (k, value) in implied {
            if !set(k) {
                obj.insert(
                    k.to_string(),
                    value.map_or(serde_json::Value::Null, Into::into),
                );
            }
        }
        for (k, val) in given {
            let field = k.clone();
            obj.insert(k, val);
            // Each key on its own first, so the error names the key whose value is wrong.
            let mut one = serde_json::to_value(self).expect("options serialise");
            one[&field] = obj[&field].clone();
            serde_json::from_value::<RunOptions>(one)
                .map_err(|e| Error::Usage(format!("option `{field}`: {e}")))?;
        }
        serde_json::from_value(v).map_err(|e| Error::Usage(format!("options: {e}")))
    }

    /// The DICOM reader's options these options ask for (series, volume, gantry tilt,
    /// gaps, slice resampling; the reader's defaults for the rest).
    pub fn dicom_read_options(&self) -> crate::io::dicom::DicomReadOptions {
        crate::io::dicom::DicomReadOptions {
            series_uid: self.series_uid.clone(),
            volume: self.volume,
            allow_tilt: self.allow_tilt,
            allow_gaps: self.allow_gaps,
            resample_slices_mm: self.resample_slices_mm,
            ..Default::default()
        }
    }

    /// True when a smoothing stage runs (a base smoother or the volume correction).
    pub fn smoothing(&self) -> bool {
        self.smooth != SmoothChoice::None || self.volume_correction
    }

    /// True when a decimation stage runs on surfaces extracted one label at a time (a
    /// ratio, a face target or an error bound).
    pub fn decimating(&self) -> bool {
        self.decimate.is_some() || self.target_faces.is_some() || self.max_error_mm.is_some()
    }

    /// True when a decimation stage runs on the shared multi-label surface: as
    /// [`RunOptions::decimating`], or its coarsening after smoothing
    /// (`shared_max_error_mm`).
    pub fn decimating_shared(&self) -> bool {
        self.decimating() || (self.smoothing() && self.shared_max_error_mm.is_some())
    }

    /// The decimation error bound on the shared surface: `max_error_mm`, else (no ratio
    /// or target either) the coarsening's `shared_max_error_mm`.
    pub fn shared_error_bound(&self) -> Option<f64> {
        match self.decimate.is_some() || self.target_faces.is_some() {
            true => self.max_error_mm,
            false => self.max_error_mm.or(self.shared_max_error_mm),
        }
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    /// Every range check refuses its bad values with the option's flag and key, and the
    /// defaults and every built-in preset pass.
    #[test]
    fn validate_names_the_option_and_passes_the_presets() {
        RunOptions::default().validate().unwrap();
        for (name, _) in super::super::PRESETS {
            super::super::load_preset(name).unwrap().validate().unwrap();
        }
        type Edit = fn(&mut RunOptions);
        let cases: &[(Edit, &str)] = &[
            (|o| o.iso = Some(f32::NAN), "--iso"),
            (
                |o| {
                    o.iso = Some(1.0);
                    o.threshold = Some(Threshold { lo: 0.0, hi: None });
                },
                "exclude each other",
            ),
            (
                |o| {
                    o.threshold = Some(Threshold {
                        lo: 3.0,
                        hi: Some(1.0),
                    })
                },
                "--threshold",
            ),
            (|o| o.keep = KeepRule::N(0), "--keep"),
            (|o| o.keep = KeepRule::MinVolume(-1.0), "--keep"),
            (|o| o.iterations = Some(0), "`iterations`"),
            (|o| o.shared_iterations = Some(0), "`shared_iterations`"),
            (|o| o.pass_band = Some(0.0), "--pass-band"),
            (|o| o.pass_band = Some(2.0), "`pass_band`"),
            (
                |o| o.shared_pass_band = Some(f64::NAN),
                "`shared_pass_band`",
            ),
            (|o| o.distance_aware = Some(-0.5), "--distance-aware"),
            (|o| o.distance_rings = 17, "--distance-rings"),
            (|o| o.decimate = Some(1.0), "--decimate"),
            (|o| o.decimate = Some(0.0), "`decimate`"),
            (|o| o.target_faces = Some(3), "--target-faces"),
            (|o| o.max_error_mm = Some(0.0), "--max-error"),
            (|o| o.shared_max_error_mm = Some(0.0), "shared_max_error_mm"),
            (|o| o.pmc_epsilon = 0.0, "pmc_epsilon"),
            (|o| o.pmc_sigma_mm = Some(-1.0), "pmc_sigma_mm"),
            (|o| o.remesh_edge_mm = Some(f64::INFINITY), "--remesh-edge"),
            (
                |o| {
                    o.remesh = Remesh::Tubes;
                    o.interfaces = true;
                },
                "--interfaces",
            ),
        ];
        for (edit, want) in cases {
            let mut o = RunOptions::default();
            edit(&mut o);
            let e = o.validate().expect_err(want).to_string();
            assert!(e.contains(want), "{want}: {e}");
        }
    }
}
