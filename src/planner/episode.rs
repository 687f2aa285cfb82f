//! One episode's state, what a step decided, and what a scheduler may know about the next step
//! before deciding it.

use std::sync::Arc;

use serde::{Deserialize, Serialize};

use super::plan::PlanCore;
use super::{EpisodeOptions, Planner, PolicyNetworks};
use crate::diffusion::SeededNoise;
use crate::error::Result;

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
    /// Extra re-samples this step made after its first plan (check right after a plan; a plan
    /// climbed by Q-ascent `when = stuck` counts as one).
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
    /// Re-samples right after a plan (climbed plans of Q-ascent `when = stuck` included).
    pub resamples: u64,
    /// Plans computed in total (including re-samples).
    pub plans: u64,
    /// V evaluations requested by this episode (rows).
    pub value_evaluations: u64,
}

/// The plan being executed.
#[derive(Debug, Clone)]
pub(super) struct ActivePlan {
    /// The plan, in network units.
    pub(super) core: PlanCore,
    /// Actions of it executed so far.
    pub(super) executed: usize,
}

/// The latents of the episode's last fresh re-plan, kept for
/// [`RevaluationOptions::reuse_steps`](super::RevaluationOptions::reuse_steps): one set of n per
/// plan that step made (the first plan, then each re-sample), in network units.
#[derive(Debug, Clone)]
pub(super) struct KeptDraws {
    /// The step (`counters.steps` before it) that sampled them.
    pub(super) step: u64,
    /// (n, latent) row-major per plan, in the order they were drawn.
    pub(super) draws: Arc<Vec<Vec<f32>>>,
}

/// One episode's state. Pinned to the planner (and so the bundle version) it started with.
#[derive(Debug)]
pub struct Episode<M: PolicyNetworks = super::Policy> {
    pub(super) planner: Arc<Planner<M>>,
    pub(super) options: EpisodeOptions,
    pub(super) noise: SeededNoise,
    pub(super) plan: Option<ActivePlan>,
    pub(super) counters: EpisodeCounters,
    /// Only with `revaluation.reuse_steps` > 0.
    pub(super) kept: Option<KeptDraws>,
}

impl<M: PolicyNetworks> Episode<M> {
    pub(crate) fn new(planner: Arc<Planner<M>>, options: EpisodeOptions, seed: u64) -> Self {
        Self { planner, options, noise: SeededNoise::new(seed), plan: None, counters: EpisodeCounters::default(), kept: None }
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

    /// The re-plan the next step makes whatever V says: [`ReplanReason::Start`] before the first
    /// plan, [`ReplanReason::Horizon`] once the plan's H actions are spent. `None` means the next
    /// step executes the current plan unless Adaptive Revaluation triggers (which needs V(s_now),
    /// so it cannot be known before the step). This is the one home of the horizon rule.
    pub fn scheduled_replan(&self) -> Option<ReplanReason> {
        match &self.plan {
            None => Some(ReplanReason::Start),
            Some(p) if p.executed >= self.planner.networks().horizon() => Some(ReplanReason::Horizon),
            Some(_) => None,
        }
    }

    /// Whether Adaptive Revaluation re-plans the next step when V(s_now) is `v_now`: the test the
    /// step applies when no re-plan is scheduled ([`Episode::scheduled_replan`] is `None`). False
    /// when a re-plan is scheduled anyway, or the mode does not revaluate. A scheduler that
    /// evaluates V(s_now) itself can so tell which steps will plan before deciding them.
    pub fn revaluation_due(&self, v_now: Option<f32>) -> bool {
        match &self.plan {
            Some(p) if self.scheduled_replan().is_none() => {
                let o = &self.options;
                o.revaluation.replans(o.mode, p.executed, v_now, p.core.v_future)
            }
            _ => false,
        }
    }

    /// The kept draws a revaluation re-plan of the next step would re-rank instead of sampling
    /// ([`RevaluationOptions::reuse_steps`](super::RevaluationOptions::reuse_steps)), if any.
    pub(super) fn reusable_draws(&self) -> Option<Arc<Vec<Vec<f32>>>> {
        let k = self.kept.as_ref()?;
        self.options.revaluation.reuses(self.counters.steps.saturating_sub(k.step)).then(|| Arc::clone(&k.draws))
    }

    /// Latent rows one plan of this episode samples (its `num_samples`): the unit a scheduler
    /// budgets re-plans in. A revaluation may re-sample up to `revaluation.max_resamples` more.
    pub fn plan_cost_rows(&self) -> usize {
        self.options.num_samples
    }
}

impl<M: PolicyNetworks> Planner<M> {
    /// Starts an episode with `options` (validated) and a seed for all its sampling.
    pub fn start_episode(self: &Arc<Self>, options: EpisodeOptions, seed: u64) -> Result<Episode<M>> {
        options.validate(self.schedule())?;
        Ok(Episode::new(Arc::clone(self), options, seed))
    }
}
