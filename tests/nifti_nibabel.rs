//! Cross-check against an independent reader/writer: nibabel.
//!
//! Python is `$MEDSURF_PYTHON`, else `.venv/bin/python` in the crate root. When neither
//! exists or nibabel is missing, the tests fail when `CI=true` (test.sh installs it) and
//! otherwise print a note and pass without checking.

mod python_support;

use glam::{DMat3, DMat4, DVec3, DVec4};
use medsurf::io::nifti;
use medsurf::io::Image;
use medsurf::volume::{Grid, Volume};
use std::path::{Path, PathBuf};
use std::process::Command;

fn python() -> Option<PathBuf> {
    python_support::python_with(&["nibabel", "numpy"], "nibabel cross-check")
}

/// Runs a Python script with arguments and parses its stdout as JSON.
fn run_python(py: &Path, script: &str, args: &[&Path]) -> serde_json::Value {
    let out = Command::new(py)
        .arg("-c")
        .arg(script)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "python failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("python printed JSON")
}

fn mat4(v: &serde_json::Value) -> DMat4 {
    let rows: Vec<Vec<f64>> = serde_json::from_value(v.clone()).unwrap();
    let col = |c: usize| DVec4::new(rows[0][c], rows[1][c], rows[2][c], rows[3][c]);
    DMat4::from_cols(col(0), col(1), col(2), col(3))
}

/// Our grid's index→RAS affine (negate the x and y rows of the LPS one).
fn ras_affine(g: &Grid) -> DMat4 {
    DMat4::from_diagonal(DVec4::new(-1.0, -1.0, 1.0, 1.0)) * g.index_to_world()
}

fn assert_affine_close(a: &DMat4, b: &DMat4, tol: f64, what: &str) {
    let (x, y) = (a.to_cols_array(), b.to_cols_array());
    for i in 0..16 {
        let scale = 1f64.max(x[i].abs()).max(y[i].abs());
        assert!((x[i] - y[i]).abs() <= tol * scale, "{what}: {a} vs {b}");
    }
}

const READ_BACK: &str = r#"
import sys, json
import numpy as np
import nibabel as nib
out = []
for p in sys.argv[1:]:
    img = nib.load(p)
    hdr = img.header
    out.append({
        "shape": [int(s) for s in img.shape],
        "dtype": str(hdr.get_data_dtype()),
        "affine": img.affine.tolist(),
        "sform_code": int(hdr["sform_code"]),
        "qform_code": int(hdr["qform_code"]),
        "qform": hdr.get_qform().tolist(),
        "data": np.asarray(img.dataobj, dtype=np.float64).ravel(order="F").tolist(),
    })
print(json.dumps(out))
"#;

fn oblique(dims: [usize; 3]) -> Grid {
    Grid {
        dims,
        spacing: [0.6, 1.1, 2.75],
        origin: DVec3::new(120.5, -340.25, 890.0),
        direction: DMat3::from_axis_angle(DVec3::new(0.3, -1.0, 0.5).normalize(), 0.7),
        slice_positions: None,
    }
}

#[test]
fn nibabel_reads_our_files() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();

    let g1 = oblique([5, 4, 3]);
    let labels: Vec<u16> = (0..g1.len()).map(|i| (i % 7) as u16).collect();
    let p1 = dir.path().join("labels.nii.gz");
    nifti::write_labels(&p1, &Volume::from_fortran_vec(g1, labels.clone())).unwrap();

    let mut g2 = oblique([3, 4, 5]);
    g2.direction.y_axis = -g2.direction.y_axis; // left-handed: qfac = -1
    let big: Vec<u16> = (0..g2.len()).map(|i| (i * 1000) as u16).collect();
    let p2 = dir.path().join("big_labels.nii");
    nifti::write_labels(&p2, &Volume::from_fortran_vec(g2, big.clone())).unwrap();

    let mut g3 = oblique([4, 3, 2]);
    g3.direction.z_axis = (g3.direction.z_axis + 0.2 * g3.direction.x_axis).normalize(); // sheared
    let vals: Vec<f32> = (0..g3.len()).map(|i| i as f32 * -0.125 + 3.0).collect();
    let p3 = dir.path().join("scalar.nii.gz");
    nifti::write_scalar(&p3, &Volume::from_fortran_vec(g3, vals.clone())).unwrap();

    let res = run_python(&py, READ_BACK, &[&p1, &p2, &p3]);
    let cases: [(&Grid, Vec<f64>, &str, i64); 3] = [
        (&g1, labels.iter().map(|&v| v as f64).collect(), "uint8", 1),
        (&g2, big.iter().map(|&v| v as f64).collect(), "uint16", 1),
        (&g3, vals.iter().map(|&v| v as f64).collect(), "float32", 0),
    ];
    for (i, (grid, data, dtype, qcode)) in cases.iter().enumerate() {
        let r = &res[i];
        let shape: Vec<usize> = serde_json::from_value(r["shape"].clone()).unwrap();
        assert_eq!(shape, grid.dims.to_vec());
        assert_eq!(r["dtype"], *dtype);
        assert_eq!(r["sform_code"], 1);
        assert_eq!(r["qform_code"], *qcode);
        let theirs: Vec<f64> = serde_json::from_value(r["data"].clone()).unwrap();
        assert_eq!(&theirs, data, "file {i}");
        let ours = ras_affine(grid);
        assert_affine_close(&mat4(&r["affine"]), &ours, 1e-6, "sform");
        if *qcode == 1 {
            assert_affine_close(&mat4(&r["qform"]), &ours, 1e-6, "qform");
        }
    }
}

const WRITE_FILES: &str = r#"
import sys, json
import numpy as np
import nibabel as nib
d = sys.argv[1]
def rot(axis, angle):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    x, y, z = axis
    c, s = np.cos(angle), np.sin(angle)
    C = 1 - c
    return np.array([[c + x*x*C, x*y*C - z*s, x*z*C + y*s],
                     [y*x*C + z*s, c + y*y*C, y*z*C - x*s],
                     [z*x*C - y*s, z*y*C + x*s, c + z*z*C]])
def affine(R, zooms, offset):
    A = np.eye(4)
    A[:3, :3] = R @ np.diag(zooms)
    A[:3, 3] = offset
    return A
i, j, k = np.meshgrid(np.arange(6), np.arange(5), np.arange(4), indexing="ij")
out = []
# 1. int16 on disk with slope/inter chosen by nibabel, sform + qform.
A = affine(rot([1, 2, 3], 0.5), [0.8, 1.7, 3.0], [-101.5, 220.25, -47.0])
vals = (i * 37.25 - j * 11.5 + k * 101.0 - 300.0).astype(np.float64)
img = nib.Nifti1Image(vals, A)
img.set_data_dtype(np.int16)
img.to_filename(d + "/ct.nii.gz")
# 2. NIfTI-2 float32, sheared sform.
B = affine(rot([0, 1, 1], -0.3), [1.0, 1.25, 2.0], [12.0, -8.0, 1500.125])
B[:3, 1] += 0.3 * B[:3, 0]
f = (i + 10 * j + 100 * k).astype(np.float32) * 0.5
nib.Nifti2Image(f, B).to_filename(d + "/n2.nii")
# 3. Big-endian uint16 labels.
lab = ((i * 7 + j * 3 + k) * 300 % 60000).astype(np.uint16)
hdr = nib.Nifti1Header(endianness=">")
img = nib.Nifti1Image(lab, A, header=hdr)
img.set_data_dtype(np.uint16)
img.to_filename(d + "/be.nii")
# 4. qform only, left-handed (qfac = -1), uint8.
C = affine(rot([1, -1, 0.2], 1.1), [2.0, 0.5, 1.5], [3.0, 4.0, 5.0])
C[:3, 2] *= -1
img = nib.Nifti1Image((i + j + k).astype(np.uint8), None)
img.set_qform(C, code=1)
img.set_sform(None, code=0)
img.to_filename(d + "/qform.nii.gz")
for name in ["ct.nii.gz", "n2.nii", "be.nii", "qform.nii.gz"]:
    img = nib.load(d + "/" + name)
    out.append({
        "name": name,
        "affine": img.affine.tolist(),
        "qfac": float(img.header["pixdim"][0]),
        "big_endian": open(d + "/" + name, "rb").read(4) == bytes([0, 0, 1, 92]),
        "data": np.asarray(img.dataobj, dtype=np.float64).ravel(order="F").tolist(),
    })
print(json.dumps(out))
"#;

#[test]
fn we_read_nibabel_files() {
    let Some(py) = python() else { return };
    let dir = tempfile::tempdir().unwrap();
    let res = run_python(&py, WRITE_FILES, &[dir.path()]);
    let expect_kind = ["scalar", "scalar", "labels", "labels"];
    for (r, kind) in res.as_array().unwrap().iter().zip(expect_kind) {
        let name = r["name"].as_str().unwrap();
        let (img, info) = nifti::read(&dir.path().join(name)).unwrap();
        let theirs: Vec<f64> = serde_json::from_value(r["data"].clone()).unwrap();
        match (&img, kind) {
            (Image::Scalar(v), "scalar") => {
                for (a, b) in v.as_fortran_slice().iter().zip(&theirs) {
                    let tol = 1e-6 * 1f64.max(b.abs());
                    assert!((*a as f64 - b).abs() <= tol, "{name}: {a} vs {b}");
                }
            }
            (Image::Labels(l), "labels") => {
                let ours: Vec<f64> = l
                    .volume
                    .as_fortran_slice()
                    .iter()
                    .map(|&v| v as f64)
                    .collect();
                assert_eq!(ours, theirs, "{name}");
            }
            _ => panic!("{name}: expected {kind}, got {info:?}"),
        }
        assert_eq!(img.grid().dims, [6, 5, 4]);
        assert_affine_close(&ras_affine(img.grid()), &mat4(&r["affine"]), 1e-6, name);
        match name {
            "n2.nii" => assert_eq!(info.version, 2),
            "be.nii" => assert_eq!(r["big_endian"], true),
            "qform.nii.gz" => {
                assert_eq!(info.affine_source, "qform");
                assert_eq!(r["qfac"], -1.0);
                assert!(img.grid().is_left_handed());
            }
            "ct.nii.gz" => assert!(info.scl_slope != 1.0, "nibabel chose a scale: {info:?}"),
            _ => {}
        }
    }
}
