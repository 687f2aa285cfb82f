//! An episode's state as a value: taken after any step ([`Episode::snapshot`]) and turned back
//! into an episode of the same planner ([`Planner::resume_episode`]) that decides exactly what the
//! original would have decided next, given the same observations. The server seals it into a
//! resume token; this module knows nothing of the encoding.

use std::sync::Arc;

use super::episode::{ActivePlan, Episode, EpisodeCounters, KeptDraws};
use super::plan::PlanCore;
use super::{EpisodeOptions, Planner, PolicyNetworks};
use crate::diffusion::{NoiseState, SeededNoise};
use crate::error::{Error, Result};

/// Everything that decides an episode's next steps.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodeSnapshot {
    /// The resolved options.
    pub options: EpisodeOptions,
    /// Where the episode's noise stream stands.
    pub noise: NoiseState,
    /// The plan being executed (`None` before the first step).
    pub plan: Option<PlanSnapshot>,
    /// The counters (`steps` is the index the next step gets).
    pub counters: EpisodeCounters,
    /// The latents kept for `revaluation.reuse_steps` while the next step may still re-rank them
    /// (`None` otherwise).
    pub kept: Option<KeptSnapshot>,
}

/// The plan being executed, in network (normalised) units.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanSnapshot {
    /// z*: (latent_dim,).
    pub latent: Vec<f32>,
    /// ŝ_{t+H}: (obs_dim,).
    pub future: Vec<f32>,
    /// V(ŝ_{t+H}), unless the mode never evaluates V.
    pub v_future: Option<f32>,
    /// min(Q1, Q2) of z*.
    pub q_best: f32,
    /// Standard deviation of the plan's Q values.
    pub q_spread: f32,
    /// Actions of the plan executed so far (0..=H).
    pub executed: usize,
}

/// The latents of the last fresh re-plan, kept for re-ranking.
#[derive(Debug, Clone, PartialEq)]
pub struct KeptSnapshot {
    /// The step that sampled them.
    pub step: u64,
    /// One (num_samples, latent_dim) row-major block per plan that step made.
    pub draws: Vec<Vec<f32>>,
}

impl<M: PolicyNetworks> Episode<M> {
    /// The episode's state now, between two steps.
    pub fn snapshot(&self) -> EpisodeSnapshot {
        EpisodeSnapshot {
            options: self.options.clone(),
            noise: self.noise.state(),
            plan: self.plan.as_ref().map(|p| PlanSnapshot {
                latent: p.core.z.clone(),
                future: p.core.future.clone(),
                v_future: p.core.v_future,
                q_best: p.core.q_best,
                q_spread: p.core.q_spread,
                executed: p.executed,
            }),
            counters: self.counters,
            // Draws past their reuse window are never read again (the next fresh plan replaces
            // them), so the snapshot leaves them out.
            kept: self.reusable_draws().map(|draws| KeptSnapshot {
                step: self.kept.as_ref().map_or(0, |k| k.step),
                draws: draws.as_ref().clone(),
            }),
        }
    }
}

impl<M: PolicyNetworks> Planner<M> {
    /// The episode `snapshot` describes, pinned to this planner. The snapshot is checked against
    /// the planner (options valid for its schedule, vector widths, finite values, a plan position
    /// within the horizon, a consistent step count), so a snapshot of another bundle's episode is
    /// refused rather than acted on.
    pub fn resume_episode(self: &Arc<Self>, snapshot: EpisodeSnapshot) -> Result<Episode<M>> {
        let EpisodeSnapshot { options, noise, plan, counters, kept } = snapshot;
        options.validate(self.schedule())?;
        let nets = self.networks();
        let plan = plan
            .map(|p| {
                width("plan.latent", &p.latent, nets.latent_dim())?;
                width("plan.future", &p.future, nets.obs_dim())?;
                let scalars = [p.q_best, p.q_spread, p.v_future.unwrap_or(0.0)];
                if !scalars.iter().all(|v| v.is_finite()) {
                    return Err(Error::invalid("plan", "has a non-finite value"));
                }
                if p.executed > nets.horizon() {
                    return Err(Error::invalid(
                        "plan.executed",
                        format!("{} actions executed of a {}-step plan", p.executed, nets.horizon()),
                    ));
                }
                let core = PlanCore {
                    z: p.latent,
                    future: p.future,
                    v_future: p.v_future,
                    q_best: p.q_best,
                    q_spread: p.q_spread,
                    candidates: None,
                };
                Ok(ActivePlan { core, executed: p.executed })
            })
            .transpose()?;
        if plan.is_none() != (counters.steps == 0) {
            return Err(Error::invalid("plan", "a plan exists exactly when a step was decided"));
        }
        let kept = kept
            .map(|k| {
                let block = options.num_samples * nets.latent_dim();
                for (j, d) in k.draws.iter().enumerate() {
                    width(&format!("kept.draws[{j}]"), d, block)?;
                }
                if k.draws.is_empty() || k.step >= counters.steps {
                    return Err(Error::invalid("kept", "kept draws come from an earlier step's plans"));
                }
                Ok(KeptDraws { step: k.step, draws: Arc::new(k.draws) })
            })
            .transpose()?;
        Ok(Episode { planner: Arc::clone(self), options, noise: SeededNoise::from_state(&noise), plan, counters, kept })
    }
}

/// `v` has `want` finite values.
fn width(field: &str, v: &[f32], want: usize) -> Result<()> {
    if v.len() != want {
        return Err(Error::invalid(field, format!("has {} values, the model expects {want}", v.len())));
    }
    if !v.iter().all(|x| x.is_finite()) {
        return Err(Error::invalid(field, "has a non-finite value"));
    }
    Ok(())
}
