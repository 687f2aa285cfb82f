//! The policy engine: latent planning with Adaptive Revaluation (paper Algorithm 2).
//!
//! A [`Planner`] holds the immutable networks of one bundle, shared by every episode; an
//! [`Episode`] holds one episode's state (the current latent z*, the predicted ŝ_{t+H}, its value,
//! the steps executed in the current plan, a seeded RNG, counters).
//!
//! Each call to [`Episode::act`] with the current observation s_{t+h}:
//! 1. **START** — no plan yet: plan from the observation.
//! 2. **HORIZON** — the plan's H actions are spent: plan again.
//! 3. **REVALUATION** (mode `diar`, [`revaluation`]) — if V(s_{t+h}) > V(ŝ_{t+H}) + margin, the current latent is
//!    expected to lead somewhere worse than where the agent already is: plan again from s_{t+h}.
//! 4. Otherwise act with the mean of π(a | s_{t+h}, z*).
//!
//! A plan (Algorithm 2, lines 4–8) samples n latents from μψ(z | s), scores them with
//! min(Q1, Q2), keeps the argmax z*, predicts ŝ_{t+H} with the state decoder's mean and evaluates
//! V(ŝ_{t+H}). Right after a plan the same revaluation test compares V(s_t) with V(ŝ_{t+H}); when
//! it fails the plan is re-sampled (the paper's Figure 5), at most
//! [`RevaluationOptions::max_resamples`] times, keeping the plan with the highest V(ŝ_{t+H}).
//!
//! Modes: `diar` (revaluation on), `no_revaluation` (execute each latent for H steps; V is only
//! reported), `ldcq` (as `no_revaluation`, and V is never evaluated: ranking exactly as LDCQ).

mod episode;
mod networks;
mod normalize;
mod options;
mod plan;
mod policy;
pub mod revaluation;
mod shared;
mod snapshot;
mod step;

pub use episode::{Decision, Episode, EpisodeCounters, ReplanReason};
pub use networks::PolicyNetworks;
pub use normalize::Normalizer;
pub use options::{AscentWhen, EpisodeOptions, MAX_Q_ASCENT_STEPS, Mode, QAscent, Ranker};
pub use plan::Plan;
pub use policy::{ModelCard, Policy};
pub use revaluation::RevaluationOptions;
pub use shared::Planner;
pub use snapshot::{EpisodeSnapshot, KeptSnapshot, PlanSnapshot};
