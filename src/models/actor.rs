//! The action-level policy π(a | s) of the baselines (IQL's AWR policy, TD3+BC's actor): an MLP
//! with LayerNorm + GELU between its linear layers whose output passes a tanh, so the mean action
//! lies in [−1, 1] per dimension (the maze2d action box; the bundle de-normalises and clips it),
//! and a state-independent log standard deviation for IQL's Gaussian.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::DiagGaussian;
use crate::nn::{Activation, Mlp, MlpConfig};

/// Bounds of the learned log standard deviation (CORL's IQL: −20 … 2).
pub const LOG_STD_RANGE: (f64, f64) = (-5.0, 2.0);

/// Configuration of the [`Actor`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ActorConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Hidden widths.
    pub hidden: Vec<usize>,
    /// Activation.
    pub activation: Activation,
    /// LayerNorm after each hidden linear layer.
    pub layer_norm: bool,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self { obs_dim: 4, act_dim: 2, hidden: vec![256, 256], activation: Activation::GeluErf, layer_norm: true }
    }
}

/// π(a | s). Parameter prefixes `net` (the MLP) and `log_std` (shape (act,)).
#[derive(Debug, Clone)]
pub struct Actor {
    net: Mlp,
    log_std: Tensor,
}

impl Actor {
    /// Builds the network.
    pub fn new(cfg: &ActorConfig, vb: VarBuilder) -> Result<Self> {
        let mut dims = vec![cfg.obs_dim];
        dims.extend(&cfg.hidden);
        dims.push(cfg.act_dim);
        let net = Mlp::new(&MlpConfig::head(&dims, cfg.activation, cfg.layer_norm), vb.pp("net"))?;
        let log_std = vb.get_with_hints(cfg.act_dim, "log_std", candle_nn::Init::Const(0.0))?;
        Ok(Self { net, log_std })
    }

    /// The Gaussian π(· | s): mean tanh(MLP(s)), σ = exp(clamp(log_std)).
    ///
    /// # Shapes
    /// `states`: (B, obs) → mean and σ (B, act).
    pub fn distribution(&self, states: &Tensor) -> Result<DiagGaussian> {
        let mean = self.forward(states)?;
        let std = self.log_std.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1)?.exp()?.broadcast_as(mean.shape())?;
        Ok(DiagGaussian { mean, std })
    }

    /// σ per action dimension, (act,).
    pub fn std(&self) -> Result<Tensor> {
        self.log_std.clamp(LOG_STD_RANGE.0, LOG_STD_RANGE.1)?.exp()
    }
}

impl Module for Actor {
    /// The mean action. (B, obs) → (B, act), each in [−1, 1].
    fn forward(&self, states: &Tensor) -> Result<Tensor> {
        self.net.forward(states)?.tanh()
    }
}
