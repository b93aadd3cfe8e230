//! The set-level summary: `summary.json` (every case with its status, error, timings and
//! surfaces) and `summary.csv` (one row per case × label; a case without surfaces gets
//! one row with the label columns empty). Shards write `summary.shard-K-of-N.*`;
//! [`merge_summaries`] combines them into the set's `summary.*`.

use crate::error::{Error, Result};
use crate::io::atomic::write_atomic;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// What happened to a case in this run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Computed in this run.
    Done,
    /// Already done with the same input and configuration: not recomputed.
    Skipped,
    /// Failed (error in its report and here).
    Failed,
    /// Not run: the batch was interrupted first.
    Left,
}

/// One surface of a case (from its report).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SurfaceRow {
    /// Label value.
    pub label: u64,
    /// Label name.
    pub name: String,
    /// Model file.
    pub file: Option<String>,
    /// Vertex count.
    pub vertices: u64,
    /// Triangle count.
    pub faces: u64,
    /// Voxel volume of the label, mm³.
    pub voxel_volume_mm3: f64,
    /// Enclosed volume of the mesh, mm³.
    pub volume_mm3: f64,
    /// Area, mm².
    pub area_mm2: f64,
    /// No boundary edge.
    pub closed: bool,
    /// 2-manifold.
    pub manifold: bool,
    /// Euler characteristic.
    pub euler: i64,
}

/// One case in the summary.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseSummary {
    /// Position in the whole (unsharded) set.
    pub index: usize,
    /// Case id (its output folder).
    pub id: String,
    /// Input.
    pub input: String,
    /// Status in this run.
    pub status: Status,
    /// Error message when it failed.
    pub error: Option<String>,
    /// Wall time of the case in this run, s (none when skipped or left).
    pub seconds: Option<f64>,
    /// Stage timings from its report, s.
    pub timings_s: BTreeMap<String, f64>,
    /// Its report.json, when written.
    pub report: Option<String>,
    /// Surfaces from its report.
    pub surfaces: Vec<SurfaceRow>,
}

/// Cases per status.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counts {
    /// Cases in this summary.
    pub total: usize,
    /// Computed now.
    pub done: usize,
    /// Done before.
    pub skipped: usize,
    /// Failed.
    pub failed: usize,
    /// Not run (interrupted).
    pub left: usize,
}

/// `summary.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// medsurf version.
    pub medsurf_version: String,
    /// The set (folder or manifest), as given.
    pub set: String,
    /// `K/N` when this is one shard's summary.
    pub shard: Option<String>,
    /// Cases per status.
    pub counts: Counts,
    /// True when a signal stopped the run before every case ran.
    pub interrupted: bool,
    /// Ids of the cases not run because of the interruption.
    pub left: Vec<String>,
    /// Files of a set folder that are no case.
    pub ignored: Vec<String>,
    /// Wall time of the run, s.
    pub seconds: f64,
    /// Every case, in set order.
    pub cases: Vec<CaseSummary>,
}

impl Summary {
    /// Recomputes `counts` and `left` from `cases`.
    pub fn recount(&mut self) {
        let mut c = Counts {
            total: self.cases.len(),
            ..Default::default()
        };
        for k in &self.cases {
            match k.status {
                Status::Done => c.done += 1,
                Status::Skipped => c.skipped += 1,
                Status::Failed => c.failed += 1,
                Status::Left => c.left += 1,
            }
        }
        self.counts = c;
        self.left = self
            .cases
            .iter()
            .filter(|k| k.status == Status::Left)
            .map(|k| k.id.clone())
            .collect();
    }
}

/// Surfaces and timings of a report (the DESIGN.md contract, as JSON).
pub fn rows_from_report(report: &serde_json::Value) -> (Vec<SurfaceRow>, BTreeMap<String, f64>) {
    let rows = report["surfaces"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|s| SurfaceRow {
                    label: s["label"].as_u64().unwrap_or(0),
                    name: s["name"].as_str().unwrap_or("").to_string(),
                    file: s["file"].as_str().map(str::to_string),
                    vertices: s["vertices"].as_u64().unwrap_or(0),
                    faces: s["faces"].as_u64().unwrap_or(0),
                    voxel_volume_mm3: s["voxel_volume_mm3"].as_f64().unwrap_or(f64::NAN),
                    volume_mm3: s["volume_mm3"].as_f64().unwrap_or(f64::NAN),
                    area_mm2: s["area_mm2"].as_f64().unwrap_or(f64::NAN),
                    closed: s["closed"].as_bool().unwrap_or(false),
                    manifold: s["manifold"].as_bool().unwrap_or(false),
                    euler: s["euler"].as_i64().unwrap_or(0),
                })
                .collect()
        })
        .unwrap_or_default();
    let timings = report["timings_s"]
        .as_object()
        .map(|o| {
            o.iter()
                .filter_map(|(k, v)| v.as_f64().map(|v| (k.clone(), v)))
                .collect()
        })
        .unwrap_or_default();
    (rows, timings)
}

/// The file names of a summary: `summary` or `summary.shard-K-of-N`.
pub fn summary_stem(shard: Option<(usize, usize)>) -> String {
    match shard {
        Some((k, n)) => format!("summary.shard-{k}-of-{n}"),
        None => "summary".into(),
    }
}

/// Stage columns of the CSV, in pipeline order.
const STAGES: &[&str] = &[
    "load",
    "labels",
    "extract",
    "components",
    "smooth",
    "decimate",
    "write",
    "measure",
];

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// The CSV text of a summary.
pub fn to_csv(s: &Summary) -> String {
    let mut out = String::from(
        "case_id,input,status,label,name,file,vertices,faces,voxel_volume_mm3,volume_mm3,\
         area_mm2,closed,manifold,euler,seconds",
    );
    for st in STAGES {
        out.push_str(&format!(",t_{st}_s"));
    }
    out.push_str(",error\n");
    let f = |v: Option<f64>| v.map(|v| format!("{v}")).unwrap_or_default();
    for c in &s.cases {
        let status = serde_json::to_value(c.status)
            .ok()
            .and_then(|v| v.as_str().map(str::to_string))
            .unwrap_or_default();
        let head = format!("{},{},{status}", csv_cell(&c.id), csv_cell(&c.input));
        let mut tail = format!(",{}", f(c.seconds));
        for st in STAGES {
            tail.push_str(&format!(",{}", f(c.timings_s.get(*st).copied())));
        }
        tail.push_str(&format!(
            ",{}\n",
            csv_cell(c.error.as_deref().unwrap_or(""))
        ));
        if c.surfaces.is_empty() {
            out.push_str(&format!("{head},,,,,,,,,,,{tail}"));
        }
        for r in &c.surfaces {
            out.push_str(&format!(
                "{head},{},{},{},{},{},{},{},{},{},{},{}{tail}",
                r.label,
                csv_cell(&r.name),
                csv_cell(r.file.as_deref().unwrap_or("")),
                r.vertices,
                r.faces,
                r.voxel_volume_mm3,
                r.volume_mm3,
                r.area_mm2,
                r.closed,
                r.manifold,
                r.euler
            ));
        }
    }
    out
}

/// Writes `STEM.json` and `STEM.csv` in `dir`, atomically.
pub fn write_summary(dir: &Path, stem: &str, s: &Summary) -> Result<(PathBuf, PathBuf)> {
    use std::io::Write;
    let json = dir.join(format!("{stem}.json"));
    let csv = dir.join(format!("{stem}.csv"));
    let text = serde_json::to_string_pretty(s).expect("summary serialises");
    write_atomic(&json, |w| w.write_all(text.as_bytes()))?;
    let text = to_csv(s);
    write_atomic(&csv, |w| w.write_all(text.as_bytes()))?;
    Ok((json, csv))
}

/// Combines the shard summaries `summary.shard-K-of-N.json` of `dir` into
/// `summary.json` / `summary.csv`. Every shard 0..N-1 must be there (with one N), and
/// each case must appear exactly once.
pub fn merge_summaries(dir: &Path) -> Result<Summary> {
    let rd = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut shards: BTreeMap<(usize, usize), Summary> = BTreeMap::new();
    for e in rd {
        let p = e.map_err(|e| Error::io(dir, e))?.path();
        let name = p
            .file_name()
            .unwrap_or_default()
            .to_string_lossy()
            .into_owned();
        let Some(kn) = name
            .strip_prefix("summary.shard-")
            .and_then(|r| r.strip_suffix(".json"))
        else {
            continue;
        };
        let parsed = kn
            .split_once("-of-")
            .and_then(|(k, n)| Some((k.parse().ok()?, n.parse().ok()?)));
        let Some(kn) = parsed else { continue };
        let text = std::fs::read_to_string(&p).map_err(|e| Error::io(&p, e))?;
        let s: Summary = serde_json::from_str(&text)
            .map_err(|e| Error::format(&p, format!("not a medsurf summary: {e}")))?;
        shards.insert(kn, s);
    }
    let Some(&(_, n)) = shards.keys().next() else {
        return Err(Error::Usage(format!(
            "{}: no shard summary (summary.shard-K-of-N.json) to merge",
            dir.display()
        )));
    };
    if let Some(&(_, m)) = shards.keys().find(|(_, m)| *m != n) {
        return Err(Error::Usage(format!(
            "{}: shard summaries of different splits (of {n} and of {m})",
            dir.display()
        )));
    }
    let missing: Vec<String> = (0..n)
        .filter(|k| !shards.contains_key(&(*k, n)))
        .map(|k| format!("{k}/{n}"))
        .collect();
    if !missing.is_empty() {
        return Err(Error::Usage(format!(
            "{}: shard summaries missing for shard {}",
            dir.display(),
            missing.join(", ")
        )));
    }
    let mut cases: Vec<CaseSummary> = Vec::new();
    let mut ignored = Vec::new();
    let mut seconds: f64 = 0.0;
    let mut interrupted = false;
    let mut set = String::new();
    for s in shards.into_values() {
        cases.extend(s.cases);
        ignored = s.ignored;
        seconds = seconds.max(s.seconds);
        interrupted |= s.interrupted;
        set = s.set;
    }
    cases.sort_by_key(|c| c.index);
    if let Some(w) = cases.windows(2).find(|w| w[0].index == w[1].index) {
        return Err(Error::Usage(format!(
            "{}: case {} appears in two shard summaries",
            dir.display(),
            w[0].id
        )));
    }
    let mut merged = Summary {
        medsurf_version: env!("CARGO_PKG_VERSION").to_string(),
        set,
        shard: None,
        counts: Counts::default(),
        interrupted,
        left: Vec::new(),
        ignored,
        seconds,
        cases,
    };
    merged.recount();
    write_summary(dir, "summary", &merged)?;
    Ok(merged)
}
