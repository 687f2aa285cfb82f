//! Twin Q networks for clipped double-Q learning (paper Appendix A.3): the state is encoded to
//! 256-d, the latent to 128-d, the two are concatenated and an MLP with LayerNorm + GELU between
//! its linear layers outputs Q(s, z).

use candle_core::{D, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use crate::nn::{Activation, Mlp, MlpConfig};

/// Configuration of one Q head (both twins share it).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct QConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// Latent width.
    pub latent_dim: usize,
    /// State encoding width (paper: 256).
    pub state_embed: usize,
    /// Latent encoding width (paper: 128).
    pub latent_embed: usize,
    /// Hidden widths of the MLP over the concatenation.
    pub hidden: Vec<usize>,
    /// Activation.
    pub activation: Activation,
}

impl Default for QConfig {
    fn default() -> Self {
        Self {
            obs_dim: 4,
            latent_dim: 16,
            state_embed: 256,
            latent_embed: 128,
            hidden: vec![256, 256],
            activation: Activation::GeluErf,
        }
    }
}

/// One Q network. Parameter prefixes `state_enc`, `latent_enc`, `head`.
#[derive(Debug, Clone)]
pub struct QNet {
    pub(crate) state_enc: Mlp,
    pub(crate) latent_enc: Mlp,
    pub(crate) head: Mlp,
}

impl QNet {
    /// Builds the network.
    pub fn new(cfg: &QConfig, vb: VarBuilder) -> Result<Self> {
        let state_enc = Mlp::new(
            &MlpConfig::embedding(&[cfg.obs_dim, cfg.state_embed, cfg.state_embed], cfg.activation, true),
            vb.pp("state_enc"),
        )?;
        let latent_enc = Mlp::new(
            &MlpConfig::embedding(&[cfg.latent_dim, cfg.latent_embed, cfg.latent_embed], cfg.activation, true),
            vb.pp("latent_enc"),
        )?;
        let mut dims = vec![cfg.state_embed + cfg.latent_embed];
        dims.extend(&cfg.hidden);
        dims.push(1);
        let head = Mlp::new(&MlpConfig::head(&dims, cfg.activation, true), vb.pp("head"))?;
        Ok(Self { state_enc, latent_enc, head })
    }

    /// Q(s, z) from precomputed state features: lets a planner encode one state once and score
    /// many latents against it.
    ///
    /// # Shapes
    /// `state_features`: (B, state_embed), `z`: (B, latent) → (B,).
    pub fn forward_features(&self, state_features: &Tensor, z: &Tensor) -> Result<Tensor> {
        let zf = self.latent_enc.forward(z)?;
        self.head.forward(&Tensor::cat(&[state_features, &zf], D::Minus1)?)?.squeeze(D::Minus1)
    }

    /// The state encoding. (B, obs) → (B, state_embed).
    pub fn encode_state(&self, states: &Tensor) -> Result<Tensor> {
        self.state_enc.forward(states)
    }

    /// Q(s, z).
    ///
    /// # Shapes
    /// `states`: (B, obs), `z`: (B, latent) → (B,).
    pub fn forward(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        self.forward_features(&self.encode_state(states)?, z)
    }
}

/// The twin Q networks `q1`, `q2` of clipped double-Q.
#[derive(Debug, Clone)]
pub struct TwinQ {
    /// First head.
    pub q1: QNet,
    /// Second head.
    pub q2: QNet,
}

impl TwinQ {
    /// Builds both heads under `q1.` and `q2.`.
    pub fn new(cfg: &QConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self { q1: QNet::new(cfg, vb.pp("q1"))?, q2: QNet::new(cfg, vb.pp("q2"))? })
    }

    /// Both heads.
    ///
    /// # Shapes
    /// `states`: (B, obs), `z`: (B, latent) → ((B,), (B,)).
    pub fn forward(&self, states: &Tensor, z: &Tensor) -> Result<(Tensor, Tensor)> {
        Ok((self.q1.forward(states, z)?, self.q2.forward(states, z)?))
    }

    /// min(Q1, Q2)(s, z). (B, obs), (B, latent) → (B,).
    pub fn min_q(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        let (a, b) = self.forward(states, z)?;
        a.minimum(&b)
    }

    /// Scores `n` latents per state: encodes each state once and broadcasts the features.
    ///
    /// # Shapes
    /// `states`: (k, obs), `z`: (k, n, latent) → min(Q1, Q2) as (k, n).
    pub fn min_q_grouped(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        let (k, n, latent) = z.dims3()?;
        let flat = z.reshape((k * n, latent))?;
        let mut out = Vec::with_capacity(2);
        for head in [&self.q1, &self.q2] {
            let f = head.encode_state(states)?;
            let e = f.dim(1)?;
            let f = f.unsqueeze(1)?.broadcast_as((k, n, e))?.contiguous()?.reshape((k * n, e))?;
            out.push(head.forward_features(&f, &flat)?);
        }
        out[0].minimum(&out[1])?.reshape((k, n))
    }
}
