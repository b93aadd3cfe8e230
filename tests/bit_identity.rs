//! Bit identity of the pipeline's outputs across restructurings (issue 19: the pipeline
//! split into stages, options validated in one place, each concept written once —
//! behaviour unchanged).
//!
//! Each case runs a phantom through a preset (every phantom through the default preset,
//! `surgical-planning`, plus other presets, routes and formats) with
//! [`medsurf::pipeline::run`], then fingerprints
//! - the model files, byte for byte (for `.vtm`: the index and every block file), and
//! - the report JSON with what legitimately differs between runs taken out (`timings_s`,
//!   `phase_timings_s`, the temporary output paths),
//!
//! and compares them with [`EXPECTED`]: first recorded on the commit before the
//! restructuring (`1b6bc0f`; blobs-512 on the same code, its run finished later), then
//! re-recorded where a merged issue changed the output on purpose (see [`EXPECTED`]). A fingerprint is
//! FNV-1a 64 over the bytes: not a cryptographic hash, but any accidental change of one
//! byte changes it.
//!
//! To re-record (only when a change of output is intended, and said so in the commit):
//! `MEDSURF_RECORD_HASHES=1 cargo test --test bit_identity -- --nocapture --test-threads 1`
//! prints the table.

use medsurf::pipeline::{self, RunOptions};
use std::hash::Hasher;
use std::path::{Path, PathBuf};

/// (case, model fingerprint, report fingerprint): models recorded on `1b6bc0f`, reports
/// re-recorded with issue 18 (the report gained `slice_axis` and `warnings`); the two
/// shared-route decimation cases re-recorded with issue 22 (no collapse joins two rim
/// vertices by a new edge, 53e6386), the two remesh reports with issue 20 (truth means);
/// then every case (blobs-256 and blobs-512 too, in release) with issues 16/17: the default preset smooths under the
/// voxel-consistency constraint with the cell-grid distance guard (every smoothed model
/// changes), and every report gains the constraint's statistics and the real
/// `bounded_vertices` of the shared route (the raw cases' models are unchanged); then
/// every case with issue 16's coarsening: every report gains
/// `shared_max_error_mm` and the voxel counters of the decimation (`rejected_voxel`,
/// `balance.undone_voxel`) and the shared route's per-label decimation statistics in
/// full; the models change where the default preset's shared surface is coarsened
/// (three-labels, three-labels-vtm-interfaces) and where a decimation follows the
/// voxel-consistent smoothing (its collapses now keep every voxel centre on its side:
/// sphere-qem-regions, three-labels-shared-target-faces, two-spheres-preview-stl,
/// two-spheres-separate-decimate, and blobs-256 / blobs-512, re-recorded in release).
/// Then every report again when serde_json's exact float parsing (`float_roundtrip`) came
/// in: the fingerprint is taken of the report parsed and written again, and the old
/// parser was one ulp off on some values (models unchanged).
/// Then every case with issue 17's shape-bias removal (`smooth::shape_bias`): every report
/// gains `shape_bias` in its config and smoothing statistics; the models change where the
/// default preset's windowed sinc smooths a single surface on an isotropic grid (islands,
/// sphere, sphere-oblique, sphere-r40, torus, two-spheres, vessel-cross, vessel-tree,
/// vessel-y); the shared route, the thick-slice grids and the other smoothers are
/// unchanged (blobs-256 / blobs-512 re-run in release: models unchanged).
/// Then the shared route's label volumes summed by parallel chunks (`smooth::shared::
/// label_volumes`), which rounds the sums differently: the reports of
/// three-labels-dual-cells-ras and blobs-256, and blobs-512's model (2 of 724 061 vertices
/// one f32 ulp apart, 3.8e-6 mm).
/// Then the distance guard's allowed distance taken from each vertex's 2-ring
/// (`smooth::guard`, "Neighbourhood"; option `distance_rings`): every report gains
/// `distance_rings` in its config; the models change where the guard is active between
/// labels that do not touch (two-spheres, two-spheres-separate-decimate, blobs-256 and
/// blobs-512, re-run in release).
/// Then the shared route's decimation protecting the vertices the smoothing guard left
/// within the margin (its final distances, its rule) instead of measuring them again
/// under a rule of its own: blobs-256 and blobs-512 (labels a sulcus apart) change,
/// every other case is unchanged (re-run in release).
/// Then `FaceGrid::nearest` breaking ties between equally near faces by the smallest face
/// index instead of by cell scan order (its answer no longer depends on the cell size):
/// blobs-256, blobs-512 change (every case re-run in release), the others are unchanged.
/// Then every report when the run options gained `qem_driver` (issue 22's pass driver,
/// `heap` by default): every model unchanged (every case re-run in release).
const EXPECTED: &[(&str, u64, u64)] = &[
    ("islands", 0xe9ed4797505b3b7a, 0xd8693ef281d0ca93),
    ("sphere", 0x59567c4369296883, 0xe9231e7ea2a92208),
    ("sphere-aniso", 0x2dfd24df68127983, 0xa72e5b4d8457e6ce),
    ("sphere-oblique", 0x03dfc0451f8f0657, 0xdd69bd163ecf68c3),
    ("sphere-r40", 0x5bc1e8bfda69c0b3, 0x3881e074a98be9cc),
    ("sphere-r40-aniso", 0x52dcadfe1b6bf630, 0x727bff4654196caa),
    ("sphere-r40-oblique", 0x44e6653baabffe55, 0xf8ec9a335301afbd),
    ("three-labels", 0x7e16a16de87e2fc6, 0x90b82e18fb280728),
    ("torus", 0x2cbdc5115508b93c, 0x526a3425e759e2d4),
    ("two-spheres", 0x26fb4a0c50ecb2ae, 0xf174186f22437f3a),
    ("vessel-cross", 0x0a1b1d51e34a14e1, 0x385fc7ded8f9a329),
    ("vessel-tree", 0xa468b1610aa06b62, 0xa85cb17c76c37820),
    ("vessel-y", 0x5532892b6ff940b5, 0x76065261a063f212),
    (
        "islands-keep-largest-26",
        0x7ab6c611cb52ca96,
        0x629e07b3fed45a7c,
    ),
    (
        "sphere-aniso-hc-uncompressed",
        0x00c26ea9677073ba,
        0xca8d8fac89d45af1,
    ),
    ("sphere-iso", 0x3bcbcd62f08c3ff8, 0x077088cc1bf51dcc),
    ("sphere-pmc", 0xd9fc22457cecae69, 0x1bc4c19125919c34),
    ("sphere-qem-regions", 0x03f28dbdd6a73b6b, 0x0cd8d7ed7ec07a49),
    ("sphere-schroeder", 0x2bb2c4b75e20bcdb, 0xdfad315bfff272cd),
    (
        "three-labels-dual-cells-ras",
        0x107fdf75114734a3,
        0x1b2b6389155ab78f,
    ),
    (
        "three-labels-raw-vtk",
        0x407438b49c0b0c71,
        0xf571d02c6b56000d,
    ),
    (
        "three-labels-shared-target-faces",
        0x73b8fa97cc50688e,
        0xcae43cafad14ae12,
    ),
    (
        "three-labels-threshold",
        0x0f476c78c6dd2c8d,
        0x8621e2be95d913d6,
    ),
    (
        "three-labels-vtm-interfaces",
        0x3ca74f9456df5970,
        0x08e452fdb97d7eed,
    ),
    (
        "torus-cuberille-laplace",
        0xc994649900cc1a30,
        0x771f74367b31a334,
    ),
    (
        "two-spheres-preview-stl",
        0x6a4966c677673690,
        0x72e4898062259cbf,
    ),
    (
        "two-spheres-separate-decimate",
        0x7bfb149379d7ebf3,
        0x1e61ec545c407ea0,
    ),
    ("vessel-tree-remesh", 0xdb55579127b369bf, 0x507d43b6845590a5),
    (
        "vessel-y-remesh-vtm",
        0x21400f271242b817,
        0xff505bc7b960b7ff,
    ),
    ("blobs-256", 0x263b26c0ac0e13a1, 0xdc56549f7135185a),
    ("blobs-512", 0xfd5ae12caab5aaa2, 0x8ec1a60054a8eef0),
];

/// A run: input (`phantom:NAME` or `phantom:FILE.toml`), preset, output extension and the
/// options changed after the preset.
struct Case {
    name: &'static str,
    input: &'static str,
    preset: &'static str,
    ext: &'static str,
    tweak: fn(&mut RunOptions),
}

fn keep(_: &mut RunOptions) {}

const CASES: &[Case] = &[
    // Every phantom through the default preset, to .vtp.
    Case {
        name: "sphere",
        input: "phantom:sphere",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "sphere-aniso",
        input: "phantom:sphere-aniso",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "sphere-oblique",
        input: "phantom:sphere-oblique",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "sphere-r40",
        input: "phantom:phantoms/sphere-r40.toml",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "sphere-r40-aniso",
        input: "phantom:phantoms/sphere-r40-aniso.toml",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "sphere-r40-oblique",
        input: "phantom:phantoms/sphere-r40-oblique.toml",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "torus",
        input: "phantom:torus",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "two-spheres",
        input: "phantom:two-spheres",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "three-labels",
        input: "phantom:three-labels",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "islands",
        input: "phantom:islands",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "vessel-tree",
        input: "phantom:vessel-tree",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "vessel-y",
        input: "phantom:vessel-y",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "vessel-cross",
        input: "phantom:vessel-cross",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "blobs-256",
        input: "phantom:blobs-256",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    Case {
        name: "blobs-512",
        input: "phantom:blobs-512",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtp",
        tweak: keep,
    },
    // Other presets, routes and formats.
    Case {
        name: "three-labels-raw-vtk",
        input: "phantom:three-labels",
        preset: "raw",
        ext: "vtk",
        tweak: keep,
    },
    Case {
        name: "two-spheres-preview-stl",
        input: "phantom:two-spheres",
        preset: "preview",
        ext: "stl",
        tweak: keep,
    },
    Case {
        name: "three-labels-vtm-interfaces",
        input: "phantom:three-labels",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtm",
        tweak: |o| o.interfaces = true,
    },
    Case {
        name: "three-labels-shared-target-faces",
        input: "phantom:three-labels",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtm",
        tweak: |o| o.target_faces = Some(400),
    },
    Case {
        name: "three-labels-dual-cells-ras",
        input: "phantom:three-labels",
        preset: "preview",
        ext: "vtp",
        tweak: |o| {
            o.multilabel = pipeline::MultiLabel::Shared;
            o.shared_surface = medsurf::extract::multilabel::MultilabelMethod::DualCells;
            o.space = medsurf::io::Space::Ras;
        },
    },
    Case {
        name: "two-spheres-separate-decimate",
        input: "phantom:two-spheres",
        preset: pipeline::DEFAULT_PRESET,
        ext: "vtm",
        tweak: |o| {
            o.multilabel = pipeline::MultiLabel::Separate;
            o.decimate = Some(0.8);
            o.max_error_mm = Some(0.3);
        },
    },
    Case {
        name: "sphere-schroeder",
        input: "phantom:sphere",
        preset: "preview",
        ext: "vtp",
        tweak: |o| o.decimator = pipeline::Decimator::Schroeder,
    },
    Case {
        name: "sphere-qem-regions",
        input: "phantom:phantoms/sphere-r40.toml",
        preset: "preview",
        ext: "vtp",
        tweak: |o| {
            o.qem_region_faces = Some(4096);
            o.qem_balance = Some(false);
        },
    },
    Case {
        name: "sphere-pmc",
        input: "phantom:sphere",
        preset: "raw",
        ext: "vtp",
        tweak: |o| o.method = pipeline::Method::Pmc,
    },
    Case {
        name: "torus-cuberille-laplace",
        input: "phantom:torus",
        preset: "raw",
        ext: "vtp",
        tweak: |o| {
            o.method = pipeline::Method::Cuberille;
            o.smooth = pipeline::SmoothChoice::Laplace;
        },
    },
    Case {
        name: "sphere-aniso-hc-uncompressed",
        input: "phantom:sphere-aniso",
        preset: "raw",
        ext: "vtp",
        tweak: |o| {
            o.smooth = pipeline::SmoothChoice::Hc;
            o.staircase_aware = Some(true);
            o.compress = false;
        },
    },
    Case {
        name: "sphere-iso",
        input: "phantom:sphere",
        preset: "raw",
        ext: "vtp",
        tweak: |o| o.iso = Some(0.5),
    },
    Case {
        name: "three-labels-threshold",
        input: "phantom:three-labels",
        preset: "vessels",
        ext: "vtp",
        tweak: |o| o.threshold = Some(pipeline::Threshold { lo: 2.0, hi: None }),
    },
    Case {
        name: "islands-keep-largest-26",
        input: "phantom:islands",
        preset: "raw",
        ext: "vtm",
        tweak: |o| {
            o.keep = medsurf::components::KeepRule::Largest;
            o.connectivity = medsurf::components::Connectivity::TwentySix;
            o.labels = pipeline::LabelSelection::List(vec![1]);
        },
    },
    Case {
        name: "vessel-tree-remesh",
        input: "phantom:vessel-tree",
        preset: "vessels",
        ext: "vtp",
        tweak: |o| o.remesh = pipeline::Remesh::Tubes,
    },
    Case {
        name: "vessel-y-remesh-vtm",
        input: "phantom:vessel-y",
        preset: "vessels",
        ext: "vtm",
        tweak: |o| {
            o.remesh = pipeline::Remesh::Tubes;
            o.remesh_edge_mm = Some(1.5);
        },
    },
];

/// FNV-1a 64 of `bytes`.
fn fingerprint(bytes: &[u8]) -> u64 {
    let mut h = fnv::FnvHasher::default();
    h.write(bytes);
    h.finish()
}

/// The model files of an output, the `.vtm` index first and then its blocks by name.
fn model_files(out: &Path) -> Vec<PathBuf> {
    let mut files = vec![out.to_path_buf()];
    if out.extension().is_some_and(|e| e == "vtm") {
        let dir = out.with_extension("");
        let mut blocks: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        blocks.sort();
        files.extend(blocks);
    }
    files
}

/// The report with what differs between identical runs taken out.
fn normalised_report(path: &Path) -> Vec<u8> {
    let text = std::fs::read_to_string(path).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    let o = v.as_object_mut().unwrap();
    o.remove("timings_s");
    o.remove("phase_timings_s");
    o.remove("output");
    for s in o["surfaces"].as_array_mut().unwrap() {
        let s = s.as_object_mut().unwrap();
        s.remove("file");
    }
    serde_json::to_vec(&v).unwrap()
}

/// Runs case `name`, returns (model fingerprint, report fingerprint).
fn run_case(name: &str) -> (u64, u64) {
    let c = CASES
        .iter()
        .find(|c| c.name == name)
        .unwrap_or_else(|| panic!("no case {name}"));
    let mut opts = pipeline::load_preset(c.preset).unwrap();
    (c.tweak)(&mut opts);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join(format!("{}.{}", c.name, c.ext));
    let report = dir.path().join("report.json");
    let t = std::time::Instant::now();
    pipeline::run(c.input, Some(&out), Some(&report), &opts)
        .unwrap_or_else(|e| panic!("{name}: {e}"));
    let mut model = Vec::new();
    for f in model_files(&out) {
        let name = f.file_name().unwrap().to_string_lossy().into_owned();
        model.extend_from_slice(name.as_bytes());
        model.extend_from_slice(&std::fs::read(&f).unwrap());
    }
    let got = (
        fingerprint(&model),
        fingerprint(&normalised_report(&report)),
    );
    if std::env::var_os("MEDSURF_RECORD_HASHES").is_some() {
        println!(
            "    (\"{name}\", {:#018x}, {:#018x}), // {:.1} s",
            got.0,
            got.1,
            t.elapsed().as_secs_f64()
        );
    }
    got
}

fn check(name: &str) {
    let got = run_case(name);
    if std::env::var_os("MEDSURF_RECORD_HASHES").is_some() {
        return;
    }
    let want = EXPECTED
        .iter()
        .find(|e| e.0 == name)
        .map(|e| (e.1, e.2))
        .unwrap_or_else(|| panic!("{name}: no recorded fingerprint"));
    assert_eq!(
        got.0, want.0,
        "{name}: the model files differ from the recorded ones ({:#018x} vs {:#018x})",
        got.0, want.0
    );
    assert_eq!(
        got.1, want.1,
        "{name}: the report differs from the recorded one ({:#018x} vs {:#018x})",
        got.1, want.1
    );
}

macro_rules! cases {
    ($($f:ident => $name:literal),* $(,)?) => {
        $(
            #[test]
            fn $f() {
                check($name);
            }
        )*
    };
}

cases! {
    default_sphere => "sphere",
    default_sphere_aniso => "sphere-aniso",
    default_sphere_oblique => "sphere-oblique",
    default_sphere_r40 => "sphere-r40",
    default_sphere_r40_aniso => "sphere-r40-aniso",
    default_sphere_r40_oblique => "sphere-r40-oblique",
    default_torus => "torus",
    default_two_spheres => "two-spheres",
    default_three_labels => "three-labels",
    default_islands => "islands",
    default_vessel_tree => "vessel-tree",
    default_vessel_y => "vessel-y",
    default_vessel_cross => "vessel-cross",
    three_labels_raw_vtk => "three-labels-raw-vtk",
    two_spheres_preview_stl => "two-spheres-preview-stl",
    three_labels_vtm_interfaces => "three-labels-vtm-interfaces",
    three_labels_shared_target_faces => "three-labels-shared-target-faces",
    three_labels_dual_cells_ras => "three-labels-dual-cells-ras",
    two_spheres_separate_decimate => "two-spheres-separate-decimate",
    sphere_schroeder => "sphere-schroeder",
    sphere_qem_regions => "sphere-qem-regions",
    sphere_pmc => "sphere-pmc",
    torus_cuberille_laplace => "torus-cuberille-laplace",
    sphere_aniso_hc_uncompressed => "sphere-aniso-hc-uncompressed",
    sphere_iso => "sphere-iso",
    three_labels_threshold => "three-labels-threshold",
    islands_keep_largest_26 => "islands-keep-largest-26",
    vessel_tree_remesh => "vessel-tree-remesh",
    vessel_y_remesh_vtm => "vessel-y-remesh-vtm",
}

/// The 256³ benchmark phantom (four touching labels, the shared route) through the
/// default preset: 111 s in release on the 2-core machine (recorded with issues 16/17),
/// so not in the default run (`cargo test --release --test bit_identity -- --ignored`).
#[test]
#[ignore = "slow: 130-156 s in release (blobs-256 through the default preset); run with --release --ignored"]
fn default_blobs_256() {
    check("blobs-256");
}

/// The 512³ benchmark phantom through the default preset: 151 s in release on the 2-core
/// machine (recorded with issues 16/17; 3 258 s in the test profile before them), so not
/// in the default run.
#[test]
#[ignore = "slow: 184-385 s in release (blobs-512 through the default preset; the longer on a loaded box); run with --release --ignored"]
fn default_blobs_512() {
    check("blobs-512");
}

/// Every case has a test and a recorded fingerprint.
#[test]
fn every_case_is_recorded() {
    for c in CASES {
        assert!(
            EXPECTED.iter().any(|e| e.0 == c.name),
            "{}: no recorded fingerprint",
            c.name
        );
    }
}
