//! The per-step decision, batched across episodes: V(s_now), who re-plans and why (the horizon
//! rule from [`Episode::scheduled_replan`], Adaptive Revaluation from [`super::revaluation`]),
//! the batched plans with their re-samples, π(a | s, z*), then the commit.

use std::sync::Arc;

use super::episode::{ActivePlan, Decision, Episode, KeptDraws, ReplanReason};
use super::plan::{PlanCore, candidates_of};
use super::revaluation::improves;
use super::{Planner, PolicyNetworks};
use crate::diffusion::SeededNoise;
use crate::error::{Error, Result};

impl<M: PolicyNetworks> Episode<M> {
    /// Decides the action for `observation` (environment units).
    pub fn act(&mut self, observation: &[f32]) -> Result<Decision> {
        let planner = Arc::clone(&self.planner);
        planner.act_batch(&mut [self], &[observation]).pop().expect("one result per episode. This is a bug.")
    }
}

impl<M: PolicyNetworks> Planner<M> {
    /// Decides one step for each episode (all pinned to this planner), batching the network
    /// calls: one V pass for every V(s_now), one batched plan per group of re-planning episodes
    /// that share sampling options, one π pass. Each episode gets its own result; a bad
    /// observation fails only its own slot and leaves that episode unchanged.
    pub fn act_batch(self: &Arc<Self>, episodes: &mut [&mut Episode<M>], observations: &[&[f32]]) -> Vec<Result<Decision>> {
        let k = episodes.len();
        let mut results: Vec<Option<Result<Decision>>> = (0..k).map(|_| None).collect();
        if observations.len() != k {
            return (0..k).map(|_| Err(Error::invalid("observations", "one observation per episode"))).collect();
        }
        let mut states: Vec<Option<Vec<f32>>> = vec![None; k];
        for i in 0..k {
            if !Arc::ptr_eq(&episodes[i].planner, self) {
                results[i] = Some(Err(Error::Planning("the episode belongs to another planner".into())));
                continue;
            }
            match self.normalizer().observation(observations[i]) {
                Ok(s) => states[i] = Some(s),
                Err(e) => results[i] = Some(Err(e)),
            }
        }
        match self.decide(episodes, &states) {
            Ok(decisions) => {
                for (i, d) in decisions.into_iter().enumerate() {
                    if let Some(d) = d {
                        results[i] = Some(Ok(d));
                    }
                }
            }
            Err(e) => {
                let msg = e.to_string();
                for (i, r) in results.iter_mut().enumerate() {
                    if states[i].is_some() {
                        *r = Some(Err(Error::Planning(format!("inference failed: {msg}"))));
                    }
                }
            }
        }
        results.into_iter().map(|r| r.expect("every slot filled. This is a bug.")).collect()
    }

    /// The batched step for the episodes with a valid state. Episodes are only mutated once every
    /// network call has succeeded.
    fn decide(&self, episodes: &mut [&mut Episode<M>], states: &[Option<Vec<f32>>]) -> Result<Vec<Option<Decision>>> {
        let live: Vec<usize> = (0..episodes.len()).filter(|&i| states[i].is_some()).collect();
        let mut out: Vec<Option<Decision>> = vec![None; episodes.len()];
        if live.is_empty() {
            return Ok(out);
        }
        let state = |i: usize| states[i].as_deref().expect("live episodes have a state. This is a bug.");
        let v_now = self.values_now(episodes, &live, &state)?;

        // Who re-plans, and why: the horizon rule first, then Adaptive Revaluation.
        let mut replans: Vec<Option<Replan>> = (0..episodes.len()).map(|_| None).collect();
        for &i in &live {
            let ep = &episodes[i];
            let reason = ep.scheduled_replan().or_else(|| {
                let p = ep.plan.as_ref().expect("no scheduled re-plan means a plan exists. This is a bug.");
                let o = &ep.options;
                o.revaluation.replans(o.mode, p.executed, v_now[i], p.core.v_future).then_some(ReplanReason::Revaluation)
            });
            replans[i] = reason.map(|reason| {
                let reuse = if reason == ReplanReason::Revaluation { ep.reusable_draws() } else { None };
                Replan::new(reason, &ep.noise, reuse)
            });
        }
        self.make_plans(episodes, &mut replans, &state, &v_now)?;

        // π(a | s, z*) for every live episode, in one pass.
        let zs: Vec<&[f32]> = live
            .iter()
            .map(|&i| match &replans[i] {
                Some(r) => r.plan.as_ref().expect("planned above. This is a bug.").z.as_slice(),
                None => episodes[i].plan.as_ref().expect("no re-plan means a plan exists. This is a bug.").core.z.as_slice(),
            })
            .collect();
        let rows: Vec<&[f32]> = live.iter().map(|&i| state(i)).collect();
        let actions = self
            .networks()
            .policy_mean(&self.tensor(&rows, self.networks().obs_dim())?, &self.tensor(&zs, self.networks().latent_dim())?)?
            .to_vec2::<f32>()?;

        // Commit: every network call succeeded.
        for (j, &i) in live.iter().enumerate() {
            let decision = episodes[i].commit(replans[i].take(), v_now[i], self.normalizer().action(&actions[j]));
            out[i] = Some(decision);
        }
        Ok(out)
    }

    /// V(s_now) for every live episode whose mode evaluates V, in one pass.
    fn values_now<'s>(
        &self,
        episodes: &[&mut Episode<M>],
        live: &[usize],
        state: &dyn Fn(usize) -> &'s [f32],
    ) -> Result<Vec<Option<f32>>> {
        let need: Vec<usize> = live.iter().copied().filter(|&i| episodes[i].options.mode.uses_value()).collect();
        let mut v_now = vec![None; episodes.len()];
        if !need.is_empty() {
            let rows: Vec<&[f32]> = need.iter().map(|&i| state(i)).collect();
            let v = self.networks().value(&self.tensor(&rows, self.networks().obs_dim())?)?.to_vec1::<f32>()?;
            for (j, &i) in need.iter().enumerate() {
                v_now[i] = Some(v[j]);
            }
        }
        Ok(v_now)
    }

    /// The new plans, batched per group of identical sampling options, re-sampled while the check
    /// right after a plan fails (bounded, keeping the highest V(ŝ_{t+H})). Noise is forked per
    /// episode, so a plan depends only on the episode's seed and history. A revaluation that may
    /// reuse the episode's kept draws ([`super::RevaluationOptions::reuse_steps`]) re-ranks the
    /// kept set of each round instead of sampling one (and samples the rounds it has none for).
    fn make_plans<'s>(
        &self,
        episodes: &[&mut Episode<M>],
        replans: &mut [Option<Replan>],
        state: &dyn Fn(usize) -> &'s [f32],
        v_now: &[Option<f32>],
    ) -> Result<()> {
        let mut pending: Vec<usize> = (0..replans.len()).filter(|&i| replans[i].is_some()).collect();
        let mut round = 0u32;
        while !pending.is_empty() {
            for group in group_by_options(&pending, episodes) {
                let opts = &episodes[group[0]].options;
                let (reusing, fresh): (Vec<usize>, Vec<usize>) =
                    group.iter().partition(|&&i| replan_of(replans, i).kept_draw(round).is_some());
                if !fresh.is_empty() {
                    let rows: Vec<&[f32]> = fresh.iter().map(|&i| state(i)).collect();
                    let mut streams: Vec<SeededNoise> = fresh.iter().map(|&i| replan_of(replans, i).fork.fork()).collect();
                    let keep = fresh.iter().any(|&i| episodes[i].options.revaluation.reuse_steps > 0) || opts.q_ascent.when_stuck();
                    let plans = self.plan_normalized(&rows, opts, &mut streams, keep, opts.q_ascent.on_every_plan())?;
                    for (&i, p) in fresh.iter().zip(plans) {
                        let keep = episodes[i].options.revaluation.reuse_steps > 0;
                        replan_of(replans, i).offer(p, round > 0, keep);
                    }
                }
                if !reusing.is_empty() {
                    let rows: Vec<&[f32]> = reusing.iter().map(|&i| state(i)).collect();
                    let kept: Vec<Arc<Vec<Vec<f32>>>> =
                        reusing.iter().map(|&i| Arc::clone(replan_of(replans, i).reuse.as_ref().expect("partitioned above. This is a bug."))).collect();
                    let draws: Vec<&[f32]> = kept.iter().map(|d| d[round as usize].as_slice()).collect();
                    let plans = self.plan_from_draws(&rows, &draws, opts, opts.q_ascent.when_stuck(), false)?;
                    for (&i, p) in reusing.iter().zip(plans) {
                        let r = replan_of(replans, i);
                        r.reused = true;
                        r.offer(p, round > 0, false);
                    }
                }
            }
            pending.retain(|&i| {
                let o = &episodes[i].options;
                let r = replan_of(replans, i);
                let p = r.plan.as_ref().expect("planned above. This is a bug.");
                o.revaluation.resamples(o.mode, r.resamples, v_now[i], p.v_future)
            });
            round += 1;
        }
        self.ascend_where_stuck(episodes, replans, state, v_now)
    }

    /// Q-ascent `when = stuck`: each re-plan whose kept plan still leads below the present state
    /// (V(s_now) > V(ŝ_{t+H}) + margin) is replaced by the plan its own candidates make once they
    /// climb Q (counted as one more re-sample).
    fn ascend_where_stuck<'s>(
        &self,
        episodes: &[&mut Episode<M>],
        replans: &mut [Option<Replan>],
        state: &dyn Fn(usize) -> &'s [f32],
        v_now: &[Option<f32>],
    ) -> Result<()> {
        let stuck: Vec<usize> = (0..replans.len())
            .filter(|&i| {
                replans[i].as_ref().is_some_and(|r| episodes[i].options.climbs_when_stuck(v_now[i], r.plan.as_ref().and_then(|p| p.v_future)))
            })
            .collect();
        for group in group_by_options(&stuck, episodes) {
            let opts = &episodes[group[0]].options;
            let rows: Vec<&[f32]> = group.iter().map(|&i| state(i)).collect();
            let plans = {
                let draws: Vec<&[f32]> = group
                    .iter()
                    .map(|&i| candidates_of(replans[i].as_ref().and_then(|r| r.plan.as_ref()).expect("stuck re-plans have a plan. This is a bug.")))
                    .collect::<Result<_>>()?;
                self.plan_from_draws(&rows, &draws, opts, false, true)?
            };
            for (&i, p) in group.iter().zip(plans) {
                let r = replan_of(replans, i);
                r.resamples += 1;
                r.plan = Some(p);
            }
        }
        Ok(())
    }
}

fn replan_of(replans: &mut [Option<Replan>], i: usize) -> &mut Replan {
    replans[i].as_mut().expect("a pending episode re-plans. This is a bug.")
}

/// One episode's re-plan within a step, before it is committed.
struct Replan {
    reason: ReplanReason,
    /// The episode's noise stream after this step's fork (committed with the plan).
    noise: SeededNoise,
    /// The stream this step's plans (and re-samples) fork from.
    fork: SeededNoise,
    /// The best plan so far.
    plan: Option<PlanCore>,
    /// Re-samples after the first plan.
    resamples: u32,
    /// The episode's kept draws this revaluation may re-rank instead of sampling.
    reuse: Option<Arc<Vec<Vec<f32>>>>,
    /// Whether any plan of this step came from the kept draws (then they stay as they are).
    reused: bool,
    /// The latents this step sampled, one set per plan, when the episode keeps them.
    draws: Vec<Vec<f32>>,
}

impl Replan {
    fn new(reason: ReplanReason, noise: &SeededNoise, reuse: Option<Arc<Vec<Vec<f32>>>>) -> Self {
        let mut noise = noise.clone();
        let fork = noise.fork();
        Self { reason, noise, fork, plan: None, resamples: 0, reuse, reused: false, draws: Vec::new() }
    }

    /// The kept set of latents for plan `round` of this step (0: the first plan), if it reuses.
    fn kept_draw(&self, round: u32) -> Option<&[f32]> {
        self.reuse.as_ref()?.get(round as usize).map(Vec::as_slice)
    }

    /// Takes `p` if it is the first plan or improves on the kept one; counts re-samples, and
    /// keeps `p`'s sampled latents when `keep_draw`.
    fn offer(&mut self, p: PlanCore, resample: bool, keep_draw: bool) {
        if resample {
            self.resamples += 1;
        }
        if keep_draw && let Some((latents, _, _)) = &p.candidates {
            self.draws.push(latents.clone());
        }
        if self.plan.as_ref().is_none_or(|old| improves(p.v_future, old.v_future)) {
            self.plan = Some(p);
        }
    }
}

impl<M: PolicyNetworks> Episode<M> {
    /// Applies one decided step: the new plan (if any), the counters, the step index.
    fn commit(&mut self, replan: Option<Replan>, v_now: Option<f32>, action: Vec<f32>) -> Decision {
        let (reason, resamples) = (replan.as_ref().map(|r| r.reason), replan.as_ref().map_or(0, |r| r.resamples));
        if let Some(r) = replan {
            if self.options.revaluation.reuse_steps > 0 && !r.reused {
                self.kept = Some(KeptDraws { step: self.counters.steps, draws: Arc::new(r.draws) });
            }
            self.noise = r.noise;
            let mut core = r.plan.expect("planned before commit. This is a bug.");
            core.candidates = None; // only a step's own re-plans read them
            self.plan = Some(ActivePlan { core, executed: 0 });
            self.counters.plans += 1 + u64::from(resamples);
            self.counters.resamples += u64::from(resamples);
            match reason {
                Some(ReplanReason::Start) => self.counters.replans_start += 1,
                Some(ReplanReason::Horizon) => self.counters.replans_horizon += 1,
                Some(ReplanReason::Revaluation) => self.counters.replans_revaluation += 1,
                None => {}
            }
        }
        if v_now.is_some() {
            self.counters.value_evaluations += 1 + if reason.is_some() { 1 + u64::from(resamples) } else { 0 };
        }
        let plan = self.plan.as_mut().expect("a plan exists now. This is a bug.");
        let decision = Decision {
            action,
            replanned: reason,
            resamples,
            v_now,
            v_future: plan.core.v_future,
            q_best: plan.core.q_best,
            q_spread: plan.core.q_spread,
            plan_step: plan.executed,
        };
        plan.executed += 1;
        self.counters.steps += 1;
        decision
    }
}

/// Groups episode indices whose planning options match: n, sampler, guidance, whether the mode
/// evaluates V, Q-ascent and the ranker (a group plans with its first member's options).
fn group_by_options<M: PolicyNetworks>(idx: &[usize], episodes: &[&mut Episode<M>]) -> Vec<Vec<usize>> {
    let mut groups: Vec<Vec<usize>> = Vec::new();
    for &i in idx {
        let o = &episodes[i].options;
        let same = |j: usize| {
            let p = &episodes[j].options;
            p.num_samples == o.num_samples
                && p.sampler == o.sampler
                && p.guidance_weight == o.guidance_weight
                && p.mode.uses_value() == o.mode.uses_value()
                && p.q_ascent == o.q_ascent
                && p.ranker == o.ranker
        };
        match groups.iter_mut().find(|g| same(g[0])) {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    groups
}
