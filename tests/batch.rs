//! End-to-end tests of `medsurf batch`: isolation of bad cases, resume, force, shards
//! and merge, manifests, and interruption (SIGTERM and SIGKILL) leaving no partial file
//! under a final name.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant, SystemTime};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_medsurf"))
}

fn medsurf(args: &[&str]) -> Output {
    bin().args(args).output().expect("medsurf runs")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn json(p: &Path) -> serde_json::Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&t).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Writes phantoms `names` as `DIR/NAME.nii.gz`.
fn phantoms(dir: &Path, names: &[&str]) {
    std::fs::create_dir_all(dir).unwrap();
    for n in names {
        let o = medsurf(&["phantom", n, "-o", s(&dir.join(format!("{n}.nii.gz")))]);
        assert!(o.status.success(), "{}", text(&o));
    }
}

/// Adds the three bad cases: a truncated `.nii.gz`, an all-zero mask, a non-image.
fn bad_cases(dir: &Path) {
    let gz = std::fs::read(dir.join("sphere.nii.gz")).unwrap();
    std::fs::write(dir.join("truncated.nii.gz"), &gz[..gz.len() / 2]).unwrap();
    let mut raw = Vec::new();
    use std::io::Read;
    flate2::read::GzDecoder::new(&gz[..])
        .read_to_end(&mut raw)
        .unwrap();
    let off = f32::from_le_bytes(raw[108..112].try_into().unwrap()) as usize;
    raw[off..].iter_mut().for_each(|b| *b = 0);
    std::fs::write(dir.join("allzero.nii"), &raw).unwrap();
    std::fs::write(dir.join("notes.nii"), b"these are not voxels\n").unwrap();
    std::fs::write(dir.join("README.txt"), b"ignored\n").unwrap();
}

/// Every file under a final name in `out` reads back whole: reports and summaries as
/// JSON, models with the library reader (closed for done cases), `.vtm` as complete XML.
/// Returns the number of model files checked.
fn validate_outputs(out: &Path) -> usize {
    let mut models = 0;
    for e in walk(out) {
        let name = e.file_name().unwrap().to_string_lossy().into_owned();
        if name.starts_with('.') {
            continue; // temporary names: never final
        }
        match e.extension().and_then(|x| x.to_str()) {
            Some("json") => {
                json(&e);
            }
            Some("vtp") | Some("vtk") => {
                let m = medsurf::io::vtk::read_mesh(&e)
                    .unwrap_or_else(|err| panic!("{}: {err}", e.display()));
                assert!(m.num_faces() > 0, "{}", e.display());
                models += 1;
            }
            Some("vtm") => {
                let t = std::fs::read_to_string(&e).unwrap();
                assert!(
                    t.trim_end().ends_with("</VTKFile>"),
                    "{} incomplete",
                    e.display()
                );
            }
            _ => {}
        }
    }
    models
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap().flatten() {
        let p = e.path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out.sort();
    out
}

fn mtime(p: &Path) -> SystemTime {
    std::fs::metadata(p).unwrap().modified().unwrap()
}

fn status_of(summary: &serde_json::Value, id: &str) -> String {
    summary["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["id"] == id)
        .unwrap_or_else(|| panic!("no case {id}"))["status"]
        .as_str()
        .unwrap()
        .to_string()
}

const GOOD: &[&str] = &["sphere", "torus", "two-spheres", "three-labels"];

#[test]
fn bad_cases_fail_alone_rerun_skips_and_preset_change_recomputes() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("set");
    let out = d.path().join("out");
    phantoms(&set, GOOD);
    bad_cases(&set);
    let run = |extra: &[&str]| {
        let mut a = vec!["batch", s(&set), "-o", s(&out), "--jobs", "2"];
        a.extend_from_slice(extra);
        medsurf(&a)
    };
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["counts"]["done"], 4, "{sm}");
    assert_eq!(sm["counts"]["failed"], 3, "{sm}");
    assert!(sm["ignored"].to_string().contains("README.txt"));
    for (id, words) in [
        ("truncated", &["truncated.nii.gz", "truncated"][..]),
        ("allzero", &["allzero.nii", "empty"][..]),
        ("notes", &["notes.nii", "sizeof_hdr"][..]),
    ] {
        assert_eq!(status_of(&sm, id), "failed");
        let c = sm["cases"]
            .as_array()
            .unwrap()
            .iter()
            .find(|c| c["id"] == id)
            .unwrap();
        let err = c["error"].as_str().unwrap();
        for w in words {
            assert!(err.contains(w), "{id}: {w:?} not in {err}");
        }
        let r = json(&out.join(id).join("report.json"));
        assert_eq!(r["batch"]["status"], "failed");
        assert_eq!(r["error"], c["error"]);
    }
    let csv = std::fs::read_to_string(out.join("summary.csv")).unwrap();
    // one row per good case × label (1 + 1 + 2 + 3) and one per failed case, + header
    assert_eq!(csv.lines().count(), 1 + 7 + 3, "{csv}");
    // Every good model reads back, closed and manifold as its report says.
    assert_eq!(validate_outputs(&out), 7);
    for id in GOOD {
        let r = json(&out.join(id).join("report.json"));
        for srf in r["surfaces"].as_array().unwrap() {
            assert_eq!(srf["closed"], true, "{id}");
            let m = medsurf::io::vtk::read_mesh(Path::new(srf["file"].as_str().unwrap())).unwrap();
            assert_eq!(m.num_faces() as u64, srf["faces"].as_u64().unwrap());
            assert!(medsurf::metrics::topology(&m).closed());
        }
    }

    // Rerun: nothing good is recomputed (model and report mtimes unchanged).
    let files: Vec<PathBuf> = GOOD.iter().flat_map(|id| walk(&out.join(id))).collect();
    let before: Vec<SystemTime> = files.iter().map(|f| mtime(f)).collect();
    let o = run(&[]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["counts"]["skipped"], 4, "{sm}");
    assert_eq!(sm["counts"]["failed"], 3, "{sm}");
    let after: Vec<SystemTime> = files.iter().map(|f| mtime(f)).collect();
    assert_eq!(before, after, "a done case was rewritten");
    // Skipped cases still fill the summary from their reports.
    assert_eq!(
        std::fs::read_to_string(out.join("summary.csv"))
            .unwrap()
            .lines()
            .count(),
        11
    );

    // A different preset is a different configuration: recomputed.
    let o = run(&["--preset", "raw"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["counts"]["done"], 4, "{sm}");
    let r = json(&out.join("sphere/report.json"));
    assert_eq!(r["config"]["smooth"], "none");
    // Same preset again: skipped; --force: redone.
    assert_eq!(
        json(&{
            run(&["--preset", "raw"]);
            out.join("summary.json")
        })["counts"]["skipped"],
        4
    );
    run(&["--preset", "raw", "--force"]);
    assert_eq!(json(&out.join("summary.json"))["counts"]["done"], 4);
    // Touching an input changes its fingerprint.
    let sphere = set.join("sphere.nii.gz");
    let bytes = std::fs::read(&sphere).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    std::fs::write(&sphere, bytes).unwrap();
    run(&["--preset", "raw"]);
    let sm = json(&out.join("summary.json"));
    assert_eq!(status_of(&sm, "sphere"), "done");
    assert_eq!(status_of(&sm, "torus"), "skipped");
}

/// Rows that do not depend on the run (status done/skipped, timings).
fn rows(sm: &serde_json::Value) -> Vec<String> {
    sm["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let ok = c["status"] == "done" || c["status"] == "skipped";
            format!(
                "{} {} {} {} {}",
                c["index"], c["id"], ok, c["error"], c["surfaces"]
            )
        })
        .collect()
}

#[test]
fn shards_partition_the_set_and_merge_equals_the_whole_run() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("set");
    phantoms(&set, GOOD);
    bad_cases(&set);
    let whole = d.path().join("whole");
    let sharded = d.path().join("sharded");
    let o = medsurf(&["batch", s(&set), "-o", s(&whole), "--preset", "raw", "-q"]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let mut seen = Vec::new();
    for k in 0..3 {
        let shard = format!("{k}/3");
        let o = medsurf(&[
            "batch",
            s(&set),
            "-o",
            s(&sharded),
            "--preset",
            "raw",
            "--shard",
            &shard,
            "-q",
        ]);
        assert!(
            o.status.code() == Some(0) || o.status.code() == Some(1),
            "{}",
            text(&o)
        );
        let sm = json(&sharded.join(format!("summary.shard-{k}-of-3.json")));
        for c in sm["cases"].as_array().unwrap() {
            assert_eq!(c["index"].as_u64().unwrap() % 3, k);
            seen.push(c["id"].as_str().unwrap().to_string());
        }
    }
    seen.sort();
    let mut all: Vec<String> = json(&whole.join("summary.json"))["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["id"].as_str().unwrap().to_string())
        .collect();
    all.sort();
    assert_eq!(seen, all, "every case exactly once over the shards");
    // Merging before every shard is there is refused.
    let o = medsurf(&["batch", "--merge-summaries", s(&sharded)]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o)); // merged, with failures
    let merged = json(&sharded.join("summary.json"));
    let whole_sm = json(&whole.join("summary.json"));
    let strip = |v: &serde_json::Value| {
        rows(v)
            .into_iter()
            .map(|r| r.replace(s(&whole), "OUT").replace(s(&sharded), "OUT"))
            .collect::<Vec<_>>()
    };
    assert_eq!(strip(&merged), strip(&whole_sm));
    assert_eq!(merged["counts"]["total"], whole_sm["counts"]["total"]);
    std::fs::remove_file(sharded.join("summary.shard-1-of-3.json")).unwrap();
    let o = medsurf(&["batch", "--merge-summaries", s(&sharded)]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("1/3"), "{}", text(&o));
    let o = medsurf(&["batch", s(&set), "-o", s(&sharded), "--shard", "3/3"]);
    assert_eq!(o.status.code(), Some(2), "{}", text(&o));
}

/// `--shard auto` from a Slurm job array's variables (plain, and with a step and an
/// offset) and `--shard auto/N` from a Kubernetes Indexed Job's: every case exactly once.
#[test]
fn shard_auto_from_slurm_and_kubernetes_covers_every_case_once() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("set");
    phantoms(&set, GOOD);
    bad_cases(&set);
    let total = json_cases(&set).len();
    // (label, shards, per-task env, --shard)
    type Env = Vec<(&'static str, String)>;
    type EnvOf<'a> = &'a dyn Fn(usize, usize) -> Env;
    let slurm = |id: usize, n: usize| -> Env {
        vec![
            ("SLURM_ARRAY_TASK_ID", id.to_string()),
            ("SLURM_ARRAY_TASK_COUNT", n.to_string()),
            ("SLURM_ARRAY_TASK_MIN", "0".into()),
            ("SLURM_ARRAY_TASK_MAX", (n - 1).to_string()),
        ]
    };
    // `sbatch --array=10-22:4`: tasks 10, 14, 18, 22 (count and step given by Slurm).
    let stepped = |k: usize, _n: usize| -> Env {
        vec![
            ("SLURM_ARRAY_TASK_ID", (10 + 4 * k).to_string()),
            ("SLURM_ARRAY_TASK_COUNT", "4".into()),
            ("SLURM_ARRAY_TASK_MIN", "10".into()),
            ("SLURM_ARRAY_TASK_MAX", "22".into()),
            ("SLURM_ARRAY_TASK_STEP", "4".into()),
        ]
    };
    let k8s = |k: usize, _n: usize| -> Env { vec![("JOB_COMPLETION_INDEX", k.to_string())] };
    let runs: [(&str, usize, EnvOf, String); 3] = [
        ("slurm", 3, &slurm, "auto".into()),
        ("slurm-step", 4, &stepped, "auto".into()),
        ("k8s", 5, &k8s, "auto/5".into()),
    ];
    for (name, n, env, spec) in runs {
        let out = d.path().join(name);
        let mut seen = Vec::new();
        for k in 0..n {
            let mut c = bin();
            for v in [
                "SLURM_ARRAY_TASK_ID",
                "SLURM_ARRAY_TASK_COUNT",
                "SLURM_ARRAY_TASK_MIN",
                "SLURM_ARRAY_TASK_MAX",
                "SLURM_ARRAY_TASK_STEP",
                "JOB_COMPLETION_INDEX",
            ] {
                c.env_remove(v);
            }
            c.envs(env(k, n));
            let o = c
                .args(["batch", s(&set), "-o", s(&out), "--preset", "raw", "-q"])
                .args(["--shard", &spec])
                .output()
                .unwrap();
            assert!(
                matches!(o.status.code(), Some(0 | 1)),
                "{name} {k}: {}",
                text(&o)
            );
            let sm = json(&out.join(format!("summary.shard-{k}-of-{n}.json")));
            for c in sm["cases"].as_array().unwrap() {
                assert_eq!(c["index"].as_u64().unwrap() as usize % n, k, "{name}");
                seen.push(c["id"].as_str().unwrap().to_string());
            }
        }
        let unique: std::collections::BTreeSet<_> = seen.iter().cloned().collect();
        assert_eq!(seen.len(), total, "{name}: every case once");
        assert_eq!(unique.len(), total, "{name}: no case twice");
        let o = medsurf(&["batch", "--merge-summaries", s(&out)]);
        assert_eq!(
            o.status.code(),
            Some(1),
            "{name}: merged (with the bad cases failed)"
        );
    }
    // Without the count, a Kubernetes index is refused naming the variable; so is no
    // cluster at all.
    let auto_with = |vars: &[(&str, &str)]| {
        let mut c = bin();
        c.env_remove("SLURM_ARRAY_TASK_ID")
            .env_remove("JOB_COMPLETION_INDEX")
            .envs(vars.iter().copied());
        let x = d.path().join("x");
        c.args(["batch", s(&set), "-o", s(&x), "--shard", "auto"])
            .output()
            .unwrap()
    };
    let o = auto_with(&[("JOB_COMPLETION_INDEX", "1")]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o).contains("JOB_COMPLETION_INDEX") && text(&o).contains("auto/N"),
        "{}",
        text(&o)
    );
    let o = auto_with(&[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(text(&o).contains("SLURM_ARRAY_TASK_ID"), "{}", text(&o));
}

/// The case ids a folder set holds, as `medsurf batch` would list them.
fn json_cases(set: &Path) -> Vec<String> {
    let (cases, _) = medsurf::batch::list_cases(set, None).unwrap();
    cases.into_iter().map(|c| c.id).collect()
}

#[test]
fn manifest_with_presets_overrides_and_label_names() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("data");
    phantoms(&set, &["two-spheres", "sphere"]);
    std::fs::write(set.join("names.txt"), "# value name\n1 liver\n2,spleen\n").unwrap();
    let manifest = d.path().join("set.csv");
    std::fs::write(
        &manifest,
        "id,input,labels,preset,overrides\n\
         pair,data/two-spheres.nii.gz,data/names.txt,raw,\n\
         ball,data/sphere.nii.gz,,raw,\"method = 'cuberille'\"\n\
         oops,data/sphere.nii.gz,,,\"no_such_option = 1\"\n\
         ph,phantom:torus,,preview,\n",
    )
    .unwrap();
    let out = d.path().join("out");
    let o = medsurf(&[
        "batch",
        s(&manifest),
        "-o",
        s(&out),
        "--format",
        "vtp",
        "-q",
    ]);
    assert_eq!(o.status.code(), Some(1), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["counts"]["done"], 3, "{sm}");
    let r = json(&out.join("pair/report.json"));
    let names: Vec<&str> = r["surfaces"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["liver", "spleen"]);
    assert!(out.join("pair/pair.vtp").is_file());
    let r = json(&out.join("ball/report.json"));
    assert_eq!(r["config"]["method"], "cuberille");
    // cuberille: the mesh volume is the voxel volume exactly
    let srf = &r["surfaces"][0];
    let (v, vv) = (
        srf["volume_mm3"].as_f64().unwrap(),
        srf["voxel_volume_mm3"].as_f64().unwrap(),
    );
    assert!((v - vv).abs() < 1e-6 * vv, "{v} vs {vv}");
    assert_eq!(status_of(&sm, "oops"), "failed");
    let err = json(&out.join("oops/report.json"))["error"].to_string();
    assert!(err.contains("no_such_option"), "{err}");
    // TOML manifest, same cases.
    let t = d.path().join("set.toml");
    std::fs::write(
        &t,
        "[[case]]\nid = 'pair'\ninput = 'data/two-spheres.nii.gz'\nlabels = 'data/names.txt'\npreset = 'raw'\n",
    )
    .unwrap();
    let o = medsurf(&["batch", s(&t), "-o", s(&out), "--format", "vtp", "-q"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    assert_eq!(json(&out.join("summary.json"))["counts"]["skipped"], 1);
}

/// Starts a batch of 8 cases at --jobs 1, waits until `after` cases are done, then sends
/// `signal`; returns the child's exit status.
fn interrupted_run(set: &Path, out: &Path, signal: &str, after: usize) -> std::process::ExitStatus {
    let mut child = bin()
        .args(["batch", s(set), "-o", s(out), "--jobs", "1", "-q"])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    loop {
        let done = std::fs::read_dir(out)
            .map(|rd| {
                rd.flatten()
                    .filter(|e| e.path().join("report.json").is_file())
                    .count()
            })
            .unwrap_or(0);
        if done >= after {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "batch made no progress"
        );
        if let Some(st) = child.try_wait().unwrap() {
            panic!("batch ended before the signal: {st}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    let k = Command::new("kill")
        .args([signal, &child.id().to_string()])
        .status()
        .unwrap();
    assert!(k.success());
    child.wait().unwrap()
}

const EIGHT: &[&str] = &[
    "sphere",
    "torus",
    "two-spheres",
    "three-labels",
    "sphere-aniso",
    "sphere-oblique",
    "islands",
    "vessel-tree",
];

#[test]
fn sigterm_finishes_the_running_case_and_a_rerun_completes() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("set");
    let out = d.path().join("out");
    phantoms(&set, EIGHT);
    let st = interrupted_run(&set, &out, "-TERM", 2);
    assert_eq!(st.code(), Some(1), "interrupted batch exits 1");
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["interrupted"], true);
    let left = sm["left"].as_array().unwrap().len();
    assert!(left >= 1, "{sm}");
    assert_eq!(sm["counts"]["failed"], 0, "{sm}");
    assert_eq!(
        sm["counts"]["done"].as_u64().unwrap() as usize + left,
        EIGHT.len(),
        "every case is done or listed as left: {sm}"
    );
    validate_outputs(&out);
    let o = medsurf(&["batch", s(&set), "-o", s(&out), "-q"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(sm["counts"]["done"].as_u64().unwrap() as usize, left);
    assert_eq!(validate_outputs(&out), 1 + 1 + 2 + 3 + 1 + 1 + 2 + 1);
}

#[test]
fn sigkill_leaves_no_partial_file_under_a_final_name() {
    let d = tempfile::tempdir().unwrap();
    let set = d.path().join("set");
    let out = d.path().join("out");
    phantoms(&set, EIGHT);
    let st = interrupted_run(&set, &out, "-KILL", 3);
    assert!(st.code().is_none(), "killed by the signal");
    validate_outputs(&out);
    let o = medsurf(&["batch", s(&set), "-o", s(&out), "-q"]);
    assert_eq!(o.status.code(), Some(0), "{}", text(&o));
    let sm = json(&out.join("summary.json"));
    assert_eq!(
        sm["counts"]["done"].as_u64().unwrap() + sm["counts"]["skipped"].as_u64().unwrap(),
        EIGHT.len() as u64
    );
    assert!(sm["counts"]["skipped"].as_u64().unwrap() >= 3);
    assert_eq!(validate_outputs(&out), 12);
    // No temporary file survives the rerun.
    let temps: Vec<PathBuf> = walk(&out)
        .into_iter()
        .filter(|p| p.file_name().unwrap().to_string_lossy().contains(".tmp-"))
        .collect();
    assert!(temps.is_empty(), "{temps:?}");
}
