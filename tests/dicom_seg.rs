//! DICOM SEG: written by medsurf's writer (BINARY, LSB-first bits running on across
//! frames), read back; omitted empty frames, odd frame sizes, names, colours, overlap.

mod dicom_support;

use dicom_core::VR;
use dicom_dictionary_std::tags;
use dicom_support::*;
use glam::DVec3;
use medsurf::io::dicom::{self, DicomReadOptions, SegWriteOptions};
use medsurf::io::Image;
use medsurf::phantom;
use medsurf::volume::{Grid, LabelInfo, LabelMap, Volume};

/// 7 × 5 frames (35 bits, not a multiple of 8), labels 1 and 2 in some slices only.
fn odd_labels() -> LabelMap {
    let g = oblique_grid([7, 5, 6]);
    let mut v = vec![0u16; g.len()];
    for k in 0..6 {
        for j in 0..5 {
            for i in 0..7 {
                let idx = i + 7 * (j + 5 * k);
                if (1..=2).contains(&k) && (i + j) % 3 != 0 {
                    v[idx] = 1;
                }
                if k == 4 && i > j {
                    v[idx] = 2;
                }
            }
        }
    }
    LabelMap {
        volume: Volume::from_fortran_vec(g, v),
        table: vec![
            LabelInfo {
                value: 1,
                name: "liver".into(),
                color: Some([0.8, 0.3, 0.2]),
            },
            LabelInfo {
                value: 2,
                name: "portal vein".into(),
                color: Some([0.1, 0.2, 0.9]),
            },
        ],
    }
}

#[test]
fn odd_frame_size_round_trip_with_omitted_empty_frames() {
    let lm = odd_labels();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seg.dcm");
    let map = dicom::write_seg(&path, &lm, &SegWriteOptions::default()).unwrap();
    assert_eq!(map, vec![(1, 1), (2, 2)]);
    let (masks, info) = dicom::read_seg(&path).unwrap();
    assert_eq!(info.frames, 3, "only non-empty frames are written");
    assert_eq!(masks.len(), 2);
    assert_eq!(masks[0].info.label, "liver");
    assert_eq!(masks[1].info.label, "portal vein");
    for (m, want) in masks.iter().zip([[0.8f32, 0.3, 0.2], [0.1, 0.2, 0.9]]) {
        let c = m.info.color.unwrap();
        for a in 0..3 {
            assert!((c[a] - want[a]).abs() < 2.0 / 255.0, "{c:?} vs {want:?}");
        }
    }
    // The SEG grid spans the frames present (slices 1..=4); compare by world position.
    let g = masks[0].mask.grid;
    assert_eq!(g.dims, [7, 5, 4]);
    let lg = lm.volume.grid;
    assert!((g.origin - lg.to_world(DVec3::new(0.0, 0.0, 1.0))).length() < 1e-6);
    for k in 0..4 {
        for j in 0..5 {
            for i in 0..7 {
                let want = lm.volume.data[[i, j, k + 1]];
                assert_eq!(
                    masks[0].mask.data[[i, j, k]],
                    (want == 1) as u8,
                    "{i} {j} {k}"
                );
                assert_eq!(masks[1].mask.data[[i, j, k]], (want == 2) as u8);
            }
        }
    }
    // Through the generic reader: a label map with names and colours.
    let (img, _) = dicom::read(&path, &DicomReadOptions::default()).unwrap();
    let Image::Labels(back) = img else {
        panic!("SEG reads as labels")
    };
    assert_eq!(back.name_of(2), "portal vein");
    assert!(back.table[0].color.is_some());
}

#[test]
fn all_frames_written_gives_the_full_grid() {
    let lm = odd_labels();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seg.dcm");
    let opts = SegWriteOptions {
        omit_empty_frames: false,
        ..Default::default()
    };
    dicom::write_seg(&path, &lm, &opts).unwrap();
    let (img, info) = dicom::read(&path, &DicomReadOptions::default()).unwrap();
    assert_eq!(info.frames, 12);
    let Image::Labels(back) = img else { panic!() };
    assert!(max_world_err(&lm.volume.grid, &back.volume.grid) < 1e-6);
    assert_eq!(back.volume.as_fortran_slice(), lm.volume.as_fortran_slice());
}

#[test]
fn phantom_seg_round_trip() {
    let p = phantom::load("three-labels").unwrap();
    let lm = p.voxelise();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seg.dcm");
    let opts = SegWriteOptions {
        omit_empty_frames: false,
        ..Default::default()
    };
    let map = dicom::write_seg(&path, &lm, &opts).unwrap();
    let (img, _) = dicom::read(&path, &DicomReadOptions::default()).unwrap();
    let Image::Labels(back) = img else { panic!() };
    assert!(max_world_err(&lm.volume.grid, &back.volume.grid) < 1e-6);
    let to_seg: std::collections::HashMap<u16, u16> = map.iter().copied().collect();
    for (a, b) in lm
        .volume
        .as_fortran_slice()
        .iter()
        .zip(back.volume.as_fortran_slice())
    {
        let want = if *a == 0 { 0 } else { to_seg[a] };
        assert_eq!(want, *b);
    }
    for (label, seg) in map {
        assert_eq!(back.name_of(seg), lm.name_of(label));
    }
}

#[test]
fn overlapping_segments_are_kept_apart_and_refused_as_one_label_map() {
    // Label 1 fills slices 0..=2, label 2 fills slices 3..=4; then segment 2's first
    // frame is moved onto slice 2, where segment 1 is.
    let g = Grid::new([7, 5, 5], [1.0, 1.0, 2.0], DVec3::new(5.0, -3.0, 40.0));
    let v: Vec<u16> = (0..g.len())
        .map(|n| if n / 35 <= 2 { 1 } else { 2 })
        .collect();
    let lm = LabelMap::new(Volume::from_fortran_vec(g, v));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seg.dcm");
    dicom::write_seg(&path, &lm, &SegWriteOptions::default()).unwrap();
    edit_frame(&path, 3, |item| {
        set_in_seq(
            item,
            tags::PLANE_POSITION_SEQUENCE,
            tags::IMAGE_POSITION_PATIENT,
            VR::DS,
            ds(&[5.0, -3.0, 44.0]),
        );
    });
    let (masks, _) = dicom::read_seg(&path).unwrap();
    let n1: usize = masks[0]
        .mask
        .as_fortran_slice()
        .iter()
        .map(|&x| x as usize)
        .sum();
    let n2: usize = masks[1]
        .mask
        .as_fortran_slice()
        .iter()
        .map(|&x| x as usize)
        .sum();
    assert_eq!((n1, n2), (105, 70), "both masks keep all their voxels");
    let err = dicom::read(&path, &DicomReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("overlap") && err.contains("segments 1") && err.contains("35 voxels"),
        "{err}"
    );
}

#[test]
fn shared_segment_identification_and_fractional() {
    // One segment, FRACTIONAL 8-bit, SegmentIdentification in the shared groups.
    let g = Grid::new([3, 2, 2], [1.0, 1.0, 1.0], DVec3::ZERO);
    let lm = LabelMap::new(Volume::from_fortran_vec(g, vec![1u16; 12]));
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("seg.dcm");
    dicom::write_seg(&path, &lm, &SegWriteOptions::default()).unwrap();
    let mut obj = dicom_object::open_file(&path).unwrap();
    obj.put(dicom_core::DataElement::new(
        tags::SEGMENTATION_TYPE,
        VR::CS,
        dicom_core::PrimitiveValue::from("FRACTIONAL"),
    ));
    obj.put(dicom_core::DataElement::new(
        tags::SEGMENTATION_FRACTIONAL_TYPE,
        VR::CS,
        dicom_core::PrimitiveValue::from("PROBABILITY"),
    ));
    obj.put(dicom_core::DataElement::new(
        tags::MAXIMUM_FRACTIONAL_VALUE,
        VR::US,
        dicom_core::PrimitiveValue::from(200u16),
    ));
    obj.put(dicom_core::DataElement::new(
        tags::BITS_ALLOCATED,
        VR::US,
        dicom_core::PrimitiveValue::from(8u16),
    ));
    obj.put(dicom_core::DataElement::new(
        tags::BITS_STORED,
        VR::US,
        dicom_core::PrimitiveValue::from(8u16),
    ));
    obj.put(dicom_core::DataElement::new(
        tags::HIGH_BIT,
        VR::US,
        dicom_core::PrimitiveValue::from(7u16),
    ));
    let px: Vec<u8> = vec![0, 99, 100, 101, 200, 150, 10, 20, 199, 0, 100, 255];
    obj.put(dicom_core::DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        dicom_core::PrimitiveValue::from(px),
    ));
    obj.write_to_file(&path).unwrap();
    edit_frame(&path, 0, |item| {
        item.remove_element(tags::SEGMENT_IDENTIFICATION_SEQUENCE);
    });
    edit_frame(&path, 1, |item| {
        item.remove_element(tags::SEGMENT_IDENTIFICATION_SEQUENCE);
    });
    let mut obj = dicom_object::open_file(&path).unwrap();
    let mut shared = obj
        .element(tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE)
        .unwrap()
        .items()
        .unwrap()[0]
        .clone();
    set_in_seq(
        &mut shared,
        tags::SEGMENT_IDENTIFICATION_SEQUENCE,
        tags::REFERENCED_SEGMENT_NUMBER,
        VR::US,
        1u16,
    );
    obj.put(dicom_core::DataElement::new(
        tags::SHARED_FUNCTIONAL_GROUPS_SEQUENCE,
        VR::SQ,
        dicom_core::value::DataSetSequence::new(vec![shared], dicom_core::Length::UNDEFINED),
    ));
    obj.write_to_file(&path).unwrap();
    let (masks, _) = dicom::read_seg(&path).unwrap();
    let m = masks[0].mask.as_fortran_slice();
    assert_eq!(m, &[0, 0, 1, 1, 1, 1, 0, 0, 1, 0, 1, 1]);
}
