//! Hyper-parameters of the action-level baselines (`diar train iql|td3bc`): one home for both,
//! with CORL's published maze2d settings as defaults where the two agree with the papers.

use serde::{Deserialize, Serialize};

use crate::models::{ActorConfig, QConfig, ValueConfig};
use crate::nn::Activation;
use crate::train::adam::AdamConfig;

/// Which baseline trains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum BaselineAlgorithm {
    /// IQL (Kostrikov et al. 2022): expectile V, Q by r + γ·V(s'), AWR policy extraction.
    #[default]
    Iql,
    /// TD3+BC (Fujimoto & Gu 2021): twin Q with target policy smoothing, a deterministic actor
    /// maximising λ·Q(s, π(s)) − ‖π(s) − a‖²; V is fitted to min(Q̄1, Q̄2)(s, π(s)) for reports.
    Td3bc,
}

impl BaselineAlgorithm {
    /// The name written into the bundle (`iql`, `td3bc`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Iql => "iql",
            Self::Td3bc => "td3bc",
        }
    }
}

/// The baselines' networks (obs/act dims are filled in from the dataset). Q is the DIAR Q
/// ([`QConfig`]) with the action in the latent's place.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BaselineModels {
    /// π(a | s).
    pub actor: ActorConfig,
    /// Twin Q(s, a).
    pub q: QConfig,
    /// V(s).
    pub value: ValueConfig,
}

impl Default for BaselineModels {
    fn default() -> Self {
        // CORL's widths and activation: 256 × 2 hidden units, ReLU (our Q and V keep their
        // LayerNorm, as ReBRAC's critics have one).
        let act = Activation::Relu;
        Self {
            actor: ActorConfig { hidden: vec![256, 256], activation: act, ..Default::default() },
            q: QConfig { latent_dim: 2, state_embed: 256, latent_embed: 64, hidden: vec![256], activation: act, ..Default::default() },
            value: ValueConfig { state_embed: 256, hidden: vec![256], activation: act, ..Default::default() },
        }
    }
}

/// One baseline training run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct BaselineStage {
    /// The algorithm (the CLI's `train iql|td3bc` sets it).
    pub algorithm: BaselineAlgorithm,
    /// Optimiser steps (CORL: 1 000 000).
    pub steps: u64,
    /// Batch size (CORL: 256).
    pub batch: usize,
    /// Adam for every network (CORL: lr 3e-4).
    pub adam: AdamConfig,
    /// Discount per environment step.
    pub gamma: f64,
    /// Polyak factor ρ of the target networks, θ̄ ← ρ·θ̄ + (1 − ρ)·θ (CORL: τ = 0.005).
    pub polyak: f64,
    /// IQL: expectile τ of V (CORL maze2d: 0.7).
    pub expectile: f64,
    /// IQL: inverse temperature β of the advantage weights exp(β·(Q − V)) (CORL maze2d: 3.0).
    pub temperature: f64,
    /// IQL: cap on the advantage weights (CORL: 100).
    pub max_weight: f64,
    /// TD3+BC: α of λ = α / mean|Q| (the paper: 2.5).
    pub alpha: f64,
    /// TD3+BC: std of the target policy's smoothing noise (0.2).
    pub policy_noise: f64,
    /// TD3+BC: the smoothing noise is clipped to ±this (0.5).
    pub noise_clip: f64,
    /// TD3+BC: the actor and the targets update every this many critic steps (2).
    pub policy_delay: u64,
    /// Evaluate the held-out TD error every this many steps.
    pub eval_every: u64,
    /// Held-out transitions (from the validation split) for that evaluation.
    pub val_transitions: usize,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
    /// Networks.
    pub models: BaselineModels,
}

impl Default for BaselineStage {
    fn default() -> Self {
        Self {
            algorithm: BaselineAlgorithm::Iql,
            steps: 1_000_000,
            batch: 256,
            adam: AdamConfig { lr: 3e-4, ..Default::default() },
            gamma: 0.99,
            polyak: 0.995,
            expectile: 0.7,
            temperature: 3.0,
            max_weight: 100.0,
            alpha: 2.5,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_delay: 2,
            eval_every: 5_000,
            val_transitions: 8_192,
            checkpoint_every: 5_000,
            models: BaselineModels::default(),
        }
    }
}

impl BaselineStage {
    /// Fills the dataset's widths into the three networks.
    pub fn set_dims(&mut self, obs_dim: usize, act_dim: usize) {
        let m = &mut self.models;
        (m.actor.obs_dim, m.actor.act_dim) = (obs_dim, act_dim);
        (m.q.obs_dim, m.q.latent_dim) = (obs_dim, act_dim);
        m.value.obs_dim = obs_dim;
    }
}
