//! Inference off the async runtime: dedicated worker threads fed by a queue, coalescing
//! concurrent steps into batched [`Planner::act_batch`] calls.
//!
//! Handlers submit jobs (the steps of one Act or ActBatch call, or one stateless plan) and await
//! a oneshot answer. An idle worker takes the first queued job and whatever else is queued
//! (waiting up to `max_queue_delay` for more), up to `max_batch` steps; a busy one takes what
//! arrived since its last pass. Each pass then
//! 1. fails the undecided steps of calls whose caller has gone or whose deadline has passed
//!    (those are never decided, so their episodes are untouched);
//! 2. decides every pending step predicted not to re-plan, in one [`Planner::act_batch`] call per
//!    planner (model version), chunked to `max_batch`, and answers those calls at once;
//! 3. decides the predicted re-plans (no plan yet, or the plan's H actions spent) in arrival
//!    order, up to `max_plan_rows` sampled latents (at least one step);
//! 4. runs one stateless plan.
//!
//! So a step that only executes its current plan (well under a millisecond) waits behind at most
//! one re-plan pass, and re-plans are still batched. Revaluation re-plans cannot be predicted
//! without evaluating V, so they run with the plain steps. Only the earliest pending step of an
//! episode is eligible in a pass, which keeps each episode's steps in arrival order. Several
//! workers lock episodes in address order, so they never deadlock.
//!
//! The queue is bounded in steps (waiting or being decided): a submit beyond `max_queue` is
//! RESOURCE_EXHAUSTED.

use std::collections::{HashSet, VecDeque};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use diar::planner::{Episode, EpisodeOptions, Plan, Planner};
use tokio::sync::oneshot;
use tracing::Span;

use crate::episodes::{EpisodeCore, EpisodeEntry, InFlight, StepOutcome, lock};
use crate::metrics::Metrics;
use crate::registry::LoadedModel;
use crate::status::ServeError;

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
    /// Latent rows (sum of `num_samples`) per pass of predicted re-plans.
    pub max_plan_rows: usize,
}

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

type ActReply = oneshot::Sender<Vec<Result<StepOutcome, ServeError>>>;

struct ActJob {
    items: Vec<ActItem>,
    arrived: Instant,
    deadline: Option<Instant>,
    span: Span,
    reply: Option<ActReply>,
}

struct PlanJob {
    model: Arc<LoadedModel>,
    observation: Vec<f32>,
    options: EpisodeOptions,
    seed: u64,
    arrived: Instant,
    deadline: Option<Instant>,
    span: Span,
    reply: oneshot::Sender<Result<PlanOutcome, ServeError>>,
}

enum Job {
    Act(ActJob),
    Plan(PlanJob),
}

struct Queued {
    job: Job,
    rows: usize,
    enqueued: Instant,
}

/// The worker threads and their queue.
#[derive(Debug)]
pub struct WorkerPool {
    tx: Mutex<Option<mpsc::Sender<Queued>>>,
    depth: Arc<AtomicUsize>,
    max_queue: usize,
    handles: Mutex<Vec<JoinHandle<()>>>,
    metrics: Metrics,
}

impl WorkerPool {
    /// Starts `cfg.workers` threads.
    pub fn start(cfg: WorkerConfig, metrics: Metrics) -> std::io::Result<Self> {
        let (tx, rx) = mpsc::channel::<Queued>();
        let rx = Arc::new(Mutex::new(rx));
        let depth = Arc::new(AtomicUsize::new(0));
        let mut handles = Vec::with_capacity(cfg.workers);
        for i in 0..cfg.workers {
            let (rx, depth, cfg, metrics) = (Arc::clone(&rx), Arc::clone(&depth), cfg.clone(), metrics.clone());
            handles.push(
                std::thread::Builder::new()
                    .name(format!("diar-worker-{i}"))
                    .spawn(move || run(&rx, &depth, &cfg, &metrics))?,
            );
        }
        Ok(Self { tx: Mutex::new(Some(tx)), depth, max_queue: cfg.max_queue, handles: Mutex::new(handles), metrics })
    }

    fn submit(&self, job: Job, rows: usize) -> Result<(), ServeError> {
        let before = self.depth.fetch_add(rows, Ordering::AcqRel);
        // A single call larger than the queue still runs when the queue is empty.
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
            self.depth.fetch_sub(rows, Ordering::AcqRel);
            self.metrics.dequeued(rows);
            return Err(ServeError::ShuttingDown);
        }
        Ok(())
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
        self.submit(Job::Act(ActJob { items, arrived, deadline, span: Span::current(), reply: Some(reply) }), rows)?;
        rx.await.map_err(|_| ServeError::Internal("the inference worker stopped before answering".into()))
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
        self.submit(Job::Plan(job), 1)?;
        rx.await.map_err(|_| ServeError::Internal("the inference worker stopped before answering".into()))?
    }

    /// Closes the queue: workers finish what is queued, then exit. Blocks until they have.
    pub fn shutdown(&self) {
        lock(&self.tx).take();
        let handles: Vec<JoinHandle<()>> = lock(&self.handles).drain(..).collect();
        for h in handles {
            if h.join().is_err() {
                tracing::error!("an inference worker thread panicked");
            }
        }
    }
}

fn run(rx: &Mutex<mpsc::Receiver<Queued>>, depth: &AtomicUsize, cfg: &WorkerConfig, metrics: &Metrics) {
    let mut w = WorkerState { acts: Vec::new(), plans: VecDeque::new(), depth, metrics };
    let mut stalled = false;
    loop {
        // Admit: block for work when idle (gathering batch-mates for `max_queue_delay`), else take
        // whatever arrived since the last pass.
        let pending =
            w.acts.iter().map(|a| a.results.iter().filter(|r| r.is_none()).count()).sum::<usize>() + w.plans.len();
        let Some(incoming) = take_queued(rx, cfg, pending, stalled) else {
            return; // queue closed and nothing pending
        };
        w.admit(incoming);
        // A panic (a bug) fails the pending calls (their reply senders drop), not the worker.
        match catch_unwind(AssertUnwindSafe(|| w.pass(cfg))) {
            // Pending steps all locked by other workers: wait a little before looking again.
            Ok(progressed) => stalled = !progressed,
            Err(panic) => {
                let msg = panic
                    .downcast_ref::<&str>()
                    .map(|s| s.to_string())
                    .or_else(|| panic.downcast_ref::<String>().cloned())
                    .unwrap_or_default();
                tracing::error!(panic = %msg, "inference pass panicked; the pending calls failed");
                w.fail_all();
            }
        }
    }
}

/// Takes up to `max_batch` queued steps (the rest stays for other workers): blocking (with the
/// batching delay) when the worker holds none (`pending` 0), else only those already queued
/// (waiting up to 1 ms for one when `stalled`), and none while another worker holds the queue.
/// `None` when the queue is closed and the worker holds nothing.
fn take_queued(
    rx: &Mutex<mpsc::Receiver<Queued>>,
    cfg: &WorkerConfig,
    pending: usize,
    stalled: bool,
) -> Option<Vec<Queued>> {
    let idle = pending == 0;
    // Only an idle worker may wait for the receiver: the worker holding it may be blocked in
    // `recv` on an empty queue, and a worker with steps in hand must not wait behind it (that
    // starved multi-pass calls until some other call arrived).
    let rx = if idle {
        lock(rx)
    } else {
        match rx.try_lock() {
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
        let until = Instant::now() + cfg.max_queue_delay;
        while rows < cfg.max_batch {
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
    while rows < cfg.max_batch {
        let Ok(q) = rx.try_recv() else { break };
        rows += q.rows;
        batch.push(q);
    }
    Some(batch)
}

struct LiveAct {
    job: ActJob,
    reply: Option<ActReply>,
    enqueued: Instant,
    results: Vec<Option<Result<StepOutcome, ServeError>>>,
}

impl LiveAct {
    fn done(&self) -> bool {
        self.results.iter().all(Option::is_some)
    }
}

/// What one worker holds between passes.
struct WorkerState<'a> {
    acts: Vec<LiveAct>,
    plans: VecDeque<(PlanJob, Instant)>,
    depth: &'a AtomicUsize,
    metrics: &'a Metrics,
}

impl WorkerState<'_> {
    fn release(&self, rows: usize) {
        self.depth.fetch_sub(rows, Ordering::AcqRel);
        self.metrics.dequeued(rows);
    }

    fn admit(&mut self, incoming: Vec<Queued>) {
        for q in incoming {
            match q.job {
                Job::Act(mut job) => {
                    let reply = job.reply.take();
                    let results = (0..job.items.len()).map(|_| None).collect();
                    self.acts.push(LiveAct { job, reply, enqueued: q.enqueued, results });
                }
                Job::Plan(job) => self.plans.push_back((job, q.enqueued)),
            }
        }
    }

    /// Answers every finished call, and fails the undecided steps of calls whose caller has gone
    /// or whose deadline has passed (those steps are never decided: their episodes are untouched).
    fn settle(&mut self) {
        let now = Instant::now();
        let mut i = 0;
        while i < self.acts.len() {
            let a = &mut self.acts[i];
            let gone = a.reply.as_ref().is_some_and(|r| r.is_closed());
            let expired = a.job.deadline.is_some_and(|d| now >= d);
            if !a.done() && (gone || expired) {
                let elapsed = a.job.arrived.elapsed();
                for r in a.results.iter_mut().filter(|r| r.is_none()) {
                    *r = Some(Err(ServeError::DeadlineExceeded(elapsed)));
                }
            }
            if a.done() {
                let mut a = self.acts.swap_remove(i);
                self.release(a.job.items.len());
                if let Some(reply) = a.reply.take() {
                    let results = std::mem::take(&mut a.results);
                    let _ = reply.send(results.into_iter().map(|r| r.expect("done. This is a bug.")).collect());
                }
            } else {
                i += 1;
            }
        }
        // Keep arrival order for fairness after swap_remove.
        self.acts.sort_by_key(|a| a.enqueued);
    }

    /// One scheduling pass: every pending plain step in one forward pass per model, then one pass
    /// of re-planning steps within the row budget, then one stateless plan. Plain steps (a few
    /// hundred µs) thus never wait behind more than one re-plan pass.
    fn pass(&mut self, cfg: &WorkerConfig) -> bool {
        self.settle();
        let (plain, replan) = self.eligible();
        let progressed = !plain.is_empty() || !replan.is_empty() || !self.plans.is_empty();
        if !plain.is_empty() {
            self.decide(&plain, cfg);
            self.answer_finished();
        }
        if !replan.is_empty() {
            // Re-plans cost `num_samples` latent rows each; take them in arrival order up to the
            // budget (at least one).
            let mut rows = 0;
            let mut take = Vec::new();
            for (j, i, cost) in replan {
                if !take.is_empty() && rows + cost > cfg.max_plan_rows {
                    break;
                }
                rows += cost;
                take.push((j, i));
            }
            self.decide(&take, cfg);
            self.answer_finished();
        }
        if let Some((job, enqueued)) = self.plans.pop_front() {
            let waited = enqueued.elapsed();
            self.metrics.queue_wait(waited);
            // Out of the queue before the answer goes out, so that a client that has its answer
            // never reads a queue depth still counting it.
            self.release(1);
            run_plan(job, waited);
        }
        self.settle();
        progressed
    }

    /// Sends the answer of every call whose steps are all decided (without reordering `acts`,
    /// so indices taken before stay valid).
    fn answer_finished(&mut self) {
        for a in self.acts.iter_mut().filter(|a| a.done()) {
            if let Some(reply) = a.reply.take() {
                let results = std::mem::take(&mut a.results);
                let _ = reply.send(results.into_iter().map(|r| r.expect("done. This is a bug.")).collect());
            }
        }
    }

    /// The first undecided step of each episode, split into predicted plain steps and predicted
    /// re-plans (no plan yet, or the plan's H actions are spent), with their latent-row cost.
    /// Revaluation re-plans cannot be predicted and run with the plain steps.
    #[allow(clippy::type_complexity)]
    fn eligible(&self) -> (Vec<(usize, usize)>, Vec<(usize, usize, usize)>) {
        let mut seen = HashSet::new();
        let (mut plain, mut replan) = (Vec::new(), Vec::new());
        for (j, a) in self.acts.iter().enumerate() {
            for (i, item) in a.job.items.iter().enumerate() {
                if a.results[i].is_some() || !seen.insert(Arc::as_ptr(&item.entry) as usize) {
                    continue;
                }
                // Another worker may be deciding this episode: leave it for the next pass.
                let core = match item.entry.core.try_lock() {
                    Ok(core) => core,
                    Err(TryLockError::Poisoned(p)) => p.into_inner(),
                    Err(TryLockError::WouldBlock) => continue,
                };
                let horizon = item.entry.model.manifest().horizon;
                let next = core.episode.counters().steps;
                let is_replay = item.step.is_some_and(|s| s != next);
                let replans = match &core.last {
                    _ if is_replay => false,
                    None => true,
                    Some((_, out)) => out.decision.plan_step + 1 >= horizon,
                };
                if replans {
                    replan.push((j, i, item.entry.options.num_samples));
                } else {
                    plain.push((j, i));
                }
            }
        }
        (plain, replan)
    }

    fn decide(&mut self, items: &[(usize, usize)], cfg: &WorkerConfig) {
        let span = tracing::debug_span!("pass", steps = items.len());
        for &(j, _) in items {
            span.follows_from(self.acts[j].job.span.id());
        }
        let _enter = span.enter();
        let mut groups: Vec<Vec<(usize, usize)>> = Vec::new();
        for &(j, i) in items {
            let planner = Arc::as_ptr(&self.acts[j].job.items[i].entry.model.planner);
            let same = |g: &Vec<(usize, usize)>| {
                Arc::as_ptr(&self.acts[g[0].0].job.items[g[0].1].entry.model.planner) == planner
            };
            match groups.iter().position(same) {
                Some(k) => groups[k].push((j, i)),
                None => groups.push(vec![(j, i)]),
            }
        }
        for group in groups {
            for chunk in group.chunks(cfg.max_batch) {
                decide_chunk(&mut self.acts, chunk, self.metrics);
            }
        }
    }

    /// Fails everything pending (after a panic).
    fn fail_all(&mut self) {
        let rows: usize = self.acts.iter().map(|a| a.job.items.len()).sum::<usize>() + self.plans.len();
        self.acts.clear();
        self.plans.clear();
        self.release(rows);
    }
}

/// One forward pass over distinct episodes of one planner.
fn decide_chunk(acts: &mut [LiveAct], chunk: &[(usize, usize)], metrics: &Metrics) {
    let mut order = chunk.to_vec();
    order.sort_by_key(|&(j, i)| Arc::as_ptr(&acts[j].job.items[i].entry) as usize);
    let entries: Vec<Arc<EpisodeEntry>> = order.iter().map(|&(j, i)| Arc::clone(&acts[j].job.items[i].entry)).collect();
    let mut guards: Vec<MutexGuard<'_, EpisodeCore>> = entries.iter().map(|e| lock(&e.core)).collect();
    let now = Instant::now();
    for &(j, _) in &order {
        metrics.queue_wait(now.saturating_duration_since(acts[j].enqueued));
    }

    // Step-index checks and replays; what is left is computed.
    let mut compute: Vec<usize> = Vec::new();
    for (k, &(j, i)) in order.iter().enumerate() {
        let item = &acts[j].job.items[i];
        let next = guards[k].episode.counters().steps;
        let result = if entries[k].is_closed() {
            Some(Err(ServeError::EpisodeNotFound { id: entries[k].id.clone(), why: "ended" }))
        } else {
            match item.step {
                None => None,
                Some(s) if s == next => None,
                Some(s) if s + 1 == next => match &guards[k].last {
                    Some((obs, out)) if out.step == s && *obs == item.observation => Some(Ok(StepOutcome {
                        replayed: true,
                        server_time: now.saturating_duration_since(acts[j].job.arrived),
                        queue_time: now.saturating_duration_since(acts[j].enqueued),
                        ..out.clone()
                    })),
                    _ => Some(Err(ServeError::StepMismatch(format!(
                        "step {s} was already decided for a different observation; the next step is {next}"
                    )))),
                },
                Some(s) => Some(Err(ServeError::StepMismatch(match next {
                    0 => format!("got {s}, the episode's next step is 0"),
                    _ => format!("got {s}, expected {next} (the next step) or {} (a retry of the last)", next - 1),
                }))),
            }
        };
        match result {
            Some(r) => acts[j].results[i] = Some(r),
            None => compute.push(k),
        }
    }
    if compute.is_empty() {
        return;
    }

    let planner: Arc<Planner> = Arc::clone(&entries[compute[0]].model.planner);
    let decisions = {
        let observations: Vec<&[f32]> =
            compute.iter().map(|&k| acts[order[k].0].job.items[order[k].1].observation.as_slice()).collect();
        let mut episodes: Vec<&mut Episode> =
            guards.iter_mut().enumerate().filter(|(k, _)| compute.contains(k)).map(|(_, g)| &mut g.episode).collect();
        planner.act_batch(&mut episodes, &observations)
    };
    metrics.batch(compute.len());
    let done = Instant::now();
    for (&k, decision) in compute.iter().zip(decisions) {
        let (j, i) = order[k];
        let live = &mut acts[j];
        match decision {
            Ok(decision) => {
                let counters = guards[k].episode.counters();
                let out = StepOutcome {
                    step: counters.steps - 1,
                    server_time: done.saturating_duration_since(live.job.arrived),
                    queue_time: now.saturating_duration_since(live.enqueued),
                    batch_size: compute.len(),
                    replayed: false,
                    decision,
                };
                guards[k].last = Some((live.job.items[i].observation.clone(), out.clone()));
                {
                    let mut st = lock(&entries[k].stats);
                    st.counters = counters;
                    st.all.record(out.server_time);
                    if out.decision.replanned.is_some() {
                        st.replan.record(out.server_time);
                    } else {
                        st.plain.record(out.server_time);
                    }
                }
                let d = &out.decision;
                metrics.step(d.replanned, d.resamples, d.q_spread, out.server_time);
                live.job.span.in_scope(|| {
                    tracing::debug!(step = out.step, replanned = ?d.replanned, batch = out.batch_size, "step decided")
                });
                live.results[i] = Some(Ok(out));
            }
            Err(e) => live.results[i] = Some(Err(e.into())),
        }
    }
}

fn run_plan(job: PlanJob, queue_time: Duration) {
    if job.reply.is_closed() {
        return;
    }
    if job.deadline.is_some_and(|d| Instant::now() >= d) {
        let _ = job.reply.send(Err(ServeError::DeadlineExceeded(job.arrived.elapsed())));
        return;
    }
    let result = job.span.in_scope(|| {
        job.model
            .planner
            .plan(&[job.observation.as_slice()], &job.options, &[job.seed])
            .map_err(ServeError::from)
            .and_then(|mut plans| {
                plans.pop().ok_or_else(|| ServeError::Internal("the planner returned no plan".into()))
            })
            .map(|plan| PlanOutcome { plan, queue_time })
    });
    let _ = job.reply.send(result);
}
