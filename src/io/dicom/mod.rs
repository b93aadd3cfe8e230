//! DICOM reader and writer: single-frame CT/MR series, enhanced multi-frame CT/MR and
//! DICOM SEG.
//!
//! # Geometry (PS3.3 C.7.6.2, Image Plane module)
//!
//! Every slice carries ImagePositionPatient (IPP, the LPS world position in mm of the
//! *centre* of its first transmitted pixel), ImageOrientationPatient (IOP, the direction
//! cosines of the first row — the direction in which the column index grows — then of the
//! first column — the direction in which the row index grows) and PixelSpacing, given as
//! **(row spacing, column spacing)**, i.e. (distance between rows, distance between
//! columns). medsurf's grid ([`crate::volume::Grid`]) maps this as:
//!
//! - index `i` = column index (runs along a row): direction = IOP\[0..3\],
//!   spacing = PixelSpacing\[1\];
//! - index `j` = row index: direction = IOP\[3..6\], spacing = PixelSpacing\[0\];
//! - index `k` = slice in sorted order: direction = the normal `n = row × column`,
//!   spacing = the step between sorted slice positions (or, on a rectilinear axis, each
//!   slice at its own position: [`crate::volume::SlicePositions`]);
//! - origin = IPP of the first sorted slice.
//!
//! # Series, localizers, copies, echoes (`series.rs`)
//!
//! Files are found recursively under a folder (anything without the `DICM` magic at byte
//! 128 is skipped, as are DICOMDIRs), headers are read up to PixelData only, and grouped
//! by SeriesInstanceUID. Within an image series, as dcm2niix and 3D Slicer sort a folder:
//!
//! - files whose ImageType holds `LOCALIZER` are left out;
//! - the files are grouped by ImageOrientationPatient; the largest group is the stack and
//!   the others are left out (a localizer / scout, or another stack). When two groups tie
//!   for the largest, the series has no stack (a 3-plane localizer series);
//! - when no two files of the stack share a position it is one volume. Otherwise copies —
//!   the same SOPInstanceUID twice — are left out, and the rest is split into volumes by
//!   the first of EchoNumbers, TemporalPositionIdentifier, AcquisitionNumber (then pairs,
//!   then all three) under which no volume holds two files at one position, numbered from
//!   1 in the order of those values ([`DicomReadOptions::volume`] picks one; several and
//!   none picked is an error listing them). No such tag: refused as a duplicate position,
//!   naming both files.
//!
//! Several series → an error listing each UID with its SeriesDescription and file count,
//! unless [`DicomReadOptions::series_uid`] picks one — but a series with no stack is left
//! out when exactly one other series has one. Everything left out is named in
//! [`DicomInfo::left_out`] and as one warning line per reason. [`survey`] lists all of it
//! (series, volumes with their geometry or the refusal, left out) without reading pixels.
//!
//! # Slice positions (`stack.rs`)
//!
//! Slices are sorted by `d = IPP · n` (never by InstanceNumber or file name). The slice
//! positions give the spacing, **never** SliceThickness or SpacingBetweenSlices (a value
//! of those that differs from the positions' step by more than 1 % gives a note in
//! [`DicomInfo::notes`]; only a single-slice series falls back to SliceThickness, else
//! 1 mm, and says so in [`DicomInfo::spacing_source`]). Then:
//!
//! - **exact**: every position within 0.1 µm of `first + k · (last − first) / (n − 1)` →
//!   that uniform grid (origin = first position), as before this rule existed;
//! - **jitter**: every position within [`DicomReadOptions::jitter_step_fraction`] (0.1) ×
//!   the step and [`DicomReadOptions::jitter_pixel_fraction`] (0.5) × the smallest pixel
//!   spacing of the least-squares uniform grid `d_k = d_0 + a + b·k` → that grid, one
//!   warning, and the largest deviation in
//!   [`DicomInfo::slice_position_max_deviation_mm`] (positions stored with few decimals:
//!   the GE series steps 6.96–7.07 mm);
//! - **irregular** (a missing slice, a variable-spacing protocol): a rectilinear k axis,
//!   every slice at its measured position ([`DicomInfo::slice_positions_mm`]), one
//!   warning. A **gap** — a step longer than [`DicomReadOptions::gap_factor`] (1.5) × the
//!   longer of its neighbouring steps, so a missing slice (2 ×) is one and a change from
//!   1 mm to 3 mm steps is not — is refused naming the two slices, their positions and
//!   the gap, unless [`DicomReadOptions::allow_gaps`];
//! - in-plane, positions that are not exact must lie within
//!   [`DicomReadOptions::line_pixel_fraction`] (0.1) × the pixel spacing of the line
//!   through the stack, and drift along it over the whole stack by more than that to
//!   count as gantry tilt. **Tilt** (the stack axis is not the normal) is refused by
//!   default naming `--allow-tilt`; with [`DicomReadOptions::allow_tilt`] the exact
//!   sheared grid is built instead (k direction = the unit vector along the stack, k
//!   spacing = its step), no resampling;
//! - refused, each with an [`Error::Header`] naming the file and the tag: a missing IPP,
//!   IOP, PixelSpacing, Rows or Columns; IOP rows not unit/orthogonal; PixelSpacing, Rows
//!   or Columns differing within the stack; two slices of one volume at one position.
//!
//! [`DicomReadOptions::resample_slices_mm`] resamples the slice axis to a uniform step
//! after reading (labels: the nearest slice; intensities: linear), with a warning.
//!
//! # Pixel data
//!
//! Decoded with dicom-pixeldata's pure-Rust codecs (native, deflate, RLE lossless,
//! JPEG baseline/extended/lossless, JPEG 2000 through the `openjp2` port); an
//! unsupported transfer syntax (JPEG-LS, HTJ2K, …) is an error naming it. Samples are interpreted from BitsAllocated /
//! BitsStored / PixelRepresentation (signed values sign-extended, never read as `u16`),
//! then `value = RescaleSlope · stored + RescaleIntercept` in f64 per slice (slope
//! absent → 1, intercept absent → 0). If every value of the volume is a whole number in
//! `0..=65535` the result is [`Image::Labels`] (a label-map series), else
//! [`Image::Scalar`] (`f32`). Note that an unsigned MR series without rescale is such a
//! whole-number series too and comes back as `Labels`; callers that want intensities can
//! convert.
//!
//! # DICOM SEG (PS3.3 C.8.20)
//!
//! See [`seg`]: BINARY and FRACTIONAL segmentations, read into one mask per segment.
//!
//! # Enhanced multi-frame CT/MR (PS3.3 C.7.6.16)
//!
//! A file with a PerFrameFunctionalGroupsSequence is one stack: each frame's IPP from
//! its PlanePositionSequence, IOP / PixelSpacing / rescale from PlaneOrientation-,
//! PixelMeasures- and PixelValueTransformationSequence per frame or shared. Frames in
//! any stored order are sorted and checked exactly like the files of a series; messages
//! name the frame.
//!
//! # Not supported (yet)
//!
//! Several enhanced files in one series, 4D (temporal / multi-stack) enhanced files;
//! colour images (SamplesPerPixel ≠ 1) are refused naming SamplesPerPixel.

mod scan;
pub mod seg;
mod series;
mod stack;
mod util;
mod write;

pub use seg::{read_seg, seg_overlaps, seg_to_labelmap, seg_union, SegMask, SegmentInfo};
pub use util::{cielab_to_rgb, new_uid, rgb_to_cielab};
pub use write::{
    write_enhanced, write_localizer, write_seg, write_seg_masks, write_series,
    EnhancedWriteOptions, Modality, SegWriteOptions, SeriesWriteOptions, SlicePositionQuirks,
};

use crate::error::{Error, Result};
use crate::io::Image;
use crate::volume::{Grid, LabelMap, Volume};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{DefaultDicomObject, OpenFileOptions};
use glam::DVec3;
use series::{plan_series, Entry, SeriesPlan};
use stack::{check_plane, same_iop, same_ps, stack_grid, Plane, Slice};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use util::{functional, items, opt_f64, opt_str, opt_uint, req_f64s, req_uint, seq_item, tag_name};

/// Options for [`read`]. `Default` is the one home of every default.
#[derive(Debug, Clone)]
pub struct DicomReadOptions {
    /// Pick this SeriesInstanceUID when the input holds several series.
    pub series_uid: Option<String>,
    /// Pick this volume (1-based, as [`survey`] and `medsurf info` list them) of a series
    /// whose slices are split into several volumes by EchoNumbers /
    /// TemporalPositionIdentifier / AcquisitionNumber.
    pub volume: Option<usize>,
    /// Build the sheared grid for a gantry-tilted stack instead of refusing it.
    pub allow_tilt: bool,
    /// Accept gaps (a step longer than [`DicomReadOptions::gap_factor`] × its neighbours,
    /// e.g. a missing slice): the slices stay at their measured positions. Default off:
    /// a gap is refused naming the two slices.
    pub allow_gaps: bool,
    /// Resample the slice axis to this uniform step (mm) after reading: linear for
    /// intensities, the nearest slice for labels and masks. `None`: no resampling.
    pub resample_slices_mm: Option<f64>,
    /// Jitter tolerance along the normal, as a fraction of the step: positions within
    /// this (and [`DicomReadOptions::jitter_pixel_fraction`]) of the least-squares uniform
    /// grid give that grid, with a warning. Default 0.1.
    pub jitter_step_fraction: f64,
    /// Jitter tolerance along the normal, as a fraction of the smallest pixel spacing.
    /// Default 0.5.
    pub jitter_pixel_fraction: f64,
    /// In-plane tolerance of positions that are not exactly uniform, as a fraction of
    /// the smallest pixel spacing: a position further than this from the line through
    /// the stack is refused, and an in-plane drift over the whole stack up to this is no
    /// tilt. Default 0.1.
    pub line_pixel_fraction: f64,
    /// A step is a gap when longer than this × the longer of its neighbouring steps (a
    /// missing slice: 2 ×). Default 1.5.
    pub gap_factor: f64,
}

impl Default for DicomReadOptions {
    fn default() -> Self {
        DicomReadOptions {
            series_uid: None,
            volume: None,
            allow_tilt: false,
            allow_gaps: false,
            resample_slices_mm: None,
            jitter_step_fraction: 0.1,
            jitter_pixel_fraction: 0.5,
            line_pixel_fraction: 0.1,
            gap_factor: 1.5,
        }
    }
}

/// Files left out of the volume read, and why (one entry per reason).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LeftOut {
    /// Why (e.g. "localizer: ImageType …\\LOCALIZER").
    pub reason: String,
    /// The files (paths as found).
    pub files: Vec<String>,
}

/// What was found and how the geometry was derived (for `medsurf info`).
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct DicomInfo {
    /// `"series"` (single-frame slices) or `"seg"` (DICOM SEG).
    pub kind: String,
    /// SeriesInstanceUID.
    pub series_uid: String,
    /// SeriesDescription (empty when absent).
    pub series_description: String,
    /// Modality (CT, MR, SEG, …).
    pub modality: String,
    /// Transfer syntax UID (of the first file).
    pub transfer_syntax: String,
    /// Files read.
    pub files: usize,
    /// Frames (slices for a series; frames for a SEG).
    pub frames: usize,
    /// ImageOrientationPatient (row cosines, column cosines).
    pub orientation: [f64; 6],
    /// PixelSpacing as stored: (row spacing, column spacing).
    pub pixel_spacing: [f64; 2],
    /// Distance between slice centres (mm); the mean step on a rectilinear axis.
    pub slice_step: f64,
    /// How `slice_step` was derived.
    pub spacing_source: String,
    /// `"uniform"`, or `"rectilinear"`: the slices at their measured positions
    /// (`slice_positions_mm`).
    pub slice_axis: String,
    /// Smallest, median and largest step between neighbouring slices along the normal,
    /// mm (zeros for one slice).
    pub slice_steps_mm: [f64; 3],
    /// Largest distance along the normal between a slice position and the uniform grid
    /// fitted to the positions, mm.
    pub slice_position_max_deviation_mm: f64,
    /// Rectilinear axis: each slice's offset from the first along k, mm (empty when
    /// uniform).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub slice_positions_mm: Vec<f64>,
    /// Gantry tilt: angle in degrees between the stack axis and the normal (0 if none).
    pub tilt_degrees: f64,
    /// The volume read (1-based) when the series holds several (see
    /// [`DicomReadOptions::volume`]); 1 otherwise.
    pub volume: usize,
    /// How many volumes the series holds.
    pub volumes: usize,
    /// What tells the volume apart (e.g. `EchoNumbers 2`); empty for a single volume.
    #[serde(skip_serializing_if = "String::is_empty")]
    pub volume_key: String,
    /// The step after [`DicomReadOptions::resample_slices_mm`], when it ran.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub resampled_slice_step_mm: Option<f64>,
    /// Non-fatal observations (jitter, irregular spacing, accepted gaps, tilt,
    /// resampling, what was left out): each one line for stderr.
    pub warnings: Vec<String>,
    /// Header values that contradict the positions and were ignored (positions win).
    pub notes: Vec<String>,
    /// Files left out of the volume, and why.
    pub left_out: Vec<LeftOut>,
    /// Segments (SEG only).
    pub segments: Vec<SegmentInfo>,
    /// The file read (SEG only; empty otherwise).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub source: String,
}

/// One file's header fields that matter for grouping and sorting.
pub(super) struct Header {
    pub(super) path: PathBuf,
    pub(super) series_uid: String,
    pub(super) description: String,
    pub(super) modality: String,
    pub(super) sop_class: String,
    pub(super) transfer_syntax: String,
}

const DICOMDIR_CLASS: &str = "1.2.840.10008.1.3.10";

fn collect_files(dir: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut entries: Vec<PathBuf> = rd.filter_map(|e| e.ok().map(|e| e.path())).collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            collect_files(&p, out)?;
        } else if crate::io::is_dicom_file(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// Opens the header (up to PixelData), after [`scan::check_lengths`] has checked every
/// element length against the file size (dicom-object allocates from those lengths).
pub(crate) fn open_header(path: &Path) -> Result<DefaultDicomObject> {
    scan::check_lengths(path)?;
    OpenFileOptions::new()
        .read_until(tags::PIXEL_DATA)
        .open_file(path)
        .map_err(|e| Error::format(path, format!("not a readable DICOM file: {e}")))
}

/// Opens the whole file, after the same length check as [`open_header`].
pub(crate) fn open_full(path: &Path) -> Result<DefaultDicomObject> {
    scan::check_lengths(path)?;
    OpenFileOptions::new()
        .open_file(path)
        .map_err(|e| Error::format(path, format!("not a readable DICOM file: {e}")))
}

fn read_header(path: &Path) -> Result<(Header, DefaultDicomObject)> {
    let obj = open_header(path)?;
    let series_uid = opt_str(&obj, tags::SERIES_INSTANCE_UID).ok_or_else(|| {
        Error::header(
            path,
            tag_name(tags::SERIES_INSTANCE_UID),
            "missing (required)",
        )
    })?;
    let h = Header {
        path: path.to_path_buf(),
        series_uid,
        description: opt_str(&obj, tags::SERIES_DESCRIPTION).unwrap_or_default(),
        modality: opt_str(&obj, tags::MODALITY).unwrap_or_default(),
        sop_class: opt_str(&obj, tags::SOP_CLASS_UID).unwrap_or_default(),
        transfer_syntax: obj
            .meta()
            .transfer_syntax()
            .trim_end_matches('\0')
            .to_string(),
    };
    Ok((h, obj))
}

/// Reads a DICOM input: a folder (searched recursively) or a single file, holding a
/// single-frame CT/MR series or a DICOM SEG. A SEG becomes a label map through
/// [`seg_to_labelmap`] (overlapping segments are an error there — use [`read_seg`] to get
/// them as separate masks). See the module docs for the rules and refusals.
pub fn read(path: &Path, opts: &DicomReadOptions) -> Result<(Image, DicomInfo)> {
    read_input(path, opts)?.into_image()
}

/// A DICOM input as the pipeline takes it: the image, what was found, and — for a SEG
/// whose segments overlap — one mask per segment.
#[derive(Debug, Clone)]
pub struct DicomInput {
    /// The image. For overlapping SEG segments: their union painted in segment order
    /// ([`seg_union`], lossy; use `masks`).
    pub image: Image,
    /// What was found.
    pub info: DicomInfo,
    /// `Some` only for a SEG with overlapping segments: every segment's own mask, to be
    /// extracted separately.
    pub masks: Option<Vec<SegMask>>,
}

impl DicomInput {
    /// The image alone; an error naming the overlap when segments overlap.
    fn into_image(self) -> Result<(Image, DicomInfo)> {
        match self.masks {
            None => Ok((self.image, self.info)),
            Some(m) => {
                let p = PathBuf::from(&self.info.source);
                seg_to_labelmap(&p, &m).map(|l| (Image::Labels(l), self.info))
            }
        }
    }
}

/// Like [`read`], but a SEG with overlapping segments is not an error: it comes back
/// with one mask per segment in [`DicomInput::masks`] (and a warning in the info).
pub fn read_input(path: &Path, opts: &DicomReadOptions) -> Result<DicomInput> {
    read_files_input(path, &input_files(path)?, opts)
}

/// The DICOM files of an input: a folder's (recursively, with the DICM magic), or the
/// one file given.
fn input_files(path: &Path) -> Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    if path.is_dir() {
        collect_files(path, &mut files)?;
        if files.is_empty() {
            return Err(Error::format(
                path,
                "no DICOM file (with the DICM magic) found in this folder",
            ));
        }
    } else {
        if !path.exists() {
            return Err(Error::io(
                path,
                std::io::Error::from(std::io::ErrorKind::NotFound),
            ));
        }
        files.push(path.to_path_buf());
    }
    Ok(files)
}

/// What [`probe`] reads from headers alone: enough to size the load.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct DicomProbe {
    /// DICOM files found (with the DICM magic).
    pub files: usize,
    /// Upper bound on the voxels the load produces: Rows × Columns × NumberOfFrames of the
    /// first file, times the file count (a SEG's frames counted as slices).
    pub voxels: u64,
}

/// Reads only the header of the first DICOM file of `path` (a folder, searched
/// recursively, or a file) to bound the size of its load, e.g. for planning memory in
/// `batch`. Nothing is allocated from the header; missing size tags are errors naming
/// the tag, as [`read`] would give them.
pub fn probe(path: &Path) -> Result<DicomProbe> {
    let mut files = Vec::new();
    if path.is_dir() {
        collect_files(path, &mut files)?;
    } else {
        files.push(path.to_path_buf());
    }
    let Some(first) = files.first() else {
        return Err(Error::format(
            path,
            "no DICOM file (with the DICM magic) found in this folder",
        ));
    };
    let obj = open_header(first)?;
    let rows = req_uint(first, &obj, tags::ROWS)?;
    let cols = req_uint(first, &obj, tags::COLUMNS)?;
    let frames = opt_uint(first, &obj, tags::NUMBER_OF_FRAMES)?
        .unwrap_or(1)
        .max(1);
    let voxels = rows
        .saturating_mul(cols)
        .saturating_mul(frames)
        .saturating_mul(files.len() as u64);
    Ok(DicomProbe {
        files: files.len(),
        voxels,
    })
}

/// Like [`read`], for an explicit list of files (`input` names the whole input in
/// messages). Files are taken as given (no DICM-magic filtering).
pub fn read_files(
    input: &Path,
    files: &[PathBuf],
    opts: &DicomReadOptions,
) -> Result<(Image, DicomInfo)> {
    read_files_input(input, files, opts)?.into_image()
}

/// One series as found in the input.
struct Found {
    uid: String,
    description: String,
    modality: String,
    files: usize,
    what: Kind,
}

enum Kind {
    /// A DICOM SEG (its files).
    Seg(Vec<Entry>),
    /// An enhanced multi-frame image (the series' files; one expected).
    Enhanced(Vec<Entry>),
    /// Single-frame images: their volumes and what was left out.
    Image(SeriesPlan),
    /// Single-frame images whose headers cannot be sorted (e.g. a file without
    /// ImageOrientationPatient): the error, given when this series is the one to read.
    Broken(Error),
}

impl Found {
    fn kind(&self) -> &'static str {
        match self.what {
            Kind::Seg(_) => "seg",
            Kind::Enhanced(_) => "enhanced",
            Kind::Image(_) | Kind::Broken(_) => "series",
        }
    }

    /// Why this series holds nothing to read (a localizer series), if so.
    fn no_stack(&self) -> Option<&str> {
        match &self.what {
            Kind::Image(p) => p.no_stack.as_deref(),
            _ => None,
        }
    }

    fn label(&self) -> String {
        format!(
            "{} ({} \"{}\", {} file{})",
            self.uid,
            self.modality,
            self.description,
            self.files,
            if self.files == 1 { "" } else { "s" }
        )
    }
}

/// Reads every header, groups the files by SeriesInstanceUID and plans each series.
fn find_series(input: &Path, files: &[PathBuf]) -> Result<Vec<Found>> {
    if files.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no DICOM file given",
            input.display()
        )));
    }
    let mut groups: BTreeMap<String, Vec<Entry>> = BTreeMap::new();
    for f in files {
        let (h, obj) = read_header(f)?;
        if h.sop_class == DICOMDIR_CLASS {
            continue;
        }
        groups
            .entry(h.series_uid.clone())
            .or_default()
            .push((h, obj));
    }
    if groups.is_empty() {
        return Err(Error::format(
            input,
            "no image series found (only DICOMDIR files)",
        ));
    }
    groups
        .into_iter()
        .map(|(uid, group)| {
            let first = &group[0].0;
            let (description, modality) = (first.description.clone(), first.modality.clone());
            let files = group.len();
            let what = if first.sop_class == uids::SEGMENTATION_STORAGE || first.modality == "SEG" {
                Kind::Seg(group)
            } else if group.iter().any(|(_, o)| is_enhanced(o)) {
                Kind::Enhanced(group)
            } else {
                match plan_series(group) {
                    Ok(plan) => Kind::Image(plan),
                    Err(e) => Kind::Broken(e),
                }
            };
            Ok(Found {
                uid,
                description,
                modality,
                files,
                what,
            })
        })
        .collect()
}

/// The series to read: the one asked for, else the only one that is not a localizer
/// series. The others come back as what was left out.
fn choose_series(
    input: &Path,
    mut all: Vec<Found>,
    opts: &DicomReadOptions,
) -> Result<(Found, Vec<LeftOut>)> {
    let list = |all: &[Found]| all.iter().map(Found::label).collect::<Vec<_>>().join("; ");
    if let Some(uid) = &opts.series_uid {
        let Some(i) = all.iter().position(|f| f.uid == uid.trim()) else {
            return Err(Error::Usage(format!(
                "{}: series {uid} not found; present: {}",
                input.display(),
                list(&all)
            )));
        };
        return Ok((all.swap_remove(i), Vec::new()));
    }
    // A series with no stack (localizers only) is left out when another has one; a
    // series that cannot be sorted still counts, so the choice is never a guess.
    let usable: Vec<usize> = (0..all.len())
        .filter(|&i| all[i].no_stack().is_none())
        .collect();
    match usable.len() {
        0 if all.len() == 1 => {
            let f = &all[0];
            Err(Error::format(
                input,
                format!(
                    "series {}: {}; nothing to read",
                    f.label(),
                    f.no_stack().unwrap_or("")
                ),
            ))
        }
        0 => Err(Error::format(
            input,
            format!(
                "no series holds a stack of slices (each is a localizer): {}",
                list(&all)
            ),
        )),
        1 => {
            let chosen = all.swap_remove(usable[0]);
            let left = all
                .iter()
                .map(|f| LeftOut {
                    reason: format!(
                        "series {}: {}",
                        f.label(),
                        f.no_stack().unwrap_or("not chosen")
                    ),
                    files: Vec::new(),
                })
                .collect();
            Ok((chosen, left))
        }
        n => {
            let names: Vec<&Found> = usable.iter().map(|&i| &all[i]).collect();
            Err(Error::Usage(format!(
                "{}: {n} series found, pick one with --series UID: {}",
                input.display(),
                names
                    .iter()
                    .map(|f| f.label())
                    .collect::<Vec<_>>()
                    .join("; ")
            )))
        }
    }
}

/// The volume to read of an image series: the one asked for (1-based), else the only one.
fn choose_volume(
    uid: &str,
    label: &str,
    plan: &SeriesPlan,
    opts: &DicomReadOptions,
) -> Result<usize> {
    let n = plan.volumes.len();
    let listing = || {
        plan.volumes
            .iter()
            .enumerate()
            .map(|(i, v)| format!("{} = {} ({} slices)", i + 1, v.key, v.files.len()))
            .collect::<Vec<_>>()
            .join("; ")
    };
    match opts.volume {
        Some(v) if (1..=n).contains(&v) => Ok(v - 1),
        Some(v) => Err(Error::Usage(format!(
            "--volume {v}: series {uid} holds {n} volume{}{}",
            if n == 1 { "" } else { "s" },
            if n > 1 {
                format!(": {}", listing())
            } else {
                String::new()
            }
        ))),
        None if n == 1 => Ok(0),
        None => Err(Error::Usage(format!(
            "series {label}: its images share slice positions and {} tell{} them apart into {n} \
             volumes: {}; pick one with --volume N (medsurf info lists them)",
            plan.split_by.join(" and "),
            if plan.split_by.len() == 1 { "s" } else { "" },
            listing()
        ))),
    }
}

/// One warning line for files left out.
fn left_out_warning(l: &LeftOut) -> String {
    let shown: Vec<&str> = l.files.iter().take(3).map(String::as_str).collect();
    let more = l.files.len().saturating_sub(3);
    if l.files.is_empty() {
        format!("left out {}", l.reason)
    } else {
        format!(
            "left out {} file{} ({}): {}{}",
            l.files.len(),
            if l.files.len() == 1 { "" } else { "s" },
            l.reason,
            shown.join(", "),
            if more > 0 {
                format!(" and {more} more")
            } else {
                String::new()
            }
        )
    }
}

/// `e` with what was left out before it (a left-out file can leave a gap).
fn noting_left_out(e: Error, left: &[LeftOut]) -> Error {
    if left.is_empty() {
        return e;
    }
    let what = left
        .iter()
        .map(left_out_warning)
        .collect::<Vec<_>>()
        .join("; ");
    match e {
        Error::Header {
            path,
            field,
            message,
        } => Error::Header {
            path,
            field,
            message: format!("{message} (before this: {what})"),
        },
        Error::Format { path, message } => Error::Format {
            path,
            message: format!("{message} (before this: {what})"),
        },
        e => e,
    }
}

/// Like [`read_files`], keeping overlapping SEG segments as in [`read_input`].
pub fn read_files_input(
    input: &Path,
    files: &[PathBuf],
    opts: &DicomReadOptions,
) -> Result<DicomInput> {
    let all = find_series(input, files)?;
    let (chosen, left) = choose_series(input, all, opts)?;
    let (uid, label) = (chosen.uid.clone(), chosen.label());
    let mut d = match chosen.what {
        Kind::Seg(group) => read_seg_series(group)?,
        Kind::Enhanced(group) => {
            let (h, o) = group
                .iter()
                .find(|(_, o)| is_enhanced(o))
                .expect("enhanced series");
            if group.len() != 1 {
                return Err(Error::format(
                    &h.path,
                    format!(
                        "series {} holds {} files, one of them an enhanced multi-frame image; \
                         expected the multi-frame file alone",
                        h.series_uid,
                        group.len()
                    ),
                ));
            }
            plain(read_enhanced(h, o, opts)?)
        }
        Kind::Broken(e) => return Err(e),
        Kind::Image(mut plan) => {
            if let Some(why) = &plan.no_stack {
                return Err(Error::format(
                    input,
                    format!("series {label}: {why}; nothing to read"),
                ));
            }
            let v = choose_volume(&uid, &label, &plan, opts)?;
            let nvol = plan.volumes.len();
            let vol = plan.volumes.swap_remove(v);
            let key = vol.key;
            let (image, mut info) =
                read_series(vol.files, opts).map_err(|e| noting_left_out(e, &plan.left_out))?;
            info.volume = v + 1;
            info.volumes = nvol;
            if nvol > 1 {
                info.warnings.push(format!(
                    "series {uid} holds {nvol} volumes told apart by {}: read volume {} ({key})",
                    plan.split_by.join(" and "),
                    v + 1
                ));
            }
            info.volume_key = key;
            info.left_out = plan.left_out;
            plain((image, info))
        }
    };
    d.info.left_out.extend(left);
    let lines: Vec<String> = d.info.left_out.iter().map(left_out_warning).collect();
    d.info.warnings.extend(lines);
    if let Some(step) = opts.resample_slices_mm {
        resample(&mut d, step, input)?;
    }
    Ok(d)
}

/// A SEG series (one file expected) → the input, overlapping segments kept as masks.
fn read_seg_series(group: Vec<Entry>) -> Result<DicomInput> {
    let first = &group[0].0;
    if group.len() != 1 {
        return Err(Error::format(
            &first.path,
            format!(
                "series {} holds {} SEG files; expected one",
                first.series_uid,
                group.len()
            ),
        ));
    }
    let p = first.path.clone();
    let (masks, mut info) = read_seg(&p)?;
    let overlaps = seg_overlaps(&masks);
    if overlaps.is_empty() {
        let lm = seg_to_labelmap(&p, &masks)?;
        return Ok(plain((Image::Labels(lm), info)));
    }
    for ((a, b), n) in &overlaps {
        info.warnings.push(format!(
            "segments {a} and {b} overlap in {n} voxels: each segment is extracted as its own mask"
        ));
    }
    let union = seg_union(&p, &masks)?;
    Ok(DicomInput {
        image: Image::Labels(union),
        info,
        masks: Some(masks),
    })
}

/// [`DicomReadOptions::resample_slices_mm`]: the image (and the SEG masks) on a uniform
/// slice axis of `step` mm, with a warning saying so.
fn resample(d: &mut DicomInput, step: f64, input: &Path) -> Result<()> {
    if !(step.is_finite() && step > 0.0) {
        return Err(Error::Usage(format!(
            "--resample-slices {step}: expected a slice step > 0 mm"
        )));
    }
    let grid_err = |source| Error::Grid {
        path: input.to_path_buf(),
        source,
    };
    let before = *d.image.grid();
    d.image = match &d.image {
        Image::Labels(l) => Image::Labels(LabelMap {
            volume: l.volume.resample_slices_nearest(step).map_err(grid_err)?,
            table: l.table.clone(),
        }),
        Image::Scalar(v) => Image::Scalar(v.resample_slices_linear(step).map_err(grid_err)?),
    };
    if let Some(masks) = &mut d.masks {
        for m in masks.iter_mut() {
            m.mask = m.mask.resample_slices_nearest(step).map_err(grid_err)?;
        }
    }
    let after = d.image.grid();
    let how = match d.image {
        Image::Labels(_) => "nearest slice (labels)",
        Image::Scalar(_) => "linear between slices (intensities)",
    };
    let from = match before.slice_positions {
        Some(t) => {
            let (lo, hi) = t.step_range();
            format!("{} slices at steps {lo:.4}..{hi:.4} mm", before.dims[2])
        }
        None => format!(
            "{} slices at {:.4} mm",
            before.dims[2],
            before.slice_spacing()
        ),
    };
    d.info.warnings.push(format!(
        "slice axis resampled (--resample-slices {step}): {from} → {} slices at {:.4} mm, {how}",
        after.dims[2],
        after.slice_spacing()
    ));
    d.info.resampled_slice_step_mm = Some(step);
    Ok(())
}

fn plain((image, info): (Image, DicomInfo)) -> DicomInput {
    DicomInput {
        image,
        info,
        masks: None,
    }
}

/// What [`survey`] found in a DICOM input: every series, its volumes and what was left
/// out, from the headers alone (no pixel data is decoded).
#[derive(Debug, Clone, serde::Serialize)]
pub struct DicomSurvey {
    /// The series, by SeriesInstanceUID.
    pub series: Vec<SeriesSurvey>,
}

/// One series of a [`DicomSurvey`].
#[derive(Debug, Clone, serde::Serialize)]
pub struct SeriesSurvey {
    /// SeriesInstanceUID.
    pub series_uid: String,
    /// SeriesDescription.
    pub series_description: String,
    /// Modality.
    pub modality: String,
    /// `series`, `enhanced` or `seg`.
    pub kind: String,
    /// Files of the series.
    pub files: usize,
    /// Its volumes (`series` only), numbered from 1 as [`DicomReadOptions::volume`] picks
    /// them.
    pub volumes: Vec<VolumeSurvey>,
    /// The tags that split it into volumes (empty for one volume).
    pub split_by: Vec<String>,
    /// Why it holds no volume (a localizer series), if so.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub no_stack: Option<String>,
    /// Why its files cannot be sorted into volumes (reading it gives this error).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
    /// Files left out, and why.
    pub left_out: Vec<LeftOut>,
}

/// One volume of a [`SeriesSurvey`]: its geometry as the reader would build it, or why
/// it would be refused.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VolumeSurvey {
    /// 1-based index ([`DicomReadOptions::volume`]).
    pub volume: usize,
    /// What tells it apart (e.g. `EchoNumbers 2`); empty for a series of one volume.
    pub key: String,
    /// Slices.
    pub slices: usize,
    /// The geometry (as in [`DicomInfo`]: axis, steps, deviation, warnings, notes) when it
    /// can be read with the options given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub geometry: Option<DicomInfo>,
    /// Why reading it would fail with the options given.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub problem: Option<String>,
}

/// Lists a DICOM input (a folder, searched recursively, or one file) without reading
/// pixel data: every series with its kind, its volumes (with the geometry the reader would
/// build, or the error it would give) and what is left out — what `medsurf info` prints.
pub fn survey(path: &Path, opts: &DicomReadOptions) -> Result<DicomSurvey> {
    let files = input_files(path)?;
    let all = find_series(path, &files)?;
    let series = all
        .into_iter()
        .map(|f| {
            let kind = f.kind().to_string();
            let mut problem = None;
            let (volumes, split_by, no_stack, left_out) = match f.what {
                Kind::Image(plan) => {
                    let vols = plan
                        .volumes
                        .iter()
                        .enumerate()
                        .map(|(i, v)| {
                            let (geometry, problem) = match series_geometry(&v.files, opts) {
                                Ok((_, _, _, info)) => (Some(info), None),
                                Err(e) => (None, Some(e.to_string())),
                            };
                            VolumeSurvey {
                                volume: i + 1,
                                key: v.key.clone(),
                                slices: v.files.len(),
                                geometry,
                                problem,
                            }
                        })
                        .collect();
                    (
                        vols,
                        plan.split_by.iter().map(|s| s.to_string()).collect(),
                        plan.no_stack,
                        plan.left_out,
                    )
                }
                Kind::Broken(e) => {
                    problem = Some(e.to_string());
                    (Vec::new(), Vec::new(), None, Vec::new())
                }
                _ => (Vec::new(), Vec::new(), None, Vec::new()),
            };
            SeriesSurvey {
                series_uid: f.uid,
                series_description: f.description,
                modality: f.modality,
                kind,
                files: f.files,
                volumes,
                split_by,
                no_stack,
                problem,
                left_out,
            }
        })
        .collect();
    Ok(DicomSurvey { series })
}

/// Label map when every value is a whole number in 0..=65535, else intensities.
fn to_image(grid: Grid, data: Vec<f32>, integral: bool) -> Image {
    if integral {
        let v: Vec<u16> = data.iter().map(|&x| x as u16).collect();
        Image::Labels(LabelMap::new(Volume::from_fortran_vec(grid, v)))
    } else {
        Image::Scalar(Volume::from_fortran_vec(grid, data))
    }
}

fn check_greyscale(p: &Path, o: &DefaultDicomObject) -> Result<()> {
    if let Some(spp) = opt_uint(p, o, tags::SAMPLES_PER_PIXEL)? {
        if spp != 1 {
            return Err(Error::header(
                p,
                tag_name(tags::SAMPLES_PER_PIXEL),
                format!("{spp}: only greyscale (1 sample per pixel) is supported"),
            ));
        }
    }
    Ok(())
}

/// The header checks of one volume's files and its geometry, without the pixels: the
/// plane, the slices sorted along the normal, the grid and the info.
fn series_geometry(
    group: &[Entry],
    opts: &DicomReadOptions,
) -> Result<(Plane, Vec<Slice>, Grid, DicomInfo)> {
    let (h0, o0) = &group[0];
    let p0 = &h0.path;
    let plane = check_plane(
        p0,
        "",
        req_f64s(p0, o0, tags::IMAGE_ORIENTATION_PATIENT, 6)?,
        req_f64s(p0, o0, tags::PIXEL_SPACING, 2)?,
        req_uint(p0, o0, tags::ROWS)?,
        req_uint(p0, o0, tags::COLUMNS)?,
    )?;
    let (iop0, ps0, rows, cols) = (&plane.iop, &plane.ps, plane.rows, plane.cols);
    let mut slices = Vec::with_capacity(group.len());
    for (h, o) in group {
        let p = &h.path;
        if let Some(nf) = opt_uint(p, o, tags::NUMBER_OF_FRAMES)? {
            if nf > 1 {
                return Err(Error::header(
                    p,
                    tag_name(tags::NUMBER_OF_FRAMES),
                    format!(
                        "{nf} frames in a series of {} files: multi-frame files must be read \
                         alone (one enhanced file per series)",
                        group.len()
                    ),
                ));
            }
        }
        check_greyscale(p, o)?;
        let iop = req_f64s(p, o, tags::IMAGE_ORIENTATION_PATIENT, 6)?;
        if !same_iop(&iop, iop0) {
            return Err(Error::header(
                p,
                tag_name(tags::IMAGE_ORIENTATION_PATIENT),
                format!("{iop:?} differs from {iop0:?} in {}: inconsistent orientation within the series", p0.display()),
            ));
        }
        let ps = req_f64s(p, o, tags::PIXEL_SPACING, 2)?;
        if !same_ps(&ps, ps0) {
            return Err(Error::header(
                p,
                tag_name(tags::PIXEL_SPACING),
                format!("{ps:?} differs from {ps0:?} in {}", p0.display()),
            ));
        }
        let (r, c) = (req_uint(p, o, tags::ROWS)?, req_uint(p, o, tags::COLUMNS)?);
        if (r, c) != (rows, cols) {
            return Err(Error::header(
                p,
                tag_name(tags::ROWS),
                format!(
                    "{r}×{c} (rows×columns) differs from {rows}×{cols} in {}",
                    p0.display()
                ),
            ));
        }
        let ipp = req_f64s(p, o, tags::IMAGE_POSITION_PATIENT, 3)?;
        let pos = DVec3::new(ipp[0], ipp[1], ipp[2]);
        slices.push(Slice {
            path: p.clone(),
            what: p.display().to_string(),
            ctx: String::new(),
            pos,
            d: pos.dot(plane.normal),
            frame: 0,
        });
    }
    let n = slices.len();
    let mut info = DicomInfo {
        kind: "series".into(),
        series_uid: h0.series_uid.clone(),
        series_description: h0.description.clone(),
        modality: h0.modality.clone(),
        transfer_syntax: h0.transfer_syntax.clone(),
        files: n,
        frames: n,
        orientation: iop0.clone().try_into().expect("6 values"),
        pixel_spacing: [ps0[0], ps0[1]],
        volume: 1,
        volumes: 1,
        ..Default::default()
    };
    let thickness = opt_f64(p0, o0, tags::SLICE_THICKNESS)?;
    let grid = stack_grid(&mut slices, &plane, thickness, opts, &mut info)?;
    if n > 1 {
        let between = opt_f64(p0, o0, tags::SPACING_BETWEEN_SLICES)?;
        contradictions(&mut info, thickness, between);
    }
    Ok((plane, slices, grid, info))
}

/// Notes for SliceThickness / SpacingBetweenSlices that disagree (by more than 1 %) with
/// the step the positions give: the positions are used.
fn contradictions(info: &mut DicomInfo, thickness: Option<f64>, between: Option<f64>) {
    let step = if info.slice_axis == "rectilinear" {
        info.slice_steps_mm[1]
    } else {
        info.slice_step
    };
    let what = if info.slice_axis == "rectilinear" {
        "median step"
    } else {
        "step"
    };
    let off = |v: f64| (v - step).abs() > 0.01 * step;
    if let Some(b) = between.filter(|&b| off(b)) {
        info.notes.push(format!(
            "SpacingBetweenSlices (0018,0088) says {b} mm, the slice positions' {what} is \
             {step:.4} mm: ignored (the positions give the spacing)"
        ));
    }
    if let Some(t) = thickness.filter(|&t| off(t)) {
        info.notes.push(format!(
            "SliceThickness (0018,0050) is {t} mm, the slice positions' {what} is {step:.4} mm \
             (gaps or overlap between the imaged slabs): the positions give the spacing"
        ));
    }
}

fn read_series(group: Vec<Entry>, opts: &DicomReadOptions) -> Result<(Image, DicomInfo)> {
    let (plane, slices, grid, info) = series_geometry(&group, opts)?;
    drop(group);
    let (rows, cols) = (plane.rows, plane.cols);
    let plane_len = grid.dims[0] * grid.dims[1];
    let mut data = vec![0f32; grid.len()];
    let mut integral = true;
    for (s, out) in slices.iter().zip(data.chunks_mut(plane_len)) {
        let obj = open_full(&s.path)?;
        let slope = opt_f64(&s.path, &obj, tags::RESCALE_SLOPE)?.unwrap_or(1.0);
        let inter = opt_f64(&s.path, &obj, tags::RESCALE_INTERCEPT)?.unwrap_or(0.0);
        let px = decode(&s.path, &obj, rows as u32, cols as u32, 1)?;
        integral &= px.convert(0, Rescale::new(slope, inter), out);
    }
    Ok((to_image(grid, data, integral), info))
}

/// True when the header describes an enhanced (functional-group) multi-frame image.
fn is_enhanced(o: &DefaultDicomObject) -> bool {
    o.element_opt(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE)
        .ok()
        .flatten()
        .is_some()
}

/// Reads an enhanced multi-frame CT/MR image (PS3.3 C.7.6.16, Multi-frame Functional
/// Groups): per-frame PlanePositionSequence; PlaneOrientationSequence,
/// PixelMeasuresSequence and PixelValueTransformationSequence per frame or shared.
/// Frames may be stored in any order: they are placed by position, with the checks of
/// a classic series.
fn read_enhanced(
    h: &Header,
    o: &DefaultDicomObject,
    opts: &DicomReadOptions,
) -> Result<(Image, DicomInfo)> {
    let p = &h.path;
    check_greyscale(p, o)?;
    let nframes = opt_uint(p, o, tags::NUMBER_OF_FRAMES)?.unwrap_or(1) as usize;
    let rows = req_uint(p, o, tags::ROWS)?;
    let cols = req_uint(p, o, tags::COLUMNS)?;
    let shared = seq_item(o, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame = items(o, tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE);
    if per_frame.len() != nframes || nframes == 0 {
        return Err(Error::header(
            p,
            tag_name(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE),
            format!("{} items for NumberOfFrames {nframes}", per_frame.len()),
        ));
    }
    let top_slope = opt_f64(p, o, tags::RESCALE_SLOPE)?;
    let top_inter = opt_f64(p, o, tags::RESCALE_INTERCEPT)?;
    let mut plane: Option<Plane> = None;
    let mut slices = Vec::with_capacity(nframes);
    let mut rescale = Vec::with_capacity(nframes);
    let mut thickness = None;
    for (f, item) in per_frame.iter().enumerate() {
        let ctx = format!(" of frame {}", f + 1);
        let missing = |t| {
            Error::header(
                p,
                format!("{}{ctx}", tag_name(t)),
                "missing (required per frame or shared)",
            )
        };
        let orient = functional(Some(item), shared, tags::PLANE_ORIENTATION_SEQUENCE)
            .ok_or_else(|| missing(tags::PLANE_ORIENTATION_SEQUENCE))?;
        let iop = req_f64s(p, orient, tags::IMAGE_ORIENTATION_PATIENT, 6)?;
        let meas = functional(Some(item), shared, tags::PIXEL_MEASURES_SEQUENCE)
            .ok_or_else(|| missing(tags::PIXEL_MEASURES_SEQUENCE))?;
        let ps = req_f64s(p, meas, tags::PIXEL_SPACING, 2)?;
        if thickness.is_none() {
            thickness = opt_f64(p, meas, tags::SLICE_THICKNESS)?;
        }
        match &plane {
            None => plane = Some(check_plane(p, &ctx, iop, ps, rows, cols)?),
            Some(pl) => {
                if !same_iop(&iop, &pl.iop) {
                    return Err(Error::header(
                        p,
                        format!("{}{ctx}", tag_name(tags::IMAGE_ORIENTATION_PATIENT)),
                        format!("{iop:?} differs from frame 1's {:?}: inconsistent orientation within the image", pl.iop),
                    ));
                }
                if !same_ps(&ps, &pl.ps) {
                    return Err(Error::header(
                        p,
                        format!("{}{ctx}", tag_name(tags::PIXEL_SPACING)),
                        format!("{ps:?} differs from frame 1's {:?}", pl.ps),
                    ));
                }
            }
        }
        let pp = functional(Some(item), shared, tags::PLANE_POSITION_SEQUENCE)
            .ok_or_else(|| missing(tags::PLANE_POSITION_SEQUENCE))?;
        let ipp = req_f64s(p, pp, tags::IMAGE_POSITION_PATIENT, 3)?;
        let pos = DVec3::new(ipp[0], ipp[1], ipp[2]);
        let pvt = functional(
            Some(item),
            shared,
            tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE,
        );
        let slope = match pvt {
            Some(t) => opt_f64(p, t, tags::RESCALE_SLOPE)?,
            None => None,
        }
        .or(top_slope)
        .unwrap_or(1.0);
        let inter = match pvt {
            Some(t) => opt_f64(p, t, tags::RESCALE_INTERCEPT)?,
            None => None,
        }
        .or(top_inter)
        .unwrap_or(0.0);
        rescale.push(Rescale::new(slope, inter));
        let d = pos.dot(plane.as_ref().expect("set above").normal);
        slices.push(Slice {
            path: p.clone(),
            what: format!("frame {}", f + 1),
            ctx,
            pos,
            d,
            frame: f,
        });
    }
    let plane = plane.expect("at least one frame");
    let mut info = DicomInfo {
        kind: "enhanced".into(),
        series_uid: h.series_uid.clone(),
        series_description: h.description.clone(),
        modality: h.modality.clone(),
        transfer_syntax: h.transfer_syntax.clone(),
        files: 1,
        frames: nframes,
        orientation: plane.iop.clone().try_into().expect("6 values"),
        pixel_spacing: [plane.ps[0], plane.ps[1]],
        volume: 1,
        volumes: 1,
        ..Default::default()
    };
    let grid = stack_grid(&mut slices, &plane, thickness, opts, &mut info)?;
    let obj = open_full(p)?;
    let px = decode(p, &obj, rows as u32, cols as u32, nframes)?;
    let plane_len = grid.dims[0] * grid.dims[1];
    let mut data = vec![0f32; grid.len()];
    let mut integral = true;
    for (s, out) in slices.iter().zip(data.chunks_mut(plane_len)) {
        integral &= px.convert(s.frame, rescale[s.frame], out);
    }
    Ok((to_image(grid, data, integral), info))
}

/// Names of transfer syntaxes the pure-Rust codec set cannot decode, for messages.
fn ts_name(uid: &str) -> &'static str {
    match uid {
        "1.2.840.10008.1.2.4.80" => "JPEG-LS Lossless",
        "1.2.840.10008.1.2.4.81" => "JPEG-LS Near-Lossless",
        "1.2.840.10008.1.2.4.90" => "JPEG 2000 Lossless",
        "1.2.840.10008.1.2.4.91" => "JPEG 2000",
        "1.2.840.10008.1.2.4.201" | "1.2.840.10008.1.2.4.202" | "1.2.840.10008.1.2.4.203" => {
            "High-Throughput JPEG 2000"
        }
        "1.2.840.10008.1.2.4.100"
        | "1.2.840.10008.1.2.4.101"
        | "1.2.840.10008.1.2.4.102"
        | "1.2.840.10008.1.2.4.103"
        | "1.2.840.10008.1.2.4.104"
        | "1.2.840.10008.1.2.4.105"
        | "1.2.840.10008.1.2.4.106"
        | "1.2.840.10008.1.2.4.107"
        | "1.2.840.10008.1.2.4.108" => "MPEG/HEVC video",
        "1.2.840.10008.1.2.4.110" | "1.2.840.10008.1.2.4.111" | "1.2.840.10008.1.2.4.112" => {
            "JPEG XL"
        }
        _ => "unknown",
    }
}

/// `value = slope · stored + intercept` (slope 0 or absent → 1).
#[derive(Debug, Clone, Copy)]
struct Rescale {
    slope: f64,
    intercept: f64,
}

impl Rescale {
    fn new(slope: f64, intercept: f64) -> Self {
        Rescale {
            slope: if slope == 0.0 { 1.0 } else { slope },
            intercept,
        }
    }
}

/// Decoded frames and how to read their samples.
struct Pixels<'a> {
    decoded: dicom_pixeldata::DecodedPixelData<'a>,
    bpp: usize,
    bits_stored: u32,
    signed: bool,
    plane: usize,
}

impl Pixels<'_> {
    /// Frame `f` into `out` with rescale; returns whether every value is a whole number
    /// in 0..=65535.
    fn convert(&self, f: usize, r: Rescale, out: &mut [f32]) -> bool {
        let n = self.plane * self.bpp;
        let bytes = &self.decoded.data()[f * n..(f + 1) * n];
        let shift = 64 - self.bits_stored;
        let mut integral = true;
        for (o, b) in out.iter_mut().zip(bytes.chunks_exact(self.bpp)) {
            let raw: u64 = match self.bpp {
                1 => b[0] as u64,
                2 => u16::from_le_bytes([b[0], b[1]]) as u64,
                _ => u32::from_le_bytes([b[0], b[1], b[2], b[3]]) as u64,
            };
            let stored = if self.signed {
                ((raw << shift) as i64 >> shift) as f64
            } else {
                ((raw << shift) >> shift) as f64
            };
            let v = r.slope * stored + r.intercept;
            integral &= v.fract() == 0.0 && (0.0..=65535.0).contains(&v);
            *o = v as f32;
        }
        integral
    }
}

/// Decodes the pixel data of `obj` (`nframes` frames of rows × cols), checking the
/// sample format and the decoded size. An undecodable transfer syntax is an error naming
/// its UID and name.
fn decode<'a>(
    path: &Path,
    obj: &'a DefaultDicomObject,
    rows: u32,
    cols: u32,
    nframes: usize,
) -> Result<Pixels<'a>> {
    use dicom_pixeldata::PixelDecoder;
    let ts = obj
        .meta()
        .transfer_syntax()
        .trim_end_matches('\0')
        .to_string();
    if obj.element_opt(tags::PIXEL_DATA).ok().flatten().is_none() {
        return Err(Error::header(path, tag_name(tags::PIXEL_DATA), "missing"));
    }
    let bits_alloc = req_uint(path, obj, tags::BITS_ALLOCATED)?;
    let bits_stored = opt_uint(path, obj, tags::BITS_STORED)?.unwrap_or(bits_alloc);
    let signed = opt_uint(path, obj, tags::PIXEL_REPRESENTATION)?.unwrap_or(0) == 1;
    if !matches!(bits_alloc, 8 | 16 | 32) || bits_stored == 0 || bits_stored > bits_alloc {
        return Err(Error::header(
            path,
            tag_name(tags::BITS_ALLOCATED),
            format!("BitsAllocated {bits_alloc} / BitsStored {bits_stored}: expected 8, 16 or 32"),
        ));
    }
    // The codecs are dependencies (dicom-transfer-syntax-registry 0.10's RLE decoder
    // indexes past a damaged segment: found by the `dicom_load` fuzz target); a panic in
    // one is this file's error, not the process's.
    let decoded =
        std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| obj.decode_pixel_data()))
            .map_err(|p| {
                let what = p
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| p.downcast_ref::<&str>().copied())
                    .unwrap_or("a panic");
                Error::header(
                    path,
                    "PixelData (7FE0,0010)",
                    format!(
                        "corrupt pixel data: the decoder for transfer syntax {ts} failed: {what}"
                    ),
                )
            })?
            .map_err(|e| {
                Error::header(
                    path,
                    "TransferSyntaxUID (0002,0010)",
                    format!(
                        "cannot decode pixel data in transfer syntax {ts} ({}): {e}",
                        ts_name(&ts)
                    ),
                )
            })?;
    if decoded.rows() != rows || decoded.columns() != cols {
        return Err(Error::format(
            path,
            "decoded frame size differs from Rows/Columns",
        ));
    }
    let bpp = (bits_alloc / 8) as usize;
    let plane = (rows as usize) * (cols as usize);
    let need = plane * bpp * nframes;
    if decoded.data().len() < need {
        return Err(Error::header(
            path,
            tag_name(tags::PIXEL_DATA),
            format!(
                "{} bytes decoded, expected {need} ({nframes} frame(s) of {rows}×{cols}×{bpp})",
                decoded.data().len(),
            ),
        ));
    }
    Ok(Pixels {
        decoded,
        bpp,
        bits_stored: bits_stored as u32,
        signed,
        plane,
    })
}
