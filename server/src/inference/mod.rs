//! Inference off the async runtime: dedicated worker threads fed by a bounded queue, coalescing
//! concurrent steps into batched [`Planner::act_batch`](diar::planner::Planner::act_batch) calls.
//!
//! Split as in Hugging Face text-embeddings-inference's router (queue / batching task / backend):
//! - `queue` owns admission: bounded depth in steps (RESOURCE_EXHAUSTED beyond `max_queue`),
//!   refusal after shutdown, and handing queued jobs to a worker (an idle one waits up to
//!   `max_queue_delay` for batch-mates, at most `max_batch` steps);
//! - `scheduler` owns batch formation: per pass, the steps that only execute their plan before
//!   those that re-plan (scheduled, or foreseen from V(s_now) for Adaptive Revaluation), re-plans
//!   within `max_plan_rows`, then one stateless plan;
//! - `lanes` bounds the workers re-planning at once (`replan_workers`), so that with fewer lanes
//!   than workers one is always free for the cheap steps;
//! - `backend` runs one formed batch: episodes locked in address order, each step admitted by
//!   its episode (replays, refusals), the rest decided in one forward pass;
//! - this module owns the threads: the [`WorkerPool`] handlers call, one loop per worker, panic
//!   containment, shutdown.
//!
//! Handlers submit jobs (the steps of one Act or ActBatch call, or one stateless plan) and await
//! a oneshot answer. Several workers never deadlock: they lock episodes in address order and skip
//! an episode another worker holds.

mod backend;
mod lanes;
mod queue;
mod scheduler;

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use diar::planner::EpisodeOptions;
use tokio::sync::oneshot;
use tracing::Span;

pub use queue::{ActItem, PlanOutcome};

use crate::episodes::{StepOutcome, lock};
use crate::metrics::Metrics;
use crate::registry::LoadedModel;
use crate::status::ServeError;
use lanes::Lanes;
use queue::{ActJob, Job, PlanJob, Queue};
use scheduler::{Limits, Scheduler};

/// Worker settings.
#[derive(Debug, Clone)]
pub struct WorkerConfig {
    /// Threads.
    pub workers: usize,
    /// Most steps per forward pass.
    pub max_batch: usize,
    /// Longest wait for batch-mates after the first job.
    pub max_queue_delay: Duration,
    /// Most queued steps.
    pub max_queue: usize,
    /// Latent rows (sum of `num_samples`) per pass of scheduled re-plans.
    pub max_plan_rows: usize,
    /// Most workers running re-plans (and stateless plans) at once.
    pub replan_workers: usize,
}

/// The worker threads and their queue.
#[derive(Debug)]
pub struct WorkerPool {
    queue: Arc<Queue>,
    handles: Mutex<Vec<JoinHandle<()>>>,
}

impl WorkerPool {
    /// Starts `cfg.workers` threads.
    pub fn start(cfg: WorkerConfig, metrics: Metrics) -> std::io::Result<Self> {
        let queue = Arc::new(Queue::new(cfg.max_queue, cfg.max_batch, cfg.max_queue_delay, metrics.clone()));
        let limits = Limits { max_batch: cfg.max_batch, max_plan_rows: cfg.max_plan_rows };
        let lanes = Arc::new(Lanes::new(cfg.replan_workers));
        let mut handles = Vec::with_capacity(cfg.workers);
        for i in 0..cfg.workers {
            let (queue, lanes, metrics) = (Arc::clone(&queue), Arc::clone(&lanes), metrics.clone());
            handles.push(
                std::thread::Builder::new()
                    .name(format!("diar-worker-{i}"))
                    .spawn(move || run(&queue, &lanes, i, &metrics, limits))?,
            );
        }
        Ok(Self { queue, handles: Mutex::new(handles) })
    }

    /// Decides the steps of one call; one result per item, in order.
    pub async fn act(
        &self,
        items: Vec<ActItem>,
        arrived: Instant,
        deadline: Option<Instant>,
    ) -> Result<Vec<Result<StepOutcome, ServeError>>, ServeError> {
        let (reply, rx) = oneshot::channel();
        let rows = items.len();
        self.queue.submit(Job::Act(ActJob { items, arrived, deadline, span: Span::current(), reply }), rows)?;
        rx.await.map_err(|_| stopped())
    }

    /// One stateless plan.
    pub async fn plan(
        &self,
        model: Arc<LoadedModel>,
        observation: Vec<f32>,
        options: EpisodeOptions,
        seed: u64,
        arrived: Instant,
        deadline: Option<Instant>,
    ) -> Result<PlanOutcome, ServeError> {
        let (reply, rx) = oneshot::channel();
        let job = PlanJob { model, observation, options, seed, arrived, deadline, span: Span::current(), reply };
        self.queue.submit(Job::Plan(job), 1)?;
        rx.await.map_err(|_| stopped())?
    }

    /// Closes the queue: workers finish what is queued, then exit. Blocks until they have.
    pub fn shutdown(&self) {
        self.queue.close();
        let handles: Vec<JoinHandle<()>> = lock(&self.handles).drain(..).collect();
        for h in handles {
            if h.join().is_err() {
                tracing::error!("an inference worker thread panicked");
            }
        }
    }
}

fn stopped() -> ServeError {
    ServeError::Internal("the inference worker stopped before answering".into())
}

/// One worker: take from the queue, run a pass, until the queue is closed and nothing is held.
fn run(queue: &Queue, lanes: &Lanes, worker: usize, metrics: &Metrics, limits: Limits) {
    let mut scheduler = Scheduler::new(queue, lanes, worker, metrics, limits);
    let mut stalled = false;
    loop {
        // Block for work when idle (gathering batch-mates), else take whatever arrived since the
        // last pass.
        let Some(incoming) = queue.take(scheduler.pending(), stalled) else {
            return; // queue closed and nothing pending
        };
        scheduler.admit(incoming);
        // A panic (a bug) fails the pending calls (their reply senders drop), not the worker.
        match catch_unwind(AssertUnwindSafe(|| scheduler.pass())) {
            // Pending steps all held by other workers: wait a little before looking again.
            Ok(progressed) => stalled = !progressed,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                tracing::error!(panic = %msg, "inference pass panicked; the pending calls failed");
                scheduler.fail_all();
            }
        }
    }
}
