//! The state-value network V(s) (paper §4.1, Appendix A.3): the state is encoded to 256-d and an
//! MLP with LayerNorm + GELU outputs V(s).

use candle_core::{D, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::nn::{Activation, Mlp, MlpConfig};

/// Configuration of the [`ValueNet`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ValueConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// State encoding width (paper: 256).
    pub state_embed: usize,
    /// Hidden widths after the encoding.
    pub hidden: Vec<usize>,
    /// Activation.
    pub activation: Activation,
}

impl Default for ValueConfig {
    fn default() -> Self {
        Self { obs_dim: 4, state_embed: 256, hidden: vec![256, 256], activation: Activation::GeluErf }
    }
}

/// V(s). Parameter prefixes `state_enc`, `head`.
#[derive(Debug, Clone)]
pub struct ValueNet {
    state_enc: Mlp,
    head: Mlp,
}

impl ValueNet {
    /// Builds the network.
    pub fn new(cfg: &ValueConfig, vb: VarBuilder) -> Result<Self> {
        let state_enc = Mlp::new(
            &MlpConfig::embedding(&[cfg.obs_dim, cfg.state_embed, cfg.state_embed], cfg.activation, true),
            vb.pp("state_enc"),
        )?;
        let mut dims = vec![cfg.state_embed];
        dims.extend(&cfg.hidden);
        dims.push(1);
        let head = Mlp::new(&MlpConfig::head(&dims, cfg.activation, true), vb.pp("head"))?;
        Ok(Self { state_enc, head })
    }
}

impl Module for ValueNet {
    /// # Shapes
    /// `states`: (B, obs) → (B,).
    fn forward(&self, states: &Tensor) -> Result<Tensor> {
        self.head.forward(&self.state_enc.forward(states)?)?.squeeze(D::Minus1)
    }
}
