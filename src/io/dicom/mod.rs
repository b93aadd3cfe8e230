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
//!   spacing = the step between sorted slice positions;
//! - origin = IPP of the first sorted slice.
//!
//! # Sorting rule and refusals
//!
//! Files are found recursively under a folder (anything without the `DICM` magic at byte
//! 128 is skipped, as are DICOMDIRs), headers are read up to PixelData only, and grouped
//! by SeriesInstanceUID. Several series → an error listing each UID with its
//! SeriesDescription and file count, unless [`DicomReadOptions::series_uid`] picks one.
//! Slices are sorted by `d = IPP · n` (never by InstanceNumber or file name). The slice
//! step comes from those positions, **never** from SliceThickness or
//! SpacingBetweenSlices (only a single-slice series falls back to SliceThickness, else
//! 1 mm, and says so in [`DicomInfo::spacing_source`]). Refused, each with an
//! [`Error::Header`] naming the file and the tag:
//!
//! - a missing IPP, IOP, PixelSpacing, Rows or Columns; IOP rows not unit/orthogonal;
//! - IOP, PixelSpacing, Rows or Columns differing between slices of the series;
//! - two slices at the same position (duplicate);
//! - a gap larger than 1.5 × the median step (missing slice);
//! - any step differing from the mean step by more than
//!   [`DicomReadOptions::spacing_tolerance`] (relative) — non-uniform spacing;
//! - gantry tilt: slice positions that move within the plane from slice to slice (the
//!   stack axis is not the normal). Refused by default with a message that says so; with
//!   [`DicomReadOptions::allow_tilt`] the exact sheared grid is built instead (k direction
//!   = the unit step vector between slice positions, k spacing = its length), no
//!   resampling — [`crate::volume::Grid`] allows a sheared direction matrix.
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
mod util;
mod write;

pub use seg::{read_seg, seg_overlaps, seg_to_labelmap, seg_union, SegMask, SegmentInfo};
pub use util::{cielab_to_rgb, new_uid, rgb_to_cielab};
pub use write::{
    write_enhanced, write_seg, write_seg_masks, write_series, EnhancedWriteOptions, Modality,
    SegWriteOptions, SeriesWriteOptions,
};

use crate::error::{Error, Result};
use crate::io::Image;
use crate::volume::{Grid, LabelMap, Volume};
use dicom_dictionary_std::{tags, uids};
use dicom_object::{DefaultDicomObject, OpenFileOptions};
use glam::{DMat3, DVec3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use util::{functional, items, opt_f64, opt_str, opt_uint, req_f64s, req_uint, seq_item, tag_name};

/// Options for [`read`].
#[derive(Debug, Clone)]
pub struct DicomReadOptions {
    /// Pick this SeriesInstanceUID when the input holds several series.
    pub series_uid: Option<String>,
    /// Relative tolerance on slice steps (fraction of the mean step). Default 0.01.
    pub spacing_tolerance: f64,
    /// Build the sheared grid for a gantry-tilted stack instead of refusing it.
    pub allow_tilt: bool,
}

impl Default for DicomReadOptions {
    fn default() -> Self {
        DicomReadOptions {
            series_uid: None,
            spacing_tolerance: 0.01,
            allow_tilt: false,
        }
    }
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
    /// Distance between slice centres (mm).
    pub slice_step: f64,
    /// How `slice_step` was derived.
    pub spacing_source: String,
    /// Gantry tilt: angle in degrees between the stack axis and the normal (0 if none).
    pub tilt_degrees: f64,
    /// Non-fatal observations.
    pub warnings: Vec<String>,
    /// Segments (SEG only).
    pub segments: Vec<SegmentInfo>,
    /// The file read (SEG only; empty otherwise).
    #[serde(skip_serializing_if = "String::is_empty")]
    pub source: String,
}

/// One file's header fields that matter for grouping and sorting.
struct Header {
    path: PathBuf,
    series_uid: String,
    description: String,
    modality: String,
    sop_class: String,
    transfer_syntax: String,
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
    read_files_input(path, &files, opts)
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

/// Like [`read_files`], keeping overlapping SEG segments as in [`read_input`].
pub fn read_files_input(
    input: &Path,
    files: &[PathBuf],
    opts: &DicomReadOptions,
) -> Result<DicomInput> {
    let path = input;
    if files.is_empty() {
        return Err(Error::Usage(format!(
            "{}: no DICOM file given",
            path.display()
        )));
    }
    let mut groups: BTreeMap<String, Vec<(Header, DefaultDicomObject)>> = BTreeMap::new();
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
    let group = match &opts.series_uid {
        Some(uid) => groups.remove(uid.trim()).ok_or_else(|| {
            Error::Usage(format!(
                "{}: series {uid} not found; present: {}",
                path.display(),
                list_series(&groups)
            ))
        })?,
        None if groups.len() == 1 => groups.into_values().next().expect("one group"),
        None if groups.is_empty() => {
            return Err(Error::format(
                path,
                "no image series found (only DICOMDIR files)",
            ));
        }
        None => {
            return Err(Error::Usage(format!(
                "{}: {} series found, pick one with --series UID: {}",
                path.display(),
                groups.len(),
                list_series(&groups)
            )));
        }
    };
    let first = &group[0].0;
    if first.sop_class == uids::SEGMENTATION_STORAGE || first.modality == "SEG" {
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
        return Ok(DicomInput {
            image: Image::Labels(union),
            info,
            masks: Some(masks),
        });
    }
    if let Some((h, o)) = group.iter().find(|(_, o)| is_enhanced(o)) {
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
        return read_enhanced(h, o, opts).map(plain);
    }
    read_series(group, opts).map(plain)
}

fn plain((image, info): (Image, DicomInfo)) -> DicomInput {
    DicomInput {
        image,
        info,
        masks: None,
    }
}

fn list_series(groups: &BTreeMap<String, Vec<(Header, DefaultDicomObject)>>) -> String {
    groups
        .iter()
        .map(|(uid, g)| {
            let h = &g[0].0;
            format!(
                "{uid} ({} \"{}\", {} file{})",
                h.modality,
                h.description,
                g.len(),
                if g.len() == 1 { "" } else { "s" }
            )
        })
        .collect::<Vec<_>>()
        .join("; ")
}

/// One plane of a stack: a single-frame file or a frame of an enhanced file.
struct Slice {
    /// File holding it.
    path: PathBuf,
    /// How messages name it: the file (series) or `frame N` (enhanced).
    what: String,
    /// Suffix for tag names in messages (`""` or ` of frame N`).
    ctx: String,
    /// ImagePositionPatient.
    pos: DVec3,
    /// `pos · n`.
    d: f64,
    /// Frame index in the file (0 for single-frame files).
    frame: usize,
}

/// Checked in-plane geometry shared by every plane of a stack.
struct Plane {
    row: DVec3,
    col: DVec3,
    normal: DVec3,
    iop: Vec<f64>,
    ps: Vec<f64>,
    rows: u64,
    cols: u64,
}

fn check_plane(
    path: &Path,
    ctx: &str,
    iop: Vec<f64>,
    ps: Vec<f64>,
    rows: u64,
    cols: u64,
) -> Result<Plane> {
    if rows == 0 || cols == 0 {
        return Err(Error::header(
            path,
            tag_name(tags::ROWS),
            format!("{rows} rows × {cols} columns"),
        ));
    }
    if ps.iter().any(|&s| s <= 0.0) {
        return Err(Error::header(
            path,
            format!("{}{ctx}", tag_name(tags::PIXEL_SPACING)),
            format!("{ps:?}: expected > 0"),
        ));
    }
    let row = DVec3::new(iop[0], iop[1], iop[2]);
    let col = DVec3::new(iop[3], iop[4], iop[5]);
    if (row.length() - 1.0).abs() > 1e-3
        || (col.length() - 1.0).abs() > 1e-3
        || row.dot(col).abs() > 1e-3
    {
        return Err(Error::header(
            path,
            format!("{}{ctx}", tag_name(tags::IMAGE_ORIENTATION_PATIENT)),
            format!("{iop:?}: row and column cosines must be unit and orthogonal"),
        ));
    }
    let row = row.normalize();
    let col = col.normalize();
    Ok(Plane {
        row,
        col,
        normal: row.cross(col).normalize(),
        iop,
        ps,
        rows,
        cols,
    })
}

fn same_iop(a: &[f64], b: &[f64]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() <= 1e-4)
}

fn same_ps(a: &[f64], b: &[f64]) -> bool {
    a.iter()
        .zip(b)
        .all(|(x, y)| (x - y).abs() <= 1e-4 * y.abs().max(1.0))
}

/// Sorts `slices` along the normal and derives the grid, with every check of the module
/// docs (duplicates, gaps, non-uniform steps, positions off a line, tilt). `single`
/// is the SliceThickness used for a one-plane stack. Fills the geometry fields of `info`.
fn stack_grid(
    slices: &mut [Slice],
    plane: &Plane,
    single: Option<f64>,
    opts: &DicomReadOptions,
    info: &mut DicomInfo,
) -> Result<Grid> {
    slices.sort_by(|a, b| {
        a.d.total_cmp(&b.d)
            .then_with(|| a.path.cmp(&b.path))
            .then_with(|| a.frame.cmp(&b.frame))
    });
    let n = slices.len();
    let normal = plane.normal;
    let ps0 = &plane.ps;
    let ipp = tag_name(tags::IMAGE_POSITION_PATIENT);
    let err = |s: &Slice, msg: String| Error::header(&s.path, format!("{ipp}{}", s.ctx), msg);
    let (kdir, kspacing) = if n == 1 {
        let t = single.filter(|t| *t > 0.0);
        info.spacing_source = match t {
            Some(_) => "single slice: SliceThickness".into(),
            None => "single slice: no SliceThickness, 1 mm assumed".into(),
        };
        (normal, t.unwrap_or(1.0))
    } else {
        let steps: Vec<f64> = slices.windows(2).map(|w| w[1].d - w[0].d).collect();
        let mut sorted = steps.clone();
        sorted.sort_by(f64::total_cmp);
        let median = sorted[sorted.len() / 2];
        let scale = ps0[0].min(ps0[1]);
        for (s, w) in steps.iter().zip(slices.windows(2)) {
            if *s < 1e-3 * scale.max(median) {
                return Err(err(
                    &w[1],
                    format!(
                        "duplicate slice position {:?}: same as {} (distance along the normal {s:.6} mm)",
                        w[1].pos.to_array(),
                        w[0].what
                    ),
                ));
            }
        }
        for (s, w) in steps.iter().zip(slices.windows(2)) {
            if *s > 1.5 * median {
                return Err(err(
                    &w[1],
                    format!(
                        "gap of {s:.4} mm after {} where the median step is {median:.4} mm: missing slice(s)",
                        w[0].what
                    ),
                ));
            }
        }
        let first = slices[0].pos;
        let last = slices[n - 1].pos;
        let kvec = (last - first) / (n - 1) as f64;
        let mean = kvec.dot(normal);
        let tol = opts.spacing_tolerance * mean;
        for (s, w) in steps.iter().zip(slices.windows(2)) {
            if (s - mean).abs() > tol {
                return Err(err(
                    &w[1],
                    format!(
                        "non-uniform slice spacing: step {s:.4} mm after {} vs mean {mean:.4} mm (tolerance {:.1}%)",
                        w[0].what,
                        opts.spacing_tolerance * 100.0
                    ),
                ));
            }
        }
        // In-plane drift of the positions: gantry tilt (or scattered positions).
        let inplane = kvec - normal * mean;
        for (s, sl) in slices.iter().enumerate() {
            let dev = sl.pos - (first + kvec * s as f64);
            let dev_n = dev.dot(normal);
            let dev_p = (dev - normal * dev_n).length();
            if dev_p > 1e-3 * scale.max(1.0) {
                return Err(err(
                    sl,
                    format!("slice positions do not lie on a line (off by {dev_p:.4} mm in-plane)"),
                ));
            }
        }
        let tilt = inplane.length().atan2(mean).to_degrees();
        info.tilt_degrees = tilt;
        if inplane.length() > 1e-4 * mean.max(1.0) && inplane.length() > 1e-4 {
            if !opts.allow_tilt {
                return Err(err(
                    &slices[n - 1],
                    format!(
                        "gantry tilt of {tilt:.3}°: slice positions move {:.4} mm in-plane per slice \
                         (stack axis is not the normal row × column); refused — allow tilt \
                         (--allow-tilt) to build the sheared grid",
                        inplane.length()
                    ),
                ));
            }
            info.warnings.push(format!(
                "gantry tilt {tilt:.3}°: sheared grid (k along the slice-position step, not the normal)"
            ));
            info.spacing_source = "ImagePositionPatient step vector (tilted stack)".into();
            (kvec.normalize(), kvec.length())
        } else {
            info.spacing_source = "ImagePositionPatient projected on the normal".into();
            (normal, mean)
        }
    };
    info.slice_step = kspacing;
    let grid = Grid {
        dims: [plane.cols as usize, plane.rows as usize, n],
        spacing: [ps0[1], ps0[0], kspacing],
        origin: slices[0].pos,
        direction: DMat3::from_cols(plane.row, plane.col, kdir),
    };
    grid.validate().map_err(|source| Error::Grid {
        path: slices[0].path.clone(),
        source,
    })?;
    Ok(grid)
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

fn read_series(
    group: Vec<(Header, DefaultDicomObject)>,
    opts: &DicomReadOptions,
) -> Result<(Image, DicomInfo)> {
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
    for (h, o) in &group {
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
        ..Default::default()
    };
    let single = opt_f64(p0, o0, tags::SLICE_THICKNESS)?;
    let grid = stack_grid(&mut slices, &plane, single, opts, &mut info)?;
    drop(group);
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
