//! Adaptive Revaluation (paper §3.3, Algorithm 2): when to abandon the current latent.
//!
//! The rule: while executing a latent z* chosen at s_t, at every step h the agent compares the
//! value of where it is, V(s_{t+h}), with the value of where the plan was predicted to lead,
//! V(ŝ_{t+H}). When **V(s_{t+h}) > V(ŝ_{t+H})** the plan is expected to end somewhere worse than
//! the present, so the agent re-plans from s_{t+h}. Algorithm 2 runs the same test at h = 0, right
//! after a plan; when the fresh plan fails it, it is re-sampled.
//!
//! The paper leaves three edge cases open; [`RevaluationOptions`] settles them:
//! - a `margin` on the test (re-plan only when V(s_now) > V(ŝ_{t+H}) + margin; 0 is the paper's
//!   rule),
//! - `min_steps_between` re-plans (no revaluation before that many actions of a plan ran),
//! - bounded re-sampling after a plan (`check_after_plan`, at most `max_resamples`, keeping the
//!   plan with the highest V(ŝ_{t+H})).
//!
//! One option departs from the paper and is off by default: `reuse_steps`. Near the goal the test
//! fails at nearly every step, and each failure draws 1 + `max_resamples` fresh sets of n latents
//! through the diffusion model. With `reuse_steps` = k > 0, a revaluation within k steps of the
//! episode's last fresh draw re-ranks that draw's latents (each set: the first plan's and each
//! re-sample's) under Q(s_now, ·) instead of sampling anew: the same selection (argmax Q per set,
//! the check after each, the highest V(ŝ_{t+H}) kept), on candidates proposed for a state at most
//! k steps old. docs/performance.md (Serving) measures its effect on the score.
//!
//! Only mode [`Mode::Diar`] revaluates; the other modes execute every latent for H steps.

use serde::{Deserialize, Serialize};

use super::Mode;

/// The edge cases of Adaptive Revaluation that the paper leaves open.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct RevaluationOptions {
    /// Apply the test right after a plan (h = 0: V(s_t) against V(ŝ_{t+H}) of the new plan) and
    /// re-sample when it fails. Default true: Algorithm 2 runs its check at h = 0 too.
    pub check_after_plan: bool,
    /// Most re-samples one step may trigger (after the first plan of that step); then the plan
    /// with the highest V(ŝ_{t+H}) found is kept. Default 2.
    pub max_resamples: u32,
    /// Re-plan only when V(s_now) > V(ŝ_{t+H}) + margin. Default 0 (the paper's rule).
    pub margin: f64,
    /// Do not re-plan for revaluation before this many steps of a plan were executed (0 = any
    /// step). Default 0.
    pub min_steps_between: usize,
    /// A revaluation within this many steps of the episode's last fresh draw of latents re-ranks
    /// that draw's candidates under Q(s_now, ·) instead of sampling new ones (see the module
    /// docs). Default 0: every plan samples afresh (the paper's rule).
    pub reuse_steps: u32,
}

impl Default for RevaluationOptions {
    fn default() -> Self {
        Self { check_after_plan: true, max_resamples: 2, margin: 0.0, min_steps_between: 0, reuse_steps: 0 }
    }
}

/// The test itself: V(s_now) > V(ŝ_{t+H}) + margin, in f64. False when either value is unknown
/// (a mode that never evaluates V).
pub fn triggers(v_now: Option<f32>, v_future: Option<f32>, margin: f64) -> bool {
    match (v_now, v_future) {
        (Some(now), Some(fut)) => now as f64 > fut as f64 + margin,
        _ => false,
    }
}

impl RevaluationOptions {
    /// Within a plan: whether the step after `executed` actions of the current plan re-plans for
    /// revaluation (mode `diar`, at least `min_steps_between` actions executed, the test fails).
    pub fn replans(&self, mode: Mode, executed: usize, v_now: Option<f32>, v_future: Option<f32>) -> bool {
        mode == Mode::Diar && executed >= self.min_steps_between && triggers(v_now, v_future, self.margin)
    }

    /// Right after a plan: whether a plan that has been re-sampled `resamples` times so far is
    /// re-sampled again (mode `diar`, `check_after_plan`, budget left, the test fails).
    pub fn resamples(&self, mode: Mode, resamples: u32, v_now: Option<f32>, v_future: Option<f32>) -> bool {
        mode == Mode::Diar
            && self.check_after_plan
            && resamples < self.max_resamples
            && triggers(v_now, v_future, self.margin)
    }
}

impl RevaluationOptions {
    /// Whether a revaluation re-plan `age` steps after the episode's last fresh draw re-ranks
    /// that draw instead of sampling (`reuse_steps` > 0 and `age` ≤ `reuse_steps`).
    pub fn reuses(&self, age: u64) -> bool {
        self.reuse_steps > 0 && age <= u64::from(self.reuse_steps)
    }
}

/// Among re-samples, whether a new plan with V(ŝ_{t+H}) `candidate` replaces the kept one
/// (`kept`): strictly higher wins, an unknown value counts as −∞, so the first plan stays on ties.
pub fn improves(candidate: Option<f32>, kept: Option<f32>) -> bool {
    candidate.unwrap_or(f32::NEG_INFINITY) > kept.unwrap_or(f32::NEG_INFINITY)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_test_is_strict_and_needs_both_values() {
        assert!(triggers(Some(1.0), Some(0.5), 0.0));
        assert!(!triggers(Some(0.5), Some(0.5), 0.0), "equal values keep the plan");
        assert!(!triggers(Some(0.4), Some(0.5), 0.0));
        assert!(!triggers(None, Some(0.5), 0.0));
        assert!(!triggers(Some(1.0), None, 0.0));
    }

    #[test]
    fn the_margin_shifts_the_threshold() {
        assert!(!triggers(Some(1.0), Some(0.5), 0.5), "1.0 > 0.5 + 0.5 is false");
        assert!(triggers(Some(1.0001), Some(0.5), 0.5));
        assert!(triggers(Some(0.4), Some(0.5), -0.2), "a negative margin re-plans earlier");
    }

    #[test]
    fn only_diar_replans_and_only_after_min_steps() {
        let o = RevaluationOptions { min_steps_between: 3, ..Default::default() };
        let (hi, lo) = (Some(2.0), Some(1.0));
        assert!(!o.replans(Mode::Diar, 2, hi, lo));
        assert!(o.replans(Mode::Diar, 3, hi, lo));
        assert!(!o.replans(Mode::NoRevaluation, 3, hi, lo));
        assert!(!o.replans(Mode::Ldcq, 3, hi, lo));
        assert!(!o.replans(Mode::Diar, 3, lo, hi));
    }

    #[test]
    fn resampling_is_bounded_and_can_be_switched_off() {
        let o = RevaluationOptions { max_resamples: 2, ..Default::default() };
        let (hi, lo) = (Some(2.0), Some(1.0));
        assert!(o.resamples(Mode::Diar, 0, hi, lo));
        assert!(o.resamples(Mode::Diar, 1, hi, lo));
        assert!(!o.resamples(Mode::Diar, 2, hi, lo), "budget spent");
        assert!(!o.resamples(Mode::Diar, 0, lo, hi), "the plan passes");
        assert!(!o.resamples(Mode::NoRevaluation, 0, hi, lo));
        let off = RevaluationOptions { check_after_plan: false, ..o };
        assert!(!off.resamples(Mode::Diar, 0, hi, lo));
    }

    #[test]
    fn reuse_is_off_by_default_and_bounded_by_age() {
        assert!(!RevaluationOptions::default().reuses(0), "off by default");
        let o = RevaluationOptions { reuse_steps: 3, ..Default::default() };
        assert!(o.reuses(1) && o.reuses(3));
        assert!(!o.reuses(4), "older draws are sampled afresh");
    }

    #[test]
    fn the_best_resample_is_kept_first_on_ties() {
        assert!(improves(Some(1.0), Some(0.5)));
        assert!(!improves(Some(0.5), Some(0.5)));
        assert!(improves(Some(-1e9), None));
        assert!(!improves(None, None));
    }
}
