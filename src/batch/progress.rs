//! What a batch tells its caller while it runs. The library never prints: the CLI
//! implements [`BatchProgress`] (bars on a terminal, log lines otherwise) and hands it
//! to [`super::run_batch_with`]; [`Silent`] tells nobody.
//!
//! Calls come from the worker threads (hence `Send + Sync`), in this order per case:
//! [`BatchProgress::case_started`], any number of [`BatchProgress::stage_finished`],
//! then [`BatchProgress::case_finished`]; a skipped case gets only `case_finished`.

use super::summary::Status;

/// Told of a batch's progress; every method has a do-nothing default.
pub trait BatchProgress: Send + Sync {
    /// The batch starts `cases` cases (after the shard filter) on `workers` workers.
    fn batch_started(&self, cases: usize, workers: usize) {
        let _ = (cases, workers);
    }

    /// Case `id` starts on worker `worker` (0-based, `< workers`).
    fn case_started(&self, worker: usize, id: &str) {
        let _ = (worker, id);
    }

    /// Pipeline stage `stage` of case `id` (on `worker`) finished.
    fn stage_finished(&self, worker: usize, id: &str, stage: &str) {
        let _ = (worker, id, stage);
    }

    /// Case `id` ended with `status` ([`Status::Done`], [`Status::Failed`] or
    /// [`Status::Skipped`], the last without a worker); `detail` is the error of a failed
    /// case or the time of a done one.
    fn case_finished(&self, worker: Option<usize>, id: &str, status: Status, detail: &str) {
        let _ = (worker, id, status, detail);
    }

    /// Every case has ended (or the batch was stopped).
    fn batch_finished(&self) {}
}

/// Tells nobody.
#[derive(Debug, Clone, Copy, Default)]
pub struct Silent;

impl BatchProgress for Silent {}
