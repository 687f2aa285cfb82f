//! The β-VAE skill model (paper §3, Algorithm 3).
//!
//! * Encoder q(z | s_{t:t+H}, a_{t:t+H}): the states are embedded by an MLP, concatenated with the
//!   raw actions, read by a stacked bidirectional GRU, and the final forward/backward states feed
//!   a mean head and a softplus σ head.
//! * Policy decoder π(a_t | s_t, z): a Gaussian over actions (its mean is the deterministic action).
//! * State decoder f(s_{t+H} | s_t, z): a Gaussian over the state H steps ahead.
//! * State prior p(z | s_t): the Gaussian the encoder is pulled toward by the KL term.

use candle_core::{D, Module, Result, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::DiagGaussian;
use crate::nn::activation::softplus;
use crate::nn::{Activation, BiGru, BiGruConfig, Mlp, MlpConfig};

/// Configuration of the skill model. Defaults follow the paper (latent 16, 2 stacked biGRU layers,
/// H = 30 for maze2d) and LDCQ's widths (256, ReLU); the GRU width (128) is ours.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SkillConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Latent (skill) width.
    pub latent_dim: usize,
    /// Segment length H.
    pub horizon: usize,
    /// Width of every MLP hidden layer.
    pub hidden: usize,
    /// Hidden width of each GRU direction.
    pub gru_hidden: usize,
    /// Stacked bidirectional GRU layers.
    pub gru_layers: usize,
    /// Activation of the MLPs.
    pub activation: Activation,
    /// Lower bound added to every softplus σ (keeps log-likelihoods finite).
    pub min_std: f64,
}

impl Default for SkillConfig {
    fn default() -> Self {
        Self {
            obs_dim: 4,
            act_dim: 2,
            latent_dim: 16,
            horizon: 30,
            hidden: 256,
            gru_hidden: 128,
            gru_layers: 2,
            activation: Activation::Relu,
            min_std: 1e-4,
        }
    }
}

/// A mean head and a softplus σ head over a shared input.
#[derive(Debug, Clone)]
struct GaussianHead {
    mean: Mlp,
    std: Mlp,
    min_std: f64,
}

impl GaussianHead {
    fn new(input: usize, hidden: usize, out: usize, cfg: &SkillConfig, vb: VarBuilder) -> Result<Self> {
        let head = MlpConfig::head(&[input, hidden, out], cfg.activation, false);
        Ok(Self {
            mean: Mlp::new(&head, vb.pp("mean"))?,
            std: Mlp::new(&head, vb.pp("std"))?,
            min_std: cfg.min_std,
        })
    }

    fn forward(&self, x: &Tensor) -> Result<DiagGaussian> {
        let mean = self.mean.forward(x)?;
        let std = softplus(&self.std.forward(x)?)?.affine(1.0, self.min_std)?;
        Ok(DiagGaussian { mean, std })
    }
}

/// Encoder q(z | s_{t:t+H}, a_{t:t+H}).
#[derive(Debug, Clone)]
pub struct SkillEncoder {
    embed: Mlp,
    gru: BiGru,
    head: GaussianHead,
}

impl SkillEncoder {
    fn new(cfg: &SkillConfig, vb: VarBuilder) -> Result<Self> {
        let embed = Mlp::new(
            &MlpConfig::embedding(&[cfg.obs_dim, cfg.hidden, cfg.hidden], cfg.activation, false),
            vb.pp("embed"),
        )?;
        let gru = BiGru::new(
            &BiGruConfig {
                input_size: cfg.hidden + cfg.act_dim,
                hidden_size: cfg.gru_hidden,
                layers: cfg.gru_layers,
            },
            vb.pp("gru"),
        )?;
        let head = GaussianHead::new(2 * cfg.gru_hidden, cfg.hidden, cfg.latent_dim, cfg, vb.pp("head"))?;
        Ok(Self { embed, gru, head })
    }

    /// # Shapes
    /// `states`: (B, H, obs), `actions`: (B, H, act) → q(z|·) with mean/std (B, latent).
    pub fn forward(&self, states: &Tensor, actions: &Tensor) -> Result<DiagGaussian> {
        let emb = self.embed.forward(states)?;
        let x = Tensor::cat(&[&emb, actions], D::Minus1)?;
        let summary = self.gru.forward(&x)?.summary()?;
        self.head.forward(&summary)
    }
}

/// A conditional Gaussian MLP `p(y | [x, z])` used by the policy and state decoders.
#[derive(Debug, Clone)]
pub struct ConditionalGaussian {
    trunk: Mlp,
    head: GaussianHead,
}

impl ConditionalGaussian {
    fn new(input: usize, out: usize, cfg: &SkillConfig, vb: VarBuilder) -> Result<Self> {
        let trunk = Mlp::new(
            &MlpConfig::embedding(&[input, cfg.hidden, cfg.hidden], cfg.activation, false),
            vb.pp("trunk"),
        )?;
        let head = GaussianHead::new(cfg.hidden, cfg.hidden, out, cfg, vb.pp("head"))?;
        Ok(Self { trunk, head })
    }

    /// # Shapes
    /// `x`: (..., in) → Gaussian with mean/std (..., out).
    pub fn forward(&self, x: &Tensor) -> Result<DiagGaussian> {
        self.head.forward(&self.trunk.forward(x)?)
    }
}

/// The β-VAE skill model: encoder, policy decoder, state decoder and state prior.
/// Parameter prefixes: `encoder.`, `policy.`, `state_decoder.`, `prior.` (the state prior; the
/// prefix predates the name and is kept so that every bundle's tensors keep their names).
#[derive(Debug, Clone)]
pub struct SkillModel {
    /// q(z | s, a).
    pub encoder: SkillEncoder,
    policy: ConditionalGaussian,
    state_decoder: ConditionalGaussian,
    state_prior: ConditionalGaussian,
    cfg: SkillConfig,
}

impl SkillModel {
    /// Builds the four networks.
    pub fn new(cfg: &SkillConfig, vb: VarBuilder) -> Result<Self> {
        let sz = cfg.obs_dim + cfg.latent_dim;
        Ok(Self {
            encoder: SkillEncoder::new(cfg, vb.pp("encoder"))?,
            policy: ConditionalGaussian::new(sz, cfg.act_dim, cfg, vb.pp("policy"))?,
            state_decoder: ConditionalGaussian::new(sz, cfg.obs_dim, cfg, vb.pp("state_decoder"))?,
            state_prior: ConditionalGaussian::new(cfg.obs_dim, cfg.latent_dim, cfg, vb.pp("prior"))?,
            cfg: cfg.clone(),
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SkillConfig {
        &self.cfg
    }

    /// q(z | s_{t:t+H}, a_{t:t+H}).
    ///
    /// # Shapes
    /// `states`: (B, H, obs), `actions`: (B, H, act) → (B, latent).
    pub fn encode(&self, states: &Tensor, actions: &Tensor) -> Result<DiagGaussian> {
        self.encoder.forward(states, actions)
    }

    /// π(a | s, z).
    ///
    /// # Shapes
    /// `states`: (..., obs), `z`: (..., latent) with the same leading dims → (..., act).
    pub fn policy(&self, states: &Tensor, z: &Tensor) -> Result<DiagGaussian> {
        self.policy.forward(&Tensor::cat(&[states, z], D::Minus1)?)
    }

    /// f(s_{t+H} | s_t, z).
    ///
    /// # Shapes
    /// `states`: (B, obs), `z`: (B, latent) → (B, obs).
    pub fn predict_future(&self, states: &Tensor, z: &Tensor) -> Result<DiagGaussian> {
        self.state_decoder.forward(&Tensor::cat(&[states, z], D::Minus1)?)
    }

    /// The state prior p(z | s_t), the Gaussian the encoder's posterior is pulled toward (KL term).
    ///
    /// # Shapes
    /// `states`: (B, obs) → (B, latent).
    pub fn state_prior(&self, states: &Tensor) -> Result<DiagGaussian> {
        self.state_prior.forward(states)
    }
}
