//! The DICOM flags of the `medsurf` binary: `--allow-tilt` on a gantry-tilted series and
//! `--threshold LO[:HI]` on a CT series with negative HU and rescale slope/intercept.

use glam::{DMat3, DVec3};
use medsurf::io::dicom::{self, SeriesWriteOptions};
use medsurf::io::{nifti, vtk};
use medsurf::phantom;
use medsurf::volume::Volume;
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
    serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap()
}

#[test]
fn allow_tilt_builds_the_sheared_grid_and_places_the_ball_right() {
    // The sphere phantom voxelised on a grid whose k axis leans 15° towards the column
    // direction (a tilted gantry), written as a CT label series.
    let mut ph = phantom::load("sphere").unwrap();
    let g = &mut ph.grid;
    let t = 15f64.to_radians();
    g.direction = DMat3::from_cols(DVec3::X, DVec3::Y, DVec3::new(0.0, t.sin(), t.cos()));
    g.spacing[2] = 1.5;
    g.origin = DVec3::new(-23.5, -23.5 - 20.0 * t.sin(), -23.5);
    let lm = ph.voxelise();
    let vals = lm
        .volume
        .as_fortran_slice()
        .iter()
        .map(|&v| v as f32)
        .collect();
    let vol = Volume::from_fortran_vec(lm.volume.grid, vals);
    let dir = tempfile::tempdir().unwrap();
    let series = dir.path().join("series");
    dicom::write_series(&series, &vol, &SeriesWriteOptions::default()).unwrap();
    let s = series.to_str().unwrap();
    let out = dir.path().join("ball.vtp");
    let o = out.to_str().unwrap();

    let refused = medsurf(&["run", s, "-o", o, "--preset", "raw"]);
    assert_eq!(refused.status.code(), Some(2));
    let e = stderr(&refused);
    assert!(
        e.contains("gantry tilt of 15.000°") && e.contains("--allow-tilt"),
        "{e}"
    );
    let info = medsurf(&["info", s]);
    assert_eq!(info.status.code(), Some(2), "{}", stderr(&info));

    let rp = dir.path().join("r.json");
    let ok = medsurf(&[
        "run",
        s,
        "-o",
        o,
        "--preset",
        "raw",
        "--allow-tilt",
        "--report",
        rp.to_str().unwrap(),
    ]);
    assert!(ok.status.success(), "{}", stderr(&ok));
    let r = report(&rp);
    assert_eq!(r["config"]["allow_tilt"], true);
    assert!((r["input_details"]["tilt_degrees"].as_f64().unwrap() - 15.0).abs() < 1e-6);
    let m = vtk::read_mesh(&out).unwrap();
    let n = m.positions.len() as f64;
    let c = m
        .positions
        .iter()
        .fold(DVec3::ZERO, |a, p| a + p.as_dvec3())
        / n;
    // sphere.toml's centre. Vertex centroid of the closed MC sphere: measured 0.028 mm
    // off. Reading the stack with k along the normal instead would shift slice k by
    // k · 1.5 · sin 15° in-plane: ≈ 6 mm at the ball's centre (k ≈ 16).
    let truth = DVec3::new(0.25, -0.4, 0.15);
    eprintln!("tilted ball: centroid error {:.4} mm", (c - truth).length());
    assert!((c - truth).length() < 0.1, "centroid {c} vs {truth}");
    let ok = medsurf(&["info", s, "--allow-tilt", "--json"]);
    assert!(ok.status.success(), "{}", stderr(&ok));
}

#[test]
fn threshold_on_a_ct_series_with_negative_hu_matches_the_analytic_volume() {
    // Partial-volume intensity of the r = 20 mm ball mapped to HU: −1000 outside,
    // +1000 inside (0 HU = half inside), stored with slope 0.5 and intercept −1024.
    let ph = phantom::load("sphere").unwrap();
    let inten = ph.intensity(1); // 0 outside, 100 inside
    let hu: Vec<f32> = inten
        .as_fortran_slice()
        .iter()
        .map(|&v| (-1000.0 + 20.0 * v as f64) as f32)
        .collect();
    let vol = Volume::from_fortran_vec(inten.grid, hu);
    let dir = tempfile::tempdir().unwrap();
    let series = dir.path().join("ct");
    let opts = SeriesWriteOptions {
        rescale_slope: 0.5,
        rescale_intercept: -1024.0,
        shuffle_seed: Some(9),
        ..Default::default()
    };
    dicom::write_series(&series, &vol, &opts).unwrap();
    let nii = dir.path().join("ct.nii.gz");
    nifti::write_scalar(&nii, &vol).unwrap();
    let exact = ph.exact_volume(1);
    let grid_volume = inten.grid.len() as f64 * inten.grid.voxel_volume();
    let run = |input: &Path, thr: &str, name: &str| -> serde_json::Value {
        let rp = dir.path().join(format!("{name}.json"));
        let out = dir.path().join(format!("{name}.vtp"));
        let o = medsurf(&[
            "run",
            input.to_str().unwrap(),
            "-o",
            out.to_str().unwrap(),
            "--preset",
            "raw",
            "--method",
            "cuberille",
            &format!("--threshold={thr}"),
            "--report",
            rp.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{thr}: {}", stderr(&o));
        report(&rp)["surfaces"][0].clone()
    };
    // Bone-like window above 0 HU: the ball.
    let ball = run(&series, "0:3071", "ball");
    let v = ball["voxel_volume_mm3"].as_f64().unwrap();
    // Half-level threshold of a partial-volume image on 1 mm voxels, r = 20 mm:
    // measured +0.11 %; bound 0.5 % (a 0.05 mm radius bias would give 0.75 %).
    eprintln!(
        "threshold ball: {v:.2} mm³ vs exact {exact:.2} ({:+.5})",
        (v - exact) / exact
    );
    assert!(((v - exact) / exact).abs() < 0.005, "{v} vs {exact}");
    assert!(((ball["volume_mm3"].as_f64().unwrap() - v) / v).abs() < 1e-9);
    // A window wholly in negative HU: the complement (air around the ball).
    let air = run(&series, "-1500:-0.5", "air");
    let va = air["voxel_volume_mm3"].as_f64().unwrap();
    assert!(
        (va + v - grid_volume).abs() < 1e-6 * grid_volume,
        "{va} + {v} vs {grid_volume}"
    );
    // The same threshold on the NIfTI of the same volume selects the same voxels.
    let nball = run(&nii, "0:3071", "nball");
    assert_eq!(nball["voxel_count"], ball["voxel_count"]);
}
