//! Per-episode planner options.

use serde::{Deserialize, Serialize};

use super::RevaluationOptions;
use super::revaluation::triggers;
use crate::bundle::PlannerDefaults;
use crate::diffusion::{SamplerConfig, Schedule};
use crate::error::{Error, Result};

/// How an episode decides when to re-plan.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Mode {
    /// DIAR: Adaptive Revaluation on.
    #[default]
    Diar,
    /// Execute every latent for H steps; V(ŝ_{t+H}) and V(s) are computed and reported only.
    NoRevaluation,
    /// LDCQ: execute every latent for H steps, rank by min(Q1, Q2), never evaluate V.
    Ldcq,
}

impl Mode {
    /// Parses `diar`, `no_revaluation`, `ldcq` (case-insensitive; `-` accepted for `_`).
    pub fn parse(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().replace('-', "_").as_str() {
            "diar" => Ok(Self::Diar),
            "no_revaluation" => Ok(Self::NoRevaluation),
            "ldcq" => Ok(Self::Ldcq),
            other => Err(Error::invalid("mode", format!("unknown mode {other:?} (diar, no_revaluation, ldcq)"))),
        }
    }

    /// Whether V is evaluated at all.
    pub fn uses_value(self) -> bool {
        self != Self::Ldcq
    }
}

/// Options of one episode; defaults come from the bundle's manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeOptions {
    /// Latents sampled per plan.
    pub num_samples: usize,
    /// Sampler for the plans.
    pub sampler: SamplerConfig,
    /// Classifier-free guidance weight.
    pub guidance_weight: f64,
    /// Re-planning mode.
    pub mode: Mode,
    /// Revaluation edge cases.
    pub revaluation: RevaluationOptions,
    /// Q-guided refinement of the sampled candidates (off by default).
    #[serde(default)]
    pub q_ascent: QAscent,
    /// How a plan picks its latent among the candidates (the paper's min(Q1, Q2) by default).
    #[serde(default)]
    pub ranker: Ranker,
}

impl EpisodeOptions {
    /// The defaults a skill bundle's manifest sets: its planner settings, mode DIAR, and
    /// [`RevaluationOptions::default`] with the manifest's margin.
    pub fn from_manifest(p: &PlannerDefaults) -> Self {
        Self {
            num_samples: p.num_samples,
            sampler: p.sampler.clone(),
            guidance_weight: p.guidance_weight,
            mode: Mode::Diar,
            revaluation: RevaluationOptions { margin: p.revaluation_margin, ..RevaluationOptions::default() },
            q_ascent: p.q_ascent,
            ranker: p.ranker,
        }
    }

    /// Whether a plan with V(ŝ_{t+H}) `v_future`, made at a state of value `v_now`, is replaced by
    /// a climbed one: Q-ascent `when = stuck` and revaluation's test V(s_now) > V(ŝ_{t+H}) + margin
    /// holds (never when either value is unknown).
    pub fn climbs_when_stuck(&self, v_now: Option<f32>, v_future: Option<f32>) -> bool {
        self.q_ascent.when_stuck() && triggers(v_now, v_future, self.revaluation.margin)
    }
}

/// How a plan picks its latent z* among the n candidates.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Ranker {
    /// The paper (Algorithm 2, line 6): argmax of min(Q1, Q2)(s, z).
    #[default]
    Q,
    /// A departure from the paper: argmax of V(ŝ_{t+H}), the value of each candidate's predicted
    /// end state (the state decoder's mean f(s, z)). It ranks by what V says of where a skill
    /// ends instead of by Q's estimate of it, for models whose Q extrapolates between proposals
    /// while V is well ordered (docs/results_antmaze.md). Costs one state-decoder and V pass over
    /// all n candidates per plan.
    FutureValue,
}

impl Ranker {
    /// Parses `q`, `future_value` (case-insensitive; `-` accepted for `_`).
    pub fn parse(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().replace('-', "_").as_str() {
            "q" => Ok(Self::Q),
            "future_value" => Ok(Self::FutureValue),
            other => Err(Error::invalid("ranker", format!("unknown ranker {other:?} (q, future_value)"))),
        }
    }

    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Q => "q",
            Self::FutureValue => "future_value",
        }
    }

    /// Whether it is the paper's ranker.
    pub fn is_q(&self) -> bool {
        *self == Self::Q
    }
}

/// Q-guided latent refinement, a departure from the paper (off by default): each candidate z
/// takes `steps` normalised gradient-ascent steps on min(Q1, Q2)(s, ·),
/// `z ← z + step_size · ∇z / ‖∇z‖`, so it moves at most `steps · step_size` from where μψ put
/// it; then the candidates are ranked as usual. Proposals at one state are as narrow as the data
/// (docs/results.md, the hold check); this lets Q look just beyond them. `when` says which plans
/// climb: every plan, or only those after which no proposal beats the present state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct QAscent {
    /// Gradient steps per plan (0 = off).
    pub steps: u32,
    /// Length of each step in latent units (the prior's scale is about 1).
    pub step_size: f64,
    /// Which plans climb.
    pub when: AscentWhen,
}

impl QAscent {
    /// Whether it changes nothing (no steps, or steps of length 0).
    pub fn is_off(&self) -> bool {
        self.steps == 0 || self.step_size == 0.0
    }

    /// Whether every plan climbs (on, and `when` is [`AscentWhen::Always`]).
    pub fn on_every_plan(&self) -> bool {
        !self.is_off() && self.when == AscentWhen::Always
    }

    /// Whether a plan whose kept candidate leads below the present state gets a climbed one.
    pub fn when_stuck(&self) -> bool {
        !self.is_off() && self.when == AscentWhen::Stuck
    }
}

/// Which plans Q-ascent refines.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AscentWhen {
    /// Every plan's candidates climb before they are ranked.
    #[default]
    Always,
    /// Plans are made from μψ's proposals as usual (with the mode's re-samples). Only when the
    /// kept plan still fails Adaptive Revaluation's test, V(s_now) > V(ŝ_{t+H}) + margin (no
    /// proposal leads somewhere better than here: near the goal, by the hold check), the kept
    /// plan's own candidates climb and the plan they make replaces it. In mode `no_revaluation`
    /// the same test decides at each horizon re-plan. Mode `ldcq` never evaluates V, so the test
    /// never holds and nothing climbs (a manifest's `stuck` leaves that mode the paper's LDCQ).
    Stuck,
}

impl AscentWhen {
    /// Parses `always`, `stuck` (case-insensitive).
    pub fn parse(s: &str) -> Result<Self> {
        match s.to_ascii_lowercase().as_str() {
            "always" => Ok(Self::Always),
            "stuck" => Ok(Self::Stuck),
            other => Err(Error::invalid("q_ascent_when", format!("unknown value {other:?} (always, stuck)"))),
        }
    }

    /// The wire name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Always => "always",
            Self::Stuck => "stuck",
        }
    }
}

/// Most Q-ascent steps per plan.
pub const MAX_Q_ASCENT_STEPS: u32 = 64;

/// Upper bound on latents per plan (keeps a request's memory bounded).
pub const MAX_NUM_SAMPLES: usize = 4096;

impl EpisodeOptions {
    /// Checks every option; errors name the field.
    pub fn validate(&self, schedule: &Schedule) -> Result<()> {
        if self.num_samples == 0 || self.num_samples > MAX_NUM_SAMPLES {
            return Err(Error::invalid("num_samples", format!("must be in 1..={MAX_NUM_SAMPLES}, got {}", self.num_samples)));
        }
        self.sampler.validate(schedule)?;
        if !self.guidance_weight.is_finite() || self.guidance_weight < 0.0 || self.guidance_weight > 100.0 {
            return Err(Error::invalid("guidance_weight", format!("must be in [0, 100], got {}", self.guidance_weight)));
        }
        let r = &self.revaluation;
        if !r.margin.is_finite() {
            return Err(Error::invalid("revaluation.margin", "must be finite"));
        }
        let a = &self.q_ascent;
        if a.steps > MAX_Q_ASCENT_STEPS {
            return Err(Error::invalid("q_ascent_steps", format!("must be at most {MAX_Q_ASCENT_STEPS}, got {}", a.steps)));
        }
        if !a.step_size.is_finite() || !(0.0..=10.0).contains(&a.step_size) {
            return Err(Error::invalid("q_ascent_step", format!("must be in [0, 10], got {}", a.step_size)));
        }
        if self.ranker == Ranker::FutureValue && !self.mode.uses_value() {
            return Err(Error::invalid("ranker", "future_value ranks by V, which mode ldcq never evaluates"));
        }
        if r.max_resamples > 64 {
            return Err(Error::invalid("revaluation.max_resamples", format!("must be at most 64, got {}", r.max_resamples)));
        }
        Ok(())
    }
}
