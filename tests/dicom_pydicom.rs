//! Cross-check against an independent reader: pydicom reads medsurf's series and SEG and
//! computes voxel-centre world positions from the standard's formulas (PS3.3 C.7.6.2.1.1).
//!
//! Python is `$MEDSURF_PYTHON`, else `.venv/bin/python` in the crate root. When neither
//! exists or pydicom/numpy are missing, the test fails when `CI=true` and otherwise prints
//! a note and passes without checking.

mod python_support;

mod dicom_support;

use dicom_support::*;
use glam::DVec3;
use medsurf::io::dicom::{self, DicomReadOptions, SegWriteOptions, SeriesWriteOptions};
use medsurf::io::Image;
use medsurf::volume::{LabelMap, Volume};
use std::path::PathBuf;
use std::process::Command;

fn python() -> Option<PathBuf> {
    python_support::python_with(&["pydicom", "numpy"], "pydicom cross-check")
}

/// For each file: (IPP + i·Δc·row + j·Δr·col) for the last pixel, and the rescaled value
/// of pixel (row 1, column 2); for the SEG: per frame, segment number and the world
/// position of its first pixel, and the unpacked bit count.
const SCRIPT: &str = r#"
import sys, json, glob, os
import numpy as np
import pydicom
out = {"slices": [], "seg": None}
for f in sorted(glob.glob(os.path.join(sys.argv[1], "*.dcm"))):
    ds = pydicom.dcmread(f)
    ipp = np.array([float(x) for x in ds.ImagePositionPatient])
    iop = [float(x) for x in ds.ImageOrientationPatient]
    row, col = np.array(iop[:3]), np.array(iop[3:])
    dr, dc = [float(x) for x in ds.PixelSpacing]
    r, c = ds.Rows - 1, ds.Columns - 1
    last = ipp + c * dc * row + r * dr * col
    px = ds.pixel_array.astype(np.float64) * float(ds.RescaleSlope) + float(ds.RescaleIntercept)
    out["slices"].append({"ipp": ipp.tolist(), "last": last.tolist(), "v12": px[1, 2]})
seg = pydicom.dcmread(sys.argv[2])
frames = []
for item in seg.PerFrameFunctionalGroupsSequence:
    frames.append({
        "seg": int(item.SegmentIdentificationSequence[0].ReferencedSegmentNumber),
        "ipp": [float(x) for x in item.PlanePositionSequence[0].ImagePositionPatient],
    })
arr = seg.pixel_array
out["seg"] = {"frames": frames, "ones": int(np.count_nonzero(arr)),
              "labels": [str(s.SegmentLabel) for s in seg.SegmentSequence],
              "version": pydicom.__version__}
print(json.dumps(out))
"#;

#[test]
fn pydicom_reads_our_series_and_seg_geometry() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let sdir = dir.path().join("series");
    let g = oblique_grid([7, 5, 4]);
    let vol = ramp(g);
    let opts = SeriesWriteOptions {
        rescale_slope: 0.5,
        rescale_intercept: -1024.0,
        shuffle_seed: Some(11),
        ..Default::default()
    };
    dicom::write_series(&sdir, &vol, &opts).unwrap();
    let labels: Vec<u16> = vol
        .as_fortran_slice()
        .iter()
        .map(|&v| (v > -500.0) as u16)
        .collect();
    let lm = LabelMap::new(Volume::from_fortran_vec(g, labels));
    let seg = dir.path().join("seg.dcm");
    dicom::write_seg(&seg, &lm, &SegWriteOptions::default()).unwrap();

    let out = Command::new(&py)
        .arg("-c")
        .arg(SCRIPT)
        .arg(&sdir)
        .arg(&seg)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let (img, _) = dicom::read(&sdir, &DicomReadOptions::default()).unwrap();
    let Image::Scalar(back) = img else { panic!() };
    let bg = back.grid;
    let f3 = |x: &serde_json::Value| {
        DVec3::new(
            x[0].as_f64().unwrap(),
            x[1].as_f64().unwrap(),
            x[2].as_f64().unwrap(),
        )
    };
    let slices = v["slices"].as_array().unwrap();
    assert_eq!(slices.len(), 4);
    for s in slices {
        let ipp = f3(&s["ipp"]);
        // Find our slice at that position.
        let k = (0..4)
            .find(|&k| (bg.to_world(DVec3::new(0.0, 0.0, k as f64)) - ipp).length() < 1e-6)
            .expect("pydicom's IPP is one of our slice origins");
        let last = bg.to_world(DVec3::new(6.0, 4.0, k as f64));
        assert!(
            (last - f3(&s["last"])).length() < 1e-6,
            "last pixel of slice {k}"
        );
        assert_eq!(s["v12"].as_f64().unwrap(), back.data[[2, 1, k]] as f64);
    }
    let segv = &v["seg"];
    let ones = lm
        .volume
        .as_fortran_slice()
        .iter()
        .filter(|&&x| x == 1)
        .count();
    assert_eq!(
        segv["ones"].as_u64().unwrap() as usize,
        ones,
        "pydicom unpacks the same bits"
    );
    for fr in segv["frames"].as_array().unwrap() {
        let p = f3(&fr["ipp"]);
        let ijk = g.world_to_index().transform_point3(p);
        assert!((ijk.x.abs() + ijk.y.abs()) < 1e-6 && (ijk.z - ijk.z.round()).abs() < 1e-6);
    }
    eprintln!("pydicom {} agrees", segv["version"]);
}
