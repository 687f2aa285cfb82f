//! Episodes and the per-step decision (Adaptive Revaluation), batched across episodes.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::plan::PlanCore;
use super::{EpisodeOptions, Mode, Planner, PolicyNetworks};
use crate::bundle::Bundle;
use crate::diffusion::SeededNoise;
use crate::error::{Error, Result};

/// Why a step re-planned.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplanReason {
    /// The episode's first step.
    Start,
    /// The H actions of the previous plan were executed.
    Horizon,
    /// V(s_now) exceeded V(ŝ_{t+H}) (+ margin) within the horizon.
    Revaluation,
}

/// One step's decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Decision {
    /// Action to execute, de-normalised and clipped to the bundle's bounds.
    pub action: Vec<f32>,
    /// Whether (and why) this step made a new plan.
    pub replanned: Option<ReplanReason>,
    /// Extra re-samples this step made after its first plan (check right after a plan).
    pub resamples: u32,
    /// V(s_now), unless the mode never evaluates V.
    pub v_now: Option<f32>,
    /// V(ŝ_{t+H}) of the plan being executed, unless the mode never evaluates V.
    pub v_future: Option<f32>,
    /// min(Q1, Q2) of the chosen latent.
    pub q_best: f32,
    /// Standard deviation of the plan's Q values.
    pub q_spread: f32,
    /// Index of this action within the current plan (0 right after a plan).
    pub plan_step: usize,
}

/// Counters of one episode.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct EpisodeCounters {
    /// Steps decided.
    pub steps: u64,
    /// Plans made for reason START.
    pub replans_start: u64,
    /// Plans made for reason HORIZON.
    pub replans_horizon: u64,
    /// Plans made for reason REVALUATION.
    pub replans_revaluation: u64,
    /// Re-samples right after a plan.
    pub resamples: u64,
    /// Plans computed in total (including re-samples).
    pub plans: u64,
    /// V evaluations requested by this episode (rows).
    pub value_evaluations: u64,
}

#[derive(Debug, Clone)]
struct ActivePlan {
    core: PlanCore,
    executed: usize,
}

/// One episode's state. Pinned to the planner (and so the bundle version) it started with.
#[derive(Debug)]
pub struct Episode<M: PolicyNetworks = Bundle> {
    planner: Arc<Planner<M>>,
    options: EpisodeOptions,
    noise: SeededNoise,
    plan: Option<ActivePlan>,
    counters: EpisodeCounters,
}

impl<M: PolicyNetworks> Episode<M> {
    pub(crate) fn new(planner: Arc<Planner<M>>, options: EpisodeOptions, seed: u64) -> Self {
        Self { planner, options, noise: SeededNoise::new(seed), plan: None, counters: EpisodeCounters::default() }
    }

    /// Decides the action for `observation` (environment units).
    pub fn act(&mut self, observation: &[f32]) -> Result<Decision> {
        let planner = Arc::clone(&self.planner);
        planner.act_batch(&mut [self], &[observation]).pop().expect("one result per episode. This is a bug.")
    }

    /// The options.
    pub fn options(&self) -> &EpisodeOptions {
        &self.options
    }

    /// The counters.
    pub fn counters(&self) -> EpisodeCounters {
        self.counters
    }

    /// The planner this episode is pinned to.
    pub fn planner(&self) -> &Arc<Planner<M>> {
        &self.planner
    }

    /// The current latent z*, if a plan exists.
    pub fn current_latent(&self) -> Option<&[f32]> {
        self.plan.as_ref().map(|p| p.core.z.as_slice())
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
                results[i] = Some(Err(Error::Config("episode belongs to another planner".into())));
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
                        *r = Some(Err(Error::Config(format!("inference failed: {msg}"))));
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
        let horizon = self.networks().horizon();

        // V(s_now) for every live episode whose mode evaluates V, in one pass.
        let need_v: Vec<usize> = live.iter().copied().filter(|&i| episodes[i].options.mode.uses_value()).collect();
        let mut v_now: Vec<Option<f32>> = vec![None; episodes.len()];
        if !need_v.is_empty() {
            let rows: Vec<&[f32]> = need_v.iter().map(|&i| state(i)).collect();
            let v = self.networks().value(&self.tensor(&rows, self.networks().obs_dim())?)?.to_vec1::<f32>()?;
            for (j, &i) in need_v.iter().enumerate() {
                v_now[i] = Some(v[j]);
            }
        }

        // Who re-plans, and why.
        let mut reason: Vec<Option<super::ReplanReason>> = vec![None; episodes.len()];
        for &i in &live {
            let ep = &episodes[i];
            reason[i] = match &ep.plan {
                None => Some(super::ReplanReason::Start),
                Some(p) if p.executed >= horizon => Some(super::ReplanReason::Horizon),
                Some(p) if ep.options.mode == Mode::Diar
                    && p.executed >= ep.options.revaluation.min_steps_between
                    && fails_check(v_now[i], p.core.v_future, ep.options.revaluation.margin) =>
                {
                    Some(super::ReplanReason::Revaluation)
                }
                Some(_) => None,
            };
        }

        // New plans, batched per group of identical sampling options; noise forked per episode
        // so a plan depends only on the episode's seed and history.
        let replanning: Vec<usize> = live.iter().copied().filter(|&i| reason[i].is_some()).collect();
        let mut noise: Vec<Option<SeededNoise>> = (0..episodes.len()).map(|_| None).collect();
        let mut new_plans: Vec<Option<PlanCore>> = vec![None; episodes.len()];
        let mut resamples = vec![0u32; episodes.len()];
        let mut forks: Vec<SeededNoise> = Vec::new();
        for &i in &replanning {
            let mut rng = episodes[i].noise.clone();
            forks.push(rng.fork());
            noise[i] = Some(rng);
        }
        let mut fork_of: Vec<Option<SeededNoise>> = (0..episodes.len()).map(|_| None).collect();
        for (&i, f) in replanning.iter().zip(forks) {
            fork_of[i] = Some(f);
        }
        let mut pending = replanning.clone();
        let mut round = 0u32;
        while !pending.is_empty() {
            for group in group_by_options(&pending, episodes) {
                let rows: Vec<&[f32]> = group.iter().map(|&i| state(i)).collect();
                let mut streams: Vec<SeededNoise> =
                    group.iter().map(|&i| fork_of[i].as_mut().expect("forked above. This is a bug.").fork()).collect();
                let plans = self.plan_normalized(&rows, &episodes[group[0]].options, &mut streams, false)?;
                for (&i, p) in group.iter().zip(plans) {
                    let better = match &new_plans[i] {
                        None => true,
                        Some(old) => p.v_future.unwrap_or(f32::NEG_INFINITY) > old.v_future.unwrap_or(f32::NEG_INFINITY),
                    };
                    if round > 0 {
                        resamples[i] += 1;
                    }
                    if better {
                        new_plans[i] = Some(p);
                    }
                }
            }
            // Check right after the plan (h = 0): re-sample while V(s_t) > V(ŝ_{t+H}) + margin.
            pending.retain(|&i| {
                let o = &episodes[i].options;
                let p = new_plans[i].as_ref().expect("planned above. This is a bug.");
                o.mode == Mode::Diar
                    && o.revaluation.check_after_plan
                    && resamples[i] < o.revaluation.max_resamples
                    && fails_check(v_now[i], p.v_future, o.revaluation.margin)
            });
            round += 1;
        }

        // π(a | s, z*) for every live episode, in one pass.
        let zs: Vec<&[f32]> = live
            .iter()
            .map(|&i| match &new_plans[i] {
                Some(p) => p.z.as_slice(),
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
            let ep = &mut *episodes[i];
            if let Some(rng) = noise[i].take() {
                ep.noise = rng;
            }
            if let Some(p) = new_plans[i].take() {
                ep.plan = Some(ActivePlan { core: p, executed: 0 });
                ep.counters.plans += 1 + u64::from(resamples[i]);
                ep.counters.resamples += u64::from(resamples[i]);
                match reason[i] {
                    Some(super::ReplanReason::Start) => ep.counters.replans_start += 1,
                    Some(super::ReplanReason::Horizon) => ep.counters.replans_horizon += 1,
                    Some(super::ReplanReason::Revaluation) => ep.counters.replans_revaluation += 1,
                    None => {}
                }
            }
            if v_now[i].is_some() {
                ep.counters.value_evaluations += 1 + if reason[i].is_some() { 1 + u64::from(resamples[i]) } else { 0 };
            }
            let plan = ep.plan.as_mut().expect("a plan exists now. This is a bug.");
            out[i] = Some(Decision {
                action: self.normalizer().action(&actions[j]),
                replanned: reason[i],
                resamples: resamples[i],
                v_now: v_now[i],
                v_future: plan.core.v_future,
                q_best: plan.core.q_best,
                q_spread: plan.core.q_spread,
                plan_step: plan.executed,
            });
            plan.executed += 1;
            ep.counters.steps += 1;
        }
        Ok(out)
    }
}

/// The revaluation test: V(s_now) > V(ŝ_{t+H}) + margin (false when V is unavailable).
fn fails_check(v_now: Option<f32>, v_future: Option<f32>, margin: f64) -> bool {
    match (v_now, v_future) {
        (Some(now), Some(fut)) => now as f64 > fut as f64 + margin,
        _ => false,
    }
}

/// Groups episode indices whose sampling options (n, sampler, guidance, mode's use of V) match.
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
        };
        match groups.iter_mut().find(|g| same(g[0])) {
            Some(g) => g.push(i),
            None => groups.push(vec![i]),
        }
    }
    groups
}
