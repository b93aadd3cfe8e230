//! Progress of a batch: on a terminal, one overall bar (done / failed / skipped, ETA)
//! and one line per running case with its last finished stage; otherwise plain log
//! lines on stderr, one per case start and end.

use indicatif::{MultiProgress, ProgressBar, ProgressDrawTarget, ProgressStyle};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Mutex;

/// Progress reporter shared by the workers.
pub struct Progress {
    multi: Option<MultiProgress>,
    overall: Option<ProgressBar>,
    slots: Mutex<Vec<Option<ProgressBar>>>,
    total: usize,
    finished: AtomicUsize,
    counts: Mutex<(usize, usize, usize)>,
    quiet: bool,
}

impl Progress {
    /// `total` cases, `workers` slots; bars when stderr is a terminal and not `quiet`.
    pub fn new(total: usize, workers: usize, quiet: bool) -> Progress {
        let tty = std::io::stderr().is_terminal() && !quiet;
        let (multi, overall) = if tty {
            let m = MultiProgress::with_draw_target(ProgressDrawTarget::stderr());
            let b = m.add(ProgressBar::new(total as u64));
            b.set_style(
                ProgressStyle::with_template(
                    "{bar:30} {pos}/{len} cases {msg} [{elapsed} eta {eta}]",
                )
                .expect("template"),
            );
            (Some(m), Some(b))
        } else {
            (None, None)
        };
        Progress {
            multi,
            overall,
            slots: Mutex::new(vec![None; workers]),
            total,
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

    /// A case starts on worker `slot`.
    pub fn start(&self, slot: usize, id: &str) {
        match &self.multi {
            Some(m) => {
                let b = m.add(ProgressBar::new_spinner());
                b.set_style(ProgressStyle::with_template("  {spinner} {msg}").expect("template"));
                b.enable_steady_tick(std::time::Duration::from_millis(200));
                b.set_message(format!("{id}: load"));
                self.slots.lock().expect("progress")[slot] = Some(b);
            }
            None => self.log(format!("medsurf batch: start {id}")),
        }
    }

    /// Stage `stage` of the case on `slot` finished.
    pub fn stage(&self, slot: usize, id: &str, stage: &str) {
        if let Some(Some(b)) = self.slots.lock().expect("progress").get(slot) {
            b.set_message(format!("{id}: {stage} done"));
        }
    }

    /// A case ended (`status` "done", "failed" or "skipped").
    pub fn end(&self, slot: Option<usize>, id: &str, status: &str, detail: &str) {
        let n = self.finished.fetch_add(1, Ordering::Relaxed) + 1;
        let (d, f, s) = {
            let mut c = self.counts.lock().expect("progress");
            match status {
                "done" => c.0 += 1,
                "failed" => c.1 += 1,
                _ => c.2 += 1,
            }
            *c
        };
        if let Some(slot) = slot {
            if let Some(b) = self.slots.lock().expect("progress")[slot].take() {
                b.finish_and_clear();
                if let Some(m) = &self.multi {
                    m.remove(&b);
                }
            }
        }
        if let Some(o) = &self.overall {
            o.set_position(n as u64);
            o.set_message(format!("({d} done, {f} failed, {s} skipped)"));
        }
        if status == "failed" || self.multi.is_none() {
            self.log(format!(
                "medsurf batch: [{n}/{}] {id} {status}{}",
                self.total,
                if detail.is_empty() {
                    String::new()
                } else {
                    format!(": {detail}")
                }
            ));
        }
    }

    /// A plain message.
    pub fn message(&self, line: String) {
        self.log(line);
    }

    /// Removes the bars.
    pub fn finish(&self) {
        if let Some(o) = &self.overall {
            o.finish_and_clear();
        }
    }
}
