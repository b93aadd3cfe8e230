//! The shared multi-label route end to end (`medsurf run` with `multilabel = shared`):
//! extraction, smoothing and decimation move every shared vertex once for all its labels,
//! so after each stage every label is still closed and 2-manifold, touching labels still
//! share their interface exactly (no gap, no overlap), volumes are restored per label,
//! and distances to labels that do not touch are kept.

use medsurf::extract::multilabel::{separating_surface, MultilabelMethod, MultilabelOptions};
use medsurf::io::vtk::read_mesh;
use medsurf::mesh::{Attribute, Mesh};
use medsurf::metrics::{enclosed_volume, min_distance_between, topology};
use medsurf::pipeline::{self, MultiLabel, RunOptions};
use std::collections::BTreeMap;
use std::path::Path;

fn i32s<'a>(m: &'a Mesh, name: &str) -> &'a [i32] {
    m.cell_attribute(name)
        .and_then(Attribute::as_i32)
        .unwrap_or_else(|| panic!("no I32 cell array {name}"))
}

/// Faces of `m` whose neighbour is `other`, as sorted triples of position bits.
fn interface_faces(m: &Mesh, other: i32) -> Vec<[[u32; 3]; 3]> {
    let nb = i32s(m, "neighbour_label");
    let mut v: Vec<[[u32; 3]; 3]> = m
        .triangles
        .iter()
        .zip(nb)
        .filter(|(_, &n)| n == other)
        .map(|(t, _)| {
            let mut c = t.map(|i| {
                let p = m.positions[i as usize];
                [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()]
            });
            c.sort();
            c
        })
        .collect();
    v.sort();
    v
}

/// Runs `source` to a `.vtm` and returns the report and the label meshes read back.
fn run(source: &str, opts: &RunOptions, dir: &Path) -> (pipeline::Report, BTreeMap<u16, Mesh>) {
    let out = dir.join("case.vtm");
    let report = pipeline::run(source, Some(&out), None, opts).unwrap();
    let meshes = report
        .surfaces
        .iter()
        .map(|s| {
            let f = s.file.as_ref().expect("block file");
            (s.label, read_mesh(Path::new(f)).unwrap())
        })
        .collect();
    (report, meshes)
}

fn check_shared(report: &pipeline::Report, meshes: &BTreeMap<u16, Mesh>) {
    for (l, m) in meshes {
        let t = topology(m);
        assert!(t.closed() && t.manifold(), "label {l}: {t:?}");
    }
    let labels: Vec<u16> = meshes.keys().copied().collect();
    let mut shared_pairs = 0;
    for (i, &a) in labels.iter().enumerate() {
        for &b in &labels[i + 1..] {
            let fa = interface_faces(&meshes[&a], b as i32);
            let fb = interface_faces(&meshes[&b], a as i32);
            assert_eq!(fa.len(), fb.len(), "interface {a}|{b}: face counts differ");
            assert!(fa == fb, "interface {a}|{b}: faces differ");
            if !fa.is_empty() {
                shared_pairs += 1;
            }
        }
    }
    assert!(shared_pairs > 0, "no shared interface at all");
    for s in &report.surfaces {
        assert!(
            s.closed && s.manifold,
            "report says label {} not closed/manifold",
            s.label
        );
    }
}

fn shared_opts() -> RunOptions {
    let mut o = pipeline::load_preset("surgical-planning").unwrap();
    o.multilabel = MultiLabel::Shared;
    o
}

#[test]
fn three_boxes_smoothed_share_their_interfaces_and_keep_volumes() {
    let dir = tempfile::tempdir().unwrap();
    let (report, meshes) = run("phantom:three-labels", &shared_opts(), dir.path());
    check_shared(&report, &meshes);
    for s in &report.surfaces {
        // Volume correction restores each label's voxel volume, all labels at once; the
        // coarsening that follows (`shared_max_error_mm`) keeps it within issue 16's
        // 0.5 % (measured: −0.06 % on label 1).
        let sm = s.smoothing.as_ref().expect("smoothing ran");
        let smoothed = (sm.volume_after - s.voxel_volume_mm3) / s.voxel_volume_mm3;
        assert!(
            smoothed.abs() < 1e-4,
            "label {}: smoothed volume off by {smoothed}",
            s.label
        );
        let rel = (s.volume_mm3 - s.voxel_volume_mm3) / s.voxel_volume_mm3;
        assert!(rel.abs() < 5e-3, "label {}: volume off by {rel}", s.label);
        assert!(sm.max_displacement_mm > 0.1, "nothing moved");
        // The boxes are 10–16 mm; their truth is sharp-edged, the mean error stays small.
        let t = s.truth.as_ref().unwrap();
        assert!(
            t.mesh_to_truth_mm.mean < 0.1,
            "label {}: mean {}",
            s.label,
            t.mesh_to_truth_mm.mean
        );
    }
    // `auto` picks the shared route for these touching labels.
    let auto = pipeline::load_preset("surgical-planning").unwrap();
    let dir2 = tempfile::tempdir().unwrap();
    let (_, m2) = run("phantom:three-labels", &auto, dir2.path());
    assert_eq!(m2[&1].num_faces(), meshes[&1].num_faces());
}

#[test]
fn decimated_shared_surfaces_stay_closed_manifold_and_shared() {
    let dir = tempfile::tempdir().unwrap();
    let mut o = shared_opts();
    o.decimate = Some(0.8);
    let (report, meshes) = run("phantom:three-labels", &o, dir.path());
    check_shared(&report, &meshes);
    for s in &report.surfaces {
        let Some(medsurf::decimate::DecimationStats::Qem(d)) = s.decimation.as_ref() else {
            panic!("label {}: no QEM decimation stats", s.label)
        };
        assert!(
            (d.faces_after as f64) < 0.35 * d.faces_before as f64,
            "label {}: {} -> {} faces",
            s.label,
            d.faces_before,
            d.faces_after
        );
        let rel = (s.volume_mm3 - s.voxel_volume_mm3) / s.voxel_volume_mm3;
        assert!(
            rel.abs() < 0.01,
            "label {}: volume off by {rel} after decimation",
            s.label
        );
    }
}

/// The raw shared route writes the separating surface unchanged (its volume and size
/// are the extractor's, checked in `tests/multilabel.rs`), with the construction chosen
/// by `shared_surface` (the hybrid by default).
#[test]
fn raw_shared_extraction_is_the_separating_surface() {
    let map = medsurf::phantom::load("three-labels").unwrap().voxelise();
    assert_eq!(
        RunOptions::default().shared_surface,
        MultilabelMethod::Hybrid
    );
    for method in [MultilabelMethod::Hybrid, MultilabelMethod::DualCells] {
        let dir = tempfile::tempdir().unwrap();
        let mut o = pipeline::load_preset("raw").unwrap();
        o.multilabel = MultiLabel::Shared;
        o.shared_surface = method;
        let (report, meshes) = run("phantom:three-labels", &o, dir.path());
        check_shared(&report, &meshes);
        let shared = separating_surface(&map, &[], &MultilabelOptions { method });
        for (s, m) in report.surfaces.iter().zip(meshes.values()) {
            let (want, _) = shared.label_mesh(s.label);
            assert_eq!(
                m.num_faces(),
                want.num_faces(),
                "{method:?} label {}",
                s.label
            );
            let (v, w) = (enclosed_volume(m), enclosed_volume(&want));
            assert!(
                ((v - w) / w).abs() < 1e-6,
                "{method:?} label {}: {v} vs {w}",
                s.label
            );
        }
    }
}

/// two-spheres through the shared route with `opts`: every label's closest approach to
/// the other kept (the guard's statistics) and the final surfaces at least 1.4 mm apart.
fn two_spheres_keep_their_distance(opts: &RunOptions) -> pipeline::Report {
    let dir = tempfile::tempdir().unwrap();
    let (report, meshes) = run("phantom:two-spheres", opts, dir.path());
    for s in &report.surfaces {
        let sm = s.smoothing.as_ref().unwrap();
        let (b, a) = (
            sm.min_distance_before.unwrap(),
            sm.min_distance_after.unwrap(),
        );
        assert!(a >= b - 1e-4, "label {}: min distance {b} -> {a}", s.label);
    }
    let gap = min_distance_between(&meshes[&1], &meshes[&2]);
    assert!(gap >= 1.4, "gap {gap}");
    report
}

#[test]
fn distance_to_labels_that_do_not_touch_is_kept() {
    // two-spheres: 2.0 mm apart, so nothing is shared; the shared route must still guard
    // their distance (it is measured between labels that do not touch).
    two_spheres_keep_their_distance(&shared_opts());
}

/// The guard lets a vertex come as close as its 2-ring was (`distance_rings`, default 2):
/// the shared route's label-only staircase starts 1.0 mm from the other sphere where the
/// truth is 2.0 mm, and with the strict per-vertex rule (0 rings) the inner corners of
/// the steps could not move in while the outer ones retreated, leaving the facing sides
/// 0.49–0.51 mm inside the truth. Measured with 2 rings: 0.252 / 0.200 mm, the figures of
/// a run without any guard; the distances are still kept.
#[test]
fn the_guard_does_not_pull_the_facing_sides_back() {
    let worst = |o: &RunOptions| {
        let report = two_spheres_keep_their_distance(o);
        for s in &report.surfaces {
            let g = s.smoothing.as_ref().unwrap().guard.unwrap();
            assert_eq!(g.unresolved, 0, "label {}", s.label);
        }
        report
            .surfaces
            .iter()
            .map(|s| s.truth.as_ref().unwrap().hausdorff_mm)
            .fold(0.0, f64::max)
    };
    let o = shared_opts();
    assert_eq!(o.distance_rings, 2);
    let h = worst(&o);
    assert!(h <= 0.30, "Hausdorff {h} mm with 2 rings");
    let strict = worst(&RunOptions {
        distance_rings: 0,
        ..o
    });
    assert!(
        strict > 0.40,
        "Hausdorff {strict} mm with the per-vertex rule"
    );
}

/// What a run told its [`pipeline::Progress`], in order.
#[derive(Default)]
struct Recorder(std::sync::Mutex<Vec<String>>);

impl pipeline::Progress for Recorder {
    fn stage_finished(&self, stage: &str) {
        self.0.lock().unwrap().push(format!("finished {stage}"));
    }
    fn stage_started(&self, stage: &str, steps: usize, unit: &str) {
        self.0
            .lock()
            .unwrap()
            .push(format!("started {stage} {steps} {unit}"));
    }
    fn stage_step(&self, stage: &str, _done: usize) {
        self.0.lock().unwrap().push(format!("step {stage}"));
    }
    fn stage_phase(&self, stage: &str, phase: &str) {
        self.0
            .lock()
            .unwrap()
            .push(format!("phase {stage} {phase}"));
    }
}

/// Runs `opts` on the three-labels phantom with a [`Recorder`]; its events and the report.
fn progress_run(opts: &RunOptions) -> (Vec<String>, pipeline::Report) {
    let rec = std::sync::Arc::new(Recorder::default());
    let report = pipeline::run_with(
        "phantom:three-labels",
        None,
        None,
        opts,
        pipeline::Timings::with_progress(rec.clone()),
    )
    .expect("run");
    let v = rec.0.lock().unwrap().clone();
    (v, report)
}

/// [`progress_run`]'s events.
fn progress_events(opts: &RunOptions) -> Vec<String> {
    progress_run(opts).0
}

/// Every stage that announced `N` steps reports exactly `N` before it finishes; each
/// timed stage finishes once per time it was timed, in the report's order.
fn check_steps(events: &[String]) {
    let mut open: Option<(String, usize, usize)> = None;
    for e in events {
        let w: Vec<&str> = e.split(' ').collect();
        match w[0] {
            "started" => {
                if let Some((s, n, k)) = open.take() {
                    assert!(
                        n == 0 || k == n,
                        "{s}: {k} of {n} steps before the next stage"
                    );
                }
                open = Some((w[1].to_string(), w[2].parse().unwrap(), 0));
            }
            "step" => {
                let (s, n, k) = open.as_mut().expect("a step inside a started stage");
                assert_eq!(w[1], s, "step of another stage");
                *k += 1;
                assert!(*k <= *n, "{s}: more steps than announced");
            }
            "phase" => {
                let (s, _, _) = open.as_ref().expect("a phase inside a started stage");
                assert_eq!(w[1], s, "phase of another stage");
            }
            _ => {}
        }
    }
    if let Some((s, n, k)) = open {
        assert!(n == 0 || k == n, "{s}: {k} of {n} steps at the end");
    }
}

#[test]
fn progress_reports_stages_steps_and_phases() {
    // Shared route, default preset: smoothing reports its phases in order, decimation
    // its patches, the measurement one step per surface.
    let opts = pipeline::load_preset(pipeline::DEFAULT_PRESET).unwrap();
    let (ev, report) = progress_run(&opts);
    check_steps(&ev);
    // The report times every phase the progress was told of, within its stage's time.
    for (stage, want) in [
        (
            "smooth",
            &[
                "setup",
                "guard",
                "smooth",
                "volume",
                "voxel repair",
                "verify",
            ][..],
        ),
        ("decimate", &["protect", "collapse"][..]),
    ] {
        let ph = report.phase_timings_s[stage].as_object().expect(stage);
        let mut keys: Vec<&str> = ph.keys().map(|k| k.as_str()).collect();
        let mut want = want.to_vec();
        keys.sort_unstable();
        want.sort_unstable();
        assert_eq!(keys, want, "{stage}: {ph:?}");
        let sum: f64 = ph.values().map(|v| v.as_f64().unwrap()).sum();
        assert!(ph.values().all(|v| v.as_f64().unwrap() >= 0.0), "{ph:?}");
        let total = report.timings_s[stage].as_f64().unwrap();
        assert!(
            sum <= total + 1e-9,
            "{stage}: phases {sum} s > stage {total} s"
        );
    }
    let phases: Vec<&str> = ev
        .iter()
        .filter_map(|e| e.strip_prefix("phase smooth "))
        .collect();
    assert_eq!(
        phases,
        [
            "setup",
            "guard",
            "smooth",
            "volume",
            "voxel repair",
            "verify"
        ],
        "{ev:?}"
    );
    assert!(
        ev.iter().any(|e| e.starts_with("started decimate ")
            && e.ends_with(" patches")
            && !e.starts_with("started decimate 0 ")),
        "{ev:?}"
    );
    assert!(
        ev.contains(&"started measure 3 surfaces".to_string()),
        "{ev:?}"
    );
    for stage in ["load", "extract", "smooth", "decimate", "measure"] {
        assert!(ev.contains(&format!("finished {stage}")), "{stage}: {ev:?}");
    }
    // Separate route: smoothing and decimation count labels.
    let mut sep = opts.clone();
    sep.multilabel = MultiLabel::Separate;
    sep.decimate = Some(0.5);
    let ev = progress_events(&sep);
    check_steps(&ev);
    assert!(
        ev.contains(&"started smooth 3 labels".to_string()),
        "{ev:?}"
    );
    assert!(
        ev.contains(&"started decimate 3 labels".to_string()),
        "{ev:?}"
    );
}
