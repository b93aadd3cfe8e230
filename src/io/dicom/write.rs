//! Writers: a single-frame CT/MR series (one file per slice), an enhanced multi-frame
//! CT/MR image (one file, functional groups) and a BINARY DICOM SEG.

use super::util::{ds, ds_multi, new_uid, rgb_to_cielab};
use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use crate::volume::{Grid, LabelInfo, LabelMap, Volume};
use dicom_core::value::{DataSetSequence, PrimitiveValue};
use dicom_core::{DataElement, Length, Tag, VR};
use dicom_dictionary_std::{tags, uids};
use dicom_object::meta::FileMetaTableBuilder;
use dicom_object::InMemDicomObject;
use glam::DVec3;
use std::path::{Path, PathBuf};

/// Modality of a written series.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Modality {
    /// CT Image Storage, `Modality = CT`.
    #[default]
    Ct,
    /// MR Image Storage, `Modality = MR`.
    Mr,
}

/// Options for [`write_series`].
#[derive(Debug, Clone)]
pub struct SeriesWriteOptions {
    /// SeriesInstanceUID (a fresh `2.25.` UID when `None`).
    pub series_uid: Option<String>,
    /// StudyInstanceUID (fresh when `None`).
    pub study_uid: Option<String>,
    /// FrameOfReferenceUID (fresh when `None`); share it with a SEG written on this series.
    pub frame_of_reference_uid: Option<String>,
    /// CT or MR.
    pub modality: Modality,
    /// SeriesDescription.
    pub description: String,
    /// RescaleSlope: stored = round((value − intercept) / slope) as `i16`.
    pub rescale_slope: f64,
    /// RescaleIntercept.
    pub rescale_intercept: f64,
    /// When set, file names and InstanceNumbers are a permutation of the slice order
    /// derived from this seed (readers must sort by position, not by name or number).
    pub shuffle_seed: Option<u64>,
    /// Slice positions as real scanners store them; [`SlicePositionQuirks::default`]
    /// writes the exact positions.
    pub positions: SlicePositionQuirks,
    /// SliceThickness to write (mm); `None`: the slice spacing along the normal (the mean
    /// on a rectilinear grid).
    pub slice_thickness: Option<f64>,
    /// SpacingBetweenSlices to write (mm); `None`: not written.
    pub spacing_between_slices: Option<f64>,
    /// EchoNumbers to write (`None`: not written): a second echo of a series is a second
    /// call with the same `series_uid`, another echo and another `file_prefix`.
    pub echo_number: Option<u32>,
    /// TemporalPositionIdentifier to write (`None`: not written).
    pub temporal_position: Option<u32>,
    /// AcquisitionNumber to write (`None`: not written).
    pub acquisition_number: Option<u32>,
    /// ImageType (values joined by `\`). Default `ORIGINAL\PRIMARY\AXIAL`.
    pub image_type: String,
    /// File names are `{file_prefix}{InstanceNumber:05}.dcm`. Default `IM`.
    pub file_prefix: String,
    /// InstanceNumber of the first slice (then +1 per slice). Default 1.
    pub first_instance: usize,
}

/// How [`write_series`] stores ImagePositionPatient: exact (the default), or as real
/// folders hold it — positions rounded to a few decimals, jittered along the slice normal,
/// slices left out.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SlicePositionQuirks {
    /// Round each coordinate of ImagePositionPatient to this many decimals.
    pub decimals: Option<u32>,
    /// Move each slice's stored position along the slice normal by a uniform random
    /// amount in ±`jitter_fraction` × the (local) slice spacing; the pixel data stay
    /// those of the grid's slice (a scanner reporting its positions inexactly).
    pub jitter_fraction: f64,
    /// Seed of the jitter.
    pub jitter_seed: u64,
    /// Slices (k indices of the volume) not written: missing slices.
    pub skip: Vec<usize>,
}

impl Default for SeriesWriteOptions {
    fn default() -> Self {
        SeriesWriteOptions {
            series_uid: None,
            study_uid: None,
            frame_of_reference_uid: None,
            modality: Modality::Ct,
            description: "medsurf".into(),
            rescale_slope: 1.0,
            rescale_intercept: 0.0,
            shuffle_seed: None,
            positions: SlicePositionQuirks::default(),
            slice_thickness: None,
            spacing_between_slices: None,
            echo_number: None,
            temporal_position: None,
            acquisition_number: None,
            image_type: "ORIGINAL\\PRIMARY\\AXIAL".into(),
            file_prefix: "IM".into(),
            first_instance: 1,
        }
    }
}

fn el(tag: Tag, vr: VR, v: impl Into<String>) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, vr, PrimitiveValue::from(v.into()))
}

fn el_u16(tag: Tag, v: &[u16]) -> DataElement<InMemDicomObject> {
    DataElement::new(
        tag,
        VR::US,
        PrimitiveValue::U16(v.iter().copied().collect()),
    )
}

fn seq(tag: Tag, items: Vec<InMemDicomObject>) -> DataElement<InMemDicomObject> {
    DataElement::new(tag, VR::SQ, DataSetSequence::new(items, Length::UNDEFINED))
}

/// The in-plane direction cosines (row = column i of the direction, column = column j),
/// refused unless unit and orthogonal.
fn plane_cosines(grid: &Grid, what: &Path) -> Result<(DVec3, DVec3)> {
    let r = grid.direction.x_axis;
    let c = grid.direction.y_axis;
    if (r.length() - 1.0).abs() > 1e-6 || (c.length() - 1.0).abs() > 1e-6 || r.dot(c).abs() > 1e-6 {
        return Err(Error::Usage(format!(
            "{}: DICOM needs orthonormal row/column directions; grid has {r:?}, {c:?}",
            what.display()
        )));
    }
    Ok((r, c))
}

#[allow(clippy::too_many_arguments)]
fn common(
    obj: &mut InMemDicomObject,
    sop_class: &str,
    sop_instance: &str,
    modality: &str,
    study: &str,
    series: &str,
    frame_ref: &str,
    description: &str,
) {
    obj.put(el(tags::SOP_CLASS_UID, VR::UI, sop_class));
    obj.put(el(tags::SOP_INSTANCE_UID, VR::UI, sop_instance));
    obj.put(el(tags::STUDY_DATE, VR::DA, "20260101"));
    obj.put(el(tags::STUDY_TIME, VR::TM, "000000"));
    obj.put(el(tags::ACCESSION_NUMBER, VR::SH, ""));
    obj.put(el(tags::MODALITY, VR::CS, modality));
    obj.put(el(tags::MANUFACTURER, VR::LO, "medsurf"));
    obj.put(el(tags::REFERRING_PHYSICIAN_NAME, VR::PN, ""));
    obj.put(el(tags::SERIES_DESCRIPTION, VR::LO, description));
    obj.put(el(tags::PATIENT_NAME, VR::PN, "Phantom^medsurf"));
    obj.put(el(tags::PATIENT_ID, VR::LO, "MEDSURF"));
    obj.put(el(tags::PATIENT_BIRTH_DATE, VR::DA, ""));
    obj.put(el(tags::PATIENT_SEX, VR::CS, "O"));
    obj.put(el(tags::STUDY_INSTANCE_UID, VR::UI, study));
    obj.put(el(tags::SERIES_INSTANCE_UID, VR::UI, series));
    obj.put(el(tags::STUDY_ID, VR::SH, "1"));
    obj.put(el(tags::FRAME_OF_REFERENCE_UID, VR::UI, frame_ref));
    obj.put(el(tags::POSITION_REFERENCE_INDICATOR, VR::LO, ""));
}

fn write_file(path: &Path, obj: InMemDicomObject) -> Result<()> {
    let file = obj
        .with_meta(FileMetaTableBuilder::new().transfer_syntax(uids::EXPLICIT_VR_LITTLE_ENDIAN))
        .map_err(|e| Error::format(path, format!("cannot build the file meta group: {e}")))?;
    write_atomic(path, |w| file.write_all(w).map_err(std::io::Error::other))
}

/// A splitmix64 stream from a seed.
fn splitmix(seed: u64) -> impl FnMut() -> u64 {
    let mut s = seed;
    move || {
        s = s.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = s;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
}

/// A permutation of `0..n` from a seed (Fisher–Yates on a splitmix64 stream).
fn permutation(n: usize, seed: u64) -> Vec<usize> {
    let mut next = splitmix(seed);
    let mut p: Vec<usize> = (0..n).collect();
    for i in (1..n).rev() {
        let j = (next() % (i as u64 + 1)) as usize;
        p.swap(i, j);
    }
    p
}

/// The ImagePositionPatient of each slice of `g` as [`SlicePositionQuirks`] asks:
/// the world centre of voxel `(0, 0, k)`, moved along the normal by the jitter, rounded.
fn stored_positions(g: &Grid, q: &SlicePositionQuirks) -> Vec<DVec3> {
    let n = g.slice_normal();
    let mut next = splitmix(q.jitter_seed);
    (0..g.dims[2])
        .map(|k| {
            let mut p = g.to_world(DVec3::new(0.0, 0.0, k as f64));
            if q.jitter_fraction != 0.0 {
                let u = (next() >> 11) as f64 / (1u64 << 53) as f64 * 2.0 - 1.0;
                p += n * (u * q.jitter_fraction * g.slice_spacing_at(k as f64));
            }
            if let Some(d) = q.decimals {
                let f = 10f64.powi(d as i32);
                p = (p * f).round() / f;
            }
            p
        })
        .collect()
}

/// Writes `vol` as a single-frame CT or MR Image Storage series into `dir` (created if
/// needed), one file per k slice, explicit VR little endian, each file written atomically.
///
/// Per slice `k`: ImagePositionPatient = world centre of voxel `(0, 0, k)` (on a
/// rectilinear k axis: at the slice's own position); ImageOrientationPatient = (direction
/// column i, direction column j); PixelSpacing = `[spacing_j, spacing_i]` (row spacing
/// first); SliceThickness = the slice spacing along the normal (or
/// [`SeriesWriteOptions::slice_thickness`]). A grid whose k axis is not along the normal
/// (sheared) is written as it is: a gantry-tilted stack. [`SlicePositionQuirks`] rounds,
/// jitters or leaves out positions as scanners do; echo, temporal position and acquisition
/// numbers, ImageType and file names come from the options. Values are stored as signed
/// 16-bit through RescaleSlope / RescaleIntercept; a value that does not fit is an error.
/// Returns the files written, in slice order.
pub fn write_series(
    dir: &Path,
    vol: &Volume<f32>,
    opts: &SeriesWriteOptions,
) -> Result<Vec<PathBuf>> {
    let g = vol.grid;
    g.validate().map_err(|source| Error::Grid {
        path: dir.to_path_buf(),
        source,
    })?;
    let (row, col) = plane_cosines(&g, dir)?;
    let slope = opts.rescale_slope;
    let inter = opts.rescale_intercept;
    if !(slope.is_finite() && slope != 0.0 && inter.is_finite()) {
        return Err(Error::Usage(format!(
            "rescale slope {slope} / intercept {inter}: expected a finite non-zero slope"
        )));
    }
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let [nx, ny, nz] = g.dims;
    if nx > 65535 || ny > 65535 {
        return Err(Error::Usage(format!(
            "slice {nx}×{ny} exceeds DICOM's 65535 rows/columns"
        )));
    }
    let study = opts.study_uid.clone().unwrap_or_else(new_uid);
    let series = opts.series_uid.clone().unwrap_or_else(new_uid);
    let frame_ref = opts.frame_of_reference_uid.clone().unwrap_or_else(new_uid);
    let (sop_class, modality) = match opts.modality {
        Modality::Ct => (uids::CT_IMAGE_STORAGE, "CT"),
        Modality::Mr => (uids::MR_IMAGE_STORAGE, "MR"),
    };
    let order: Vec<usize> = match opts.shuffle_seed {
        Some(s) => permutation(nz, s),
        None => (0..nz).collect(),
    };
    let data = vol.as_fortran_slice();
    let positions = stored_positions(&g, &opts.positions);
    let thickness = opts.slice_thickness.unwrap_or_else(|| g.slice_spacing());
    let mut out = Vec::with_capacity(nz);
    for k in 0..nz {
        if opts.positions.skip.contains(&k) {
            continue;
        }
        let slice = &data[k * nx * ny..(k + 1) * nx * ny];
        let mut bytes = Vec::with_capacity(slice.len() * 2);
        let mut lo = i16::MAX;
        let mut hi = i16::MIN;
        for &v in slice {
            let s = ((v as f64 - inter) / slope).round();
            if !(s >= i16::MIN as f64 && s <= i16::MAX as f64) {
                return Err(Error::Usage(format!(
                    "value {v} does not fit int16 with slope {slope} and intercept {inter}"
                )));
            }
            let s = s as i16;
            lo = lo.min(s);
            hi = hi.max(s);
            bytes.extend_from_slice(&s.to_le_bytes());
        }
        let number = order[k] + opts.first_instance;
        let mut obj = InMemDicomObject::new_empty();
        let sop = new_uid();
        common(
            &mut obj,
            sop_class,
            &sop,
            modality,
            &study,
            &series,
            &frame_ref,
            &opts.description,
        );
        let pos = positions[k];
        obj.put(el(tags::IMAGE_TYPE, VR::CS, opts.image_type.as_str()));
        obj.put(el(tags::SERIES_NUMBER, VR::IS, "1"));
        obj.put(el(tags::INSTANCE_NUMBER, VR::IS, number.to_string()));
        obj.put(el(tags::PATIENT_ORIENTATION, VR::CS, ""));
        obj.put(el(tags::SLICE_THICKNESS, VR::DS, ds(thickness)));
        if let Some(b) = opts.spacing_between_slices {
            obj.put(el(tags::SPACING_BETWEEN_SLICES, VR::DS, ds(b)));
        }
        for (tag, v) in [
            (tags::ECHO_NUMBERS, opts.echo_number),
            (tags::TEMPORAL_POSITION_IDENTIFIER, opts.temporal_position),
            (tags::ACQUISITION_NUMBER, opts.acquisition_number),
        ] {
            if let Some(v) = v {
                obj.put(el(tag, VR::IS, v.to_string()));
            }
        }
        obj.put(el(tags::KVP, VR::DS, ""));
        obj.put(el(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds_multi(&pos.to_array()),
        ));
        obj.put(el(
            tags::IMAGE_ORIENTATION_PATIENT,
            VR::DS,
            ds_multi(&[row.x, row.y, row.z, col.x, col.y, col.z]),
        ));
        obj.put(el_u16(tags::SAMPLES_PER_PIXEL, &[1]));
        obj.put(el(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"));
        obj.put(el_u16(tags::ROWS, &[ny as u16]));
        obj.put(el_u16(tags::COLUMNS, &[nx as u16]));
        obj.put(el(
            tags::PIXEL_SPACING,
            VR::DS,
            ds_multi(&[g.spacing[1], g.spacing[0]]),
        ));
        obj.put(el_u16(tags::BITS_ALLOCATED, &[16]));
        obj.put(el_u16(tags::BITS_STORED, &[16]));
        obj.put(el_u16(tags::HIGH_BIT, &[15]));
        obj.put(el_u16(tags::PIXEL_REPRESENTATION, &[1]));
        obj.put(DataElement::new(
            tags::SMALLEST_IMAGE_PIXEL_VALUE,
            VR::SS,
            PrimitiveValue::I16([lo].into_iter().collect()),
        ));
        obj.put(DataElement::new(
            tags::LARGEST_IMAGE_PIXEL_VALUE,
            VR::SS,
            PrimitiveValue::I16([hi].into_iter().collect()),
        ));
        obj.put(el(tags::RESCALE_INTERCEPT, VR::DS, ds(inter)));
        obj.put(el(tags::RESCALE_SLOPE, VR::DS, ds(slope)));
        if opts.modality == Modality::Ct {
            obj.put(el(tags::RESCALE_TYPE, VR::LO, "HU"));
        }
        obj.put(DataElement::new(
            tags::PIXEL_DATA,
            VR::OW,
            PrimitiveValue::from(bytes),
        ));
        let path = dir.join(format!("{}{number:05}.dcm", opts.file_prefix));
        write_file(&path, obj)?;
        out.push(path);
    }
    Ok(out)
}

/// Writes a three-plane localizer (scout) into `dir`: one `size × size` image of `pixel`
/// mm pixels in each of the axial, coronal and sagittal planes through `centre` (LPS
/// mm), ImageType `ORIGINAL\PRIMARY\LOCALIZER` unless `opts.image_type` is changed from
/// its default, files `{file_prefix}…` (default prefix `LOC`). Give `opts.series_uid` of
/// an image series to mix it into that series, as some scanners do. Returns the files.
pub fn write_localizer(
    dir: &Path,
    centre: DVec3,
    size: usize,
    pixel: f64,
    opts: &SeriesWriteOptions,
) -> Result<Vec<PathBuf>> {
    use glam::DMat3;
    let defaults = SeriesWriteOptions::default();
    let image_type = if opts.image_type == defaults.image_type {
        "ORIGINAL\\PRIMARY\\LOCALIZER".to_string()
    } else {
        opts.image_type.clone()
    };
    let prefix = if opts.file_prefix == defaults.file_prefix {
        "LOC".to_string()
    } else {
        opts.file_prefix.clone()
    };
    // (row, column) directions: axial, coronal, sagittal (as scanners orient them).
    let planes = [
        (DVec3::X, DVec3::Y),
        (DVec3::X, DVec3::NEG_Z),
        (DVec3::Y, DVec3::NEG_Z),
    ];
    let mut files = Vec::new();
    for (n, (r, c)) in planes.into_iter().enumerate() {
        let half = (size as f64 - 1.0) * 0.5 * pixel;
        let origin = centre - r * half - c * half;
        let grid = Grid {
            dims: [size, size, 1],
            spacing: [pixel, pixel, pixel],
            origin,
            direction: DMat3::from_cols(r, c, r.cross(c)),
            slice_positions: None,
        };
        let ramp: Vec<f32> = (0..size * size).map(|i| (i % 97) as f32).collect();
        let o = SeriesWriteOptions {
            image_type: image_type.clone(),
            file_prefix: format!("{prefix}{}_", n + 1),
            shuffle_seed: None,
            positions: SlicePositionQuirks::default(),
            ..opts.clone()
        };
        files.extend(write_series(
            dir,
            &Volume::from_fortran_vec(grid, ramp),
            &o,
        )?);
    }
    Ok(files)
}

/// Options for [`write_enhanced`].
#[derive(Debug, Clone, Default)]
pub struct EnhancedWriteOptions {
    /// UIDs, modality, description, rescale; `shuffle_seed` permutes the **frame order**
    /// (frame `f` of the file holds slice `perm[f]`).
    pub series: SeriesWriteOptions,
    /// Put PlaneOrientation, PixelMeasures and PixelValueTransformation in every
    /// per-frame item instead of the shared item (both layouts are legal).
    pub per_frame_groups: bool,
}

/// Stored int16 samples (little endian) of one slice.
fn quantise(slice: &[f32], slope: f64, inter: f64) -> Result<Vec<u8>> {
    let mut bytes = Vec::with_capacity(slice.len() * 2);
    for &v in slice {
        let s = ((v as f64 - inter) / slope).round();
        if !(s >= i16::MIN as f64 && s <= i16::MAX as f64) {
            return Err(Error::Usage(format!(
                "value {v} does not fit int16 with slope {slope} and intercept {inter}"
            )));
        }
        bytes.extend_from_slice(&(s as i16).to_le_bytes());
    }
    Ok(bytes)
}

/// Writes `vol` as one Enhanced CT (or MR) Image Storage file (PS3.3 A.38 / A.36):
/// NumberOfFrames = k slices, per-frame PlanePositionSequence (world centre of voxel
/// `(0, 0, k)`) and FrameContentSequence (InStackPositionNumber = k + 1), orientation,
/// pixel measures (PixelSpacing row spacing first, SliceThickness, SpacingBetweenSlices)
/// and rescale shared or per frame ([`EnhancedWriteOptions::per_frame_groups`]), frames
/// stored in a permuted order when `series.shuffle_seed` is set. int16 samples as in
/// [`write_series`]. Test data: no DimensionOrganizationSequence, no acquisition modules.
pub fn write_enhanced(path: &Path, vol: &Volume<f32>, opts: &EnhancedWriteOptions) -> Result<()> {
    let so = &opts.series;
    let g = vol.grid;
    g.validate().map_err(|source| Error::Grid {
        path: path.to_path_buf(),
        source,
    })?;
    let (row, col) = plane_cosines(&g, path)?;
    let (slope, inter) = (so.rescale_slope, so.rescale_intercept);
    if !(slope.is_finite() && slope != 0.0 && inter.is_finite()) {
        return Err(Error::Usage(format!(
            "rescale slope {slope} / intercept {inter}: expected a finite non-zero slope"
        )));
    }
    let [nx, ny, nz] = g.dims;
    if nx > 65535 || ny > 65535 {
        return Err(Error::Usage(format!(
            "slice {nx}×{ny} exceeds DICOM's 65535 rows/columns"
        )));
    }
    let order: Vec<usize> = match so.shuffle_seed {
        Some(s) => permutation(nz, s),
        None => (0..nz).collect(),
    };
    let (sop_class, modality) = match so.modality {
        Modality::Ct => (uids::ENHANCED_CT_IMAGE_STORAGE, "CT"),
        Modality::Mr => (uids::ENHANCED_MR_IMAGE_STORAGE, "MR"),
    };
    let data = vol.as_fortran_slice();
    let plane = nx * ny;
    let mut orient = InMemDicomObject::new_empty();
    orient.put(el(
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        ds_multi(&[row.x, row.y, row.z, col.x, col.y, col.z]),
    ));
    let mut measures = InMemDicomObject::new_empty();
    measures.put(el(
        tags::PIXEL_SPACING,
        VR::DS,
        ds_multi(&[g.spacing[1], g.spacing[0]]),
    ));
    measures.put(el(tags::SLICE_THICKNESS, VR::DS, ds(g.slice_spacing())));
    measures.put(el(
        tags::SPACING_BETWEEN_SLICES,
        VR::DS,
        ds(g.slice_spacing()),
    ));
    let mut pvt = InMemDicomObject::new_empty();
    pvt.put(el(tags::RESCALE_INTERCEPT, VR::DS, ds(inter)));
    pvt.put(el(tags::RESCALE_SLOPE, VR::DS, ds(slope)));
    pvt.put(el(
        tags::RESCALE_TYPE,
        VR::LO,
        if so.modality == Modality::Ct {
            "HU"
        } else {
            "US"
        },
    ));
    let groups = vec![
        seq(tags::PLANE_ORIENTATION_SEQUENCE, vec![orient]),
        seq(tags::PIXEL_MEASURES_SEQUENCE, vec![measures]),
        seq(tags::PIXEL_VALUE_TRANSFORMATION_SEQUENCE, vec![pvt]),
    ];
    let mut pixels = Vec::with_capacity(plane * nz * 2);
    let mut frames = Vec::with_capacity(nz);
    for &k in &order {
        let bytes = quantise(&data[k * plane..(k + 1) * plane], slope, inter)?;
        pixels.extend_from_slice(&bytes);
        let pos = g.to_world(DVec3::new(0.0, 0.0, k as f64));
        let mut pp = InMemDicomObject::new_empty();
        pp.put(el(
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds_multi(&pos.to_array()),
        ));
        let mut fc = InMemDicomObject::new_empty();
        fc.put(DataElement::new(
            tags::IN_STACK_POSITION_NUMBER,
            VR::UL,
            PrimitiveValue::U32([k as u32 + 1].into_iter().collect()),
        ));
        fc.put(DataElement::new(
            tags::DIMENSION_INDEX_VALUES,
            VR::UL,
            PrimitiveValue::U32([k as u32 + 1].into_iter().collect()),
        ));
        let mut frame = InMemDicomObject::new_empty();
        frame.put(seq(tags::FRAME_CONTENT_SEQUENCE, vec![fc]));
        frame.put(seq(tags::PLANE_POSITION_SEQUENCE, vec![pp]));
        if opts.per_frame_groups {
            for e in &groups {
                frame.put(e.clone());
            }
        }
        frames.push(frame);
    }
    let mut obj = InMemDicomObject::new_empty();
    common(
        &mut obj,
        sop_class,
        &new_uid(),
        modality,
        &so.study_uid.clone().unwrap_or_else(new_uid),
        &so.series_uid.clone().unwrap_or_else(new_uid),
        &so.frame_of_reference_uid.clone().unwrap_or_else(new_uid),
        &so.description,
    );
    obj.put(el(
        tags::IMAGE_TYPE,
        VR::CS,
        "ORIGINAL\\PRIMARY\\VOLUME\\NONE",
    ));
    obj.put(el(tags::SERIES_NUMBER, VR::IS, "1"));
    obj.put(el(tags::INSTANCE_NUMBER, VR::IS, "1"));
    obj.put(el(tags::CONTENT_DATE, VR::DA, "20260101"));
    obj.put(el(tags::CONTENT_TIME, VR::TM, "000000"));
    obj.put(el(tags::NUMBER_OF_FRAMES, VR::IS, nz.to_string()));
    obj.put(el_u16(tags::SAMPLES_PER_PIXEL, &[1]));
    obj.put(el(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"));
    obj.put(el_u16(tags::ROWS, &[ny as u16]));
    obj.put(el_u16(tags::COLUMNS, &[nx as u16]));
    obj.put(el_u16(tags::BITS_ALLOCATED, &[16]));
    obj.put(el_u16(tags::BITS_STORED, &[16]));
    obj.put(el_u16(tags::HIGH_BIT, &[15]));
    obj.put(el_u16(tags::PIXEL_REPRESENTATION, &[1]));
    let mut shared = InMemDicomObject::new_empty();
    if !opts.per_frame_groups {
        for e in groups {
            shared.put(e);
        }
    }
    obj.put(seq(tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE, vec![shared]));
    obj.put(seq(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE, frames));
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OW,
        PrimitiveValue::from(pixels),
    ));
    write_file(path, obj)
}

/// Options for [`write_seg`].
#[derive(Debug, Clone)]
pub struct SegWriteOptions {
    /// SeriesInstanceUID of the SEG (fresh when `None`).
    pub series_uid: Option<String>,
    /// StudyInstanceUID (fresh when `None`).
    pub study_uid: Option<String>,
    /// FrameOfReferenceUID (fresh when `None`).
    pub frame_of_reference_uid: Option<String>,
    /// SeriesDescription / ContentLabel source.
    pub description: String,
    /// Omit frames with no voxel of their segment (as most writers do). When false, one
    /// frame per (segment, slice) is written.
    pub omit_empty_frames: bool,
}

impl Default for SegWriteOptions {
    fn default() -> Self {
        SegWriteOptions {
            series_uid: None,
            study_uid: None,
            frame_of_reference_uid: None,
            description: "medsurf segmentation".into(),
            omit_empty_frames: true,
        }
    }
}

/// Writes `labels` as a BINARY DICOM SEG (Segmentation Storage): one segment per non-zero
/// label (SegmentNumber 1, 2, … in label order; SegmentLabel from the table,
/// RecommendedDisplayCIELabValue from its colour), one frame per (segment, slice) with
/// content (or every slice, see [`SegWriteOptions::omit_empty_frames`]), frames grouped by
/// segment then slice. 1-bit pixels, packed LSB first, running on across frames.
/// Returns the segment number of each label.
pub fn write_seg(
    path: &Path,
    labels: &LabelMap,
    opts: &SegWriteOptions,
) -> Result<Vec<(u16, u16)>> {
    let present: Vec<u16> = labels.label_counts().into_iter().map(|(l, _)| l).collect();
    if present.is_empty() {
        return Err(Error::Empty(format!(
            "{}: no non-zero label to write as a segment",
            path.display()
        )));
    }
    let segs: Vec<LabelInfo> = present
        .iter()
        .map(|&l| LabelInfo {
            value: l,
            name: labels.name_of(l),
            color: labels
                .table
                .iter()
                .find(|e| e.value == l)
                .and_then(|e| e.color),
        })
        .collect();
    let data = labels.volume.as_fortran_slice();
    write_seg_with(
        path,
        &labels.volume.grid,
        &segs,
        &|si, n| data[n] == present[si],
        opts,
    )?;
    Ok(present
        .iter()
        .enumerate()
        .map(|(si, &l)| (l, (si + 1) as u16))
        .collect())
}

/// Writes one segment per mask (SegmentNumber 1, 2, … in order; name and colour from
/// its [`LabelInfo`], whose `value` is ignored), like [`write_seg`] — but the masks may
/// **overlap**, as they may in a real SEG. All masks must share one grid.
pub fn write_seg_masks(
    path: &Path,
    masks: &[(LabelInfo, &Volume<u8>)],
    opts: &SegWriteOptions,
) -> Result<()> {
    let Some((_, first)) = masks.first() else {
        return Err(Error::Empty(format!(
            "{}: no mask to write",
            path.display()
        )));
    };
    if masks.iter().any(|(_, m)| m.grid != first.grid) {
        return Err(Error::Usage(format!(
            "{}: every mask of a SEG must be on the same grid",
            path.display()
        )));
    }
    let segs: Vec<LabelInfo> = masks.iter().map(|(i, _)| i.clone()).collect();
    let data: Vec<&[u8]> = masks.iter().map(|(_, m)| m.as_fortran_slice()).collect();
    write_seg_with(path, &first.grid, &segs, &|si, n| data[si][n] != 0, opts)
}

/// The SEG writer: segment `si` holds voxel `n` (Fortran index) when `inside(si, n)`.
fn write_seg_with(
    path: &Path,
    grid: &Grid,
    segs: &[LabelInfo],
    inside: &dyn Fn(usize, usize) -> bool,
    opts: &SegWriteOptions,
) -> Result<()> {
    let g = *grid;
    g.validate().map_err(|source| Error::Grid {
        path: path.to_path_buf(),
        source,
    })?;
    let (row, col) = plane_cosines(&g, path)?;
    if !g.is_uniform() {
        return Err(Error::Usage(format!(
            "{}: a DICOM SEG is written on a uniform slice lattice (SpacingBetweenSlices); \
             this grid keeps its slices at measured positions: resample it first",
            path.display()
        )));
    }
    let [nx, ny, nz] = g.dims;
    if nx > 65535 || ny > 65535 {
        return Err(Error::Usage(format!(
            "slice {nx}×{ny} exceeds DICOM's 65535 rows/columns"
        )));
    }
    let lin = g.linear();
    let plane = nx * ny;
    let mut bits: Vec<u8> = Vec::new();
    let mut nbits = 0usize;
    let mut frames = Vec::new();
    let mut segments = Vec::new();
    for (si, info) in segs.iter().enumerate() {
        let number = (si + 1) as u16;
        let name = info.name.clone();
        let mut seg = InMemDicomObject::new_empty();
        seg.put(el_u16(tags::SEGMENT_NUMBER, &[number]));
        seg.put(el(tags::SEGMENT_LABEL, VR::LO, name.clone()));
        seg.put(el(tags::SEGMENT_ALGORITHM_TYPE, VR::CS, "MANUAL"));
        let code = |value: &str, scheme: &str, meaning: &str| {
            let mut c = InMemDicomObject::new_empty();
            c.put(el(tags::CODE_VALUE, VR::SH, value));
            c.put(el(tags::CODING_SCHEME_DESIGNATOR, VR::SH, scheme));
            c.put(el(tags::CODE_MEANING, VR::LO, meaning));
            c
        };
        seg.put(seq(
            tags::SEGMENTED_PROPERTY_CATEGORY_CODE_SEQUENCE,
            vec![code("85756007", "SCT", "Tissue")],
        ));
        seg.put(seq(
            tags::SEGMENTED_PROPERTY_TYPE_CODE_SEQUENCE,
            vec![code("85756007", "SCT", "Tissue")],
        ));
        if let Some(c) = info.color {
            seg.put(el_u16(
                tags::RECOMMENDED_DISPLAY_CIE_LAB_VALUE,
                &rgb_to_cielab(c),
            ));
        }
        segments.push(seg);
        for k in 0..nz {
            let base = k * plane;
            let any = (base..base + plane).any(|n| inside(si, n));
            if !any && opts.omit_empty_frames {
                continue;
            }
            bits.resize((nbits + plane).div_ceil(8), 0);
            for p in 0..plane {
                if inside(si, base + p) {
                    let b = nbits + p;
                    bits[b / 8] |= 1 << (b % 8);
                }
            }
            nbits += plane;
            let pos = g.origin + lin.z_axis * k as f64;
            let mut pp = InMemDicomObject::new_empty();
            pp.put(el(
                tags::IMAGE_POSITION_PATIENT,
                VR::DS,
                ds_multi(&pos.to_array()),
            ));
            let mut sid = InMemDicomObject::new_empty();
            sid.put(el_u16(tags::REFERENCED_SEGMENT_NUMBER, &[number]));
            let mut fc = InMemDicomObject::new_empty();
            fc.put(DataElement::new(
                tags::DIMENSION_INDEX_VALUES,
                VR::UL,
                PrimitiveValue::U32([number as u32, k as u32 + 1].into_iter().collect()),
            ));
            let mut frame = InMemDicomObject::new_empty();
            frame.put(seq(tags::FRAME_CONTENT_SEQUENCE, vec![fc]));
            frame.put(seq(tags::PLANE_POSITION_SEQUENCE, vec![pp]));
            frame.put(seq(tags::SEGMENT_IDENTIFICATION_SEQUENCE, vec![sid]));
            frames.push(frame);
        }
    }
    if bits.len() % 2 == 1 {
        bits.push(0);
    }
    let study = opts.study_uid.clone().unwrap_or_else(new_uid);
    let series = opts.series_uid.clone().unwrap_or_else(new_uid);
    let frame_ref = opts.frame_of_reference_uid.clone().unwrap_or_else(new_uid);
    let mut obj = InMemDicomObject::new_empty();
    common(
        &mut obj,
        uids::SEGMENTATION_STORAGE,
        &new_uid(),
        "SEG",
        &study,
        &series,
        &frame_ref,
        &opts.description,
    );
    obj.put(el(tags::IMAGE_TYPE, VR::CS, "DERIVED\\PRIMARY"));
    obj.put(el(tags::SERIES_NUMBER, VR::IS, "100"));
    obj.put(el(tags::INSTANCE_NUMBER, VR::IS, "1"));
    obj.put(el(tags::CONTENT_LABEL, VR::CS, "SEGMENTATION"));
    obj.put(el(
        tags::CONTENT_DESCRIPTION,
        VR::LO,
        opts.description.clone(),
    ));
    obj.put(el(tags::CONTENT_CREATOR_NAME, VR::PN, "medsurf"));
    obj.put(el(tags::CONTENT_DATE, VR::DA, "20260101"));
    obj.put(el(tags::CONTENT_TIME, VR::TM, "000000"));
    obj.put(el_u16(tags::SAMPLES_PER_PIXEL, &[1]));
    obj.put(el(tags::PHOTOMETRIC_INTERPRETATION, VR::CS, "MONOCHROME2"));
    obj.put(el(tags::NUMBER_OF_FRAMES, VR::IS, frames.len().to_string()));
    obj.put(el_u16(tags::ROWS, &[ny as u16]));
    obj.put(el_u16(tags::COLUMNS, &[nx as u16]));
    obj.put(el_u16(tags::BITS_ALLOCATED, &[1]));
    obj.put(el_u16(tags::BITS_STORED, &[1]));
    obj.put(el_u16(tags::HIGH_BIT, &[0]));
    obj.put(el_u16(tags::PIXEL_REPRESENTATION, &[0]));
    obj.put(el(tags::LOSSY_IMAGE_COMPRESSION, VR::CS, "00"));
    obj.put(el(tags::SEGMENTATION_TYPE, VR::CS, "BINARY"));
    obj.put(seq(tags::SEGMENT_SEQUENCE, segments));
    let mut orient = InMemDicomObject::new_empty();
    orient.put(el(
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        ds_multi(&[row.x, row.y, row.z, col.x, col.y, col.z]),
    ));
    let mut measures = InMemDicomObject::new_empty();
    measures.put(el(
        tags::PIXEL_SPACING,
        VR::DS,
        ds_multi(&[g.spacing[1], g.spacing[0]]),
    ));
    measures.put(el(tags::SLICE_THICKNESS, VR::DS, ds(g.slice_spacing())));
    measures.put(el(
        tags::SPACING_BETWEEN_SLICES,
        VR::DS,
        ds(g.slice_spacing()),
    ));
    let mut shared = InMemDicomObject::new_empty();
    shared.put(seq(tags::PLANE_ORIENTATION_SEQUENCE, vec![orient]));
    shared.put(seq(tags::PIXEL_MEASURES_SEQUENCE, vec![measures]));
    obj.put(seq(tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE, vec![shared]));
    obj.put(seq(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE, frames));
    obj.put(DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        PrimitiveValue::from(bits),
    ));
    write_file(path, obj)?;
    Ok(())
}
