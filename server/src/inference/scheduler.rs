//! Batch formation: what one worker holds between passes, and what each pass decides.
//!
//! Each pass
//! 1. fails the undecided steps of calls whose caller has gone or whose deadline has passed
//!    (those are never decided, so their episodes are untouched);
//! 2. decides every pending step that only executes its plan, in one forward pass per planner
//!    (model version), chunked to `max_batch`, and answers those calls at once;
//! 3. decides the steps that re-plan, in arrival order, up to `max_plan_rows` sampled latents
//!    ([`Episode::plan_cost_rows`] each, at least one step), and runs one stateless plan: both
//!    only while this worker holds a re-plan [lane](super::lanes) (else they wait for a later
//!    pass, and the worker goes on deciding the cheap steps that arrive).
//!
//! Which steps re-plan: those the planner schedules ([`Episode::scheduled_replan`]: no plan yet,
//! or the plan's H actions spent), and those Adaptive Revaluation will make re-plan, told apart by
//! evaluating V(s_now) of the other steps of revaluating episodes in one small pass
//! ([`Episode::revaluation_due`]). A lone step of a revaluating episode (all the worker holds)
//! skips that forecast when a lane is free: it is decided under the lane, re-planning or not. So
//! a step that only executes its current plan (well under a millisecond) never shares a forward
//! pass with a re-plan and waits behind at most one re-plan pass of its own worker (none when
//! another worker is free, which fewer lanes than workers guarantee), and re-plans are still
//! batched. Only the earliest pending step of an episode is eligible in a pass, which keeps each
//! episode's steps in arrival order; an episode another worker is deciding waits for the next
//! pass.
//!
//! [`Episode::scheduled_replan`]: diar::planner::Episode::scheduled_replan
//! [`Episode::revaluation_due`]: diar::planner::Episode::revaluation_due
//! [`Episode::plan_cost_rows`]: diar::planner::Episode::plan_cost_rows

use std::collections::{HashSet, VecDeque};
use std::sync::Arc;
use std::time::Instant;

use tracing::Span;

use super::backend::{self, StepRef};
use super::lanes::Lanes;
use super::queue::{ActItem, ActReply, Job, PlanJob, Queue, Queued};
use crate::episodes::{StepOutcome, try_lock};
use crate::metrics::Metrics;
use crate::status::ServeError;

/// Pass limits.
#[derive(Debug, Clone, Copy)]
pub(super) struct Limits {
    /// Most steps per forward pass.
    pub(super) max_batch: usize,
    /// Latent rows per pass of scheduled re-plans.
    pub(super) max_plan_rows: usize,
}

/// One call's steps as a worker holds them.
struct LiveAct {
    items: Vec<ActItem>,
    arrived: Instant,
    deadline: Option<Instant>,
    span: Span,
    reply: Option<ActReply>,
    enqueued: Instant,
    results: Vec<Option<Result<StepOutcome, ServeError>>>,
    /// Per item, the revaluation forecast once made ([`Scheduler::eligible`]): a step waiting
    /// for a re-plan lane is not forecast again at every pass.
    foreseen: Vec<Option<bool>>,
}

impl LiveAct {
    fn done(&self) -> bool {
        self.results.iter().all(Option::is_some)
    }

    /// Sends the results (once; the call must be done).
    fn answer(&mut self) {
        if let Some(reply) = self.reply.take() {
            let results = std::mem::take(&mut self.results);
            let _ = reply.send(results.into_iter().map(|r| r.expect("done. This is a bug.")).collect());
        }
    }
}

/// A step by position: `(call, item)` in [`Scheduler::acts`].
type Slot = (usize, usize);

/// What one worker holds between passes.
pub(super) struct Scheduler<'a> {
    acts: Vec<LiveAct>,
    plans: VecDeque<(PlanJob, Instant)>,
    queue: &'a Queue,
    lanes: &'a Lanes,
    /// This worker's index (its place in the line for a lane).
    worker: usize,
    metrics: &'a Metrics,
    limits: Limits,
}

impl<'a> Scheduler<'a> {
    /// A scheduler of worker `worker` holding nothing.
    pub(super) fn new(queue: &'a Queue, lanes: &'a Lanes, worker: usize, metrics: &'a Metrics, limits: Limits) -> Self {
        Self { acts: Vec::new(), plans: VecDeque::new(), queue, lanes, worker, metrics, limits }
    }

    /// Undecided steps and plans held.
    pub(super) fn pending(&self) -> usize {
        self.acts.iter().map(|a| a.results.iter().filter(|r| r.is_none()).count()).sum::<usize>() + self.plans.len()
    }

    /// Takes over jobs from the queue.
    pub(super) fn admit(&mut self, incoming: Vec<Queued>) {
        for q in incoming {
            match q.job {
                Job::Act(job) => {
                    let results = (0..job.items.len()).map(|_| None).collect();
                    let foreseen = vec![None; job.items.len()];
                    self.acts.push(LiveAct {
                        items: job.items,
                        arrived: job.arrived,
                        deadline: job.deadline,
                        span: job.span,
                        reply: Some(job.reply),
                        enqueued: q.enqueued,
                        results,
                        foreseen,
                    });
                }
                Job::Plan(job) => self.plans.push_back((job, q.enqueued)),
            }
        }
    }

    /// One pass (see the module docs); whether anything was eligible.
    pub(super) fn pass(&mut self) -> bool {
        self.settle();
        // A lone step that may revaluate needs no forecast when a lane is free: it is decided
        // under that lane, and re-plans there if it must.
        let lanes: &'a Lanes = self.lanes;
        let lone = self.lone_unsure().and_then(|slot| lanes.try_take(self.worker).map(|lane| (slot, lane)));
        if let Some((slot, _lane)) = lone {
            self.decide(&[slot]);
            self.answer_finished();
            self.settle();
            return true;
        }
        let (plain, replan) = self.eligible();
        let mut progressed = !plain.is_empty();
        if !plain.is_empty() {
            self.decide(&plain);
            self.answer_finished();
        }
        if replan.is_empty() && self.plans.is_empty() {
            self.lanes.leave(self.worker);
        } else if let Some(_lane) = self.lanes.try_take(self.worker) {
            progressed = true;
            if !replan.is_empty() {
                let take = within_row_budget(replan, self.limits.max_plan_rows);
                self.decide(&take);
                self.answer_finished();
            }
            if let Some((job, enqueued)) = self.plans.pop_front() {
                let waited = enqueued.elapsed();
                self.metrics.queue_wait(waited);
                // Out of the queue before the answer goes out, so that a client that has its
                // answer never reads a queue depth still counting it.
                self.queue.release(1);
                backend::plan(job, waited);
            }
        }
        self.settle();
        progressed
    }

    /// Fails everything held (after a panic): the reply senders drop.
    pub(super) fn fail_all(&mut self) {
        self.lanes.leave(self.worker);
        let rows: usize = self.acts.iter().map(|a| a.items.len()).sum::<usize>() + self.plans.len();
        self.acts.clear();
        self.plans.clear();
        self.queue.release(rows);
    }

    /// Answers and drops every finished call, after failing the undecided steps of calls whose
    /// caller has gone or whose deadline has passed (never decided: their episodes are untouched).
    fn settle(&mut self) {
        let now = Instant::now();
        let mut i = 0;
        while i < self.acts.len() {
            let a = &mut self.acts[i];
            let gone = a.reply.as_ref().is_some_and(|r| r.is_closed());
            let expired = a.deadline.is_some_and(|d| now >= d);
            if !a.done() && (gone || expired) {
                let elapsed = a.arrived.elapsed();
                for r in a.results.iter_mut().filter(|r| r.is_none()) {
                    *r = Some(Err(ServeError::DeadlineExceeded(elapsed)));
                }
            }
            if a.done() {
                let mut a = self.acts.swap_remove(i);
                self.queue.release(a.items.len());
                a.answer();
            } else {
                i += 1;
            }
        }
        // Keep arrival order for fairness after swap_remove.
        self.acts.sort_by_key(|a| a.enqueued);
    }

    /// Sends the answer of every call whose steps are all decided (without reordering `acts`,
    /// so slots taken before stay valid).
    fn answer_finished(&mut self) {
        for a in self.acts.iter_mut().filter(|a| a.done()) {
            a.answer();
        }
    }

    /// The first undecided step of each episode, split into those that only execute their plan
    /// and those that re-plan, with the latter's latent-row cost. Re-plans the planner schedules
    /// ([`Episode::scheduled_replan`]) are known at once; for the other steps of episodes that
    /// revaluate, V(s_now) is evaluated here in one small pass per planner and
    /// [`Episode::revaluation_due`] says which will re-plan (a forecast for the order of the
    /// passes only: the step itself decides). A step that will be replayed or refused computes
    /// nothing and goes with the plain steps.
    ///
    /// [`Episode::scheduled_replan`]: diar::planner::Episode::scheduled_replan
    /// [`Episode::revaluation_due`]: diar::planner::Episode::revaluation_due
    fn eligible(&mut self) -> (Vec<Slot>, Vec<(Slot, usize)>) {
        let mut seen = HashSet::new();
        let (mut plain, mut replan, mut unsure) = (Vec::new(), Vec::new(), Vec::new());
        for (j, a) in self.acts.iter().enumerate() {
            for (i, item) in a.items.iter().enumerate() {
                if a.results[i].is_some() || !seen.insert(Arc::as_ptr(&item.entry) as usize) {
                    continue;
                }
                // Another worker may be deciding this episode: leave it for the next pass.
                let Some(core) = try_lock(&item.entry.core) else { continue };
                if !core.computes(item.step) {
                    plain.push((j, i));
                } else if core.episode.scheduled_replan().is_some() || a.foreseen[i] == Some(true) {
                    replan.push(((j, i), core.episode.plan_cost_rows()));
                } else if core.may_revaluate(item.step) && a.foreseen[i].is_none() {
                    unsure.push(((j, i), core.episode.plan_cost_rows()));
                } else {
                    plain.push((j, i));
                }
            }
        }
        if !unsure.is_empty() {
            let due = self.revaluations_due(&unsure);
            for (((j, i), cost), due) in unsure.into_iter().zip(due) {
                self.acts[j].foreseen[i] = Some(due);
                if due { replan.push(((j, i), cost)) } else { plain.push((j, i)) }
            }
            // Back in arrival order (`acts` is, and so are the slots).
            replan.sort_unstable_by_key(|&(slot, _)| slot);
            plain.sort_unstable();
        }
        (plain, replan)
    }

    /// The one undecided step held, when it is all this worker holds and its episode may
    /// revaluate (mode diar, nothing scheduled, not yet forecast, not a replay or refusal).
    fn lone_unsure(&self) -> Option<Slot> {
        if !self.plans.is_empty() {
            return None;
        }
        let mut undecided =
            self.acts.iter().enumerate().flat_map(|(j, a)| (0..a.items.len()).filter(move |&i| a.results[i].is_none()).map(move |i| (j, i)));
        let (j, i) = undecided.next()?;
        if undecided.next().is_some() || self.acts[j].foreseen[i].is_some() {
            return None;
        }
        let item = &self.acts[j].items[i];
        try_lock(&item.entry.core)?.may_revaluate(item.step).then_some((j, i))
    }

    /// For each of `steps`: whether Adaptive Revaluation will make it re-plan, from V(s_now)
    /// evaluated in one pass per planner. False when that cannot be told (a bad observation, a
    /// failed pass, an episode another worker took meanwhile).
    fn revaluations_due(&self, steps: &[(Slot, usize)]) -> Vec<bool> {
        let slots: Vec<Slot> = steps.iter().map(|&(slot, _)| slot).collect();
        let item = |k: usize| {
            let (j, i) = slots[k];
            &self.acts[j].items[i]
        };
        let mut due = vec![false; steps.len()];
        for group in self.by_planner(&slots) {
            let observations: Vec<&[f32]> = group.iter().map(|&k| item(k).observation.as_slice()).collect();
            let values = backend::values_now(&item(group[0]).entry.model.planner, &observations);
            for (&k, v) in group.iter().zip(values) {
                due[k] = v.is_some_and(|v| try_lock(&item(k).entry.core).is_some_and(|core| core.episode.revaluation_due(Some(v))));
            }
        }
        due
    }

    /// The positions in `slots` grouped by the planner (model version) of their episode, each
    /// group in the order given.
    fn by_planner(&self, slots: &[Slot]) -> Vec<Vec<usize>> {
        let planner_of = |&(j, i): &Slot| Arc::as_ptr(&self.acts[j].items[i].entry.model.planner);
        let mut groups: Vec<Vec<usize>> = Vec::new();
        for (k, slot) in slots.iter().enumerate() {
            match groups.iter().position(|g| planner_of(&slots[g[0]]) == planner_of(slot)) {
                Some(g) => groups[g].push(k),
                None => groups.push(vec![k]),
            }
        }
        groups
    }

    /// Decides `slots`: grouped by planner, in forward passes of at most `max_batch` steps.
    fn decide(&mut self, slots: &[Slot]) {
        let span = tracing::debug_span!("pass", steps = slots.len());
        for &(j, _) in slots {
            span.follows_from(self.acts[j].span.id());
        }
        let _enter = span.enter();
        let groups: Vec<Vec<Slot>> = self.by_planner(slots).into_iter().map(|g| g.into_iter().map(|k| slots[k]).collect()).collect();
        for chunk in groups.iter().flat_map(|g| g.chunks(self.limits.max_batch)) {
            let steps: Vec<StepRef<'_>> = chunk
                .iter()
                .map(|&(j, i)| {
                    let a = &self.acts[j];
                    StepRef { item: &a.items[i], arrived: a.arrived, enqueued: a.enqueued, span: &a.span }
                })
                .collect();
            let results = backend::decide(&steps, self.metrics);
            drop(steps);
            for (&(j, i), r) in chunk.iter().zip(results) {
                self.acts[j].results[i] = Some(r);
            }
        }
    }
}

/// The scheduled re-plans of one pass: in arrival order while their rows fit `budget` (at least
/// one).
fn within_row_budget(replan: Vec<(Slot, usize)>, budget: usize) -> Vec<Slot> {
    let mut rows = 0;
    let mut take = Vec::new();
    for (slot, cost) in replan {
        if !take.is_empty() && rows + cost > budget {
            break;
        }
        rows += cost;
        take.push(slot);
    }
    take
}

#[cfg(test)]
mod tests {
    use super::within_row_budget;

    #[test]
    fn the_row_budget_takes_arrival_order_and_at_least_one() {
        let replan = vec![((0, 0), 600), ((0, 1), 400), ((1, 0), 100)];
        assert_eq!(within_row_budget(replan.clone(), 1024), vec![(0, 0), (0, 1)]);
        assert_eq!(within_row_budget(replan.clone(), 100), vec![(0, 0)], "one step even over the budget");
        assert_eq!(within_row_budget(replan, 4096).len(), 3);
    }
}
