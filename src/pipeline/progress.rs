//! Stage timings and the progress callback.
//!
//! The library never prints: a caller that wants to show progress (the CLI's stage line,
//! `batch`'s per-case lines) implements [`Progress`] and hands it to [`Timings`]; every
//! stage tells it when it starts (with the steps it will count), each step and phase,
//! and when it finishes.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

/// Told of the pipeline's progress. Calls come from the thread running the case, once
/// per timed stage as it finishes, in the order of the report's `timings_s`; they must
/// be cheap.
pub trait Progress: Send + Sync {
    /// Stage `stage` (`load`, `labels`, `extract`, `components`, `smooth`, `decimate`,
    /// `remesh`, `write`, `measure`) finished.
    fn stage_finished(&self, stage: &str);

    /// Stage `stage` starts and will report `steps` steps of `unit` (`labels`,
    /// `patches`, `surfaces`, ...) through [`Progress::stage_step`]; `steps` is 0 when
    /// the stage cannot count its work in advance (it may still report its phases).
    fn stage_started(&self, _stage: &str, _steps: usize, _unit: &str) {}

    /// `done` steps of the running stage `stage` are finished. Calls may come from any
    /// thread of the stage, so two may arrive out of order.
    fn stage_step(&self, _stage: &str, _done: usize) {}

    /// The running stage `stage` entered its phase `phase` (the shared route's `smooth`:
    /// `setup`, `guard`, `smooth`, `volume`, `voxel repair`, `verify`; its `decimate`:
    /// `protect`, `collapse`).
    fn stage_phase(&self, _stage: &str, _phase: &str) {}

    /// True when the caller wants the run to stop (e.g. Ctrl-C in Python). The pipeline
    /// asks between stages and then returns [`crate::error::Error::Interrupted`] without
    /// writing anything more; a stage already running finishes first.
    fn cancelled(&self) -> bool {
        false
    }
}

/// Stage timings in seconds, in execution order, and whom to tell when a stage ends.
#[derive(Clone, Default)]
pub struct Timings {
    stages: Vec<(String, f64)>,
    progress: Option<Arc<dyn Progress>>,
    /// When each phase of a stage began and each stage ended, in order
    /// ([`Timings::phases_json`]).
    marks: Arc<Mutex<Vec<Mark>>>,
}

/// A phase of `stage` began (`phase` its name), or the stage ended (`phase` `None`).
#[derive(Clone, Debug)]
struct Mark {
    stage: &'static str,
    phase: Option<&'static str>,
    at: Instant,
}

impl std::fmt::Debug for Timings {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Timings")
            .field("stages", &self.stages)
            .field("progress", &self.progress.is_some())
            .finish()
    }
}

impl Timings {
    /// No stage yet; `progress` is told of every stage from now on.
    pub fn with_progress(progress: Arc<dyn Progress>) -> Timings {
        Timings {
            progress: Some(progress),
            ..Default::default()
        }
    }

    /// Adds the time since `t` to `stage` (and tells the progress callback, if any). A
    /// stage timed twice (e.g. `labels` per label) adds up.
    pub fn add(&mut self, stage: &str, t: Instant) {
        if let Some(p) = &self.progress {
            p.stage_finished(stage);
        }
        let now = Instant::now();
        let s = (now - t).as_secs_f64();
        if let Ok(mut m) = self.marks.lock() {
            // The open phase of this stage ends with it.
            if let Some(k) = m.last().filter(|k| k.phase.is_some() && k.stage == stage) {
                let stage = k.stage;
                m.push(Mark {
                    stage,
                    phase: None,
                    at: now,
                });
            }
        }
        if let Some(e) = self.stages.iter_mut().find(|(n, _)| n == stage) {
            e.1 += s;
        } else {
            self.stages.push((stage.to_string(), s));
        }
    }

    /// Tells the progress callback that `stage` starts in `steps` steps of `unit`
    /// ([`Progress::stage_started`]); the returned counter reports each finished step.
    pub fn start(&self, stage: &'static str, steps: usize, unit: &str) -> Steps {
        if let Some(p) = &self.progress {
            p.stage_started(stage, steps, unit);
        }
        Steps {
            progress: self.progress.clone(),
            stage,
            done: AtomicUsize::new(0),
            marks: self.marks.clone(),
        }
    }

    /// [`crate::error::Error::Interrupted`] when the progress callback says the caller
    /// cancelled the run ([`Progress::cancelled`]).
    pub fn check_cancelled(&self) -> crate::error::Result<()> {
        match &self.progress {
            Some(p) if p.cancelled() => Err(crate::error::Error::Interrupted),
            _ => Ok(()),
        }
    }

    /// `(stage, seconds)` in execution order.
    pub fn stages(&self) -> &[(String, f64)] {
        &self.stages
    }

    /// The report's `timings_s`.
    pub fn to_json(&self) -> serde_json::Map<String, serde_json::Value> {
        self.stages
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::json!(v)))
            .collect()
    }

    /// The report's `phase_timings_s`: per stage that reported phases ([`Steps::phase`]),
    /// seconds per phase, a phase lasting from its start to the next phase's or the
    /// stage's end (a phase entered twice adds up). The phases of a stage add up to its
    /// `timings_s` entry but for what the stage did before its first phase.
    pub fn phases_json(&self) -> serde_json::Map<String, serde_json::Value> {
        let marks = match self.marks.lock() {
            Ok(m) => m.clone(),
            Err(_) => return Default::default(),
        };
        let mut out: Vec<(&str, Vec<(&str, f64)>)> = Vec::new();
        for (k, next) in marks.iter().zip(marks.iter().skip(1)) {
            let Some(phase) = k.phase else { continue };
            let s = (next.at - k.at).as_secs_f64();
            if out.last().is_none_or(|(st, _)| *st != k.stage) {
                out.push((k.stage, Vec::new()));
            }
            let list = &mut out.last_mut().expect("pushed").1;
            match list.iter_mut().find(|(p, _)| *p == phase) {
                Some(e) => e.1 += s,
                None => list.push((phase, s)),
            }
        }
        let mut map = serde_json::Map::new();
        for (stage, list) in out {
            let entry = map
                .entry(stage.to_string())
                .or_insert_with(|| serde_json::Value::Object(Default::default()));
            if let serde_json::Value::Object(o) = entry {
                for (p, s) in list {
                    let v = o.get(p).and_then(|v| v.as_f64()).unwrap_or(0.0) + s;
                    o.insert(p.to_string(), serde_json::json!(v));
                }
            }
        }
        map
    }
}

/// The steps of a running stage ([`Timings::start`]): [`Steps::step`] once per finished
/// step, from any thread; [`Steps::phase`] when the stage enters a phase.
pub struct Steps {
    progress: Option<Arc<dyn Progress>>,
    stage: &'static str,
    done: AtomicUsize,
    marks: Arc<Mutex<Vec<Mark>>>,
}

impl Steps {
    /// One more step finished.
    pub fn step(&self) {
        if let Some(p) = &self.progress {
            let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
            p.stage_step(self.stage, d);
        }
    }

    /// The stage now knows its work: `steps` steps of `unit`
    /// ([`Progress::stage_started`] again; the count starts from 0).
    pub fn restart(&self, steps: usize, unit: &str) {
        self.done.store(0, Ordering::Relaxed);
        if let Some(p) = &self.progress {
            p.stage_started(self.stage, steps, unit);
        }
    }

    /// The stage entered `phase` (timed in the report's `phase_timings_s`).
    pub fn phase(&self, phase: &'static str) {
        if let Ok(mut m) = self.marks.lock() {
            m.push(Mark {
                stage: self.stage,
                phase: Some(phase),
                at: Instant::now(),
            });
        }
        if let Some(p) = &self.progress {
            p.stage_phase(self.stage, phase);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn phases_add_up_within_their_stage() {
        let mut t = Timings::default();
        let t0 = Instant::now();
        let steps = t.start("smooth", 0, "");
        steps.phase("setup");
        std::thread::sleep(std::time::Duration::from_millis(20));
        steps.phase("guard");
        std::thread::sleep(std::time::Duration::from_millis(10));
        steps.phase("setup");
        std::thread::sleep(std::time::Duration::from_millis(10));
        // Another stage timed meanwhile does not end the open phase.
        t.add("labels", Instant::now());
        t.add("smooth", t0);
        let t1 = Instant::now();
        t.start("write", 0, "");
        t.add("write", t1);
        let ph = t.phases_json();
        let st = t.to_json();
        assert_eq!(ph.keys().collect::<Vec<_>>(), ["smooth"], "{ph:?}");
        let s = ph["smooth"].as_object().unwrap();
        assert_eq!(s.keys().collect::<Vec<_>>(), ["guard", "setup"], "{s:?}");
        let (setup, guard) = (s["setup"].as_f64().unwrap(), s["guard"].as_f64().unwrap());
        assert!(setup >= 0.030 && guard >= 0.010, "{s:?}");
        assert!(
            setup + guard <= st["smooth"].as_f64().unwrap() + 1e-9,
            "{s:?} {st:?}"
        );
    }
}
