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

impl Shard {
    /// `--shard K/N`, `--shard auto` or `--shard auto/N`: `auto` takes this task's shard
    /// from the cluster's environment (`var` reads a variable; the CLI passes
    /// `std::env::var`):
    ///
    /// - a Slurm job array (`sbatch --array=0-7`): K = (`SLURM_ARRAY_TASK_ID` −
    ///   `SLURM_ARRAY_TASK_MIN`) / `SLURM_ARRAY_TASK_STEP` (step 1 when unset), N =
    ///   `SLURM_ARRAY_TASK_COUNT` (or, when unset, from `…_MIN`, `…_MAX` and the step);
    /// - a Kubernetes Indexed Job: K = `JOB_COMPLETION_INDEX`; Kubernetes does not tell
    ///   the pod the number of completions, so N must be given (`auto/N`).
    ///
    /// With `auto/N` and Slurm, N must equal the array's task count. Errors name the
    /// variable and what was expected.
    pub fn parse_with_env(
        spec: &str,
        var: impl Fn(&str) -> Option<String>,
    ) -> std::result::Result<Shard, String> {
        let Some(rest) = spec.strip_prefix("auto") else {
            return spec.parse();
        };
        let given: Option<usize> = match rest.strip_prefix('/') {
            None if rest.is_empty() => None,
            Some(n) => match n.trim().parse::<usize>() {
                Ok(n) if n > 0 => Some(n),
                _ => {
                    return Err(format!(
                        "--shard {spec}: expected auto or auto/N with N ≥ 1"
                    ))
                }
            },
            None => return Err(format!("--shard {spec}: expected K/N, auto or auto/N")),
        };
        let num = |name: &str| -> std::result::Result<Option<i64>, String> {
            match var(name) {
                None => Ok(None),
                Some(v) => v
                    .trim()
                    .parse::<i64>()
                    .map(Some)
                    .map_err(|_| format!("--shard {spec}: {name}={v:?} is not an integer")),
            }
        };
        let shard = if let Some(id) = num("SLURM_ARRAY_TASK_ID")? {
            let min = num("SLURM_ARRAY_TASK_MIN")?.unwrap_or(0);
            let step = num("SLURM_ARRAY_TASK_STEP")?.unwrap_or(1);
            if step < 1 || id < min || (id - min) % step != 0 {
                return Err(format!(
                    "--shard {spec}: SLURM_ARRAY_TASK_ID={id} is not on the array \
                     (SLURM_ARRAY_TASK_MIN={min}, SLURM_ARRAY_TASK_STEP={step})"
                ));
            }
            let count = match (num("SLURM_ARRAY_TASK_COUNT")?, num("SLURM_ARRAY_TASK_MAX")?) {
                (Some(c), _) => c,
                (None, Some(max)) => (max - min) / step + 1,
                (None, None) => {
                    return Err(format!(
                        "--shard {spec}: SLURM_ARRAY_TASK_ID is set but neither \
                         SLURM_ARRAY_TASK_COUNT nor SLURM_ARRAY_TASK_MAX"
                    ))
                }
            };
            let k = (id - min) / step;
            if count < 1 || k >= count {
                return Err(format!(
                    "--shard {spec}: task {id} is shard {k} of {count} \
                     (SLURM_ARRAY_TASK_COUNT / _MAX); expected fewer"
                ));
            }
            if given.is_some_and(|n| n as i64 != count) {
                return Err(format!(
                    "--shard {spec}: the Slurm array has {count} tasks, not {}",
                    given.unwrap_or(0)
                ));
            }
            Shard {
                k: k as usize,
                n: count as usize,
            }
        } else if let Some(k) = num("JOB_COMPLETION_INDEX")? {
            let Some(n) = given else {
                return Err(format!(
                    "--shard {spec}: JOB_COMPLETION_INDEX={k} gives this pod's index but \
                     not the number of shards; give it as --shard auto/N (N = the Job's \
                     completions)"
                ));
            };
            if k < 0 || k as usize >= n {
                return Err(format!(
                    "--shard {spec}: JOB_COMPLETION_INDEX={k}; expected 0 ≤ index < {n}"
                ));
            }
            Shard { k: k as usize, n }
        } else {
            return Err(format!(
                "--shard {spec}: neither SLURM_ARRAY_TASK_ID (a Slurm job array) nor \
                 JOB_COMPLETION_INDEX (a Kubernetes Indexed Job) is set"
            ));
        };
        Ok(shard)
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

/// Withdraws a stop request ([`request_stop`]), so the next batch of this process runs:
/// for a long-lived caller (the Python package) that ran a batch a signal stopped.
pub fn clear_stop_request() {
    STOP.store(false, Ordering::SeqCst);
}

/// Runs the set `set` into `out_dir`, telling nobody of its progress.
pub fn run_batch(set: &Path, out_dir: &Path, opts: &BatchOptions) -> Result<BatchResult> {
    run_batch_with(set, out_dir, opts, Arc::new(Silent))
}

/// A batch before it runs: this shard's cases in set order, their configurations (or why
/// a case has none), and the summaries of the cases already done (skipped). The parts of
/// [`run_batch_with`] — [`plan`], [`run_planned_case`] per pending case, [`finish`] — are
/// public so another engine (the Python package's Dask tasks) runs the same cases by
/// the same rules and writes the same summary.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The set as given.
    pub set: PathBuf,
    /// The output folder.
    pub out_dir: PathBuf,
    /// `(index in the whole set, case)` of this shard.
    pub cases: Vec<(usize, Case)>,
    /// Per case: its configuration, or the error that makes it fail.
    pub configs: Vec<std::result::Result<runner::CaseConfig, String>>,
    /// Per case: its summary when it is already done (skipped), else `None`.
    pub skipped: Vec<Option<CaseSummary>>,
    /// Files of a set folder that are no case.
    pub ignored: Vec<PathBuf>,
    /// The shard, when one.
    pub shard: Option<Shard>,
    /// Model format.
    pub format: String,
    started: Instant,
}

impl Plan {
    /// Positions (into [`Plan::cases`]) of the cases to run.
    pub fn pending(&self) -> Vec<usize> {
        (0..self.cases.len())
            .filter(|&j| self.skipped[j].is_none())
            .collect()
    }
}

/// Checks the batch options, lists the set, configures every case of the shard and finds
/// those already done (same input fingerprint, same configuration, model files there;
/// unless `opts.force`). Bad batch options are an error; a bad case is not (it fails
/// when run).
pub fn plan(set: &Path, out_dir: &Path, opts: &BatchOptions) -> Result<Plan> {
    let started = Instant::now();
    pipeline::Format::from_path(Path::new(&format!("x.{}", opts.format)))?;
    if opts.jobs == Some(0) {
        return Err(Error::Usage("--jobs 0: expected at least 1".into()));
    }
    opts.run.validate()?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let (all, ignored) = list_cases(set, Some(out_dir))?;
    let cases: Vec<(usize, Case)> = all
        .into_iter()
        .enumerate()
        .filter(|(i, _)| opts.shard.is_none_or(|s| i % s.n == s.k))
        .collect();
    let configs: Vec<std::result::Result<runner::CaseConfig, String>> = cases
        .iter()
        .map(|(_, c)| runner::case_config(c, &opts.run, &opts.format).map_err(|e| e.to_string()))
        .collect();
    let skipped = cases
        .iter()
        .zip(&configs)
        .map(|((index, case), cfg)| {
            let report = out_dir.join(&case.id).join("report.json");
            let v = match (opts.force, cfg, fingerprint::fingerprint(&case.input)) {
                (false, Ok(cfg), Ok(fp)) => runner::done_report(&report, &fp, cfg)?,
                _ => return None,
            };
            let (surfaces, timings_s) = summary::rows_from_report(&v);
            Some(CaseSummary {
                index: *index,
                id: case.id.clone(),
                input: case.input.clone(),
                status: Status::Skipped,
                error: None,
                seconds: None,
                timings_s,
                report: Some(report.display().to_string()),
                surfaces,
            })
        })
        .collect();
    Ok(Plan {
        set: set.to_path_buf(),
        out_dir: out_dir.to_path_buf(),
        cases,
        configs,
        skipped,
        ignored,
        shard: opts.shard,
        format: opts.format.clone(),
        started,
    })
}

/// Runs the planned case `j` on a rayon pool of `threads` threads (0: rayon's default),
/// as a worker of [`run_batch_with`] does: its folder, its model, its report last.
/// Never fails: an error or a panic is recorded in the summary it returns.
pub fn run_planned_case(plan: &Plan, j: usize, threads: usize) -> CaseSummary {
    let (index, case) = &plan.cases[j];
    run_case_in(
        *index,
        case,
        &plan.configs[j],
        &plan.out_dir,
        &plan.format,
        threads,
    )
}

/// [`run_planned_case`] from its parts, for a worker that holds no [`Plan`] (another
/// process): the case, its configuration as [`runner::case_config`] gives it.
pub fn run_case_in(
    index: usize,
    case: &Case,
    config: &std::result::Result<runner::CaseConfig, String>,
    out_dir: &Path,
    format: &str,
    threads: usize,
) -> CaseSummary {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("medsurf-case-{i}"))
        .build()
        .expect("a thread pool");
    let job = runner::CaseJob {
        index,
        case,
        config,
        out_dir,
        format,
    };
    let silent: Arc<dyn BatchProgress> = Arc::new(Silent);
    runner::run_case(&job, &pool, &silent, 0)
}

/// Writes the summary of a planned batch: `results[j]` is what running case `j` gave
/// (`None` for a skipped case, whose summary the plan holds, or for a case that did not
/// run, which is listed as left). `interrupted` says a stop request ended the run early.
pub fn finish(
    plan: &Plan,
    results: Vec<Option<CaseSummary>>,
    interrupted: bool,
) -> Result<BatchResult> {
    assert_eq!(
        results.len(),
        plan.cases.len(),
        "one result per planned case"
    );
    let cases: Vec<CaseSummary> = results
        .into_iter()
        .zip(&plan.skipped)
        .zip(&plan.cases)
        .map(|((r, skip), (index, case))| {
            r.or_else(|| skip.clone()).unwrap_or_else(|| CaseSummary {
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
        set: plan.set.display().to_string(),
        shard: plan.shard.map(|s| format!("{}/{}", s.k, s.n)),
        counts: Default::default(),
        interrupted,
        left: Vec::new(),
        ignored: plan
            .ignored
            .iter()
            .map(|p| p.display().to_string())
            .collect(),
        seconds: plan.started.elapsed().as_secs_f64(),
        cases,
    };
    summary.recount();
    let stem = summary::summary_stem(plan.shard.map(|s| (s.k, s.n)));
    let (summary_json, _) = summary::write_summary(&plan.out_dir, &stem, &summary)?;
    Ok(BatchResult {
        summary,
        summary_json,
    })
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
    let plan = plan(set, out_dir, opts)?;
    let pending = plan.pending();
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let jobs = opts.jobs.unwrap_or(cores).max(1);
    let workers = jobs.min(plan.cases.len()).max(1);
    let threads_per_case = (cores / workers).max(1);
    let budget = memory::Budget::new(opts.max_memory.unwrap_or_else(memory::available_bytes));
    progress.batch_started(plan.cases.len(), workers);
    for s in plan.skipped.iter().flatten() {
        progress.case_finished(None, &s.id, Status::Skipped, "");
    }
    let results: Vec<Option<CaseSummary>> = vec![None; plan.cases.len()];
    let (mine, configs) = (&plan.cases, &plan.configs);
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
    finish(&plan, results.into_inner().expect("results"), interrupted)
}

#[cfg(test)]
mod tests {
    use super::Shard;

    fn env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |name| {
            vars.iter()
                .find(|(k, _)| *k == name)
                .map(|(_, v)| v.to_string())
        }
    }

    /// `auto` reads Slurm (count, or min/max/step), `auto/N` Kubernetes (or checks
    /// Slurm's count); every refusal names the variable.
    #[test]
    fn shard_from_cluster_environment() {
        let p = |spec: &str, vars: &[(&str, &str)]| Shard::parse_with_env(spec, env(vars));
        assert_eq!(p("2/5", &[]), Ok(Shard { k: 2, n: 5 }));
        let slurm = [
            ("SLURM_ARRAY_TASK_ID", "3"),
            ("SLURM_ARRAY_TASK_COUNT", "8"),
        ];
        assert_eq!(p("auto", &slurm), Ok(Shard { k: 3, n: 8 }));
        assert_eq!(p("auto/8", &slurm), Ok(Shard { k: 3, n: 8 }));
        assert!(p("auto/4", &slurm).unwrap_err().contains("8 tasks"));
        let stepped = [
            ("SLURM_ARRAY_TASK_ID", "18"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_MAX", "22"),
            ("SLURM_ARRAY_TASK_STEP", "4"),
        ];
        assert_eq!(p("auto", &stepped), Ok(Shard { k: 2, n: 4 }));
        let off = [
            ("SLURM_ARRAY_TASK_ID", "17"),
            ("SLURM_ARRAY_TASK_MIN", "10"),
            ("SLURM_ARRAY_TASK_MAX", "22"),
            ("SLURM_ARRAY_TASK_STEP", "4"),
        ];
        assert!(p("auto", &off).unwrap_err().contains("not on the array"));
        let no_count = [("SLURM_ARRAY_TASK_ID", "1")];
        assert!(p("auto", &no_count)
            .unwrap_err()
            .contains("SLURM_ARRAY_TASK_COUNT"));
        let bad = [
            ("SLURM_ARRAY_TASK_ID", "x"),
            ("SLURM_ARRAY_TASK_COUNT", "2"),
        ];
        assert!(p("auto", &bad)
            .unwrap_err()
            .contains("SLURM_ARRAY_TASK_ID=\"x\""));
        let k8s = [("JOB_COMPLETION_INDEX", "4")];
        assert_eq!(p("auto/5", &k8s), Ok(Shard { k: 4, n: 5 }));
        assert!(p("auto", &k8s).unwrap_err().contains("auto/N"));
        assert!(p("auto/4", &k8s).unwrap_err().contains("index < 4"));
        assert!(p("auto", &[])
            .unwrap_err()
            .contains("neither SLURM_ARRAY_TASK_ID"));
        assert!(p("auto/0", &k8s).is_err() && p("autox", &k8s).is_err());
    }
}
