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
fn duplicated_slice() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    std::fs::copy(&files[2], dir.path().join("copy.dcm")).unwrap();
    let err = read_err(dir.path());
    assert!(err.contains("duplicate slice position"), "{err}");
    assert!(err.contains("ImagePositionPatient (0020,0032)"), "{err}");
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
fn non_uniform_spacing() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    // Slice 3 moved by 0.3 mm along z (the normal): steps 2.3 / 1.7.
    set_element(
        &files[3],
        tags::IMAGE_POSITION_PATIENT,
        VR::DS,
        &ds(&[-100.0, 50.0, 306.3]),
    );
    let err = read_err(dir.path());
    assert!(err.contains("non-uniform slice spacing"), "{err}");
    assert!(err.contains("ImagePositionPatient"), "{err}");
}

#[test]
fn differing_orientation() {
    let dir = tempfile::tempdir().unwrap();
    let files = series(dir.path());
    let c = 0.1f64.cos();
    let s = 0.1f64.sin();
    set_element(
        &files[4],
        tags::IMAGE_ORIENTATION_PATIENT,
        VR::DS,
        &ds(&[c, s, 0.0, -s, c, 0.0]),
    );
    let err = read_err(dir.path());
    assert!(
        err.contains("ImageOrientationPatient (0020,0037)")
            && err.contains("inconsistent orientation"),
        "{err}"
    );
    assert!(err.contains(&file_name(&files[4])), "{err}");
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
