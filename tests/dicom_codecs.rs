//! Compressed transfer syntaxes on real files nobody here wrote: pydicom's bundled
//! `MR_small.dcm` (explicit VR little endian) and its JPEG 2000 lossless and JPEG-LS
//! lossless encodings. JPEG 2000 decodes through dicom-pixeldata's `openjp2` feature
//! (pure Rust) and must give the very same samples; JPEG-LS has no pure-Rust decoder
//! and must be a clear error naming it.
//!
//! The files are found through the Python of `$MEDSURF_PYTHON` (pydicom's test data);
//! without it the test is skipped as the other Python-backed tests are.

mod python_support;

use medsurf::io::dicom::{self, DicomReadOptions};
use medsurf::io::Image;
use std::path::PathBuf;
use std::process::Command;

fn pydicom_file(name: &str) -> Option<PathBuf> {
    let py = python_support::python_with(&["pydicom"], "pydicom test files")?;
    let out = Command::new(py)
        .args([
            "-c",
            &format!("from pydicom.data import get_testdata_file as g; print(g('{name}'))"),
        ])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let p = PathBuf::from(String::from_utf8(out.stdout).unwrap().trim());
    assert!(p.is_file(), "pydicom has no {name} ({p:?})");
    Some(p)
}

fn values(img: &Image) -> Vec<f32> {
    match img {
        Image::Scalar(v) => v.as_fortran_slice().to_vec(),
        Image::Labels(l) => l
            .volume
            .as_fortran_slice()
            .iter()
            .map(|&x| x as f32)
            .collect(),
    }
}

#[test]
fn jpeg2000_lossless_decodes_to_the_uncompressed_samples() {
    let (Some(raw), Some(j2k)) = (
        pydicom_file("MR_small.dcm"),
        pydicom_file("MR_small_jp2klossless.dcm"),
    ) else {
        return;
    };
    let o = DicomReadOptions::default();
    let (a, ia) = dicom::read(&raw, &o).unwrap();
    let (b, ib) = dicom::read(&j2k, &o).unwrap();
    assert_eq!(ib.transfer_syntax, "1.2.840.10008.1.2.4.90");
    assert_ne!(ia.transfer_syntax, ib.transfer_syntax);
    assert_eq!(a.grid(), b.grid());
    let (va, vb) = (values(&a), values(&b));
    assert_eq!(va.len(), 64 * 64);
    assert!(
        va.iter().any(|&v| v != va[0]),
        "a real image, not a constant"
    );
    assert_eq!(va, vb);
}

#[test]
fn jpeg_ls_is_a_clear_error_naming_the_transfer_syntax() {
    let Some(jls) = pydicom_file("MR_small_jpeg_ls_lossless.dcm") else {
        return;
    };
    let e = dicom::read(&jls, &DicomReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("1.2.840.10008.1.2.4.80") && e.contains("JPEG-LS Lossless"),
        "{e}"
    );
    assert!(
        e.contains("MR_small_jpeg_ls_lossless.dcm") && e.contains("TransferSyntaxUID"),
        "{e}"
    );
}
