//! Running one case in isolation: its own output folder, its own rayon pool, errors and
//! panics caught and recorded, `report.json` written last (it marks the case done).

use super::case::{read_label_names, Case};
use super::fingerprint::{fingerprint, Fingerprint};
use super::progress::BatchProgress;
use super::summary::{rows_from_report, CaseSummary, Status};
use crate::error::{Error, Result};
use crate::io::Image;
use crate::pipeline::{self, RunOptions, Timings};
use serde::Serialize;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

/// The effective configuration of a case: what its report records and what a rerun
/// must match to skip it.
#[derive(Debug, Clone, Serialize)]
pub struct CaseConfig {
    /// Pipeline options after the preset and the case's overrides.
    pub run: RunOptions,
    /// Model format (file extension).
    pub format: String,
    /// Label names from the case's names file.
    pub label_names: Option<BTreeMap<u16, String>>,
}

/// Builds a case's configuration: its preset (or the batch's `base`), then its overrides
/// ([`RunOptions::with_overrides`]: the command line's rules; unknown fields are an
/// error), then its label names.
pub fn case_config(case: &Case, base: &RunOptions, format: &str) -> Result<CaseConfig> {
    let mut run = match &case.preset {
        Some(p) => pipeline::load_preset(p)?,
        None => base.clone(),
    };
    if let Some(o) = &case.overrides {
        let map = match serde_json::to_value(o) {
            Ok(serde_json::Value::Object(m)) => m,
            _ => {
                return Err(Error::Usage(format!(
                    "case {}: overrides: not a table",
                    case.id
                )))
            }
        };
        run = run
            .with_overrides(&map)
            .map_err(|e| Error::Usage(format!("case {}: overrides: {e}", case.id)))?;
    }
    let label_names = case
        .label_names
        .as_deref()
        .map(read_label_names)
        .transpose()?;
    Ok(CaseConfig {
        run,
        format: format.to_string(),
        label_names,
    })
}

/// The model file of a case.
pub fn model_path(dir: &Path, id: &str, format: &str) -> PathBuf {
    dir.join(format!("{id}.{format}"))
}

/// The report of a finished case, if it is done with this fingerprint and configuration
/// and its model files exist.
pub fn done_report(
    report_path: &Path,
    fp: &Fingerprint,
    cfg: &CaseConfig,
) -> Option<serde_json::Value> {
    let text = std::fs::read_to_string(report_path).ok()?;
    let v: serde_json::Value = serde_json::from_str(&text).ok()?;
    let b = &v["batch"];
    let same = b["status"] == "done"
        && b["fingerprint"] == serde_json::to_value(fp).ok()?
        && b["config"] == serde_json::to_value(cfg).ok()?;
    let files_there = v["surfaces"].as_array().is_some_and(|s| {
        s.iter()
            .all(|s| s["file"].as_str().is_some_and(|f| Path::new(f).is_file()))
    });
    (same && files_there).then_some(v)
}

/// Removes temporary files (`.NAME.tmp-…`) left in `dir` by a killed run.
fn remove_stale_temps(dir: &Path) {
    let Ok(rd) = std::fs::read_dir(dir) else {
        return;
    };
    for e in rd.flatten() {
        let p = e.path();
        let name = e.file_name().to_string_lossy().into_owned();
        if p.is_dir() {
            remove_stale_temps(&p);
        } else if name.starts_with('.') && name.contains(".tmp-") {
            let _ = std::fs::remove_file(&p);
        }
    }
}

fn panic_message(p: &(dyn std::any::Any + Send)) -> String {
    if let Some(s) = p.downcast_ref::<&str>() {
        s.to_string()
    } else if let Some(s) = p.downcast_ref::<String>() {
        s.clone()
    } else {
        "panic with a non-text payload".into()
    }
}

/// Everything a worker needs to run a case.
pub struct CaseJob<'a> {
    /// Position in the whole set.
    pub index: usize,
    /// The case.
    pub case: &'a Case,
    /// Its configuration, or why it has none.
    pub config: &'a std::result::Result<CaseConfig, String>,
    /// The batch's output folder.
    pub out_dir: &'a Path,
    /// Model format.
    pub format: &'a str,
}

/// Tells the batch's progress of the pipeline stages of one case.
struct CaseStages {
    progress: Arc<dyn BatchProgress>,
    worker: usize,
    id: String,
}

impl pipeline::Progress for CaseStages {
    fn stage_finished(&self, stage: &str) {
        self.progress.stage_finished(self.worker, &self.id, stage);
    }
}

/// Runs a case on `pool` and records it: the model under `OUT/ID/ID.FORMAT`, then
/// `OUT/ID/report.json` with a `batch` section (status, error, fingerprint, config).
pub fn run_case(
    job: &CaseJob,
    pool: &rayon::ThreadPool,
    progress: &Arc<dyn BatchProgress>,
    slot: usize,
) -> CaseSummary {
    let t0 = Instant::now();
    let case = job.case;
    let dir = job.out_dir.join(&case.id);
    let report_path = dir.join("report.json");
    let model = model_path(&dir, &case.id, job.format);
    let fp = fingerprint(&case.input);
    let result: Result<(serde_json::Value, CaseConfig)> = (|| {
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        remove_stale_temps(&dir);
        match std::fs::remove_file(&report_path) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(Error::io(&report_path, e))
            }
            _ => {}
        }
        let cfg = job.config.clone().map_err(Error::Usage)?;
        fp.as_ref().map_err(|e| Error::Usage(e.to_string()))?;
        let stages = CaseStages {
            progress: progress.clone(),
            worker: slot,
            id: case.id.clone(),
        };
        let run = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            pool.install(|| {
                let mut timings = Timings::with_progress(Arc::new(stages));
                let t = Instant::now();
                let mut input =
                    pipeline::load_input_with(&case.input, &cfg.run.dicom_read_options())?;
                timings.add("load", t);
                if let Some(names) = &cfg.label_names {
                    if let Image::Labels(lm) = &mut input.image {
                        lm.set_names(names);
                    }
                }
                pipeline::run_loaded(&input, Some(&model), None, &cfg.run, timings)
            })
        }));
        let report = match run {
            Ok(r) => r?,
            Err(p) => {
                return Err(Error::Usage(format!(
                    "{}: internal error (panic): {}",
                    case.input,
                    panic_message(p.as_ref())
                )))
            }
        };
        Ok((
            serde_json::to_value(&report).expect("report serialises"),
            cfg,
        ))
    })();
    let seconds = t0.elapsed().as_secs_f64();
    let fp_json = fp.as_ref().ok().and_then(|f| serde_json::to_value(f).ok());
    let (mut value, status, error) = match result {
        Ok((v, cfg)) => {
            let mut v = v;
            v["batch"] = serde_json::json!({
                "case_id": case.id,
                "status": "done",
                "error": null,
                "fingerprint": fp_json,
                "config": cfg,
                "seconds": seconds,
            });
            (v, Status::Done, None)
        }
        Err(e) => {
            let msg = e.to_string();
            let cfg = job.config.as_ref().ok();
            let v = serde_json::json!({
                "medsurf_version": env!("CARGO_PKG_VERSION"),
                "input": case.input,
                "config": cfg.map(|c| &c.run),
                "error": msg,
                "surfaces": [],
                "batch": {
                    "case_id": case.id,
                    "status": "failed",
                    "error": msg,
                    "fingerprint": fp_json,
                    "config": cfg,
                    "seconds": seconds,
                },
            });
            (v, Status::Failed, Some(msg))
        }
    };
    let (mut status, mut error) = (status, error);
    let written = (|| -> Result<()> {
        std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
        let text = serde_json::to_string_pretty(&value).expect("report serialises");
        crate::io::atomic::write_atomic(&report_path, |w| {
            use std::io::Write;
            w.write_all(text.as_bytes())?;
            w.write_all(b"\n")
        })
    })();
    if let Err(e) = written {
        status = Status::Failed;
        error = Some(format!("writing the report: {e}"));
        value["surfaces"] = serde_json::json!([]);
    }
    let (surfaces, timings_s) = rows_from_report(&value);
    CaseSummary {
        index: job.index,
        id: case.id.clone(),
        input: case.input.clone(),
        status,
        error,
        seconds: Some(seconds),
        timings_s,
        report: Some(report_path.display().to_string()),
        surfaces,
    }
}
