//! Issue 18 with series written by an independent writer: pydicom writes a jittered and
//! rounded series, one with a slice missing, one with variable spacing, one with a
//! 3-plane localizer mixed in and one with two echoes interleaved; medsurf reads each.
//!
//! Python is `$MEDSURF_PYTHON`, else `.venv/bin/python` (see `tests/python_support`):
//! without pydicom the test fails when `CI=true` and is skipped with a note otherwise.

mod python_support;

use glam::DVec3;
use medsurf::io::dicom::{self, DicomReadOptions};
use medsurf::io::Image;
use std::path::Path;
use std::process::Command;

/// Writes five folders under argv[1]. Every image is 8 × 6 pixels of 0.7 × 0.9 mm
/// (columns × rows), rows along +x, columns along +y rotated by 20° about x, so the
/// normal is oblique; slice k's pixel (r, c) holds 100·k + 10·r + c (+ 5000 for echo 2).
const SCRIPT: &str = r#"
import sys, os, math
import numpy as np
import pydicom
from pydicom.dataset import Dataset, FileDataset, FileMetaDataset
from pydicom.uid import ExplicitVRLittleEndian, CTImageStorage, MRImageStorage, generate_uid

root = sys.argv[1]
a = math.radians(20.0)
row = np.array([1.0, 0.0, 0.0])
col = np.array([0.0, math.cos(a), math.sin(a)])
normal = np.cross(row, col)
origin = np.array([-40.0, 12.5, 300.0])
study, frame = generate_uid(), generate_uid()

def image(path, series, pos, k, iop=(row, col), echo=None, image_type="ORIGINAL\\PRIMARY\\AXIAL",
          number=1, rows=6, cols=8, offset=0, thickness="2.5"):
    meta = FileMetaDataset()
    meta.MediaStorageSOPClassUID = MRImageStorage if echo else CTImageStorage
    meta.MediaStorageSOPInstanceUID = generate_uid()
    meta.TransferSyntaxUID = ExplicitVRLittleEndian
    ds = FileDataset(path, {}, file_meta=meta, preamble=b"\0" * 128)
    ds.SOPClassUID = meta.MediaStorageSOPClassUID
    ds.SOPInstanceUID = meta.MediaStorageSOPInstanceUID
    ds.StudyInstanceUID, ds.SeriesInstanceUID, ds.FrameOfReferenceUID = study, series, frame
    ds.Modality = "MR" if echo else "CT"
    ds.SeriesDescription = os.path.basename(os.path.dirname(path))
    ds.PatientName, ds.PatientID = "Irregular^Pydicom", "PYD18"
    ds.ImageType = image_type.split("\\")
    ds.InstanceNumber = number
    if echo is not None:
        ds.EchoNumbers = echo
    ds.ImagePositionPatient = [f"{x:.2f}" for x in pos]
    ds.ImageOrientationPatient = [f"{x:.6f}" for x in list(iop[0]) + list(iop[1])]
    ds.PixelSpacing = ["0.9", "0.7"]
    ds.SliceThickness = thickness
    ds.Rows, ds.Columns = rows, cols
    ds.SamplesPerPixel, ds.PhotometricInterpretation = 1, "MONOCHROME2"
    ds.BitsAllocated, ds.BitsStored, ds.HighBit, ds.PixelRepresentation = 16, 16, 15, 0
    r, c = np.mgrid[0:rows, 0:cols]
    px = (100 * k + 10 * r + c + offset).astype(np.uint16)
    ds.PixelData = px.tobytes()
    ds.save_as(path, enforce_file_format=True)

def stack(name, offsets, skip=(), echo=None, series=None, offset=0, prefix="S"):
    d = os.path.join(root, name)
    os.makedirs(d, exist_ok=True)
    series = series or generate_uid()
    for k, t in enumerate(offsets):
        if k in skip:
            continue
        # Shuffled names: the reader must sort by position.
        image(os.path.join(d, f"{prefix}{(k * 7) % 97:03d}.dcm"), series, origin + normal * t, k,
              echo=echo, offset=offset, number=k + 1)
    return d, series

rng = np.random.default_rng(18)
# 1. 12 slices 2.5 mm apart, each moved by up to ±1.2 % of the step, 2 decimals.
stack("jitter", [2.5 * k + rng.uniform(-0.03, 0.03) for k in range(12)])
# 2. 12 slices 2.5 mm apart, slice 5 missing.
stack("missing", [2.5 * k for k in range(12)], skip=(5,))
# 3. 3 mm steps at the ends, 1 mm in the middle.
stack("variable", [0, 3, 6, 9, 10, 11, 12, 13, 14, 17, 20, 23])
# 4. 10 slices plus a 3-plane localizer (ImageType LOCALIZER) in the same series.
d, s = stack("localizer", [2.5 * k for k in range(10)])
for n, (r_, c_) in enumerate([(row, col), (np.array([1.0, 0, 0]), np.array([0, 0, -1.0])),
                               (np.array([0, 1.0, 0]), np.array([0, 0, -1.0]))]):
    image(os.path.join(d, f"LOC{n}.dcm"), s, origin, 0, iop=(r_, c_),
          image_type="ORIGINAL\\PRIMARY\\LOCALIZER", rows=16, cols=16, number=100 + n)
# 5. two echoes of 8 slices in one series, files interleaved.
s = generate_uid()
stack("echoes", [2.5 * k for k in range(8)], echo=1, series=s, prefix="A")
stack("echoes", [2.5 * k for k in range(8)], echo=2, series=s, offset=5000, prefix="B")
print(pydicom.__version__)
"#;

fn labels(img: Image) -> Vec<u16> {
    match img {
        Image::Labels(l) => l.volume.as_fortran_slice().to_vec(),
        Image::Scalar(_) => panic!("whole-number pixels read as labels"),
    }
}

/// The value pydicom wrote at column i, row j of slice k.
fn written(i: usize, j: usize, k: usize, echo2: bool) -> u16 {
    (100 * k + 10 * j + i + if echo2 { 5000 } else { 0 }) as u16
}

fn check_values(v: &[u16], slices: &[usize], echo2: bool) {
    for (kk, &k) in slices.iter().enumerate() {
        for j in 0..6 {
            for i in 0..8 {
                assert_eq!(
                    v[i + 8 * (j + 6 * kk)],
                    written(i, j, k, echo2),
                    "slice {k}"
                );
            }
        }
    }
}

#[test]
fn pydicom_written_irregular_series_read_as_acquired() {
    let Some(py) = python_support::python_with(&["pydicom", "numpy"], "pydicom series") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let out = Command::new(&py)
        .arg("-c")
        .arg(SCRIPT)
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let a = 20f64.to_radians();
    let normal = DVec3::X.cross(DVec3::new(0.0, a.cos(), a.sin()));
    let origin = DVec3::new(-40.0, 12.5, 300.0);
    let at = |d: &str| dir.path().join(d);
    let read = |d: &Path, o: &DicomReadOptions| dicom::read(d, o);
    let none = DicomReadOptions::default();

    // 1. Jitter: the uniform grid, slice k within the jitter (+ rounding) of 2.5 k mm.
    let (img, info) = read(&at("jitter"), &none).unwrap();
    let g = *img.grid();
    assert!(g.is_uniform(), "{:?}", info.warnings);
    assert!((g.spacing[2] - 2.5).abs() < 0.01, "{:?}", g.spacing);
    assert!(
        info.slice_position_max_deviation_mm > 0.0 && info.slice_position_max_deviation_mm < 0.04
    );
    assert!(info
        .warnings
        .iter()
        .any(|w| w.contains("uniform grid used")));
    for k in 0..12 {
        let p = g.to_world(DVec3::new(0.0, 0.0, k as f64));
        assert!(
            (p - (origin + normal * 2.5 * k as f64)).length() < 0.04,
            "slice {k}"
        );
    }
    check_values(&labels(img), &(0..12).collect::<Vec<_>>(), false);

    // 2. A missing slice: refused naming the gap; accepted with allow_gaps at the
    // measured positions.
    let err = read(&at("missing"), &none).unwrap_err().to_string();
    assert!(
        err.contains("gap of 5.00") && err.contains("--allow-gaps"),
        "{err}"
    );
    let gaps = DicomReadOptions {
        allow_gaps: true,
        ..Default::default()
    };
    let (img, _) = read(&at("missing"), &gaps).unwrap();
    let g = *img.grid();
    let t = g.slice_positions.expect("rectilinear");
    let want: Vec<f64> = (0..12)
        .filter(|&k| k != 5)
        .map(|k| 2.5 * k as f64)
        .collect();
    assert_eq!(t.len(), want.len());
    for (a, b) in t.offsets().iter().zip(&want) {
        assert!((a - b).abs() < 0.01, "{:?}", t.offsets());
    }
    let kept: Vec<usize> = (0..12).filter(|&k| k != 5).collect();
    check_values(&labels(img), &kept, false);

    // 3. Variable spacing: every slice where it was written.
    let (img, info) = read(&at("variable"), &none).unwrap();
    assert_eq!(info.slice_axis, "rectilinear");
    let g = *img.grid();
    let want = [
        0.0, 3.0, 6.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 17.0, 20.0, 23.0,
    ];
    for (k, &z) in want.iter().enumerate() {
        let p = g.to_world(DVec3::new(2.0, 3.0, k as f64));
        let q = origin
            + DVec3::X * 2.0 * 0.7
            + DVec3::new(0.0, a.cos(), a.sin()) * 3.0 * 0.9
            + normal * z;
        assert!((p - q).length() < 0.01, "slice {k}: {p} vs {q}");
    }

    // 4. The localizer is left out, all three files named; the stack is read whole.
    let (img, info) = read(&at("localizer"), &none).unwrap();
    assert_eq!(img.grid().dims, [8, 6, 10]);
    let loc: Vec<&String> = info.left_out.iter().flat_map(|l| &l.files).collect();
    assert_eq!(loc.len(), 3, "{:?}", info.left_out);
    assert!(loc.iter().all(|f| f.contains("LOC")));
    check_values(&labels(img), &(0..10).collect::<Vec<_>>(), false);

    // 5. Two echoes: two volumes, each with its own values.
    let err = read(&at("echoes"), &none).unwrap_err().to_string();
    assert!(
        err.contains("EchoNumbers") && err.contains("--volume"),
        "{err}"
    );
    for v in [1, 2] {
        let o = DicomReadOptions {
            volume: Some(v),
            ..Default::default()
        };
        let (img, info) = read(&at("echoes"), &o).unwrap();
        assert_eq!(info.volume_key, format!("EchoNumbers {v}"));
        check_values(&labels(img), &(0..8).collect::<Vec<_>>(), v == 2);
    }
}
