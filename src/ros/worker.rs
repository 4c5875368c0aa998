//! The node's forecast thread: it owns the live [`Forecaster`] so that no forecast, however
//! long the scene makes it, runs on the node's executor.
//!
//! The executor sends [`Job`]s in sample order (forecaster ops for every accepted sample, a
//! forecast for every due decision) and awaits [`Answer`]s. The thread applies the ops in the
//! order sent, so each forecast sees exactly the samples up to its trigger, as
//! [`crate::advisor::Advisor::on_sample`] would: the answer is the same wherever it is computed.
//! Forecast requests are a bounded queue of one, newest wins: when the thread reaches a
//! request and a later one is already queued, the earlier is answered `Superseded` without
//! being computed. Which requests were computed is timing, so the audit log records it: each
//! decision names its trigger's input index, and a replay recomputes at that index.
//!
//! Ops queue without bound here; the node bounds them by refusing samples at its door while
//! [`ForecastWorker::backlog`] is over its limit. Stopping never waits for the thread:
//! dropping the handle closes the queue, and a forecast in flight is abandoned with the
//! process.

use crate::advisor::{Forecaster, LiveOp, Trigger};
use crate::forecast::Forecast;
use std::collections::VecDeque;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;

/// What the executor asks of the forecast thread, in sample order.
#[derive(Debug, Clone)]
pub enum Job {
    Apply(LiveOp),
    Forecast(Trigger),
}

/// What the forecast thread answers, one per forecast request (and one per failed op).
#[derive(Debug)]
pub enum Answer {
    /// The forecast after the trigger's sample, or why it could not be made.
    Forecast {
        trigger: Trigger,
        result: Result<Box<Forecast>, String>,
    },
    /// Not computed: a later request was already queued when the thread reached it.
    Superseded(Trigger),
    /// An op failed (the forecaster refused a sample): reported, not fatal.
    Failed(String),
}

/// The executor's handle on the forecast thread.
pub struct ForecastWorker {
    jobs: mpsc::Sender<Job>,
    answers: async_channel::Receiver<Answer>,
    backlog: Arc<AtomicUsize>,
}

impl ForecastWorker {
    /// Starts the thread with `forecaster` (fresh: no op applied yet).
    pub fn spawn(mut forecaster: Forecaster) -> std::io::Result<ForecastWorker> {
        let (jobs, rx) = mpsc::channel::<Job>();
        let (tx, answers) = async_channel::unbounded::<Answer>();
        let backlog = Arc::new(AtomicUsize::new(0));
        let pending = Arc::clone(&backlog);
        std::thread::Builder::new()
            .name("faultmargin-forecast".into())
            .spawn(move || {
                let mut queue: VecDeque<Job> = VecDeque::new();
                loop {
                    if queue.is_empty() {
                        match rx.recv() {
                            Ok(job) => queue.push_back(job),
                            Err(_) => return,
                        }
                    }
                    queue.extend(rx.try_iter());
                    let Some(job) = queue.pop_front() else {
                        continue;
                    };
                    pending.fetch_sub(1, Ordering::Relaxed);
                    let answer = match job {
                        Job::Apply(op) => match forecaster.apply(&op) {
                            Ok(()) => continue,
                            Err(e) => Answer::Failed(format!("forecaster refused {op:?}: {e}")),
                        },
                        Job::Forecast(trigger) => {
                            if queue.iter().any(|j| matches!(j, Job::Forecast(_))) {
                                Answer::Superseded(trigger)
                            } else {
                                let result = forecaster
                                    .forecast()
                                    .map(Box::new)
                                    .map_err(|e| e.to_string());
                                Answer::Forecast { trigger, result }
                            }
                        }
                    };
                    if tx.send_blocking(answer).is_err() {
                        return;
                    }
                }
            })?;
        Ok(ForecastWorker {
            jobs,
            answers,
            backlog,
        })
    }

    /// Queues a job; false when the thread is gone.
    pub fn send(&self, job: Job) -> bool {
        self.backlog.fetch_add(1, Ordering::Relaxed);
        if self.jobs.send(job).is_err() {
            self.backlog.fetch_sub(1, Ordering::Relaxed);
            return false;
        }
        true
    }

    /// Jobs sent and not yet taken by the thread.
    pub fn backlog(&self) -> usize {
        self.backlog.load(Ordering::Relaxed)
    }

    /// The answers, for the executor to await.
    pub fn answers(&self) -> async_channel::Receiver<Answer> {
        self.answers.clone()
    }
}
