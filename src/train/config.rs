//! Training configuration: every hyper-parameter of the three stages; the presets (the paper's
//! values, a 2-core CPU budget, each for maze2d and AntMaze) are in `presets`, the checks of a
//! whole configuration in `validate`.

mod baseline;
mod presets;
mod validate;

pub use baseline::{BaselineAlgorithm, BaselineModels, BaselineStage};

use serde::{Deserialize, Serialize};

use super::adam::AdamConfig;
use crate::data::SplitMode;
use crate::diffusion::{SamplerConfig, ScheduleConfig, Variance};
use crate::models::{DenoiserConfig, AuxDenoiserConfig, QConfig, SkillConfig, ValueConfig};

/// How trajectories are split before windowing (see [`crate::data::SplitMode`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Windows may cross timeouts (maze2d's one continuous trajectory, as LDCQ).
    #[default]
    Continuous,
    /// No window crosses a terminal or a timeout.
    CutAtTimeouts,
}

impl From<Split> for SplitMode {
    fn from(s: Split) -> Self {
        match s {
            Split::Continuous => SplitMode::Continuous,
            Split::CutAtTimeouts => SplitMode::CutAtTimeouts,
        }
    }
}

/// Data handling shared by the stages.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DataConfig {
    /// Segment length H (maze2d 30, antmaze/kitchen 20).
    pub horizon: usize,
    /// Discount inside a segment's return R = Σ_{j<H} γ^j r_{t+j}.
    pub gamma: f64,
    /// Trajectory splitting.
    pub split: Split,
    /// Fraction of segments held out for validation.
    pub val_fraction: f64,
    /// A constant added to every step's reward before returns are formed (0: the data's own
    /// rewards). IQL's and CORL's AntMaze recipe trains on r − 1 (`-1.0`); the served Q and V
    /// are then in the shifted units, so revaluation's margin is too.
    pub reward_shift: f64,
}

impl Default for DataConfig {
    fn default() -> Self {
        Self { horizon: 30, gamma: 0.995, split: Split::Continuous, val_fraction: 0.05, reward_shift: 0.0 }
    }
}

/// Network configurations (obs/act dims are filled in from the dataset).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct ModelsConfig {
    /// β-VAE.
    pub skill: SkillConfig,
    /// The VAE's auxiliary transformer denoiser (loss L4).
    #[serde(alias = "prior")]
    pub aux_denoiser: AuxDenoiserConfig,
    /// Latent denoiser.
    pub denoiser: DenoiserConfig,
    /// Twin Q.
    pub q: QConfig,
    /// V.
    pub value: ValueConfig,
    /// Latent diffusion schedule (paper: T = 500).
    pub schedule: ScheduleConfig,
    /// Diffusion steps of the auxiliary denoiser (paper: 200).
    #[serde(alias = "prior_steps")]
    pub aux_denoiser_steps: usize,
}

/// Stage 1: β-VAE + auxiliary transformer denoiser (Algorithm 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct VaeStage {
    /// Passes over the training segments.
    pub epochs: f64,
    /// Cap on optimiser steps (0 = none).
    pub max_steps: u64,
    /// Batch size.
    pub batch: usize,
    /// Optimiser.
    pub adam: AdamConfig,
    /// KL weight β.
    pub beta: f64,
    /// Min-SNR γ of the auxiliary denoiser's loss (L4).
    pub min_snr_gamma: f64,
    /// Feed the state decoder a detached z (LDCQ), so its loss does not shape the encoder.
    pub detach_state_decoder: bool,
    /// Train the auxiliary denoiser on a detached z (LDCQ) instead of letting L4 reach the encoder.
    #[serde(alias = "prior_detach_z")]
    pub aux_detach_z: bool,
    /// Decay d of an exponential moving average of the skill model's weights (0 = off):
    /// θ̄ ← d_t·θ̄ + (1 − d_t)·θ after every step, d_t = min(d, (1 + t)/(10 + t)) at step t.
    /// When on, validation scores θ̄ and the stage keeps θ̄ (best or last) instead of θ.
    pub ema_decay: f64,
    /// Standard deviation (normalised state units) of Gaussian noise added to the states the
    /// policy decoder π(a|s,z) is trained on (0 = off). The encoder, the state prior and the
    /// state decoder see the clean segment, the action targets stay the data's, and validation
    /// is scored without the noise. Noise injection of this kind is the usual behaviour-cloning
    /// remedy for a policy that leaves its data's states closed loop.
    pub policy_state_noise: f64,
    /// Validation every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
}

impl Default for VaeStage {
    fn default() -> Self {
        Self {
            epochs: 100.0,
            max_steps: 0,
            batch: 128,
            adam: AdamConfig { lr: 5e-5, ..Default::default() },
            beta: 0.1,
            min_snr_gamma: 5.0,
            detach_state_decoder: true,
            aux_detach_z: true,
            ema_decay: 0.0,
            policy_state_noise: 0.0,
            eval_every: 500,
            checkpoint_every: 2000,
        }
    }
}

/// Stage 2: latent diffusion model (Algorithm 4).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DiffusionStage {
    /// Passes over the encoded latents.
    pub epochs: f64,
    /// Cap on optimiser steps (0 = none).
    pub max_steps: u64,
    /// Batch size.
    pub batch: usize,
    /// Optimiser.
    pub adam: AdamConfig,
    /// Probability of dropping the state condition (classifier-free guidance training).
    pub drop_prob: f64,
    /// Min-SNR γ.
    pub min_snr_gamma: f64,
    /// Encode every `encode_stride`-th segment (1 = all, as the paper).
    pub encode_stride: usize,
    /// Validation every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Advantage weighting of the prior (an option, not the paper's; 0 = off, the paper's
    /// unweighted stage 2): each encoded pair's loss is weighted by min(exp(β·A), max) / mean,
    /// with A its advantage under stage 3's Q and V (which must be in `OUT/weights`, e.g. from
    /// `--from-bundle`), so the prior proposes the data's better skills more often (AWR's policy
    /// extraction, in latent space). β in 1/return units.
    pub advantage_temperature: f64,
    /// Which advantage weights the pairs (with `advantage_temperature > 0`).
    pub advantage: AdvantageEstimate,
    /// Cap on one pair's weight before the weights are scaled to mean 1.
    pub advantage_max_weight: f64,
}

/// The advantage estimate of an encoded pair (s_t, z_t) for stage 2's optional weighting.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum AdvantageEstimate {
    /// The segment's own outcome: R + γ_seg·(1 − done)·V(s_{t+H}) − V(s_t) (stage 3's target
    /// minus V; γ_seg as `qv.discount` sets it).
    #[default]
    Td,
    /// Stage 3's estimate: min(Q1, Q2)(s_t, z_t) − V(s_t).
    Q,
}

impl Default for DiffusionStage {
    fn default() -> Self {
        Self {
            epochs: 450.0,
            max_steps: 0,
            batch: 128,
            adam: AdamConfig { lr: 1e-4, ..Default::default() },
            drop_prob: 0.1,
            min_snr_gamma: 5.0,
            encode_stride: 1,
            eval_every: 1000,
            checkpoint_every: 5000,
            advantage_temperature: 0.0,
            advantage: AdvantageEstimate::Td,
            advantage_max_weight: 100.0,
        }
    }
}

/// How the discount applies to the bootstrap of one H-step segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum SegmentDiscount {
    /// γ once per segment (LDCQ's code; the paper's Eq. 8 as written).
    PerSegment,
    /// γ^H per segment (a step-level discount): the default, see docs/training.md.
    #[default]
    PerStep,
}

/// Which Q/V weights a finished stage keeps.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QvSelect {
    /// The last step's weights. Held-out TD error does not rank policies (a Q that fits its
    /// own bootstrap well can still rank latents badly), so this is the default.
    #[default]
    Final,
    /// The weights of the evaluation step with the lowest held-out mean |TD error|.
    BestValTd,
}

/// Which states the V update uses (the paper is ambiguous).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ValueStates {
    /// s_t with latents sampled at s_t (Eq. 7).
    #[default]
    Current,
    /// s_{t+H} with latents sampled at s_{t+H} (Algorithm 1).
    Next,
}

/// What Q's Bellman target bootstraps from at s_{t+H}.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum QTarget {
    /// `V(s_{t+H})`, V fitted by expectile regression on Q (DIAR, Eq. 8).
    #[default]
    Value,
    /// `max_k min(Q̄1, Q̄2)(s_{t+H}, z'_k)` over `num_latents` latents drawn from μψ at s_{t+H}
    /// (LDCQ's batch-constrained target). V is still fitted, but Q never reads it.
    MaxQ,
}

/// Stage 3: Q and V (Algorithm 1, Eq. 7–9).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct QvStage {
    /// Optimiser steps.
    pub steps: u64,
    /// Batch size.
    pub batch: usize,
    /// Optimiser of the Q heads and of V.
    pub adam: AdamConfig,
    /// Discount γ.
    pub gamma: f64,
    /// γ per segment or γ^H.
    pub discount: SegmentDiscount,
    /// Q's bootstrap: V (DIAR) or the max over diffusion samples (the LDCQ baseline).
    pub q_target: QTarget,
    /// Target-network update: θ̄ ← ρ·θ̄ + (1 − ρ)·θ.
    pub polyak: f64,
    /// Expectile τ of the V loss.
    pub expectile: f64,
    /// PER exponent α.
    pub per_alpha: f64,
    /// PER β at the start (annealed linearly to `per_beta_end`).
    pub per_beta_start: f64,
    /// PER β at the end.
    pub per_beta_end: f64,
    /// Latents per state for the V target and for `q_target = max_q` (paper: 500).
    pub num_latents: usize,
    /// Sampler drawing those latents (paper: DDPM with 5 extra steps).
    pub sampler: SamplerConfig,
    /// States in the precomputed latent pool (0 = every buffer state).
    pub pool_states: usize,
    /// V update states.
    pub value_states: ValueStates,
    /// Build the replay buffer from every `buffer_stride`-th segment.
    pub buffer_stride: usize,
    /// Also keep every segment that ends at a terminal (the only segments with reward in
    /// AntMaze's data), whatever `buffer_stride` drops: one per arrival at the goal, so a stride
    /// of 8 would otherwise keep one arrival in eight.
    pub keep_terminal_segments: bool,
    /// StepLR: multiply the learning rate by `lr_gamma` every `lr_step_every` steps (0 = off).
    pub lr_step_every: u64,
    /// StepLR factor.
    pub lr_gamma: f64,
    /// Held-out TD error every this many steps.
    pub eval_every: u64,
    /// Held-out segments for the TD error (every `buffer_stride`-th of the validation split).
    pub val_segments: usize,
    /// Which weights the stage keeps.
    pub select: QvSelect,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
}

impl Default for QvStage {
    fn default() -> Self {
        Self {
            steps: 100_000,
            batch: 128,
            adam: AdamConfig { lr: 5e-4, clip_grad_norm: 1.0, ..Default::default() },
            gamma: 0.995,
            discount: SegmentDiscount::PerStep,
            q_target: QTarget::Value,
            polyak: 0.995,
            expectile: 0.9,
            per_alpha: 0.7,
            per_beta_start: 0.3,
            per_beta_end: 1.0,
            num_latents: 500,
            sampler: SamplerConfig::Ddpm { extra_steps: 5, variance: Variance::Beta },
            pool_states: 0,
            value_states: ValueStates::Current,
            buffer_stride: 1,
            keep_terminal_segments: false,
            lr_step_every: 50 * 7800,
            lr_gamma: 0.3,
            eval_every: 1000,
            val_segments: default_val_segments(),
            select: QvSelect::Final,
            checkpoint_every: 5000,
        }
    }
}

fn default_val_segments() -> usize {
    4096
}

/// The whole training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// Name of the bundle written (e.g. `maze2d-umaze`).
    pub name: String,
    /// Seed of every random choice (initialisation, batches, noise).
    pub seed: u64,
    /// Data handling.
    pub data: DataConfig,
    /// Networks.
    pub models: ModelsConfig,
    /// Stage 1.
    pub vae: VaeStage,
    /// Stage 2.
    pub diffusion: DiffusionStage,
    /// Stage 3.
    pub qv: QvStage,
    /// Planner defaults written into the bundle.
    pub planner: crate::bundle::PlannerDefaults,
    /// The action-level baselines (`diar train iql|td3bc`; not part of DIAR's three stages).
    pub baseline: BaselineStage,
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl TrainConfig {
    /// The discount of one H-step segment's bootstrap, as `qv.discount` sets it: γ (per segment)
    /// or γ^H (per step).
    pub fn segment_discount(&self) -> f64 {
        match self.qv.discount {
            SegmentDiscount::PerSegment => self.qv.gamma,
            SegmentDiscount::PerStep => self.qv.gamma.powi(self.data.horizon as i32),
        }
    }

    /// Applies `path=value` overrides (`qv.steps=500`, `vae.adam.lr=1e-4`, `data.split="cut_at_timeouts"`);
    /// the value is parsed as JSON, falling back to a string.
    pub fn apply_override(&mut self, spec: &str) -> crate::Result<()> {
        let (path, raw) = spec
            .split_once('=')
            .ok_or_else(|| crate::Error::invalid("override", format!("expected key.path=value, got {spec:?}")))?;
        let value: serde_json::Value =
            serde_json::from_str(raw).unwrap_or_else(|_| serde_json::Value::String(raw.to_string()));
        let mut root = serde_json::to_value(&*self).map_err(crate::Error::json("the training configuration"))?;
        let mut node = &mut root;
        for key in path.split('.') {
            node = node
                .get_mut(key)
                .ok_or_else(|| crate::Error::invalid("override", format!("unknown key {path:?}")))?;
        }
        *node = value;
        *self = serde_json::from_value(root).map_err(|e| crate::Error::invalid("override", format!("{path}: {e}")))?;
        Ok(())
    }

    /// Every hyper-parameter as (dotted key, value), sorted by key: the keys that
    /// `apply_override`, the TOML file and the CLI's per-key flags accept. A sampler (an object
    /// with a `kind`) is one key whose value is the whole JSON object.
    pub fn leaf_keys(&self) -> Vec<(String, serde_json::Value)> {
        fn walk(prefix: &str, v: &serde_json::Value, out: &mut Vec<(String, serde_json::Value)>) {
            match v {
                serde_json::Value::Object(m) if !m.contains_key("kind") => {
                    for (k, child) in m {
                        let key = if prefix.is_empty() { k.clone() } else { format!("{prefix}.{k}") };
                        walk(&key, child, out);
                    }
                }
                _ => out.push((prefix.to_string(), v.clone())),
            }
        }
        let mut out = Vec::new();
        if let Ok(v) = serde_json::to_value(self) {
            walk("", &v, &mut out);
        }
        out
    }

    /// Fills the dataset-dependent dims into every network config.
    pub fn set_dims(&mut self, obs_dim: usize, act_dim: usize) {
        let m = &mut self.models;
        let l = m.skill.latent_dim;
        m.skill.obs_dim = obs_dim;
        m.skill.act_dim = act_dim;
        m.skill.horizon = self.data.horizon;
        m.aux_denoiser.obs_dim = obs_dim;
        m.aux_denoiser.latent_dim = l;
        m.denoiser.obs_dim = obs_dim;
        m.denoiser.latent_dim = l;
        m.q.obs_dim = obs_dim;
        m.q.latent_dim = l;
        m.value.obs_dim = obs_dim;
        self.baseline.set_dims(obs_dim, act_dim);
    }
}
