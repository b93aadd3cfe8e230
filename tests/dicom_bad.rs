//! Bad series, built by editing good ones: each refusal names the file and the tag.

mod dicom_support;

use dicom_core::VR;
use dicom_dictionary_std::tags;
use dicom_support::*;
use glam::DVec3;
use medsurf::io::dicom::{self, DicomReadOptions, SeriesWriteOptions};
use medsurf::volume::Grid;
use std::path::PathBuf;

fn series(dir: &std::path::Path) -> Vec<PathBuf> {
    let g = Grid::new([4, 3, 6], [0.8, 0.9, 2.0], DVec3::new(-100.0, 50.0, 300.0));
    dicom::write_series(
        dir,
        &ramp(g),
        &SeriesWriteOptions {
            rescale_slope: 0.5,
            rescale_intercept: -1024.0,
            ..Default::default()
        },
    )
    .unwrap()
}

fn read_err(dir: &std::path::Path) -> String {
    let e = dicom::read(dir, &DicomReadOptions::default()).unwrap_err();
    e.to_string()
}

fn file_name(p: &std::path::Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

#[test]
fn the_same_image_stored_twice_is_left_out_and_named() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    std::fs::copy(&files[2], dir.path().join("copy.dcm")).unwrap();
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(img.grid().dims[2], 6);
    assert!(img.grid().is_uniform());
    let copies = info
        .left_out
        .iter()
        .find(|l| l.reason.contains("same SOPInstanceUID"))
        .unwrap_or_else(|| panic!("{:?}", info.left_out));
    // Sorted by path, copy.dcm comes first and is kept; the other is the copy left out.
    assert_eq!(copies.files.len(), 1);
    assert!(
        copies.files[0].contains(&file_name(&files[2])) && copies.files[0].contains("copy.dcm"),
        "{copies:?}"
    );
    assert!(info.warnings.iter().any(|w| w.contains("left out 1 file")));
}

#[test]
fn duplicated_position_with_another_image() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    let copy = dir.path().join("copy.dcm");
    std::fs::copy(&files[2], &copy).unwrap();
    set_element(
        &copy,
        tags::SOP_INSTANCE_UID,
        VR::UI,
        "1.2.826.0.1.3680043.10.99",
    );
    let err = read_err(dir.path());
    assert!(err.contains("duplicate slice position"), "{err}");
    assert!(err.contains("ImagePositionPatient (0020,0032)"), "{err}");
    assert!(err.contains("EchoNumbers"), "{err}");
    assert!(
        err.contains("copy.dcm") && err.contains(&file_name(&files[2])),
        "{err}"
    );
}

#[test]
fn missing_slice() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    std::fs::remove_file(&files[3]).unwrap();
    let err = read_err(dir.path());
    assert!(err.contains("missing slice"), "{err}");
    assert!(
        err.contains("ImagePositionPatient") && err.contains(&file_name(&files[4])),
        "{err}"
    );
}

#[test]
fn uneven_spacing_keeps_the_measured_positions() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    // Slice 3 moved by 0.3 mm along z (the normal): steps 2.3 / 1.7, 0.25 mm off the
    // fitted uniform grid (more than 0.1 × the 2 mm step): kept where it is.
    set_element(
        &files[3],
        tags::IMAGE_POSITION_PATIENT,
        VR::DS,
        &ds(&[-100.0, 50.0, 306.3]),
    );
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let g = img.grid();
    let t = g.slice_positions.expect("a rectilinear k axis");
    let want = [0.0, 2.0, 4.0, 6.3, 8.0, 10.0];
    for (a, b) in t.offsets().iter().zip(want) {
        assert!((a - b).abs() < 1e-9, "{:?}", t.offsets());
    }
    assert_eq!(info.slice_axis, "rectilinear");
    assert!(
        info.warnings
            .iter()
            .any(|w| w.contains("slice spacing varies")),
        "{:?}",
        info.warnings
    );
    let p = g.to_world(DVec3::new(0.0, 0.0, 3.0));
    assert!((p - DVec3::new(-100.0, 50.0, 306.3)).length() < 1e-9);
}

#[test]
fn a_slice_in_another_orientation_is_left_out() {
    // The last slice rotated in-plane: left out (a localizer or another stack), named.
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    let c = 0.1f64.cos();
    let s = 0.1f64.sin();
    set_element(
        &files[5],
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        &ds(&[c, s, 0.0, -s, c, 0.0]),
    );
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(img.grid().dims[2], 5);
    let l = &info.left_out[0];
    assert!(
        l.reason.contains("ImageOrientationPatient") && l.files[0].contains(&file_name(&files[5])),
        "{l:?}"
    );
    // The same in the middle of the stack leaves a gap: refused, naming what was left out.
    set_element(
        &files[5],
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        "1\\0\\0\\0\\1\\0",
    );
    set_element(
        &files[3],
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        &ds(&[c, s, 0.0, -s, c, 0.0]),
    );
    let err = read_err(dir.path());
    assert!(err.contains("gap of 4.0000 mm"), "{err}");
    assert!(
        err.contains("left out") && err.contains(&file_name(&files[3])),
        "{err}"
    );
}

#[test]
fn differing_pixel_spacing() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    set_element(&files[1], tags::PIXEL_SPACING, VR::DS, "0.9\\0.9");
    let err = read_err(dir.path());
    assert!(
        err.contains("PixelSpacing (0028,0030)") && err.contains(&file_name(&files[1])),
        "{err}"
    );
}

#[test]
fn missing_image_position() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    let mut obj = dicom_object::open_file(&files[2]).unwrap();
    obj.remove_element(tags::IMAGE_POSITION_PATIENT);
    obj.write_to_file(&files[2]).unwrap();
    let err = read_err(dir.path());
    assert!(
        err.contains("ImagePositionPatient")
            && err.contains("missing")
            && err.contains(&file_name(&files[2])),
        "{err}"
    );
}

#[test]
fn truncated_file() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    let bytes = std::fs::read(&files[2]).unwrap();
    std::fs::write(&files[2], &bytes[..bytes.len() - 7]).unwrap();
    let err = read_err(dir.path());
    assert!(err.contains(&file_name(&files[2])), "{err}");
}

#[test]
fn unsupported_transfer_syntax_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    // Re-label slice 0 as JPEG-LS with encapsulated (bogus) pixel data.
    let obj = dicom_object::open_file(&files[0]).unwrap();
    let mut inner = obj.into_inner();
    use dicom_core::value::PixelFragmentSequence;
    inner.put(dicom_core::DataElement::new(
        tags::PIXEL_DATA,
        VR::OB,
        PixelFragmentSequence::new(vec![], vec![vec![0u8; 16]]),
    ));
    let file = inner
        .with_meta(
            dicom_object::meta::FileMetaTableBuilder::new()
                .transfer_syntax("1.2.840.10008.1.2.4.80"),
        )
        .unwrap();
    file.write_to_file(&files[0]).unwrap();
    let err = read_err(dir.path());
    assert!(
        err.contains("1.2.840.10008.1.2.4.80") && err.contains("JPEG-LS"),
        "{err}"
    );
}

#[test]
fn an_unsortable_series_does_not_block_picking_another() {
    let dir = tempfile::tempdir().unwrap();
    let g = Grid::new([4, 3, 4], [0.8, 0.9, 2.0], DVec3::new(-100.0, 50.0, 300.0));
    let uid = |n: u32| format!("1.2.826.0.1.3680043.10.18.{n}");
    for (n, sub) in [(11, "a"), (12, "b")] {
        let o = SeriesWriteOptions {
            series_uid: Some(uid(n)),
            ..Default::default()
        };
        dicom::write_series(&dir.path().join(sub), &ramp(g), &o).unwrap();
    }
    let broken = std::fs::read_dir(dir.path().join("b"))
        .unwrap()
        .next()
        .unwrap()
        .unwrap()
        .path();
    let mut obj = dicom_object::open_file(&broken).unwrap();
    obj.remove_element(tags::IMAGE_ORIENTATION_PATIENT);
    obj.write_to_file(&broken).unwrap();
    // Two series: the choice is the user's, even though one cannot be read.
    let err = read_err(dir.path());
    assert!(
        err.contains("2 series found") && err.contains(&uid(12)),
        "{err}"
    );
    let pick = |n| DicomReadOptions {
        series_uid: Some(uid(n)),
        ..Default::default()
    };
    let (img, _) = dicom::read(dir.path(), &pick(11)).unwrap();
    assert_eq!(img.grid().dims, [4, 3, 4]);
    let err = dicom::read(dir.path(), &pick(12)).unwrap_err().to_string();
    assert!(
        err.contains("ImageOrientationPatient") && err.contains(&file_name(&broken)),
        "{err}"
    );
    let s = dicom::survey(dir.path(), &DicomReadOptions::default()).unwrap();
    let b = s.series.iter().find(|x| x.series_uid == uid(12)).unwrap();
    assert!(b.problem.as_deref().unwrap().contains("missing"), "{b:?}");
}
