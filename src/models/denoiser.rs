//! The latent diffusion denoiser μψ(z_j, s, j) (paper §3 and Appendix A.2): a U-Net of residual
//! MLP blocks that predicts z_0.
//!
//! ```text
//! t_emb = MLP(sinusoidal(j))            s_emb = MLP(s)  or the learned null embedding ∅
//! x = Linear(z → w0)
//! down:  RB(w0) → proj(w0→w1) → RB(w1) → … → RB(w_last)           (block outputs kept as skips)
//! up:    proj(w_i+1→w_i) + skip_i → RB(w_i)   for i = last−1 … 0
//! out:   RB(w0)(x_up + x) → Linear(w0 → z)
//! RB(d)(x) = x + GELU(LN(W2·h)),  h = GELU(FiLM_t(LN(W1·[x, LN(Ws·s_emb)])))
//! ```
//!
//! Classifier-free guidance: a learned vector `null_state` (width `state_embed`) replaces the
//! state embedding of every row whose `keep` flag is 0, during training (condition dropout) and
//! for the unconditional branch at sampling time. (LDCQ's U-Net ignores its mask, so its guidance
//! weight has no effect; here it does, and a test checks it.)

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, Linear, VarBuilder, linear};
use serde::{Deserialize, Serialize};

use crate::diffusion::Denoise;
use crate::nn::{Activation, LayerNorm, Mlp, MlpConfig, sinusoidal_embedding};

/// Configuration of the [`Denoiser`]. Defaults follow LDCQ's U-Net (widths 128/32/16/8, time and
/// state embeddings of 256, GELU).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct DenoiserConfig {
    /// Observation (condition) width.
    pub obs_dim: usize,
    /// Latent width.
    pub latent_dim: usize,
    /// Block widths from the top of the U down to the bottleneck.
    pub widths: Vec<usize>,
    /// Width of the sinusoidal step encoding.
    pub time_sinusoid_dim: usize,
    /// Width of the time embedding fed to each block.
    pub time_embed: usize,
    /// Width of the state embedding fed to each block.
    pub state_embed: usize,
    /// Activation.
    pub activation: Activation,
}

impl Default for DenoiserConfig {
    fn default() -> Self {
        Self {
            obs_dim: 4,
            latent_dim: 16,
            widths: vec![128, 32, 16, 8],
            time_sinusoid_dim: 128,
            time_embed: 256,
            state_embed: 256,
            activation: Activation::GeluErf,
        }
    }
}

/// A residual MLP block with FiLM time conditioning and a state input.
#[derive(Debug, Clone)]
pub(crate) struct ResBlock {
    pub(crate) state_proj: Linear,
    pub(crate) state_norm: LayerNorm,
    pub(crate) fc1: Linear,
    pub(crate) norm1: LayerNorm,
    pub(crate) film: Linear,
    pub(crate) fc2: Linear,
    pub(crate) norm2: LayerNorm,
    pub(crate) act: Activation,
    pub(crate) width: usize,
}

impl ResBlock {
    fn new(d: usize, cfg: &DenoiserConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            state_proj: linear(cfg.state_embed, d, vb.pp("state_proj"))?,
            state_norm: LayerNorm::new(d, vb.pp("state_norm"))?,
            fc1: linear(2 * d, d, vb.pp("fc1"))?,
            norm1: LayerNorm::new(d, vb.pp("norm1"))?,
            film: linear(cfg.time_embed, 2 * d, vb.pp("film"))?,
            fc2: linear(d, d, vb.pp("fc2"))?,
            norm2: LayerNorm::new(d, vb.pp("norm2"))?,
            act: cfg.activation,
            width: d,
        })
    }

    /// `x`: (B, d), `t_emb`: (B, time_embed), `s_emb`: (B, state_embed) → (B, d).
    fn forward(&self, x: &Tensor, t_emb: &Tensor, s_emb: &Tensor) -> Result<Tensor> {
        let s = self.state_norm.forward(&self.state_proj.forward(s_emb)?)?;
        let h = self.norm1.forward(&self.fc1.forward(&Tensor::cat(&[x, &s], D::Minus1)?)?)?;
        let film = self.film.forward(t_emb)?;
        let scale = film.narrow(1, 0, self.width)?;
        let shift = film.narrow(1, self.width, self.width)?;
        let h = self.act.apply(&((h * scale.affine(1.0, 1.0)?)? + shift)?)?;
        let h = self.act.apply(&self.norm2.forward(&self.fc2.forward(&h)?)?)?;
        x + h
    }

    /// The same block for `k` groups of `n` rows that share a time embedding and, per group, a
    /// state embedding: the state and time terms are computed once per group / once in total and
    /// broadcast, which removes most of the per-row work when sampling.
    ///
    /// `x`: (k·n, d), `t_emb`: (1, time_embed), `s_emb`: (k, state_embed) → (k·n, d).
    fn forward_grouped(&self, x: &Tensor, t_emb: &Tensor, s_emb: &Tensor) -> Result<Tensor> {
        let d = self.width;
        let k = s_emb.dim(0)?;
        let rows = x.dim(0)?;
        let w = self.fc1.weight();
        let w_x = w.narrow(1, 0, d)?.contiguous()?;
        let w_s = w.narrow(1, d, d)?.contiguous()?;
        let s = self.state_norm.forward(&self.state_proj.forward(s_emb)?)?;
        let mut s_part = s.matmul(&w_s.t()?)?;
        if let Some(b) = self.fc1.bias() {
            s_part = s_part.broadcast_add(b)?;
        }
        let h = x.matmul(&w_x.t()?)?.reshape((k, rows / k, d))?.broadcast_add(&s_part.unsqueeze(1)?)?;
        let h = self.norm1.forward(&h.reshape((rows, d))?)?;
        let film = self.film.forward(t_emb)?;
        let scale = film.narrow(1, 0, d)?.affine(1.0, 1.0)?;
        let shift = film.narrow(1, d, d)?;
        let h = self.act.apply(&h.broadcast_mul(&scale)?.broadcast_add(&shift)?)?;
        let h = self.act.apply(&self.norm2.forward(&self.fc2.forward(&h)?)?)?;
        x + h
    }
}

/// A width change `GELU(LN(Linear))` between U-Net levels.
#[derive(Debug, Clone)]
pub(crate) struct Resize {
    pub(crate) fc: Linear,
    pub(crate) norm: LayerNorm,
    pub(crate) act: Activation,
}

impl Resize {
    fn new(from: usize, to: usize, act: Activation, vb: VarBuilder) -> Result<Self> {
        Ok(Self { fc: linear(from, to, vb.pp("fc"))?, norm: LayerNorm::new(to, vb.pp("norm"))?, act })
    }

    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.act.apply(&self.norm.forward(&self.fc.forward(x)?)?)
    }
}

/// The latent denoiser. Parameter prefixes: `time`, `state`, `null_state`, `input`, `down.{i}`,
/// `down_proj.{i}`, `up.{i}`, `up_proj.{i}`, `final_block`, `output`.
#[derive(Debug, Clone)]
pub struct Denoiser {
    pub(crate) time: Mlp,
    pub(crate) state: Mlp,
    pub(crate) null_state: Tensor,
    pub(crate) input: Linear,
    pub(crate) down: Vec<ResBlock>,
    pub(crate) down_proj: Vec<Resize>,
    pub(crate) up: Vec<ResBlock>,
    pub(crate) up_proj: Vec<Resize>,
    pub(crate) final_block: ResBlock,
    pub(crate) output: Linear,
    pub(crate) cfg: DenoiserConfig,
}

impl Denoiser {
    /// Builds the network.
    pub fn new(cfg: &DenoiserConfig, vb: VarBuilder) -> Result<Self> {
        let w = &cfg.widths;
        if w.is_empty() || w.contains(&0) {
            candle_core::bail!("denoiser widths must be non-empty and positive, got {w:?}")
        }
        let time = Mlp::new(
            &MlpConfig::embedding(&[cfg.time_sinusoid_dim, cfg.time_embed, cfg.time_embed], cfg.activation, true),
            vb.pp("time"),
        )?;
        let state = Mlp::new(
            &MlpConfig::embedding(&[cfg.obs_dim, cfg.state_embed, cfg.state_embed], cfg.activation, true),
            vb.pp("state"),
        )?;
        let null_state =
            vb.get_with_hints(cfg.state_embed, "null_state", Init::Randn { mean: 0.0, stdev: 0.02 })?;
        let input = linear(cfg.latent_dim, w[0], vb.pp("input"))?;
        let mut down = Vec::new();
        let mut down_proj = Vec::new();
        let mut up = Vec::new();
        let mut up_proj = Vec::new();
        for (i, &d) in w.iter().enumerate() {
            down.push(ResBlock::new(d, cfg, vb.pp(format!("down.{i}")))?);
            if i + 1 < w.len() {
                down_proj.push(Resize::new(d, w[i + 1], cfg.activation, vb.pp(format!("down_proj.{i}")))?);
                up_proj.push(Resize::new(w[i + 1], d, cfg.activation, vb.pp(format!("up_proj.{i}")))?);
                up.push(ResBlock::new(d, cfg, vb.pp(format!("up.{i}")))?);
            }
        }
        let final_block = ResBlock::new(w[0], cfg, vb.pp("final_block"))?;
        let output = linear(w[0], cfg.latent_dim, vb.pp("output"))?;
        Ok(Self { time, state, null_state, input, down, down_proj, up, up_proj, final_block, output, cfg: cfg.clone() })
    }

    /// The configuration.
    pub fn config(&self) -> &DenoiserConfig {
        &self.cfg
    }

    /// Predicts z_0.
    ///
    /// # Shapes
    /// `z`: (B, latent), `steps`: (B,) f32, `states`: (B, obs), `keep`: optional (B, 1) with
    /// 1.0 = use the state, 0.0 = use the null embedding → (B, latent).
    pub fn forward(&self, z: &Tensor, steps: &Tensor, states: &Tensor, keep: Option<&Tensor>) -> Result<Tensor> {
        let t_emb = self.time.forward(&sinusoidal_embedding(steps, self.cfg.time_sinusoid_dim)?)?;
        let s_emb = self.state_embedding(states, keep)?;
        self.unet(z, |block, x| block.forward(x, &t_emb, &s_emb))
    }

    /// Predicts z_0 for `k` groups of `n` latents sharing one diffusion step and, per group, one
    /// state (see [`Denoise::predict_z0_grouped`]); equal to [`Denoiser::forward`] on the
    /// expanded inputs up to float rounding, and several times cheaper.
    ///
    /// # Shapes
    /// `z`: (k·n, latent), `states`: (k, obs), `keep`: optional (k, 1) → (k·n, latent).
    pub fn forward_grouped(&self, z: &Tensor, step: usize, states: &Tensor, keep: Option<&Tensor>) -> Result<Tensor> {
        let k = states.dim(0)?;
        let rows = z.dim(0)?;
        if k == 0 || rows % k != 0 {
            candle_core::bail!("{rows} latents cannot be split into {k} equal groups")
        }
        let step = Tensor::full(step as f32, 1, z.device())?;
        let t_emb = self.time.forward(&sinusoidal_embedding(&step, self.cfg.time_sinusoid_dim)?)?;
        let s_emb = self.state_embedding(states, keep)?;
        self.unet(z, |block, x| block.forward_grouped(x, &t_emb, &s_emb))
    }

    /// State embedding, with dropped rows replaced by the null embedding: (B, obs) → (B, E).
    fn state_embedding(&self, states: &Tensor, keep: Option<&Tensor>) -> Result<Tensor> {
        let s_emb = self.state.forward(states)?;
        match keep {
            None => Ok(s_emb),
            Some(keep) => {
                // keep·s_emb + (1 − keep)·∅
                let null = self.null_state.unsqueeze(0)?;
                let drop = keep.affine(-1.0, 1.0)?;
                s_emb.broadcast_mul(keep)? + drop.broadcast_mul(&null)?
            }
        }
    }

    /// The U traversal, with `block` applying one residual block to the running activation.
    fn unet(&self, z: &Tensor, block: impl Fn(&ResBlock, &Tensor) -> Result<Tensor>) -> Result<Tensor> {
        let x_in = self.input.forward(z)?;
        let mut x = x_in.clone();
        let mut skips = Vec::with_capacity(self.down.len());
        for (i, b) in self.down.iter().enumerate() {
            let h = block(b, &x)?;
            x = match self.down_proj.get(i) {
                Some(proj) => proj.forward(&h)?,
                None => h.clone(),
            };
            skips.push(h);
        }
        for i in (0..self.up.len()).rev() {
            x = (self.up_proj[i].forward(&x)? + &skips[i])?;
            x = block(&self.up[i], &x)?;
        }
        let x = block(&self.final_block, &(x + x_in)?)?;
        self.output.forward(&x)
    }
}

impl Denoise for Denoiser {
    fn latent_dim(&self) -> usize {
        self.cfg.latent_dim
    }

    fn predict_z0_grouped(&self, z: &Tensor, step: usize, states: &Tensor, keep: Option<&Tensor>) -> Result<Tensor> {
        self.forward_grouped(z, step, states, keep)
    }
}
