//! The inference queue: admission (bounded depth, shedding with RESOURCE_EXHAUSTED, refusal after
//! shutdown) and hand-over of queued jobs to the workers.
//!
//! Depth counts steps (a stateless plan counts one) from submission until the scheduler releases
//! them, answered or failed, so it covers both waiting and being decided. What a worker does
//! with the jobs it takes is the [scheduler](super::scheduler)'s business.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, TryLockError};
use std::time::{Duration, Instant};

use diar::planner::{EpisodeOptions, Plan};
use tokio::sync::oneshot;
use tracing::Span;

use crate::episodes::{EpisodeEntry, InFlight, StepOutcome, lock};
use crate::metrics::Metrics;
use crate::registry::LoadedModel;
use crate::status::ServeError;

/// One episode step to decide.
#[derive(Debug)]
pub struct ActItem {
    /// The episode.
    pub entry: Arc<EpisodeEntry>,
    /// Its observation (already validated).
    pub observation: Vec<f32>,
    /// The step index the caller expects, if it said.
    pub step: Option<u64>,
    /// Keeps the reaper away until the step is done.
    pub in_flight: InFlight,
}

/// A stateless plan's answer.
#[derive(Debug)]
pub struct PlanOutcome {
    /// The plan.
    pub plan: Plan,
    /// Time spent queued.
    pub queue_time: Duration,
}

/// The answer to one call's steps: one result per item, in order.
pub(super) type ActReply = oneshot::Sender<Vec<Result<StepOutcome, ServeError>>>;

/// The steps of one Act or ActBatch call (or one stream message).
pub(super) struct ActJob {
    pub(super) items: Vec<ActItem>,
    pub(super) arrived: Instant,
    pub(super) deadline: Option<Instant>,
    pub(super) span: Span,
    pub(super) reply: ActReply,
}

/// One stateless plan.
pub(super) struct PlanJob {
    pub(super) model: Arc<LoadedModel>,
    pub(super) observation: Vec<f32>,
    pub(super) options: EpisodeOptions,
    pub(super) seed: u64,
    pub(super) arrived: Instant,
    pub(super) deadline: Option<Instant>,
    pub(super) span: Span,
    pub(super) reply: oneshot::Sender<Result<PlanOutcome, ServeError>>,
}

pub(super) enum Job {
    Act(ActJob),
    Plan(PlanJob),
}

/// A job with its size in queue rows and when it was queued.
pub(super) struct Queued {
    pub(super) job: Job,
    pub(super) rows: usize,
    pub(super) enqueued: Instant,
}

/// The bounded queue the handlers submit to and the workers take from.
#[derive(Debug)]
pub(super) struct Queue {
    tx: Mutex<Option<mpsc::Sender<Queued>>>,
    rx: Mutex<mpsc::Receiver<Queued>>,
    depth: AtomicUsize,
    max_queue: usize,
    max_batch: usize,
    max_queue_delay: Duration,
    metrics: Metrics,
}

impl Queue {
    /// An open queue of at most `max_queue` rows; [`Queue::take`] hands out up to `max_batch`
    /// rows, an idle worker waiting up to `max_queue_delay` for batch-mates.
    pub(super) fn new(max_queue: usize, max_batch: usize, max_queue_delay: Duration, metrics: Metrics) -> Self {
        let (tx, rx) = mpsc::channel();
        Self {
            tx: Mutex::new(Some(tx)),
            rx: Mutex::new(rx),
            depth: AtomicUsize::new(0),
            max_queue,
            max_batch,
            max_queue_delay,
            metrics,
        }
    }

    /// Queues `job` of `rows` rows: RESOURCE_EXHAUSTED when it does not fit (a single call larger
    /// than the whole queue still runs when the queue is empty), UNAVAILABLE once closed.
    pub(super) fn submit(&self, job: Job, rows: usize) -> Result<(), ServeError> {
        let before = self.depth.fetch_add(rows, Ordering::AcqRel);
        if before > 0 && before + rows > self.max_queue {
            self.depth.fetch_sub(rows, Ordering::AcqRel);
            return Err(ServeError::QueueFull(before));
        }
        self.metrics.queued(rows);
        let sent = match lock(&self.tx).as_ref() {
            Some(tx) => tx.send(Queued { job, rows, enqueued: Instant::now() }).is_ok(),
            None => false,
        };
        if !sent {
            self.release(rows);
            return Err(ServeError::ShuttingDown);
        }
        Ok(())
    }

    /// Gives back `rows` rows (their steps are answered or failed).
    pub(super) fn release(&self, rows: usize) {
        self.depth.fetch_sub(rows, Ordering::AcqRel);
        self.metrics.dequeued(rows);
    }

    /// Closes the queue: what is queued is still taken, nothing new is admitted.
    pub(super) fn close(&self) {
        lock(&self.tx).take();
    }

    /// Takes up to `max_batch` queued rows (the rest stays for other workers): blocking (with
    /// the batching delay) when the worker holds nothing (`pending` 0), else only what is
    /// already queued (waiting up to 1 ms for one when `stalled`), and nothing while another
    /// worker holds the queue. `None` when the queue is closed and the worker holds nothing.
    pub(super) fn take(&self, pending: usize, stalled: bool) -> Option<Vec<Queued>> {
        let idle = pending == 0;
        // Only an idle worker may wait for the receiver: the worker holding it may be blocked in
        // `recv` on an empty queue, and a worker with steps in hand must not wait behind it (that
        // starved multi-pass calls until some other call arrived).
        let rx = if idle {
            lock(&self.rx)
        } else {
            match self.rx.try_lock() {
                Ok(rx) => rx,
                Err(TryLockError::Poisoned(p)) => p.into_inner(),
                Err(TryLockError::WouldBlock) => {
                    if stalled {
                        std::thread::sleep(Duration::from_millis(1));
                    }
                    return Some(Vec::new());
                }
            }
        };
        let mut batch = Vec::new();
        let mut rows = 0;
        if stalled && !idle {
            if let Ok(q) = rx.recv_timeout(Duration::from_millis(1)) {
                batch.push(q);
            }
        } else if idle {
            let first = rx.recv().ok()?;
            rows += first.rows;
            batch.push(first);
            let until = Instant::now() + self.max_queue_delay;
            while rows < self.max_batch {
                let now = Instant::now();
                let next = if now >= until { rx.try_recv().ok() } else { rx.recv_timeout(until - now).ok() };
                match next {
                    Some(q) => {
                        rows += q.rows;
                        batch.push(q);
                    }
                    None => break,
                }
            }
        }
        // Leave the rest for other workers.
        while rows < self.max_batch {
            let Ok(q) = rx.try_recv() else { break };
            rows += q.rows;
            batch.push(q);
        }
        Some(batch)
    }
}
