//! medsurf reads `.vtp` files written by VTK itself in every XML layout VTK's writer
//! produces: inline base64 (compressed and not), appended base64, appended raw, ascii —
//! the files a user brings back from ParaView, Slicer or pyvista (`medsurf compare`).
//! A layout once made the reader panic (vtkio's base64 path); every one must load the same
//! triangles and points, and a corrupted one must be an error, not a panic.

mod python_support;

use medsurf::io::vtk::{read_mesh, write_vtp, VtkWriteOptions};
use medsurf::mesh::Mesh;
use std::process::Command;

const SCRIPT: &str = r#"
import sys, vtk
src, out = sys.argv[1], sys.argv[2]
r = vtk.vtkXMLPolyDataReader(); r.SetFileName(src); r.Update()
layouts = {
  "binary-zlib": (1, "binary", True), "binary-raw": (1, "binary", False),
  "appended-b64-zlib": (2, "b64", True), "appended-raw-zlib": (2, "raw", True),
  "appended-raw": (2, "raw", False), "ascii": (0, "", False),
}
for name, (mode, enc, comp) in layouts.items():
    for h64 in (False, True):
        w = vtk.vtkXMLPolyDataWriter(); w.SetInputData(r.GetOutput())
        w.SetFileName(f"{out}/{name}-{'u64' if h64 else 'u32'}.vtp")
        w.SetDataMode(mode)
        if mode == 2: w.SetEncodeAppendedData(enc == "b64")
        if h64: w.SetHeaderTypeToUInt64()
        else: w.SetHeaderTypeToUInt32()
        if comp: w.SetCompressorTypeToZLib(); w.SetBlockSize(4096)
        else: w.SetCompressorTypeToNone()
        assert w.Write() == 1
"#;

fn sphere() -> Mesh {
    let ph = medsurf::phantom::load("sphere").unwrap();
    let lm = ph.voxelise();
    medsurf::extract::marching_cubes::marching_cubes(
        &lm.mask_of(1),
        &medsurf::extract::marching_cubes::McOptions::default(),
    )
}

#[test]
fn reads_every_layout_vtk_writes() {
    let Some(py) = python_support::python_with(&["vtk"], "reading VTK-written .vtp layouts") else {
        return;
    };
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("ours.vtp");
    let mesh = sphere();
    write_vtp(&src, &mesh, &VtkWriteOptions::default()).unwrap();
    let o = Command::new(py)
        .args([
            "-c",
            SCRIPT,
            src.to_str().unwrap(),
            dir.path().to_str().unwrap(),
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let mut n = 0;
    for e in std::fs::read_dir(dir.path()).unwrap() {
        let p = e.unwrap().path();
        if p == src {
            continue;
        }
        let m = read_mesh(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        assert_eq!(m.triangles, mesh.triangles, "{}", p.display());
        let worst = m
            .positions
            .iter()
            .zip(&mesh.positions)
            .map(|(a, b)| (*a - *b).length())
            .fold(0.0f32, f32::max);
        // ascii carries ~7 significant digits; binary layouts are exact.
        assert!(worst < 1e-4, "{}: positions differ by {worst}", p.display());
        n += 1;

        // Truncate the file in its data part: an error naming the file, no panic.
        let bytes = std::fs::read(&p).unwrap();
        let cut = dir.path().join("cut.vtp");
        std::fs::write(&cut, &bytes[..bytes.len() * 3 / 4]).unwrap();
        let r = std::panic::catch_unwind(|| read_mesh(&cut));
        match r {
            Ok(Err(e)) => assert!(e.to_string().contains("cut.vtp"), "{e}"),
            Ok(Ok(_)) => panic!("{}: a truncated copy was read", p.display()),
            Err(_) => panic!("{}: a truncated copy made the reader panic", p.display()),
        }
        std::fs::remove_file(&cut).unwrap();
    }
    assert_eq!(n, 12);
}
