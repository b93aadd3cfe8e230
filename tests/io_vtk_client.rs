//! Real-client test: files written by medsurf are read by VTK's own readers
//! (vtkXMLPolyDataReader, vtkPolyDataReader, vtkSTLReader, vtkXMLMultiBlockDataReader) and
//! by `pyvista.read`, through one call of `tests/python/check_mesh.py`.
//!
//! The interpreter is `$MEDSURF_PYTHON`, default `<crate root>/.venv/bin/python`. When it
//! or its `vtk` / `pyvista` modules are missing, the test fails if `CI=true` and otherwise
//! prints a note and passes.

mod io_support;

use glam::Vec3;
use io_support::*;
use medsurf::io::stl::write_stl;
use medsurf::io::vtk::{write_legacy, write_vtm, write_vtp, VtkWriteOptions};
use medsurf::io::Space;
use medsurf::mesh::Mesh;
use serde_json::Value;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;

/// Runs the checker on `files`; `None` (after a note) when Python/VTK is unavailable
/// outside CI.
fn run_checker(files: &[PathBuf]) -> Option<Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let python = std::env::var_os("MEDSURF_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join(".venv/bin/python"));
    let ci = std::env::var("CI").map(|v| v == "true").unwrap_or(false);
    let unavailable = |why: String| -> Option<Value> {
        let msg = format!(
            "VTK client check unavailable: {why}. Set MEDSURF_PYTHON to a Python with `vtk` and `pyvista` \
             (e.g. python -m venv .venv && .venv/bin/pip install vtk pyvista)."
        );
        if ci {
            panic!("{msg} (CI=true, so this is a failure)");
        }
        // Straight to stderr: the test harness captures `eprintln!`.
        let _ = writeln!(std::io::stderr(), "NOTE: skipping: {msg}");
        None
    };
    let out = match Command::new(&python)
        .arg(root.join("tests/python/check_mesh.py"))
        .args(files)
        .output()
    {
        Ok(o) => o,
        Err(e) => return unavailable(format!("cannot run {}: {e}", python.display())),
    };
    if out.status.code() == Some(3) {
        return unavailable(format!(
            "{}: {}",
            python.display(),
            String::from_utf8_lossy(&out.stdout).trim()
        ));
    }
    assert!(
        out.status.success(),
        "check_mesh.py failed ({}):\n{}\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let v: Value = serde_json::from_slice(&out.stdout).unwrap_or_else(|e| {
        panic!(
            "check_mesh.py output is not JSON ({e}):\n{}",
            String::from_utf8_lossy(&out.stdout)
        )
    });
    Some(v)
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Checks one file's report against the mesh as written in `space`.
fn check(name: &str, info: &Value, mesh: &Mesh, space: Space, with_attrs: bool, welded: bool) {
    let ctx = format!("{name}: {info}");
    assert_eq!(
        info["errors"].as_array().map(Vec::len),
        Some(0),
        "VTK reported errors: {ctx}"
    );
    let written = if space == Space::Ras {
        to_ras(mesh)
    } else {
        mesh.clone()
    };
    let nv = mesh.num_vertices() as u64;
    let nt = mesh.num_faces() as u64;
    if welded {
        // vtkSTLReader merges coincident points.
        assert_eq!(info["points"].as_u64(), Some(nv), "{ctx}");
    } else {
        assert_eq!(info["points"].as_u64(), Some(nv), "{ctx}");
        assert_eq!(info["pyvista_points"].as_u64(), Some(nv), "{ctx}");
    }
    assert_eq!(info["cells"].as_u64(), Some(nt), "{ctx}");
    assert_eq!(info["polys"].as_u64(), Some(nt), "{ctx}");
    assert_eq!(info["pyvista_cells"].as_u64(), Some(nt), "{ctx}");
    if nt == 0 {
        return;
    }
    let vol = signed_volume(&written);
    assert!(vol > 0.0);
    assert!(
        rel(info["volume"].as_f64().unwrap(), vol) < 1e-5,
        "volume {vol}: {ctx}"
    );
    // Winding as VTK sees it is outward (positive signed volume) in both frames.
    assert!(
        rel(info["signed_volume"].as_f64().unwrap(), vol) < 1e-5,
        "signed volume {vol}: {ctx}"
    );
    assert!(
        rel(info["area"].as_f64().unwrap(), area(&written)) < 1e-5,
        "area: {ctx}"
    );
    let b = bounds(&written);
    let got: Vec<f64> = info["bounds"]
        .as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect();
    for k in 0..6 {
        assert!(
            (got[k] - b[k]).abs() <= 1e-6 * b[k].abs().max(1.0),
            "bounds {b:?}: {ctx}"
        );
    }
    if with_attrs {
        for (n, _) in &mesh.point_data {
            assert!(
                info["point_arrays"].get(n).is_some(),
                "point array {n}: {ctx}"
            );
        }
        for (n, _) in &mesh.cell_data {
            assert!(
                info["cell_arrays"].get(n).is_some(),
                "cell array {n}: {ctx}"
            );
        }
        assert_eq!(info["point_arrays"]["normal"][1].as_u64(), Some(3), "{ctx}");
        assert_eq!(
            info["cell_arrays"]["label"][0].as_str(),
            Some("int"),
            "{ctx}"
        );
        assert_eq!(
            info["cell_arrays"]["cell value"][0].as_str(),
            Some("float"),
            "{ctx}"
        );
    }
}

#[test]
fn vtk_and_pyvista_read_our_files() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let small = icosphere(3, 25.0, Vec3::new(-60.0, 110.0, 35.0));
    // > 65536 vertices: several 64 KiB compression blocks per array.
    let big = icosphere(7, 80.0, Vec3::new(12.5, -30.0, 200.0));
    assert!(big.num_vertices() > 65536);
    let empty = Mesh::default();

    // (file, mesh, space, attrs?, stl?)
    let mut cases: Vec<(PathBuf, &Mesh, Space, bool, bool)> = Vec::new();
    for (tag, mesh) in [("small", &small), ("big", &big)] {
        for space in [Space::Lps, Space::Ras] {
            let s = space.tag();
            for compress in [true, false] {
                let p = d.join(format!(
                    "{tag}_{s}_{}.vtp",
                    if compress { "z" } else { "raw" }
                ));
                write_vtp(&p, mesh, &VtkWriteOptions { space, compress }).unwrap();
                cases.push((p, mesh, space, true, false));
            }
            let p = d.join(format!("{tag}_{s}.vtk"));
            write_legacy(
                &p,
                mesh,
                &VtkWriteOptions {
                    space,
                    compress: true,
                },
            )
            .unwrap();
            cases.push((p, mesh, space, true, false));
            let p = d.join(format!("{tag}_{s}.stl"));
            write_stl(&p, mesh, space).unwrap();
            cases.push((p, mesh, space, false, true));
        }
    }
    for (name, compress) in [("empty_z.vtp", true), ("empty_raw.vtp", false)] {
        let p = d.join(name);
        write_vtp(
            &p,
            &empty,
            &VtkWriteOptions {
                space: Space::Lps,
                compress,
            },
        )
        .unwrap();
        cases.push((p, &empty, Space::Lps, false, false));
    }
    let p = d.join("empty.vtk");
    write_legacy(&p, &empty, &VtkWriteOptions::default()).unwrap();
    cases.push((p, &empty, Space::Lps, false, false));
    let p = d.join("empty.stl");
    write_stl(&p, &empty, Space::Lps).unwrap();
    cases.push((p, &empty, Space::Lps, false, true));

    let vtm = d.join("organs.vtm");
    let blocks = vec![
        ("liver".to_string(), small.clone()),
        ("left kidney".to_string(), big.clone()),
    ];
    write_vtm(
        &vtm,
        &blocks,
        &VtkWriteOptions {
            space: Space::Ras,
            compress: true,
        },
    )
    .unwrap();

    let mut files: Vec<PathBuf> = cases.iter().map(|c| c.0.clone()).collect();
    files.push(vtm.clone());
    let Some(report) = run_checker(&files) else {
        return;
    };
    eprintln!(
        "checked with VTK {} / pyvista {}",
        report["vtk_version"], report["pyvista_version"]
    );
    let get = |p: &Path| report["files"][p.to_str().unwrap()].clone();

    for (p, mesh, space, attrs, stl) in &cases {
        let info = get(p);
        let name = p.file_name().unwrap().to_string_lossy();
        check(&name, &info, mesh, *space, *attrs, *stl);
        // The frame as 3D Slicer reads it.
        let want = format!("SPACE={}", space.tag());
        if name.ends_with(".vtp") {
            assert_eq!(
                info["field"]["SPACE"].as_str(),
                Some(space.tag()),
                "{name}: {info}"
            );
        } else {
            assert!(
                info["header"].as_str().unwrap_or("").contains(&want),
                "{name}: {info}"
            );
        }
    }
    let info = get(&vtm);
    assert_eq!(info["errors"].as_array().map(Vec::len), Some(0), "{info}");
    let bl = info["blocks"].as_array().unwrap();
    assert_eq!(bl.len(), 2, "{info}");
    for (b, (name, mesh)) in bl.iter().zip(&blocks) {
        assert_eq!(b["name"].as_str(), Some(name.as_str()), "{info}");
        let mut b = b.clone();
        b["errors"] = Value::Array(vec![]);
        b["pyvista_points"] = b["points"].clone();
        b["pyvista_cells"] = b["cells"].clone();
        check(name, &b, mesh, Space::Ras, true, false);
    }
    let names: Vec<&str> = info["pyvista_block_names"]
        .as_array()
        .unwrap_or_else(|| panic!("{info}"))
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    assert_eq!(names, ["liver", "left kidney"]);
    assert_eq!(
        info["pyvista_cells"].as_u64(),
        Some((small.num_faces() + big.num_faces()) as u64),
        "{info}"
    );
}
