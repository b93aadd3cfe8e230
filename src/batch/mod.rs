//! Batch processing of a segmentation set: parallel, resumable, shardable, and nothing
//! lost on bad input.
//!
//! Contract (see docs/batch.md):
//! - SET is a folder ([`discover`]) or a CSV/TOML manifest ([`manifest`]); cases keep
//!   set order, and `--shard K/N` takes the cases whose index ≡ K (mod N).
//! - Each case writes `OUT/ID/ID.FORMAT` (every file through a temporary name and a
//!   rename) and then `OUT/ID/report.json` (the DESIGN.md report plus a `batch` section).
//!   The report is written last: a case is done exactly when its report says so.
//! - A case that fails or panics is recorded with its error; the others go on.
//! - Rerun: a case whose report says done with the same input [`fingerprint`] and the
//!   same effective configuration (and whose model files exist) is skipped; `force`
//!   redoes it. Failed cases are retried.
//! - Cases run on `jobs` workers, each with its own rayon pool of `cores / jobs` threads,
//!   admitted while the header-based memory estimates of the running cases fit the
//!   budget ([`memory`]).
//! - A stop request ([`request_stop`], which the CLI calls on SIGINT / SIGTERM) starts
//!   no new case, lets the running ones finish, and the summary lists the cases left.
//! - The library prints nothing and never exits: progress goes to the caller's
//!   [`BatchProgress`], the summary and the errors are returned.

pub mod case;
pub mod discover;
pub mod fingerprint;
pub mod manifest;
pub mod memory;
pub mod progress;
pub mod runner;
pub mod summary;

use crate::error::{Error, Result};
use crate::pipeline::{self, RunOptions};
use case::Case;
pub use progress::{BatchProgress, Silent};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;
use summary::{CaseSummary, Status, Summary};

/// `--shard K/N`: the cases with index ≡ K (mod N), 0 ≤ K < N.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Shard {
    /// This shard, 0-based.
    pub k: usize,
    /// Number of shards.
    pub n: usize,
}

impl std::str::FromStr for Shard {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Shard, String> {
        let bad = || format!("--shard {s}: expected K/N with 0 ≤ K < N, e.g. 0/4");
        let (k, n) = s.split_once('/').ok_or_else(bad)?;
        let (k, n): (usize, usize) = (
            k.trim().parse().map_err(|_| bad())?,
            n.trim().parse().map_err(|_| bad())?,
        );
        if n == 0 || k >= n {
            return Err(bad());
        }
        Ok(Shard { k, n })
    }
}

/// Options of a batch run.
#[derive(Debug, Clone)]
pub struct BatchOptions {
    /// Pipeline options for every case without its own preset.
    pub run: RunOptions,
    /// Model format: `vtm`, `vtp`, `vtk` or `stl`.
    pub format: String,
    /// Cases at once; `None`: the number of cores.
    pub jobs: Option<usize>,
    /// Redo cases that are done.
    pub force: bool,
    /// Only this shard of the set.
    pub shard: Option<Shard>,
    /// Memory budget for the running cases, bytes; `None`: [`memory::available_bytes`].
    pub max_memory: Option<u64>,
}

impl Default for BatchOptions {
    fn default() -> Self {
        BatchOptions {
            run: RunOptions::default(),
            format: "vtm".into(),
            jobs: None,
            force: false,
            shard: None,
            max_memory: None,
        }
    }
}

/// What a batch run did.
#[derive(Debug, Clone)]
pub struct BatchResult {
    /// The summary as written.
    pub summary: Summary,
    /// Where `summary.json` went.
    pub summary_json: PathBuf,
}

impl BatchResult {
    /// True when every case of the run is done or skipped.
    pub fn all_ok(&self) -> bool {
        self.summary.counts.failed == 0 && self.summary.counts.left == 0
    }
}

/// The cases of a set: a folder or a `.csv` / `.toml` manifest (with the files it
/// ignored).
pub fn list_cases(set: &Path, out_dir: Option<&Path>) -> Result<(Vec<Case>, Vec<PathBuf>)> {
    if set.is_dir() {
        let d = discover::discover(set, out_dir)?;
        if d.cases.is_empty() {
            return Err(Error::Usage(format!(
                "{}: no case found (expected .nii / .nii.gz files, DICOM series folders or SEG files)",
                set.display()
            )));
        }
        Ok((d.cases, d.ignored))
    } else if set.is_file() {
        let l = set.to_string_lossy().to_ascii_lowercase();
        if l.ends_with(".csv") || l.ends_with(".toml") {
            Ok((manifest::read_manifest(set)?, Vec::new()))
        } else {
            Err(Error::Usage(format!(
                "{}: a set is a folder or a .csv / .toml manifest",
                set.display()
            )))
        }
    } else {
        Err(Error::io(
            set,
            std::io::Error::new(std::io::ErrorKind::NotFound, "no such file or folder"),
        ))
    }
}

static STOP: AtomicBool = AtomicBool::new(false);

/// Asks a running batch to stop: no new case starts, the running ones finish, the
/// summary lists the cases left. Safe to call from a signal handler's thread (the CLI
/// calls it on SIGINT / SIGTERM; every file under a final name is whole, they are all
/// written by rename).
pub fn request_stop() {
    STOP.store(true, Ordering::SeqCst);
}

/// Runs the set `set` into `out_dir`, telling nobody of its progress.
pub fn run_batch(set: &Path, out_dir: &Path, opts: &BatchOptions) -> Result<BatchResult> {
    run_batch_with(set, out_dir, opts, Arc::new(Silent))
}

/// Runs the set `set` into `out_dir`, telling `progress` as cases start and end. Bad
/// batch options (the format, the base options) are an error before any case runs; a
/// bad case is recorded in the summary and the others go on.
pub fn run_batch_with(
    set: &Path,
    out_dir: &Path,
    opts: &BatchOptions,
    progress: Arc<dyn BatchProgress>,
) -> Result<BatchResult> {
    let t0 = Instant::now();
    pipeline::Format::from_path(Path::new(&format!("x.{}", opts.format)))?;
    if opts.jobs == Some(0) {
        return Err(Error::Usage("--jobs 0: expected at least 1".into()));
    }
    opts.run.validate()?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let (all, ignored) = list_cases(set, Some(out_dir))?;
    let mine: Vec<(usize, Case)> = all
        .into_iter()
        .enumerate()
        .filter(|(i, _)| opts.shard.is_none_or(|s| i % s.n == s.k))
        .collect();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = opts.jobs.unwrap_or(cores).max(1);
    let workers = jobs.min(mine.len()).max(1);
    let threads_per_case = (cores / workers).max(1);
    let budget = memory::Budget::new(opts.max_memory.unwrap_or_else(memory::available_bytes));
    progress.batch_started(mine.len(), workers);

    // Configurations and the resume check, before anything runs.
    let configs: Vec<std::result::Result<runner::CaseConfig, String>> = mine
        .iter()
        .map(|(_, c)| runner::case_config(c, &opts.run, &opts.format).map_err(|e| e.to_string()))
        .collect();
    let mut results: Vec<Option<CaseSummary>> = vec![None; mine.len()];
    let mut pending = Vec::new();
    for (j, ((index, case), cfg)) in mine.iter().zip(&configs).enumerate() {
        let report = out_dir.join(&case.id).join("report.json");
        let done = match (opts.force, cfg, fingerprint::fingerprint(&case.input)) {
            (false, Ok(cfg), Ok(fp)) => runner::done_report(&report, &fp, cfg),
            _ => None,
        };
        match done {
            Some(v) => {
                let (surfaces, timings_s) = summary::rows_from_report(&v);
                progress.case_finished(None, &case.id, Status::Skipped, "");
                results[j] = Some(CaseSummary {
                    index: *index,
                    id: case.id.clone(),
                    input: case.input.clone(),
                    status: Status::Skipped,
                    error: None,
                    seconds: None,
                    timings_s,
                    report: Some(report.display().to_string()),
                    surfaces,
                });
            }
            None => pending.push(j),
        }
    }

    let next = AtomicUsize::new(0);
    let results = Mutex::new(results);
    std::thread::scope(|s| {
        for slot in 0..workers {
            let (pending, next, results, configs, mine) =
                (&pending, &next, &results, &configs, &mine);
            let (budget, progress) = (&budget, progress.clone());
            s.spawn(move || {
                let pool = rayon::ThreadPoolBuilder::new()
                    .num_threads(threads_per_case)
                    .thread_name(move |i| format!("medsurf-case{slot}-{i}"))
                    .build()
                    .expect("a thread pool");
                loop {
                    if STOP.load(Ordering::SeqCst) {
                        break;
                    }
                    let n = next.fetch_add(1, Ordering::SeqCst);
                    let Some(&j) = pending.get(n) else { break };
                    let (index, case) = &mine[j];
                    let est = memory::estimate_bytes(&case.input);
                    budget.acquire(est);
                    if STOP.load(Ordering::SeqCst) {
                        budget.release(est);
                        break;
                    }
                    progress.case_started(slot, &case.id);
                    let job = runner::CaseJob {
                        index: *index,
                        case,
                        config: &configs[j],
                        out_dir,
                        format: &opts.format,
                    };
                    let r = runner::run_case(&job, &pool, &progress, slot);
                    budget.release(est);
                    let detail = r
                        .error
                        .clone()
                        .unwrap_or_else(|| format!("{:.2} s", r.seconds.unwrap_or(0.0)));
                    progress.case_finished(Some(slot), &case.id, r.status, &detail);
                    results.lock().expect("results")[j] = Some(r);
                }
            });
        }
    });
    progress.batch_finished();
    let interrupted = STOP.load(Ordering::SeqCst);
    let cases: Vec<CaseSummary> = results
        .into_inner()
        .expect("results")
        .into_iter()
        .zip(&mine)
        .map(|(r, (index, case))| {
            r.unwrap_or_else(|| CaseSummary {
                index: *index,
                id: case.id.clone(),
                input: case.input.clone(),
                status: Status::Left,
                error: None,
                seconds: None,
                timings_s: Default::default(),
                report: None,
                surfaces: Vec::new(),
            })
        })
        .collect();
    let mut summary = Summary {
        medsurf_version: env!("CARGO_PKG_VERSION").to_string(),
        set: set.display().to_string(),
        shard: opts.shard.map(|s| format!("{}/{}", s.k, s.n)),
        counts: Default::default(),
        interrupted,
        left: Vec::new(),
        ignored: ignored.iter().map(|p| p.display().to_string()).collect(),
        seconds: t0.elapsed().as_secs_f64(),
        cases,
    };
    summary.recount();
    let stem = summary::summary_stem(opts.shard.map(|s| (s.k, s.n)));
    let (summary_json, _) = summary::write_summary(out_dir, &stem, &summary)?;
    Ok(BatchResult {
        summary,
        summary_json,
    })
}
