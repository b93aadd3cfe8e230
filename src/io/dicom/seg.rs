//! DICOM SEG reader (Segmentation IOD, PS3.3 A.51 / C.8.20).
//!
//! - **SegmentationType** BINARY (BitsAllocated 1) or FRACTIONAL (BitsAllocated 8).
//!   BINARY pixel data is decoded here from the raw PixelData bytes: bit `b` of the
//!   stream is bit `b % 8` (LSB first) of byte `b / 8`, and frames follow each other
//!   **without padding to a byte** (frame `f`, pixel `p` is bit `f·rows·cols + p`).
//!   dicom-pixeldata is not used for it because it truncates such frames when
//!   rows × cols is not a multiple of 8. FRACTIONAL values are thresholded: a voxel is
//!   in the segment when `2 · value ≥ MaximumFractionalValue` (value ≥ half the
//!   maximum; the same rule for PROBABILITY and OCCUPANCY).
//! - Each frame's segment comes from SegmentIdentificationSequence →
//!   ReferencedSegmentNumber in its PerFrameFunctionalGroupsSequence item, else in the
//!   SharedFunctionalGroupsSequence. Its plane from PlanePositionSequence (per frame;
//!   required) and PlaneOrientationSequence / PixelMeasuresSequence (per frame or shared;
//!   all frames must agree).
//! - Slices: the frames' positions projected on the normal (row × column), distinct
//!   values sorted. Empty frames may be omitted, so gaps are allowed, but every
//!   position must sit on a regular lattice: the step is SpacingBetweenSlices (from
//!   PixelMeasuresSequence) when present and consistent with the positions, else the
//!   smallest distance between distinct positions, and every distance must be a whole
//!   multiple of it (1 % tolerance). The grid spans the lowest to the highest frame
//!   position (the referenced image series may be larger; medsurf does not read it).
//!   Positions drifting within the plane (tilted stacks) are refused.
//! - Segments: SegmentNumber, SegmentLabel (name), RecommendedDisplayCIELabValue
//!   (converted to sRGB, D65). Each segment becomes its own `u8` mask; overlapping
//!   segments are therefore kept. [`seg_to_labelmap`] merges them into one label map
//!   (label = segment number) and refuses overlap, naming the two segments.

use super::util::{
    cielab_to_rgb, functional, items, opt_f64s, opt_str, opt_uint, req_f64s, req_uint, seq_item,
    tag_name,
};
use super::{open_full, DicomInfo};
use crate::error::{Error, Result};
use crate::volume::{Grid, LabelInfo, LabelMap, Volume};
use dicom_dictionary_std::tags;
use glam::{DMat3, DVec3};
use std::path::Path;

/// One segment of a DICOM SEG.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct SegmentInfo {
    /// SegmentNumber (the label value in [`seg_to_labelmap`]).
    pub number: u16,
    /// SegmentLabel.
    pub label: String,
    /// RecommendedDisplayCIELabValue as stored (PCS-Lab, 0..65535).
    pub cielab: Option<[u16; 3]>,
    /// The same colour as sRGB in [0, 1].
    pub color: Option<[f32; 3]>,
    /// Frames that referenced this segment.
    pub frames: usize,
}

/// A segment and its mask (1 inside, 0 outside), all masks on one grid.
#[derive(Debug, Clone)]
pub struct SegMask {
    /// The segment.
    pub info: SegmentInfo,
    /// Its voxels.
    pub mask: Volume<u8>,
}

/// Reads a DICOM SEG file into one mask per segment (see the module docs).
pub fn read_seg(path: &Path) -> Result<(Vec<SegMask>, DicomInfo)> {
    let obj = open_full(path)?;
    let modality = opt_str(&obj, tags::MODALITY).unwrap_or_default();
    let seg_type = opt_str(&obj, tags::SEGMENTATION_TYPE).ok_or_else(|| {
        Error::header(
            path,
            tag_name(tags::SEGMENTATION_TYPE),
            "missing: not a DICOM SEG",
        )
    })?;
    let rows = req_uint(path, &obj, tags::ROWS)? as usize;
    let cols = req_uint(path, &obj, tags::COLUMNS)? as usize;
    let nframes = opt_uint(path, &obj, tags::NUMBER_OF_FRAMES)?.unwrap_or(1) as usize;
    let bits = req_uint(path, &obj, tags::BITS_ALLOCATED)?;
    if rows == 0 || cols == 0 || nframes == 0 {
        return Err(Error::header(
            path,
            tag_name(tags::NUMBER_OF_FRAMES),
            format!("{nframes} frames of {rows}×{cols}: nothing to read"),
        ));
    }
    let fractional = match (seg_type.as_str(), bits) {
        ("BINARY", 1) => false,
        ("FRACTIONAL", 8) => true,
        _ => {
            return Err(Error::header(
                path,
                tag_name(tags::SEGMENTATION_TYPE),
                format!("{seg_type} with BitsAllocated {bits}: expected BINARY/1 or FRACTIONAL/8"),
            ))
        }
    };
    let max_frac = if fractional {
        opt_uint(path, &obj, tags::MAXIMUM_FRACTIONAL_VALUE)?
            .unwrap_or(255)
            .max(1)
    } else {
        1
    };
    // Pixel data size check before any allocation from header sizes.
    let pix = obj
        .element_opt(tags::PIXEL_DATA)
        .ok()
        .flatten()
        .ok_or_else(|| Error::header(path, tag_name(tags::PIXEL_DATA), "missing"))?;
    let bytes = pix.to_bytes().map_err(|e| {
        Error::header(
            path,
            tag_name(tags::PIXEL_DATA),
            format!("not native (uncompressed) pixel data: {e}"),
        )
    })?;
    let plane = rows * cols;
    let total = plane
        .checked_mul(nframes)
        .ok_or_else(|| Error::header(path, tag_name(tags::NUMBER_OF_FRAMES), "size overflow"))?;
    let need = if fractional { total } else { total.div_ceil(8) };
    if bytes.len() < need {
        return Err(Error::header(
            path,
            tag_name(tags::PIXEL_DATA),
            format!(
                "{} bytes, expected {need} for {nframes} frames of {rows}×{cols}",
                bytes.len()
            ),
        ));
    }

    // Segments.
    let mut segments = Vec::new();
    for it in items(&obj, tags::SEGMENT_SEQUENCE) {
        let number = req_uint(path, it, tags::SEGMENT_NUMBER)?;
        if number == 0 || number > 65535 {
            return Err(Error::header(
                path,
                tag_name(tags::SEGMENT_NUMBER),
                format!("{number}: expected 1..=65535"),
            ));
        }
        let cielab = match opt_f64s(path, it, tags::RECOMMENDED_DISPLAY_CIE_LAB_VALUE)? {
            Some(v) if v.len() == 3 => Some([v[0] as u16, v[1] as u16, v[2] as u16]),
            _ => None,
        };
        segments.push(SegmentInfo {
            number: number as u16,
            label: opt_str(it, tags::SEGMENT_LABEL).unwrap_or_else(|| format!("segment_{number}")),
            cielab,
            color: cielab.map(cielab_to_rgb),
            frames: 0,
        });
    }
    if segments.is_empty() {
        return Err(Error::header(
            path,
            tag_name(tags::SEGMENT_SEQUENCE),
            "missing or empty",
        ));
    }

    // Frames: segment, position; orientation and spacing must agree.
    let shared = seq_item(&obj, tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE);
    let per_frame = items(&obj, tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE);
    if per_frame.len() != nframes {
        return Err(Error::header(
            path,
            tag_name(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE),
            format!("{} items for NumberOfFrames {nframes}", per_frame.len()),
        ));
    }
    let mut iop0: Option<Vec<f64>> = None;
    let mut ps0: Option<Vec<f64>> = None;
    let mut between: Option<f64> = None;
    let mut frames = Vec::with_capacity(nframes);
    for (f, item) in per_frame.iter().enumerate() {
        let ctx = |t| format!("{} of frame {}", tag_name(t), f + 1);
        let orient = functional(Some(item), shared, tags::PLANE_ORIENTATION_SEQUENCE)
            .ok_or_else(|| Error::header(path, ctx(tags::PLANE_ORIENTATION_SEQUENCE), "missing"))?;
        let iop = req_f64s(path, orient, tags::IMAGE_ORIENTATION_PATIENT, 6)?;
        match &iop0 {
            None => iop0 = Some(iop),
            Some(a) if a.iter().zip(&iop).all(|(x, y)| (x - y).abs() <= 1e-4) => {}
            Some(a) => {
                return Err(Error::header(
                    path,
                    ctx(tags::IMAGE_ORIENTATION_PATIENT),
                    format!("{iop:?} differs from frame 1's {a:?}"),
                ))
            }
        }
        let meas = functional(Some(item), shared, tags::PIXEL_MEASURES_SEQUENCE)
            .ok_or_else(|| Error::header(path, ctx(tags::PIXEL_MEASURES_SEQUENCE), "missing"))?;
        let ps = req_f64s(path, meas, tags::PIXEL_SPACING, 2)?;
        if ps.iter().any(|&s| s <= 0.0) {
            return Err(Error::header(
                path,
                ctx(tags::PIXEL_SPACING),
                format!("{ps:?}: expected > 0"),
            ));
        }
        match &ps0 {
            None => ps0 = Some(ps),
            Some(a)
                if a.iter()
                    .zip(&ps)
                    .all(|(x, y)| (x - y).abs() <= 1e-4 * x.max(1.0)) => {}
            Some(a) => {
                return Err(Error::header(
                    path,
                    ctx(tags::PIXEL_SPACING),
                    format!("{ps:?} differs from frame 1's {a:?}"),
                ))
            }
        }
        if between.is_none() {
            between = opt_f64s(path, meas, tags::SPACING_BETWEEN_SLICES)?
                .and_then(|v| v.first().copied())
                .filter(|v| *v > 0.0);
        }
        let pp = seq_item(item, tags::PLANE_POSITION_SEQUENCE)
            .ok_or_else(|| Error::header(path, ctx(tags::PLANE_POSITION_SEQUENCE), "missing"))?;
        let ipp = req_f64s(path, pp, tags::IMAGE_POSITION_PATIENT, 3)?;
        let sid = functional(Some(item), shared, tags::SEGMENT_IDENTIFICATION_SEQUENCE)
            .ok_or_else(|| {
                Error::header(path, ctx(tags::SEGMENT_IDENTIFICATION_SEQUENCE), "missing")
            })?;
        let number = req_uint(path, sid, tags::REFERENCED_SEGMENT_NUMBER)?;
        let si = segments
            .iter()
            .position(|s| s.number as u64 == number)
            .ok_or_else(|| {
                Error::header(
                    path,
                    ctx(tags::REFERENCED_SEGMENT_NUMBER),
                    format!("{number} is not in SegmentSequence"),
                )
            })?;
        segments[si].frames += 1;
        frames.push((si, DVec3::new(ipp[0], ipp[1], ipp[2])));
    }
    let iop = iop0.expect("at least one frame");
    let ps = ps0.expect("at least one frame");
    let row = DVec3::new(iop[0], iop[1], iop[2]);
    let col = DVec3::new(iop[3], iop[4], iop[5]);
    if (row.length() - 1.0).abs() > 1e-3
        || (col.length() - 1.0).abs() > 1e-3
        || row.dot(col).abs() > 1e-3
    {
        return Err(Error::header(
            path,
            tag_name(tags::IMAGE_ORIENTATION_PATIENT),
            format!("{iop:?}: row and column cosines must be unit and orthogonal"),
        ));
    }
    let (row, col) = (row.normalize(), col.normalize());
    let normal = row.cross(col).normalize();

    // Slice lattice.
    let mut ds: Vec<f64> = frames.iter().map(|(_, p)| p.dot(normal)).collect();
    ds.sort_by(f64::total_cmp);
    let eps = 1e-3 * ps[0].min(ps[1]);
    ds.dedup_by(|a, b| (*a - *b).abs() < eps);
    let d0 = ds[0];
    let min_gap = ds
        .windows(2)
        .map(|w| w[1] - w[0])
        .fold(f64::INFINITY, f64::min);
    let on_lattice = |step: f64| {
        ds.iter().all(|d| {
            let q = (d - d0) / step;
            (q - q.round()).abs() <= 0.01
        })
    };
    let (step, source) = match between {
        Some(b) if on_lattice(b) => (b, "SpacingBetweenSlices, consistent with PlanePosition"),
        _ if ds.len() > 1 => (min_gap, "smallest distance between frame positions"),
        Some(b) => (b, "single position: SpacingBetweenSlices"),
        None => (1.0, "single position: 1 mm assumed"),
    };
    if !on_lattice(step) {
        return Err(Error::header(
            path,
            tag_name(tags::IMAGE_POSITION_PATIENT),
            format!("frame positions along the normal {ds:?} are not on a regular slice lattice (step {step:.4} mm)"),
        ));
    }
    let nslices = ((ds[ds.len() - 1] - d0) / step).round() as usize + 1;
    if nslices > nframes.saturating_mul(1000).max(4096) {
        return Err(Error::header(
            path,
            tag_name(tags::IMAGE_POSITION_PATIENT),
            format!("frame positions span {nslices} slices of {step} mm: implausible"),
        ));
    }
    // Origin: the frame position of the lowest slice, projected back along the normal;
    // all frames must share the in-plane offset (no tilt).
    let p_ref = frames
        .iter()
        .map(|(_, p)| *p)
        .min_by(|a, b| a.dot(normal).total_cmp(&b.dot(normal)))
        .expect("frames");
    for (f, (_, p)) in frames.iter().enumerate() {
        let dev = *p - p_ref;
        let inplane = (dev - normal * dev.dot(normal)).length();
        if inplane > 1e-3 * ps[0].min(ps[1]).max(1.0) {
            return Err(Error::header(
                path,
                format!("{} of frame {}", tag_name(tags::IMAGE_POSITION_PATIENT), f + 1),
                format!("position moves {inplane:.4} mm in-plane from the lowest frame: tilted or shifted frames are not supported"),
            ));
        }
    }
    let grid = Grid {
        dims: [cols, rows, nslices],
        spacing: [ps[1], ps[0], step],
        origin: p_ref,
        direction: DMat3::from_cols(row, col, normal),
        slice_positions: None,
    };
    grid.validate().map_err(|source| Error::Grid {
        path: path.to_path_buf(),
        source,
    })?;
    let mut masks: Vec<Vec<u8>> = segments.iter().map(|_| vec![0u8; grid.len()]).collect();
    for (f, (si, p)) in frames.iter().enumerate() {
        let k = ((p.dot(normal) - d0) / step).round() as usize;
        let dst = &mut masks[*si][k * plane..(k + 1) * plane];
        let base = f * plane;
        for (q, d) in dst.iter_mut().enumerate() {
            let b = base + q;
            let on = if fractional {
                2 * bytes[b] as u64 >= max_frac
            } else {
                (bytes[b / 8] >> (b % 8)) & 1 == 1
            };
            if on {
                *d = 1;
            }
        }
    }
    let info = DicomInfo {
        kind: "seg".into(),
        series_uid: opt_str(&obj, tags::SERIES_INSTANCE_UID).unwrap_or_default(),
        series_description: opt_str(&obj, tags::SERIES_DESCRIPTION).unwrap_or_default(),
        modality,
        transfer_syntax: obj
            .meta()
            .transfer_syntax()
            .trim_end_matches('\0')
            .to_string(),
        files: 1,
        frames: nframes,
        orientation: iop.clone().try_into().expect("6 values"),
        pixel_spacing: [ps[0], ps[1]],
        slice_step: step,
        spacing_source: source.into(),
        tilt_degrees: 0.0,
        warnings: Vec::new(),
        segments: segments.clone(),
        source: path.display().to_string(),
        slice_axis: "uniform".into(),
        volume: 1,
        volumes: 1,
        ..Default::default()
    };
    let out = segments
        .into_iter()
        .zip(masks)
        .map(|(info, m)| SegMask {
            info,
            mask: Volume::from_fortran_vec(grid, m),
        })
        .collect();
    Ok((out, info))
}

/// Voxel counts of every overlapping pair of segments `(a, b)` (segment numbers,
/// `a` listed first in `masks`); empty when no voxel is in two segments.
pub fn seg_overlaps(masks: &[SegMask]) -> Vec<((u16, u16), usize)> {
    let mut out = Vec::new();
    for (x, a) in masks.iter().enumerate() {
        for b in &masks[x + 1..] {
            let n = a
                .mask
                .as_fortran_slice()
                .iter()
                .zip(b.mask.as_fortran_slice())
                .filter(|(p, q)| **p != 0 && **q != 0)
                .count();
            if n > 0 {
                out.push(((a.info.number, b.info.number), n));
            }
        }
    }
    out
}

/// All segments painted into one label map in SegmentSequence order (a later segment
/// overwrites an earlier one where they overlap), with the label table. Lossy when
/// segments overlap: for grids and summaries only; [`seg_to_labelmap`] refuses overlap.
pub fn seg_union(path: &Path, masks: &[SegMask]) -> Result<LabelMap> {
    let Some(first) = masks.first() else {
        return Err(Error::Empty(format!("{}: no segment", path.display())));
    };
    let grid = first.mask.grid;
    let mut data = vec![0u16; grid.len()];
    for m in masks {
        for (d, &v) in data.iter_mut().zip(m.mask.as_fortran_slice()) {
            if v != 0 {
                *d = m.info.number;
            }
        }
    }
    let table = masks
        .iter()
        .map(|m| LabelInfo {
            value: m.info.number,
            name: m.info.label.clone(),
            color: m.info.color,
        })
        .collect();
    Ok(LabelMap {
        volume: Volume::from_fortran_vec(grid, data),
        table,
    })
}

/// Merges SEG masks into one label map (label = SegmentNumber, name = SegmentLabel,
/// colour from CIELab). Overlapping segments are an error naming both (and the voxel
/// count), since one label per voxel cannot hold them: extract the masks separately
/// ([`super::read_input`] does so).
pub fn seg_to_labelmap(path: &Path, masks: &[SegMask]) -> Result<LabelMap> {
    let overlaps = seg_overlaps(masks);
    if let Some(((a, b), n)) = overlaps.first() {
        let name = |x: u16| {
            masks
                .iter()
                .find(|m| m.info.number == x)
                .map(|m| m.info.label.clone())
                .unwrap_or_default()
        };
        return Err(Error::format(
            path,
            format!(
                "segments {a} \"{}\" and {b} \"{}\" overlap in {n} voxels ({} overlapping pair(s) in all): \
                 one label map cannot hold them; extract the segments as separate masks",
                name(*a),
                name(*b),
                overlaps.len()
            ),
        ));
    }
    seg_union(path, masks)
}
