//! The CLI's progress display: for `batch`, on a terminal, one overall bar (done / failed
//! / skipped, ETA) and one line per running case with its last finished stage; otherwise
//! plain log lines on stderr, one per case start and end. For `run`, one line for the
//! running stage (a bar with its steps and ETA, or a spinner with its phase). And the
//! signal handler that asks a batch to stop.

use crate::batch::{self, summary::Status, BatchProgress};
use crate::pipeline;
use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// [`BatchProgress`] on stderr: bars on a terminal, log lines otherwise, nothing when
/// quiet.
pub struct BatchBars {
    multi: Option<MultiProgress>,
    overall: Mutex<Option<ProgressBar>>,
    slots: Mutex<Vec<Option<ProgressBar>>>,
    total: AtomicUsize,
    finished: AtomicUsize,
    counts: Mutex<(usize, usize, usize)>,
    quiet: bool,
}

impl BatchBars {
    /// Bars when stderr is a terminal and not `quiet`.
    pub fn new(quiet: bool) -> BatchBars {
        let tty = std::io::stderr().is_terminal() && !quiet;
        BatchBars {
            multi: tty.then(|| MultiProgress::with_draw_target(ProgressDrawTarget::stderr())),
            overall: Mutex::new(None),
            slots: Mutex::new(Vec::new()),
            total: AtomicUsize::new(0),
            finished: AtomicUsize::new(0),
            counts: Mutex::new((0, 0, 0)),
            quiet,
        }
    }

    fn log(&self, line: String) {
        if self.quiet {
            return;
        }
        match &self.multi {
            Some(m) => {
                let _ = m.println(line);
            }
            None => eprintln!("{line}"),
        }
    }
}

impl BatchProgress for BatchBars {
    fn batch_started(&self, cases: usize, workers: usize) {
        self.total.store(cases, Ordering::Relaxed);
        *self.slots.lock().expect("progress") = vec![None; workers];
        if let Some(m) = &self.multi {
            let b = m.add(ProgressBar::new(cases as u64));
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} cases {msg} [{elapsed} eta {eta}]",
                )
                .expect("template"),
            );
            *self.overall.lock().expect("progress") = Some(b);
        }
    }

    fn case_started(&self, worker: usize, id: &str) {
        match &self.multi {
            Some(m) => {
                let b = m.add(ProgressBar::new_spinner());
                b.set_style(ProgressStyle::with_template("  {spinner} {msg}").expect("template"));
                b.enable_steady_tick(std::time::Duration::from_millis(200));
                b.set_message(format!("{id}: load"));
                if let Some(slot) = self.slots.lock().expect("progress").get_mut(worker) {
                    *slot = Some(b);
                }
            }
            None => self.log(format!("medsurf batch: start {id}")),
        }
    }

    fn stage_finished(&self, worker: usize, id: &str, stage: &str) {
        if let Some(Some(b)) = self.slots.lock().expect("progress").get(worker) {
            b.set_message(format!("{id}: {stage} done"));
        }
    }

    fn case_finished(&self, worker: Option<usize>, id: &str, status: Status, detail: &str) {
        let n = self.finished.fetch_add(1, Ordering::Relaxed) + 1;
        let (d, f, s) = {
            let mut c = self.counts.lock().expect("progress");
            match status {
                Status::Done => c.0 += 1,
                Status::Failed => c.1 += 1,
                _ => c.2 += 1,
            }
            *c
        };
        if let Some(worker) = worker {
            let bar = self
                .slots
                .lock()
                .expect("progress")
                .get_mut(worker)
                .and_then(Option::take);
            if let Some(b) = bar {
                b.finish_and_clear();
                if let Some(m) = &self.multi {
                    m.remove(&b);
                }
            }
        }
        if let Some(o) = self.overall.lock().expect("progress").as_ref() {
            o.set_position(n as u64);
            o.set_message(format!("({d} done, {f} failed, {s} skipped)"));
        }
        let word = match status {
            Status::Done => "done",
            Status::Failed => "failed",
            Status::Skipped => "skipped",
            Status::Left => "left",
        };
        if status == Status::Failed || self.multi.is_none() {
            self.log(format!(
                "medsurf batch: [{n}/{}] {id} {word}{}",
                self.total.load(Ordering::Relaxed),
                if detail.is_empty() {
                    String::new()
                } else {
                    format!(": {detail}")
                }
            ));
        }
    }

    fn batch_finished(&self) {
        if let Some(o) = self.overall.lock().expect("progress").as_ref() {
            o.finish_and_clear();
        }
    }
}

/// `run`'s [`pipeline::Progress`] on stderr: on a terminal (and not quiet) one line for
/// the running stage, a bar with `k/N` steps and the ETA when the stage counts its work
/// (labels, patches, surfaces), a spinner with its phase otherwise; nothing elsewhere.
pub struct RunBar {
    bar: Option<ProgressBar>,
}

impl RunBar {
    /// The line, hidden when stderr is not a terminal or `quiet`; `what` names the job.
    pub fn new(what: &str, quiet: bool) -> RunBar {
        let tty = std::io::stderr().is_terminal() && !quiet;
        let bar = tty.then(|| {
            let b = ProgressBar::with_draw_target(None, ProgressDrawTarget::stderr());
            b.set_style(spinner_style());
            b.set_prefix("load");
            b.set_message(what.to_string());
            b.enable_steady_tick(std::time::Duration::from_millis(120));
            b
        });
        RunBar { bar }
    }

    /// Clears the line (the summary lines follow).
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish_and_clear();
        }
    }
}

fn spinner_style() -> ProgressStyle {
    ProgressStyle::with_template("{prefix:>9} {spinner} {msg} [{elapsed}]").expect("template")
}

impl pipeline::Progress for RunBar {
    fn stage_finished(&self, stage: &str) {
        // The line stays the running stage's (`labels` and `components` finish inside
        // `extract`); its message says what finished.
        if let Some(b) = &self.bar {
            if b.length().is_none() {
                b.set_message(format!("{stage} done"));
            }
        }
    }

    fn stage_started(&self, stage: &str, steps: usize, unit: &str) {
        if let Some(b) = &self.bar {
            b.reset();
            b.set_prefix(stage.to_string());
            if steps > 0 {
                b.set_length(steps as u64);
                b.set_style(
                    ProgressStyle::with_template(
                        "{prefix:>9} {bar:30} {pos}/{len} {msg} [{elapsed} eta {eta}]",
                    )
                    .expect("template"),
                );
                b.set_message(unit.to_string());
            } else {
                b.unset_length();
                b.set_style(spinner_style());
                b.set_message(String::new());
            }
            // Every stage start is drawn: the rate limit (20 Hz) would skip a stage
            // shorter than a frame, and the line would never name it.
            b.force_draw();
        }
    }

    fn stage_step(&self, _stage: &str, _done: usize) {
        if let Some(b) = &self.bar {
            b.inc(1);
        }
    }

    fn stage_phase(&self, _stage: &str, phase: &str) {
        if let Some(b) = &self.bar {
            b.set_message(phase.to_string());
        }
    }
}

/// Installs the SIGINT / SIGTERM handler (once per process): the first signal asks the
/// batch to stop starting cases ([`batch::request_stop`]), a second one exits at once
/// with status 130 (every file under a final name is still whole: they are all written
/// by rename).
pub fn install_signal_handler() {
    static SIGNALS: AtomicUsize = AtomicUsize::new(0);
    let _ = ctrlc::set_handler(|| {
        if SIGNALS.fetch_add(1, Ordering::SeqCst) == 0 {
            batch::request_stop();
            eprintln!(
                "medsurf batch: stopping — no new case starts, running cases finish (signal again to abandon them)"
            );
        } else {
            std::process::exit(130);
        }
    });
}
