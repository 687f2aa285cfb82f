//! Executes what the [scheduler](super::scheduler) formed: one batched forward pass over distinct
//! episodes of one planner, or one stateless plan.
//!
//! A pass locks its episodes in address order (so workers sharing episodes never deadlock), asks
//! each episode to [admit](crate::episodes::EpisodeEntry::admit) its step (replays and refusals
//! cost nothing), decides the rest in one [`Planner::act_batch`] call and records each decided
//! step in its episode.

use std::sync::{Arc, MutexGuard};
use std::time::{Duration, Instant};

use diar::planner::{Episode, Planner, PolicyNetworks};
use tracing::Span;

use super::queue::{ActItem, PlanJob, PlanOutcome};
use crate::episodes::{Admission, EpisodeCore, StepOutcome, lock};
use crate::metrics::Metrics;
use crate::status::ServeError;

/// One step of a pass, with the times of the call it belongs to.
pub(super) struct StepRef<'a> {
    pub(super) item: &'a ActItem,
    /// When the call arrived.
    pub(super) arrived: Instant,
    /// When it was queued.
    pub(super) enqueued: Instant,
    /// The call's span.
    pub(super) span: &'a Span,
}

/// Decides `steps` (distinct episodes, one planner) in one forward pass; one result per step,
/// in order.
pub(super) fn decide(steps: &[StepRef<'_>], metrics: &Metrics) -> Vec<Result<StepOutcome, ServeError>> {
    let mut order: Vec<usize> = (0..steps.len()).collect();
    order.sort_by_key(|&k| Arc::as_ptr(&steps[k].item.entry) as usize);
    let mut guards: Vec<MutexGuard<'_, EpisodeCore>> = order.iter().map(|&k| lock(&steps[k].item.entry.core)).collect();
    let now = Instant::now();
    for s in steps {
        metrics.queue_wait(now.saturating_duration_since(s.enqueued));
    }

    let mut results: Vec<Option<Result<StepOutcome, ServeError>>> = (0..steps.len()).map(|_| None).collect();
    // Positions in `order` (and `guards`) of the steps to compute.
    let mut compute: Vec<usize> = Vec::new();
    for (g, &k) in order.iter().enumerate() {
        let s = &steps[k];
        match s.item.entry.admit(&guards[g], s.item.step, &s.item.observation) {
            Admission::Compute => compute.push(g),
            Admission::Replay(out) => {
                results[k] = Some(Ok(StepOutcome {
                    server_time: now.saturating_duration_since(s.arrived),
                    queue_time: now.saturating_duration_since(s.enqueued),
                    ..out
                }))
            }
            Admission::Reject(e) => results[k] = Some(Err(e)),
        }
    }

    if let Some(&first) = compute.first() {
        let planner: Arc<Planner> = Arc::clone(&steps[order[first]].item.entry.model.planner);
        let decisions = {
            let observations: Vec<&[f32]> =
                compute.iter().map(|&g| steps[order[g]].item.observation.as_slice()).collect();
            let mut episodes: Vec<&mut Episode> = guards
                .iter_mut()
                .enumerate()
                .filter(|(g, _)| compute.contains(g))
                .map(|(_, core)| &mut core.episode)
                .collect();
            planner.act_batch(&mut episodes, &observations)
        };
        metrics.batch(compute.len());
        let done = Instant::now();
        for (&g, decision) in compute.iter().zip(decisions) {
            let k = order[g];
            let s = &steps[k];
            results[k] = Some(match decision {
                Ok(decision) => {
                    let out = StepOutcome {
                        step: guards[g].next_step() - 1,
                        server_time: done.saturating_duration_since(s.arrived),
                        queue_time: now.saturating_duration_since(s.enqueued),
                        batch_size: compute.len(),
                        replayed: false,
                        decision,
                        resume_token: None,
                    };
                    let out = s.item.entry.record(&mut guards[g], &s.item.observation, out);
                    let d = &out.decision;
                    metrics.step(d.replanned, d.resamples, d.q_spread, out.server_time);
                    let (step, batch) = (out.step, out.batch_size);
                    s.span.in_scope(|| tracing::debug!(step, replanned = ?d.replanned, batch, "step decided"));
                    Ok(out)
                }
                Err(e) => Err(e.into()),
            });
        }
    }
    results.into_iter().map(|r| r.expect("every step admitted or decided. This is a bug.")).collect()
}

/// V(s_now) of each observation, in one forward pass of `planner`'s value network: what a step
/// computes first, evaluated ahead so the scheduler can tell which steps Adaptive Revaluation will
/// make re-plan. `None` for an observation the planner would refuse, and for all of them when the
/// pass fails (the step itself then reports the error).
pub(super) fn values_now(planner: &Planner, observations: &[&[f32]]) -> Vec<Option<f32>> {
    let states: Vec<Option<Vec<f32>>> =
        observations.iter().map(|o| planner.normalizer().observation(o).ok()).collect();
    let rows: Vec<&[f32]> = states.iter().flatten().map(Vec::as_slice).collect();
    let mut out = vec![None; observations.len()];
    if rows.is_empty() {
        return out;
    }
    let dim = planner.networks().obs_dim();
    let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
    let values = candle_core::Tensor::from_vec(flat, (rows.len(), dim), planner.device())
        .map_err(diar::Error::from)
        .and_then(|t| planner.networks().value(&t))
        .and_then(|v| Ok(v.to_vec1::<f32>()?));
    if let Ok(values) = values {
        let mut values = values.into_iter();
        for (o, s) in out.iter_mut().zip(&states) {
            if s.is_some() {
                *o = values.next();
            }
        }
    }
    out
}

/// Runs one stateless plan and answers it (not when its caller has gone; DEADLINE_EXCEEDED when
/// its deadline passed while queued).
pub(super) fn plan(job: PlanJob, queue_time: Duration) {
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
