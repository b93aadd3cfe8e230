//! End-to-end tests of the `medsurf` binary, as a user runs it.

use std::path::Path;
use std::process::{Command, Output};

fn medsurf(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_medsurf"))
        .args(args)
        .output()
        .expect("medsurf runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn report(path: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("report written"))
        .expect("report is JSON")
}

#[test]
fn run_on_builtin_phantom_writes_closed_surface_and_report() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sub/sphere.vtp");
    let rep = dir.path().join("sphere.json");
    let o = medsurf(&[
        "run",
        "phantom:sphere",
        "-o",
        out.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.exists());
    let r = report(&rep);
    for key in ["input", "config", "timings_s", "surfaces"] {
        assert!(r.get(key).is_some(), "report lacks {key}");
    }
    let s = &r["surfaces"][0];
    for key in [
        "label",
        "name",
        "file",
        "vertices",
        "faces",
        "voxel_volume_mm3",
        "volume_mm3",
        "area_mm2",
        "closed",
        "manifold",
        "euler",
    ] {
        assert!(s.get(key).is_some(), "surface entry lacks {key}");
    }
    assert_eq!(s["closed"], true);
    assert_eq!(s["manifold"], true);
    assert_eq!(s["euler"], 2);
    // Binary-mask marching cubes: within half a voxel diagonal (0.87 mm at 1 mm voxels).
    let h = s["truth"]["hausdorff_mm"].as_f64().unwrap();
    assert!(h < 0.87, "Hausdorff {h}");
    // No temporary files left beside the outputs.
    for e in std::fs::read_dir(dir.path().join("sub")).unwrap() {
        let n = e.unwrap().file_name().to_string_lossy().into_owned();
        assert!(!n.contains(".tmp-"), "temporary file left: {n}");
    }
}

#[test]
fn multilabel_to_vtm_has_one_block_per_label() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("two.vtm");
    let rep = dir.path().join("two.json");
    let o = medsurf(&[
        "run",
        "phantom:two-spheres",
        "-o",
        out.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    let surfaces = r["surfaces"].as_array().unwrap();
    assert_eq!(surfaces.len(), 2);
    for s in surfaces {
        let f = std::path::PathBuf::from(s["file"].as_str().unwrap());
        assert!(f.exists(), "block file {} missing", f.display());
    }
}

#[test]
fn multilabel_to_one_vtp_carries_the_label_of_every_face() {
    // One .vtp for several labels: the `label` cell array must survive the merge of the
    // per-label meshes (it once was dropped when appending into an empty mesh).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("two.vtp");
    let rep = dir.path().join("two.json");
    let o = medsurf(&[
        "run",
        "phantom:two-spheres",
        "--preset",
        "raw",
        "-o",
        out.to_str().unwrap(),
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    let mesh = medsurf::io::vtk::read_mesh(&out).unwrap();
    let labels = mesh
        .cell_attribute("label")
        .cloned()
        .expect("label cell array");
    let medsurf::mesh::Attribute::I32(v) = labels else {
        panic!("label array is not Int32")
    };
    assert_eq!(v.len(), mesh.num_faces());
    for s in r["surfaces"].as_array().unwrap() {
        let l = s["label"].as_i64().unwrap() as i32;
        let faces = s["faces"].as_u64().unwrap() as usize;
        assert_eq!(v.iter().filter(|&&x| x == l).count(), faces, "label {l}");
    }
}

#[test]
fn phantom_to_nifti_then_run_cuberille_keeps_voxel_volume() {
    let dir = tempfile::tempdir().unwrap();
    let nii = dir.path().join("torus.nii.gz");
    let o = medsurf(&["phantom", "torus", "-o", nii.to_str().unwrap()]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = dir.path().join("torus.stl");
    let rep = dir.path().join("torus.json");
    let o = medsurf(&[
        "run",
        nii.to_str().unwrap(),
        "-o",
        out.to_str().unwrap(),
        "--method",
        "cuberille",
        "--preset",
        "raw",
        "--report",
        rep.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = &report(&rep)["surfaces"][0];
    let (v, vv) = (
        s["volume_mm3"].as_f64().unwrap(),
        s["voxel_volume_mm3"].as_f64().unwrap(),
    );
    assert!((v - vv).abs() <= 1e-9 * vv, "{v} vs {vv}");
    assert_eq!(s["euler"], 0);
    // STL: 84 + 50 bytes per triangle.
    let len = std::fs::metadata(&out).unwrap().len();
    assert_eq!(len, 84 + 50 * s["faces"].as_u64().unwrap());
}

#[test]
fn info_json_lists_labels() {
    let o = medsurf(&["info", "phantom:two-spheres", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let labels: Vec<u64> = j["labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|l| l["label"].as_u64().unwrap())
        .collect();
    assert_eq!(labels, vec![1, 2]);
    assert_eq!(j["grid"]["frame"], "LPS");
}

#[test]
fn phantom_list_names_required_phantoms() {
    let o = medsurf(&["phantom", "--list"]);
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    for name in [
        "sphere",
        "sphere-aniso",
        "sphere-oblique",
        "torus",
        "two-spheres",
        "three-labels",
        "vessel-tree",
        "blobs-256",
        "blobs-512",
    ] {
        assert!(
            s.lines().any(|l| l.split_whitespace().next() == Some(name)),
            "missing phantom {name}"
        );
    }
}

#[test]
fn compare_against_truth_and_between_files() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("a.vtp");
    let b = dir.path().join("b.vtk");
    assert!(
        medsurf(&["run", "phantom:sphere", "-o", a.to_str().unwrap()])
            .status
            .success()
    );
    assert!(medsurf(&[
        "run",
        "phantom:sphere",
        "-o",
        b.to_str().unwrap(),
        "--space",
        "ras"
    ])
    .status
    .success());
    let o = medsurf(&[
        "compare",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    // The RAS file is converted back to LPS on read: same surface.
    assert!(j["hausdorff_mm"].as_f64().unwrap() < 1e-4, "{j}");
    let o = medsurf(&["compare", a.to_str().unwrap(), "phantom:sphere", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert!(j["hausdorff_mm"].as_f64().unwrap() < 0.87);
    assert!(j["volume_rel_diff"].as_f64().unwrap().abs() < 0.02);
}

#[test]
fn bad_input_exits_2_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("x.vtp");
    let o_s = out.to_str().unwrap();
    // Missing file.
    let o = medsurf(&["run", "/nonexistent/seg.nii.gz", "-o", o_s]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("/nonexistent/seg.nii.gz"),
        "{}",
        stderr(&o)
    );
    // Not a NIfTI file.
    let junk = dir.path().join("junk.nii");
    std::fs::write(&junk, b"this is not a nifti file at all").unwrap();
    let o = medsurf(&["run", junk.to_str().unwrap(), "-o", o_s]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("junk.nii"), "{}", stderr(&o));
    // Unknown output format, unknown phantom, bad labels, bad threshold, bad method.
    for args in [
        vec!["run", "phantom:sphere", "-o", "x.obj"],
        vec!["run", "phantom:nosuch", "-o", o_s],
        vec!["run", "phantom:sphere", "-o", o_s, "--labels", "7"],
        vec!["run", "phantom:sphere", "-o", o_s, "--labels", "a,b"],
        vec!["run", "phantom:sphere", "-o", o_s, "--threshold", "5:1"],
        vec!["run", "phantom:sphere", "-o", o_s, "--method", "nets"],
    ] {
        let o = medsurf(&args);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", stderr(&o));
        assert!(!stderr(&o).contains("panicked"), "{args:?} panicked");
    }
    assert!(!out.exists(), "no output on failure");
}

/// Malformed NIfTI files, made by damaging a valid one, each give exit 2 and a message
/// naming the file and the problem; none panics and no output is written.
#[test]
fn malformed_nifti_exits_2_naming_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let good = dir.path().join("good.nii");
    assert!(
        medsurf(&["phantom", "sphere", "-o", good.to_str().unwrap()])
            .status
            .success()
    );
    let bytes = std::fs::read(&good).unwrap();
    let gz = dir.path().join("good.nii.gz");
    assert!(medsurf(&["phantom", "sphere", "-o", gz.to_str().unwrap()])
        .status
        .success());
    let gz_bytes = std::fs::read(&gz).unwrap();

    let patch = |name: &str, f: &dyn Fn(&mut Vec<u8>)| {
        let mut b = bytes.clone();
        f(&mut b);
        let p = dir.path().join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let cases: Vec<(std::path::PathBuf, &str)> = vec![
        (
            {
                let p = dir.path().join("truncated.nii.gz");
                std::fs::write(&p, &gz_bytes[..gz_bytes.len() / 2]).unwrap();
                p
            },
            "truncated",
        ),
        // vox_offset (f32 at byte 108) far past the end of the file.
        (
            patch("voxoffset.nii", &|b| {
                b[108..112].copy_from_slice(&1.0e9f32.to_le_bytes())
            }),
            "vox_offset",
        ),
        // dim[1..=3] (i16 at bytes 42, 44, 46) = 32767³ ≈ 3.5e13 voxels.
        (
            patch("hugedims.nii", &|b| {
                for o in [42, 44, 46] {
                    b[o..o + 2].copy_from_slice(&32767i16.to_le_bytes());
                }
            }),
            "dim",
        ),
        // srow_x[0] (f32 at byte 280) = NaN, with sform_code 1.
        (
            patch("nanaffine.nii", &|b| {
                b[280..284].copy_from_slice(&f32::NAN.to_le_bytes())
            }),
            "srow",
        ),
    ];
    for (path, needle) in cases {
        let out = dir.path().join("x.vtp");
        let o = medsurf(&["run", path.to_str().unwrap(), "-o", out.to_str().unwrap()]);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{}: {err}", path.display());
        assert!(!err.contains("panicked"), "{}: {err}", path.display());
        let fname = path.file_name().unwrap().to_str().unwrap();
        assert!(err.contains(fname), "message does not name the file: {err}");
        assert!(
            err.to_lowercase().contains(needle),
            "message does not mention {needle}: {err}"
        );
        assert!(!out.exists());
    }
}

#[test]
fn preset_file_sets_options_and_flags_override_it() {
    let dir = tempfile::tempdir().unwrap();
    let preset = dir.path().join("mine.toml");
    std::fs::write(&preset, "method = \"cuberille\"\nlabels = [2]\n").unwrap();
    let out = dir.path().join("x.vtp");
    let rep = dir.path().join("r.json");
    let (o_s, r_s, p_s) = (
        out.to_str().unwrap(),
        rep.to_str().unwrap(),
        preset.to_str().unwrap(),
    );
    let o = medsurf(&[
        "run",
        "phantom:two-spheres",
        "-o",
        o_s,
        "--report",
        r_s,
        "--preset",
        p_s,
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(r["config"]["method"], "cuberille");
    assert_eq!(r["surfaces"].as_array().unwrap().len(), 1);
    assert_eq!(r["surfaces"][0]["label"], 2);
    let o = medsurf(&[
        "run",
        "phantom:two-spheres",
        "-o",
        o_s,
        "--report",
        r_s,
        "--preset",
        p_s,
        "--method",
        "mc",
        "--labels",
        "all",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r = report(&rep);
    assert_eq!(r["config"]["method"], "mc");
    assert_eq!(r["surfaces"].as_array().unwrap().len(), 2);
    // Unknown preset, unknown key: exit 2 naming the problem.
    let o = medsurf(&["run", "phantom:sphere", "-o", o_s, "--preset", "nosuch"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("nosuch"));
    std::fs::write(&preset, "smoothing = \"yes\"\n").unwrap();
    let o = medsurf(&["run", "phantom:sphere", "-o", o_s, "--preset", p_s]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("smoothing"), "{}", stderr(&o));
}

#[test]
fn keep_largest_drops_the_islands_and_reports_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("i.vtp");
    let rep = dir.path().join("i.json");
    let (o_s, r_s) = (out.to_str().unwrap(), rep.to_str().unwrap());
    let o = medsurf(&[
        "run",
        "phantom:islands",
        "-o",
        o_s,
        "--report",
        r_s,
        "--keep",
        "largest",
        "--labels",
        "1",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let s = &report(&rep)["surfaces"][0];
    let c = &s["components"];
    assert_eq!(c["kept"].as_array().unwrap().len(), 1);
    assert_eq!(c["dropped"].as_array().unwrap().len(), 7, "{c}");
    assert_eq!(s["voxel_count"], c["kept_count"]);
    assert_eq!(s["topology"]["components"], 1);
    // 26-connectivity joins the edge- and corner-touching blocks to the body.
    let o = medsurf(&[
        "run",
        "phantom:islands",
        "-o",
        o_s,
        "--report",
        r_s,
        "--keep",
        "largest",
        "--labels",
        "1",
        "--connectivity",
        "26",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        report(&rep)["surfaces"][0]["components"]["dropped"]
            .as_array()
            .unwrap()
            .len(),
        5
    );
    for bad in [["--keep", "biggest"], ["--connectivity", "8"]] {
        let o = medsurf(&["run", "phantom:islands", "-o", o_s, bad[0], bad[1]]);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
    }
}

/// A phantom written as a DICOM series plus a DICOM SEG: both load through `run` and give
/// the same surface, placed where the analytic truth is.
#[test]
fn dicom_phantom_series_and_seg_run_end_to_end() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path().join("dcm");
    let o = medsurf(&[
        "phantom",
        "sphere-oblique",
        "-o",
        d.to_str().unwrap(),
        "--format",
        "dicom",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let mut vols = Vec::new();
    for input in [d.join("series"), d.join("seg.dcm")] {
        let out = dir.path().join("x.vtp");
        let rep = dir.path().join("x.json");
        let o = medsurf(&[
            "run",
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--report",
            rep.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}: {}", input.display(), stderr(&o));
        let s = &report(&rep)["surfaces"][0];
        assert_eq!(s["closed"], true);
        vols.push(s["volume_mm3"].as_f64().unwrap());
        let o = medsurf(&[
            "compare",
            out.to_str().unwrap(),
            "phantom:sphere-oblique",
            "--json",
        ]);
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        assert!(
            j["hausdorff_mm"].as_f64().unwrap() < 0.944,
            "{}: {j}",
            input.display()
        );
    }
    assert!((vols[0] - vols[1]).abs() < 1e-6 * vols[0], "{vols:?}");
    // Two series in one folder: an error that lists them, unless --series picks one.
    let o = medsurf(&[
        "phantom",
        "sphere",
        "-o",
        dir.path().join("dcm2").to_str().unwrap(),
        "--format",
        "dicom",
    ]);
    assert!(o.status.success());
    std::fs::rename(dir.path().join("dcm2/series"), d.join("series/other")).unwrap();
    let o = medsurf(&[
        "run",
        d.join("series").to_str().unwrap(),
        "-o",
        dir.path().join("y.vtp").to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).to_lowercase().contains("series"),
        "{}",
        stderr(&o)
    );
}

/// The default preset (surgical-planning) smooths with the distance-aware constraint:
/// the minimum distance between the two labels does not shrink, surfaces stay closed
/// and manifold, volumes are the voxel volumes, and the result is closer to the truth
/// than the raw extraction.
#[test]
fn default_preset_smooths_and_keeps_the_gap() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.vtm");
    let rep = dir.path().join("s.json");
    let raw = dir.path().join("raw.json");
    let (o_s, r_s) = (out.to_str().unwrap(), rep.to_str().unwrap());
    let o = medsurf(&["run", "phantom:two-spheres", "-o", o_s, "--report", r_s]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = medsurf(&[
        "run",
        "phantom:two-spheres",
        "-o",
        o_s,
        "--report",
        raw.to_str().unwrap(),
        "--preset",
        "raw",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (r, r0) = (report(&rep), report(&raw));
    assert_eq!(r["config"]["smooth"], "sinc");
    for (s, s0) in r["surfaces"]
        .as_array()
        .unwrap()
        .iter()
        .zip(r0["surfaces"].as_array().unwrap())
    {
        assert_eq!(s["closed"], true);
        assert_eq!(s["manifold"], true);
        let sm = &s["smoothing"];
        let (before, after) = (
            sm["min_distance_before"].as_f64().unwrap(),
            sm["min_distance_after"].as_f64().unwrap(),
        );
        assert!(after >= before - 1e-9, "gap shrank: {before} → {after}");
        let (v, vv) = (
            s["volume_mm3"].as_f64().unwrap(),
            s["voxel_volume_mm3"].as_f64().unwrap(),
        );
        assert!((v - vv).abs() < 1e-3 * vv, "{v} vs {vv}");
        let (m, m0) = (
            s["truth"]["mesh_to_truth_mm"]["mean"].as_f64().unwrap(),
            s0["truth"]["mesh_to_truth_mm"]["mean"].as_f64().unwrap(),
        );
        assert!(
            m < m0,
            "smoothing did not get closer to the truth: {m} vs raw {m0}"
        );
    }
}

#[test]
fn decimate_flag_reduces_faces_and_keeps_the_mesh_closed() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("d.vtp");
    let rep = dir.path().join("d.json");
    let (o_s, r_s) = (out.to_str().unwrap(), rep.to_str().unwrap());
    // `run phantom:sphere --decimate 0.9` plus `extra`; the report's first surface.
    let run_sphere = |extra: &[&str]| {
        let mut args = vec![
            "run",
            "phantom:sphere",
            "-o",
            o_s,
            "--report",
            r_s,
            "--decimate",
            "0.9",
        ];
        args.extend_from_slice(extra);
        let o = medsurf(&args);
        assert!(o.status.success(), "{extra:?}: {}", stderr(&o));
        report(&rep)["surfaces"][0].clone()
    };
    let s = run_sphere(&[]);
    let d = &s["decimation"];
    let (before, after) = (
        d["faces_before"].as_u64().unwrap(),
        d["faces_after"].as_u64().unwrap(),
    );
    assert!(after <= before / 10 + 2, "{before} → {after}");
    assert_eq!(s["closed"], true);
    assert_eq!(s["manifold"], true);
    assert_eq!(s["euler"], 2);
    // The sphere (15 k faces) is below the region driver's default threshold.
    assert_eq!(d["regions"], 0);
    // The surface was smoothed, so the chord balancing ran; off on a raw extraction and
    // when asked.
    assert!(d["balance"]["moved"].as_u64().unwrap() > 0, "{d}");
    for extra in [["--smooth", "none"], ["--qem-balance", "false"]] {
        let d = &run_sphere(&extra)["decimation"];
        assert_eq!(d["balance"]["moved"], 0, "{extra:?}: {d}");
    }
    // Forced into 1 024-face regions from the command line: the report says so.
    let s = run_sphere(&["--qem-region-faces", "1024"]);
    assert!(s["decimation"]["regions"].as_u64().unwrap() >= 8, "{s}");
    assert_eq!(s["closed"], true);
    assert_eq!(s["manifold"], true);
    for bad in [
        ["--decimate", "1.5"],
        ["--target-faces", "2"],
        ["--max-error", "-1"],
        ["--pass-band", "0"],
    ] {
        let o = medsurf(&["run", "phantom:sphere", "-o", o_s, bad[0], bad[1]]);
        assert_eq!(o.status.code(), Some(2), "{bad:?}");
    }
}

/// `compare --voxels`: raw marching cubes keeps every voxel centre on its side; Taubin
/// without the voxel-consistency constraint does not; the default preset (constraint on)
/// does again, agreeing with its own report; an absent label is refused naming it.
#[test]
fn compare_voxels_classifies_the_mask_centres() {
    let dir = tempfile::tempdir().unwrap();
    let voxels = |mesh: &Path| -> serde_json::Value {
        let o = medsurf(&[
            "compare",
            mesh.to_str().unwrap(),
            "phantom:vessel-y",
            "--voxels",
            "phantom:vessel-y#1",
            "--json",
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
        let j: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
        j["voxels"].clone()
    };
    let run = |name: &str, flags: &[&str]| {
        let out = dir.path().join(format!("{name}.vtp"));
        let rep = dir.path().join(format!("{name}.json"));
        let mut args = vec!["run", "phantom:vessel-y", "-o", out.to_str().unwrap()];
        args.extend_from_slice(&["--report", rep.to_str().unwrap(), "--no-truth"]);
        args.extend_from_slice(flags);
        let o = medsurf(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        (out, report(&rep))
    };
    let (raw, _) = run("raw", &["--preset", "raw"]);
    let v = voxels(&raw);
    assert!(v["boundary_centres"].as_u64().unwrap() > 1000);
    assert_eq!(v["boundary_wrong"], 0, "{v}");
    assert_eq!(v["dice"], 1.0);
    let (free, _) = run(
        "free",
        &[
            "--smooth",
            "taubin",
            "--iterations",
            "60",
            "--no-voxel-consistency",
        ],
    );
    let v = voxels(&free);
    assert!(v["boundary_wrong"].as_u64().unwrap() > 0, "{v}");
    assert!(v["dice"].as_f64().unwrap() < 1.0);
    let (default, r) = run("default", &[]);
    let v = voxels(&default);
    assert_eq!(v["boundary_wrong"], 0, "{v}");
    let own = &r["surfaces"][0]["smoothing"]["voxel_repair"];
    assert_eq!(
        own["boundary_centres"], v["boundary_centres"],
        "{own} vs {v}"
    );
    assert_eq!(own["voxel_agreement"], v["share"], "{own} vs {v}");
    let o = medsurf(&[
        "compare",
        raw.to_str().unwrap(),
        "phantom:vessel-y",
        "--voxels",
        "phantom:vessel-y#4",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("label 4 is not present"),
        "{}",
        stderr(&o)
    );
}

/// `medsurf ARGS` on a pseudo-terminal (util-linux `script`), its output with the
/// terminal's carriage returns and escape sequences; `None` when `script` is missing.
fn on_terminal(args: &[&str]) -> Option<String> {
    let cmd = std::iter::once(env!("CARGO_BIN_EXE_medsurf"))
        .chain(args.iter().copied())
        .map(|a| format!("'{a}'"))
        .collect::<Vec<_>>()
        .join(" ");
    let o = Command::new("script")
        .args(["-qfec", &cmd, "/dev/null"])
        .stdin(std::process::Stdio::null())
        .output()
        .ok()?;
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stdout));
    Some(String::from_utf8_lossy(&o.stdout).into_owned())
}

#[test]
fn run_on_a_terminal_shows_the_stages_and_quiet_silences_them() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("three.vtm");
    let args = ["run", "phantom:three-labels", "-o", out.to_str().unwrap()];
    let Some(shown) = on_terminal(&args) else {
        eprintln!("skipped: no `script` to make a pseudo-terminal");
        return;
    };
    // The stage line (drawn at least when each stage starts) and the summary.
    for s in [
        "smooth",
        "decimate",
        "patches",
        "measure",
        "surfaces",
        "label   1",
        "wrote",
    ] {
        assert!(shown.contains(s), "no {s:?} on the terminal:\n{shown}");
    }
    let quiet = on_terminal(&[&args[..], &["--quiet"]].concat()).unwrap();
    assert!(out.exists());
    for s in ["smooth", "patches", "label   1", "wrote"] {
        assert!(!quiet.contains(s), "{s:?} printed with --quiet:\n{quiet}");
    }
    // Not a terminal: no progress line either (only the summary).
    let o = medsurf(&args);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(!stderr(&o).contains("patches"), "{}", stderr(&o));
    assert!(stderr(&o).contains("wrote"), "{}", stderr(&o));
}
