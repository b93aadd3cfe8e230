//! Shared helpers for the DICOM tests: grids, volumes, and editing written files with
//! dicom-object directly (to build bad series from good ones).
#![allow(dead_code)]

use dicom_core::value::{DataSetSequence, PrimitiveValue};
use dicom_core::{DataElement, Length, Tag, VR};
use dicom_object::{open_file, InMemDicomObject};
use glam::{DMat3, DVec3};
use medsurf::volume::{Grid, Volume};
use std::path::Path;

/// Anisotropic, oblique, far from the origin.
pub fn oblique_grid(dims: [usize; 3]) -> Grid {
    let axis = DVec3::new(1.0, 2.0, 3.0).normalize();
    Grid {
        dims,
        spacing: [0.7, 1.3, 2.5],
        origin: DVec3::new(-312.25, 1207.3, -845.1),
        direction: DMat3::from_axis_angle(axis, 0.4),
        slice_positions: None,
    }
}

/// A volume with distinct values per voxel, including negatives (HU-like), on `grid`:
/// stored values are whole multiples of 0.5 offset by -1024 (slope 0.5 / intercept -1024).
pub fn ramp(grid: Grid) -> Volume<f32> {
    let [nx, ny, nz] = grid.dims;
    let mut v = Vec::with_capacity(grid.len());
    for k in 0..nz {
        for j in 0..ny {
            for i in 0..nx {
                let s = (i * 7 + j * 131 + k * 1009) % 3000;
                v.push(-1024.0 + 0.5 * s as f32);
            }
        }
    }
    Volume::from_fortran_vec(grid, v)
}

pub fn max_world_err(a: &Grid, b: &Grid) -> f64 {
    assert_eq!(a.dims, b.dims);
    let mut e = 0.0f64;
    for c in 0..8 {
        let ijk = DVec3::new(
            if c & 1 == 0 {
                0.0
            } else {
                a.dims[0] as f64 - 1.0
            },
            if c & 2 == 0 {
                0.0
            } else {
                a.dims[1] as f64 - 1.0
            },
            if c & 4 == 0 {
                0.0
            } else {
                a.dims[2] as f64 - 1.0
            },
        );
        e = e.max((a.to_world(ijk) - b.to_world(ijk)).length());
    }
    e
}

pub fn ds(v: &[f64]) -> String {
    v.iter()
        .map(|x| format!("{x:.6}"))
        .collect::<Vec<_>>()
        .join("\\")
}

/// Rewrites one top-level element of a DICOM file.
pub fn set_element(path: &Path, tag: Tag, vr: VR, value: &str) {
    let mut obj = open_file(path).unwrap();
    obj.put(DataElement::new(tag, vr, PrimitiveValue::from(value)));
    obj.write_to_file(path).unwrap();
}

/// Edits per-frame functional group item `frame` of a SEG through `f`.
pub fn edit_frame(path: &Path, frame: usize, f: impl FnOnce(&mut InMemDicomObject)) {
    use dicom_dictionary_std::tags;
    let mut obj = open_file(path).unwrap();
    let mut items: Vec<InMemDicomObject> = obj
        .element(tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()
        .to_vec();
    f(&mut items[frame]);
    obj.put(DataElement::new(
        tags::PER_FRAME_FUNCTIONAL_GROUPS_SEQUENCE,
        VR::SQ,
        DataSetSequence::new(items, Length::UNDEFINED),
    ));
    obj.write_to_file(path).unwrap();
}

/// Replaces a one-item sequence `seq` inside `item` with one holding `tag = value`.
pub fn set_in_seq(
    item: &mut InMemDicomObject,
    seq: Tag,
    tag: Tag,
    vr: VR,
    value: impl Into<PrimitiveValue>,
) {
    let mut inner = item
        .element_opt(seq)
        .ok()
        .flatten()
        .and_then(|e| e.items())
        .and_then(|i| i.first().cloned())
        .unwrap_or_else(InMemDicomObject::new_empty);
    inner.put(DataElement::new(tag, vr, value.into()));
    item.put(DataElement::new(
        seq,
        VR::SQ,
        DataSetSequence::new(vec![inner], Length::UNDEFINED),
    ));
}
