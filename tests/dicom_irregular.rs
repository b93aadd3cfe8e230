//! Issue 18: real scanner series — slice positions rounded and jittered, a slice missing,
//! spacing that varies, a localizer mixed in, two echoes interleaved — read as the
//! acquisition placed them, checked against the analytic sphere.

mod dicom_support;

use glam::DVec3;
use medsurf::io::dicom::{
    self, write_localizer, DicomReadOptions, SeriesWriteOptions, SlicePositionQuirks,
};
use medsurf::io::Image;
use medsurf::mesh::Mesh;
use medsurf::metrics::{self, TriangleIndex};
use medsurf::phantom::{self, Phantom};
use medsurf::pipeline::{self, RunOptions, Timings};
use medsurf::volume::{LabelMap, Volume};
use std::path::Path;

/// The phantom's label map as `f32` samples (what the series writer stores).
fn as_f32(lm: &LabelMap) -> Volume<f32> {
    let v = lm
        .volume
        .as_fortran_slice()
        .iter()
        .map(|&x| x as f32)
        .collect();
    Volume::from_fortran_vec(lm.volume.grid, v)
}

/// The phantom voxelised on its own in-plane lattice but with slices at `offsets` mm
/// along its k direction (from its origin): a rectilinear grid, each slice sampled where
/// it lies.
fn voxelise_at(ph: &Phantom, offsets: &[f64]) -> LabelMap {
    let g = ph.grid;
    let mut data = Vec::with_capacity(g.dims[0] * g.dims[1] * offsets.len());
    for &t in offsets {
        let mut one = ph.clone();
        one.grid.dims[2] = 1;
        one.grid.origin = g.origin + g.direction.z_axis * t;
        data.extend_from_slice(one.voxelise().volume.as_fortran_slice());
    }
    let mut grid = g;
    grid.dims[2] = offsets.len();
    let t0: Vec<f64> = offsets.iter().map(|t| t - offsets[0]).collect();
    let mut grid = grid.with_slice_positions(&t0).unwrap();
    grid.origin = g.origin + g.direction.z_axis * offsets[0];
    LabelMap::new(Volume::from_fortran_vec(grid, data))
}

fn write(dir: &Path, vol: &Volume<f32>, positions: SlicePositionQuirks) {
    let opts = SeriesWriteOptions {
        positions,
        shuffle_seed: Some(9),
        ..Default::default()
    };
    dicom::write_series(dir, vol, &opts).unwrap();
}

/// Marching cubes (the raw preset) on a DICOM folder read with `dopts`.
fn extract(dir: &Path, dopts: &DicomReadOptions) -> (pipeline::Input, Mesh) {
    let input = pipeline::load_input_with(dir.to_str().unwrap(), dopts).unwrap();
    let opts: RunOptions = pipeline::load_preset("raw").unwrap();
    let ex = pipeline::extract_all(&input, &opts, &mut Timings::default()).unwrap();
    let mesh = ex.surfaces.into_iter().next().unwrap().mesh;
    (input, mesh)
}

/// Area-weighted centroid of a surface (a sphere's is its centre).
fn surface_centroid(m: &Mesh) -> DVec3 {
    let (mut c, mut a) = (DVec3::ZERO, 0.0);
    for t in &m.triangles {
        let [p, q, r] = t.map(|i| m.positions[i as usize].as_dvec3());
        let area = 0.5 * (q - p).cross(r - p).length();
        c += (p + q + r) / 3.0 * area;
        a += area;
    }
    c / a
}

fn hausdorff_to_truth(ph: &Phantom, m: &Mesh) -> f64 {
    let (a, b) = pipeline::truth_distances(ph, 1, m);
    a.max.max(b.max)
}

fn volume_error(ph: &Phantom, m: &Mesh) -> f64 {
    let exact = ph.exact_volume(1);
    (metrics::enclosed_volume(m) - exact) / exact
}

fn files_named(dir: &Path, prefix: &str) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect();
    v.sort();
    v
}

#[test]
fn rounded_jittered_positions_give_the_uniform_grid_and_the_sphere_in_place() {
    // sphere-oblique (rotated, 1.25 mm slices, 600 mm from the origin), positions moved by
    // up to ±1.2 % of the step along the normal and stored with 2 decimals.
    let ph = phantom::load("sphere-oblique").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    let quirks = SlicePositionQuirks {
        decimals: Some(2),
        jitter_fraction: 0.012,
        jitter_seed: 18,
        ..Default::default()
    };
    write(dir.path(), &as_f32(&lm), quirks);
    let (input, m) = extract(dir.path(), &DicomReadOptions::default());
    let g = input.image.grid();
    assert!(g.is_uniform(), "jitter must not make the axis rectilinear");
    let d = &input.details;
    let dev = d["slice_position_max_deviation_mm"].as_f64().unwrap();
    // Positions rounded to 0.005 mm per coordinate and jittered by ≤ 0.015 mm.
    assert!(dev > 0.003 && dev < 0.05, "deviation {dev}");
    let warnings: Vec<&str> = d["warnings"]
        .as_array()
        .unwrap()
        .iter()
        .map(|w| w.as_str().unwrap())
        .collect();
    assert_eq!(warnings.len(), 1, "{warnings:?}");
    assert!(
        warnings[0].contains("deviate up to") && warnings[0].contains("uniform grid used"),
        "{warnings:?}"
    );
    assert!((g.spacing[2] - 1.25).abs() < 0.005, "{:?}", g.spacing);
    let truth = ph.exact_centroid(1).unwrap();
    let c = surface_centroid(&m);
    let err = (c - truth).length();
    eprintln!("jittered series: deviation {dev:.4} mm, surface centroid off by {err:.4} mm");
    assert!(err < 0.05, "centroid {c} vs {truth}: {err} mm");
}

#[test]
fn exact_positions_take_the_uniform_path_unchanged() {
    let ph = phantom::load("sphere-oblique").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &as_f32(&lm), SlicePositionQuirks::default());
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    let g = img.grid();
    assert!(g.is_uniform());
    assert!(info.warnings.is_empty(), "{:?}", info.warnings);
    assert!(info.slice_position_max_deviation_mm < 1e-6);
    // The grid of the endpoint formula (first position, (last − first) / (n − 1)).
    let want = lm.volume.grid;
    for k in [0.0, 13.5, 31.0] {
        let p = DVec3::new(7.0, 3.0, k);
        assert!((g.to_world(p) - want.to_world(p)).length() < 1e-6);
    }
}

#[test]
fn a_missing_slice_is_refused_naming_the_gap_and_accepted_with_allow_gaps() {
    let ph = phantom::load("sphere-oblique").unwrap();
    let lm = ph.voxelise();
    let h = lm.volume.grid.spacing[2];
    let full = tempfile::tempdir().unwrap();
    write(full.path(), &as_f32(&lm), SlicePositionQuirks::default());
    let (_, m) = extract(full.path(), &DicomReadOptions::default());
    let h_uniform = hausdorff_to_truth(&ph, &m);
    let v_uniform = volume_error(&ph, &m);
    eprintln!(
        "uniform series: Hausdorff {h_uniform:.4} mm, volume {:+.3} %",
        100.0 * v_uniform
    );

    // The ball's centre is at k = 15.4, its poles at k ≈ 3.4 and 27.4 (radius 15 mm).
    let centre_k = 15.4;
    for k in (4..=26).step_by(2).chain([15]) {
        let dir = tempfile::tempdir().unwrap();
        let quirks = SlicePositionQuirks {
            skip: vec![k],
            ..Default::default()
        };
        write(dir.path(), &as_f32(&lm), quirks);
        let files = files_named(dir.path(), "IM");
        let err = dicom::read(dir.path(), &DicomReadOptions::default())
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("gap of 2.5000 mm") && err.contains("--allow-gaps"),
            "{err}"
        );
        // Both slices around the gap are named (file names are shuffled: count them).
        let named = files.iter().filter(|f| err.contains(f.as_str())).count();
        assert_eq!(named, 2, "{err}");

        let opts = DicomReadOptions {
            allow_gaps: true,
            ..Default::default()
        };
        let (input, m) = extract(dir.path(), &opts);
        assert!(!input.image.grid().is_uniform());
        let hd = hausdorff_to_truth(&ph, &m);
        let ve = volume_error(&ph, &m);
        let lat = ((k as f64 - centre_k) * h / 15.0).asin().to_degrees();
        eprintln!(
            "slice {k} missing (latitude {lat:+.0}°): Hausdorff {hd:.4} mm (+{:.4}), volume \
             {:+.3} %",
            hd - h_uniform,
            100.0 * ve
        );
        assert!(ve.abs() < 0.01, "slice {k}: volume error {ve}");
        // Within ±30° of the equator the surface between the two slices around the gap
        // is nearly straight: the issue's bound holds.
        if lat.abs() <= 30.0 {
            assert!(hd <= h_uniform + 0.1, "slice {k}: {hd} vs {h_uniform}");
        }
        // Anywhere: a crossing on the doubled z edge is placed at its midpoint, up to one
        // step from the true crossing instead of half a step.
        assert!(hd <= h_uniform + 0.5 * h, "slice {k}: {hd} vs {h_uniform}");
    }
}

#[test]
fn variable_spacing_puts_the_surface_on_the_true_positions() {
    // 3 mm steps at both ends, 1 mm in the middle (a protocol refining the centre).
    // World z from -25 to 23 mm (the ball: z in -19.85..20.15), along the phantom's k axis.
    let ph = phantom::load("sphere").unwrap();
    let mut offsets = vec![];
    let mut z = -25.0;
    while z < 24.0 {
        offsets.push(z - ph.grid.origin.z);
        z += if (-10.0..10.0).contains(&z) { 1.0 } else { 3.0 };
    }
    let lm = voxelise_at(&ph, &offsets);
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &as_f32(&lm), SlicePositionQuirks::default());
    let (input, m) = extract(dir.path(), &DicomReadOptions::default());
    let g = *input.image.grid();
    let t = g.slice_positions.expect("rectilinear");
    let (lo, hi) = t.step_range();
    assert!(
        (lo - 1.0).abs() < 1e-6 && (hi - 3.0).abs() < 1e-6,
        "{lo} {hi}"
    );
    assert_eq!(input.details["slice_axis"], "rectilinear");
    assert!(metrics::topology(&m).closed() && metrics::topology(&m).manifold());
    // Every point of the surface within half the local voxel diagonal of the truth, and
    // every point of the truth within half the local diagonal of the surface.
    let diag = |p: DVec3| {
        let k = g.to_index(p).z;
        let s = g.slice_spacing_at(k);
        (g.spacing[0].powi(2) + g.spacing[1].powi(2) + s * s).sqrt()
    };
    let mut worst: f64 = 0.0;
    for p in metrics::sample_points(&m, 0.3) {
        let r = ph.sdf(1, p).abs() / (0.5 * diag(p));
        worst = worst.max(r);
    }
    let index = TriangleIndex::new(&m);
    for p in ph.surface_samples(1, 0.5) {
        let r = index.distance(p) / (0.5 * diag(p));
        worst = worst.max(r);
    }
    eprintln!(
        "variable spacing: worst distance / (half the local voxel diagonal) = {worst:.3}; \
         Hausdorff {:.4} mm, volume {:+.3} %",
        hausdorff_to_truth(&ph, &m),
        100.0 * volume_error(&ph, &m)
    );
    assert!(worst <= 1.0, "{worst}");

    // Read as if uniform (the mean step), the poles would move by millimetres.
    let mut flat = g;
    flat.slice_positions = None;
    let wrong = g.to_world(DVec3::new(0.0, 0.0, 5.0)) - flat.to_world(DVec3::new(0.0, 0.0, 5.0));
    assert!(wrong.length() > 3.0, "{wrong}");
}

#[test]
fn cuberille_on_variable_spacing_encloses_the_per_slice_voxel_volume() {
    let ph = phantom::load("sphere").unwrap();
    let offsets: Vec<f64> = [0.0, 1.0, 2.0, 5.0, 8.0, 9.0, 10.0, 11.0, 14.0, 17.0, 20.0]
        .iter()
        .map(|t| t * 4.0)
        .collect();
    let lm = voxelise_at(&ph, &offsets);
    let dir = tempfile::tempdir().unwrap();
    write(dir.path(), &as_f32(&lm), SlicePositionQuirks::default());
    let input =
        pipeline::load_input_with(dir.path().to_str().unwrap(), &Default::default()).unwrap();
    let opts = RunOptions {
        method: pipeline::Method::Cuberille,
        ..pipeline::load_preset("raw").unwrap()
    };
    let ex = pipeline::extract_all(&input, &opts, &mut Timings::default()).unwrap();
    let s = &ex.surfaces[0];
    let Image::Labels(l) = &input.image else {
        panic!("labels")
    };
    // Each slice's voxels are as thick as from the midpoint to the previous slice to the
    // midpoint to the next (the end slices: their one step); pixels are 1 × 1 mm.
    let t = &offsets;
    let n = t.len();
    let plane = 48 * 48;
    let want: f64 = (0..n)
        .map(|k| {
            let thick = match k {
                0 => t[1] - t[0],
                _ if k == n - 1 => t[n - 1] - t[n - 2],
                _ => 0.5 * (t[k + 1] - t[k - 1]),
            };
            let c = l.volume.as_fortran_slice()[k * plane..(k + 1) * plane]
                .iter()
                .filter(|&&v| v == 1)
                .count();
            c as f64 * thick
        })
        .sum();
    let got = metrics::enclosed_volume(&s.mesh);
    assert!((got - want).abs() < 1e-4 * want, "{got} vs {want}");
    assert!((s.voxel_volume_mm3 - want).abs() < 1e-9 * want);
}

#[test]
fn a_localizer_mixed_into_the_folder_is_left_out_and_named() {
    // (a) an axial series with a 3-plane localizer (ImageType LOCALIZER) in the same
    // series, so its axial plane shares the stack's orientation.
    let ph = phantom::load("sphere").unwrap();
    let lm = ph.voxelise();
    let alone = tempfile::tempdir().unwrap();
    let uid = "1.2.826.0.1.3680043.10.18.1".to_string();
    let opts = SeriesWriteOptions {
        series_uid: Some(uid.clone()),
        ..Default::default()
    };
    dicom::write_series(alone.path(), &as_f32(&lm), &opts).unwrap();
    let (want, _) = dicom::read(alone.path(), &DicomReadOptions::default()).unwrap();
    let mixed = tempfile::tempdir().unwrap();
    dicom::write_series(mixed.path(), &as_f32(&lm), &opts).unwrap();
    let loc = write_localizer(mixed.path(), DVec3::ZERO, 32, 8.0, &opts).unwrap();
    assert_eq!(loc.len(), 3);
    let (img, info) = dicom::read(mixed.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(img.grid(), want.grid());
    let (Image::Labels(a), Image::Labels(b)) = (&img, &want) else {
        panic!("labels")
    };
    assert_eq!(a.volume.as_fortran_slice(), b.volume.as_fortran_slice());
    assert_eq!(info.left_out.len(), 1, "{:?}", info.left_out);
    assert!(info.left_out[0].reason.contains("LOCALIZER"));
    let mut named = info.left_out[0].files.clone();
    named.sort();
    let mut written: Vec<String> = loc.iter().map(|p| p.display().to_string()).collect();
    written.sort();
    assert_eq!(named, written);
    assert!(info.warnings.iter().any(|w| w.contains("left out 3 files")));

    // (b) an oblique series plus localizer planes without the LOCALIZER flag, mixed into
    // the same series: left out because their orientation is not the stack's.
    let ph = phantom::load("sphere-oblique").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(dir.path(), &as_f32(&lm), &opts).unwrap();
    let scout = SeriesWriteOptions {
        image_type: "ORIGINAL\\PRIMARY\\OTHER".into(),
        ..opts.clone()
    };
    let centre = ph.exact_centroid(1).unwrap();
    write_localizer(dir.path(), centre, 32, 8.0, &scout).unwrap();
    let (img, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(img.grid().dims, lm.volume.grid.dims);
    assert_eq!(info.left_out.len(), 3, "{:?}", info.left_out);
    assert!(info
        .left_out
        .iter()
        .all(|l| l.reason.contains("ImageOrientationPatient") && l.files.len() == 1));

    // (c) the localizer as a series of its own, next to the image series: that series is
    // left out (three orientations, no stack) and the image series is read.
    let dir = tempfile::tempdir().unwrap();
    dicom::write_series(&dir.path().join("ct"), &as_f32(&lm), &opts).unwrap();
    let own = SeriesWriteOptions {
        series_uid: Some("1.2.826.0.1.3680043.10.18.2".into()),
        description: "3-plane loc".into(),
        ..scout
    };
    write_localizer(&dir.path().join("loc"), centre, 32, 8.0, &own).unwrap();
    let (_, info) = dicom::read(dir.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(info.series_uid, uid);
    assert!(
        info.left_out
            .iter()
            .any(|l| l.reason.contains("1.2.826.0.1.3680043.10.18.2")
                && l.reason.contains("3 orientations")),
        "{:?}",
        info.left_out
    );
}

#[test]
fn two_echoes_interleaved_give_two_volumes() {
    let ph = phantom::load("sphere-aniso").unwrap();
    let lm = ph.voxelise();
    let e1 = as_f32(&lm);
    let e2 = Volume::from_fortran_vec(
        e1.grid,
        e1.as_fortran_slice()
            .iter()
            .map(|v| 3.0 * v + 1.0)
            .collect(),
    );
    let dir = tempfile::tempdir().unwrap();
    let uid = "1.2.826.0.1.3680043.10.18.3".to_string();
    for (echo, vol, seed) in [(1, &e1, 4), (2, &e2, 5)] {
        let o = SeriesWriteOptions {
            series_uid: Some(uid.clone()),
            modality: dicom::Modality::Mr,
            echo_number: Some(echo),
            shuffle_seed: Some(seed),
            // Instance numbers (and names) of the two echoes interleave.
            file_prefix: "MR".into(),
            first_instance: if echo == 1 { 1 } else { 100 },
            ..Default::default()
        };
        dicom::write_series(dir.path(), vol, &o).unwrap();
    }
    let err = dicom::read(dir.path(), &DicomReadOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("EchoNumbers 1") && err.contains("EchoNumbers 2") && err.contains("--volume"),
        "{err}"
    );
    for (v, want) in [(1, &e1), (2, &e2)] {
        let opts = DicomReadOptions {
            volume: Some(v),
            ..Default::default()
        };
        let (img, info) = dicom::read(dir.path(), &opts).unwrap();
        assert_eq!(img.grid().dims, want.grid.dims);
        assert!(img.grid().is_uniform());
        let Image::Labels(l) = img else {
            panic!("labels")
        };
        let got: Vec<f32> = l
            .volume
            .as_fortran_slice()
            .iter()
            .map(|&x| x as f32)
            .collect();
        assert_eq!(got, want.as_fortran_slice(), "volume {v}");
        assert_eq!((info.volume, info.volumes), (v, 2));
        assert_eq!(info.volume_key, format!("EchoNumbers {v}"));
        assert!(info.warnings.iter().any(|w| w.contains("2 volumes")));
    }
    let s = dicom::survey(dir.path(), &DicomReadOptions::default()).unwrap();
    assert_eq!(s.series.len(), 1);
    let vols = &s.series[0].volumes;
    assert_eq!(vols.len(), 2);
    assert_eq!(s.series[0].split_by, vec!["EchoNumbers".to_string()]);
    assert!(vols.iter().all(|v| v.slices == 19 && v.problem.is_none()));
    let bad = DicomReadOptions {
        volume: Some(3),
        ..Default::default()
    };
    let err = dicom::read(dir.path(), &bad).unwrap_err().to_string();
    assert!(
        err.contains("--volume 3") && err.contains("2 volumes"),
        "{err}"
    );
}

#[test]
fn temporal_positions_split_when_echoes_do_not() {
    let ph = phantom::load("sphere-aniso").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    for phase in [1, 2, 3] {
        let o = SeriesWriteOptions {
            series_uid: Some("1.2.826.0.1.3680043.10.18.4".into()),
            echo_number: Some(1),
            temporal_position: Some(phase),
            file_prefix: format!("T{phase}_"),
            ..Default::default()
        };
        dicom::write_series(dir.path(), &as_f32(&lm), &o).unwrap();
    }
    let s = dicom::survey(dir.path(), &DicomReadOptions::default()).unwrap();
    let keys: Vec<&str> = s.series[0].volumes.iter().map(|v| v.key.as_str()).collect();
    assert_eq!(
        keys,
        [
            "TemporalPositionIdentifier 1",
            "TemporalPositionIdentifier 2",
            "TemporalPositionIdentifier 3"
        ]
    );
}

fn medsurf(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_medsurf"))
        .args(args)
        .output()
        .expect("medsurf runs")
}

/// The issue's series: an oblique MR stack of 20 slices 7 mm apart whose positions are
/// stored with limited decimals (steps 6.93–7.07 mm), SliceThickness 5 and
/// SpacingBetweenSlices 2. `medsurf info` and `run` refused it ("non-uniform slice
/// spacing … tolerance 1.0%").
#[test]
fn issue_18_oblique_mr_with_rounded_positions_loads() {
    let mut ph = phantom::load("sphere").unwrap();
    let dir_m = glam::DMat3::from_axis_angle(DVec3::new(1.0, 0.3, 0.2).normalize(), 0.35);
    let (n, px, step) = ([64usize, 64, 20], 0.9375, 7.0);
    let half = DVec3::new(31.5 * px, 31.5 * px, 9.5 * step);
    ph.grid.dims = n;
    ph.grid.spacing = [px, px, step];
    ph.grid.direction = dir_m;
    ph.grid.origin = DVec3::new(0.25, -0.4, 0.15) - dir_m * half;
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    let opts = SeriesWriteOptions {
        modality: dicom::Modality::Mr,
        positions: SlicePositionQuirks {
            decimals: Some(2),
            jitter_fraction: 0.01,
            jitter_seed: 7,
            ..Default::default()
        },
        slice_thickness: Some(5.0),
        spacing_between_slices: Some(2.0),
        ..Default::default()
    };
    dicom::write_series(dir.path(), &as_f32(&lm), &opts).unwrap();
    let s = dir.path().to_str().unwrap();
    let info = medsurf(&["info", s]);
    let out = String::from_utf8_lossy(&info.stdout);
    assert!(
        info.status.success(),
        "{}",
        String::from_utf8_lossy(&info.stderr)
    );
    assert!(
        out.contains("uniform slice axis") && out.contains("20 slices"),
        "{out}"
    );
    assert!(
        out.contains("SpacingBetweenSlices (0018,0088) says 2 mm"),
        "{out}"
    );
    assert!(out.contains("SliceThickness (0018,0050) is 5 mm"), "{out}");
    let o = dir.path().join("ball.vtp");
    let rp = dir.path().join("r.json");
    let run = medsurf(&[
        "run",
        s,
        "-o",
        o.to_str().unwrap(),
        "--preset",
        "raw",
        "--report",
        rp.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    // One warning line (the deviation), two notes.
    assert_eq!(err.matches("warning:").count(), 1, "{err}");
    assert_eq!(err.matches("note:").count(), 2, "{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rp).unwrap()).unwrap();
    let dev = r["input_details"]["slice_position_max_deviation_mm"]
        .as_f64()
        .unwrap();
    assert!(dev > 0.005 && dev < 0.1, "{dev}");
    assert_eq!(r["grid"]["slice_axis"], "uniform");
}

#[test]
fn cli_gaps_volumes_resampling_and_what_needs_a_uniform_axis() {
    // A missing slice: run refuses naming --allow-gaps, accepts with it.
    let ph = phantom::load("sphere-aniso").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    let series = dir.path().join("gap");
    write(
        &series,
        &as_f32(&lm),
        SlicePositionQuirks {
            skip: vec![9],
            ..Default::default()
        },
    );
    let s = series.to_str().unwrap();
    let o = dir.path().join("m.vtp");
    let o = o.to_str().unwrap();
    let refused = medsurf(&["run", s, "-o", o, "--preset", "raw"]);
    let e = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{e}");
    assert!(
        e.contains("gap of 6.0000 mm") && e.contains("--allow-gaps"),
        "{e}"
    );
    let info = medsurf(&["info", s]);
    assert_eq!(info.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&info.stdout).contains("refused: "));
    let ok = medsurf(&["run", s, "-o", o, "--preset", "raw", "--allow-gaps"]);
    let e = String::from_utf8_lossy(&ok.stderr);
    assert!(ok.status.success(), "{e}");
    assert!(e.contains("accepted (--allow-gaps)"), "{e}");
    // The default preset smooths with staircase-aware bounds (3 mm slices): it says which.
    let ok = medsurf(&["run", s, "-o", o, "--allow-gaps"]);
    let e = String::from_utf8_lossy(&ok.stderr);
    assert!(ok.status.success(), "{e}");
    assert!(
        e.contains("staircase-aware smoothing on unevenly spaced slices"),
        "{e}"
    );
    // Tubes need a uniform axis: refused naming --resample-slices, fine after it.
    let tubes = medsurf(&["run", s, "-o", o, "--allow-gaps", "--remesh", "tubes"]);
    let e = String::from_utf8_lossy(&tubes.stderr);
    assert_eq!(tubes.status.code(), Some(2), "{e}");
    assert!(e.contains("--resample-slices"), "{e}");
    let rp = dir.path().join("r.json");
    let res = medsurf(&[
        "run",
        s,
        "-o",
        o,
        "--preset",
        "raw",
        "--allow-gaps",
        "--resample-slices",
        "1.5",
        "--report",
        rp.to_str().unwrap(),
    ]);
    let e = String::from_utf8_lossy(&res.stderr);
    assert!(res.status.success(), "{e}");
    assert!(
        e.contains("slice axis resampled (--resample-slices 1.5)"),
        "{e}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&rp).unwrap()).unwrap();
    assert_eq!(r["grid"]["slice_axis"], "uniform");
    assert_eq!(r["grid"]["dims"][2], 37); // 54 mm at 1.5 mm
    assert_eq!(r["config"]["resample_slices_mm"], 1.5);
    let t = &r["surfaces"][0]["truth"];
    assert!(t.is_null(), "a DICOM input has no phantom truth");
    // Resampling is for DICOM series: asked for on NIfTI it is an error.
    let nii = dir.path().join("b.nii.gz");
    medsurf::io::nifti::write_labels(&nii, &lm.volume).unwrap();
    let n = medsurf(&[
        "run",
        nii.to_str().unwrap(),
        "-o",
        o,
        "--resample-slices",
        "1",
    ]);
    assert_eq!(n.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&n.stderr).contains("not a DICOM series"));
}

#[test]
fn info_lists_series_volumes_and_what_was_left_out() {
    let ph = phantom::load("sphere-aniso").unwrap();
    let lm = ph.voxelise();
    let dir = tempfile::tempdir().unwrap();
    let uid = "1.2.826.0.1.3680043.10.18.5";
    for echo in [1, 2] {
        let o = SeriesWriteOptions {
            series_uid: Some(uid.into()),
            echo_number: Some(echo),
            file_prefix: format!("E{echo}_"),
            ..Default::default()
        };
        dicom::write_series(dir.path(), &as_f32(&lm), &o).unwrap();
    }
    let o = SeriesWriteOptions {
        series_uid: Some(uid.into()),
        ..Default::default()
    };
    write_localizer(dir.path(), DVec3::ZERO, 16, 10.0, &o).unwrap();
    let s = dir.path().to_str().unwrap();
    let info = medsurf(&["info", s]);
    let out = String::from_utf8_lossy(&info.stdout);
    assert!(info.status.success(), "{out}");
    assert!(out.contains("volume 1 (EchoNumbers 1): 19 slices"), "{out}");
    assert!(out.contains("volume 2 (EchoNumbers 2): 19 slices"), "{out}");
    assert!(out.contains("left out 3 files: localizer"), "{out}");
    assert!(out.contains("pick one volume"), "{out}");
    let one = medsurf(&["info", s, "--volume", "2", "--json"]);
    assert!(one.status.success());
    let j: serde_json::Value = serde_json::from_slice(&one.stdout).unwrap();
    assert_eq!(j["details"]["volume"], 2);
    assert_eq!(j["details"]["volume_key"], "EchoNumbers 2");
    assert_eq!(
        j["dicom"]["series"][0]["volumes"].as_array().unwrap().len(),
        2
    );
    assert_eq!(j["grid"]["dims"][2], 19);
    let run = medsurf(&[
        "run",
        s,
        "-o",
        dir.path().join("e2.vtp").to_str().unwrap(),
        "--preset",
        "raw",
        "--volume",
        "2",
    ]);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}
