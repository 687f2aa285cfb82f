//! The auxiliary denoiser: a transformer diffusion model trained jointly with the β-VAE as its auxiliary loss L4
//! (paper Algorithm 3, Appendix A.1). It is a small denoiser over three tokens — the state, the
//! noised latent and the diffusion step — read by pre-norm transformer blocks; the latent token's
//! output predicts z_0. It is used only during VAE training; serving uses the U-Net
//! [`super::Denoiser`].

use candle_core::{D, Module, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

use crate::diffusion::Denoise;
use crate::nn::{Activation, LayerNorm, Linear, linear, sinusoidal_embedding};

/// Configuration of the [`AuxDenoiser`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AuxDenoiserConfig {
    /// Observation width.
    pub obs_dim: usize,
    /// Latent width.
    pub latent_dim: usize,
    /// Token width.
    pub d_model: usize,
    /// Attention heads (must divide `d_model`).
    pub heads: usize,
    /// Transformer blocks.
    pub layers: usize,
    /// Feed-forward hidden width.
    pub ffn: usize,
    /// Width of the sinusoidal step encoding.
    pub time_sinusoid_dim: usize,
}

impl Default for AuxDenoiserConfig {
    fn default() -> Self {
        Self { obs_dim: 4, latent_dim: 16, d_model: 128, heads: 4, layers: 2, ffn: 256, time_sinusoid_dim: 128 }
    }
}

#[derive(Debug, Clone)]
struct Block {
    norm1: LayerNorm,
    qkv: Linear,
    proj: Linear,
    norm2: LayerNorm,
    ff1: Linear,
    ff2: Linear,
    heads: usize,
}

impl Block {
    fn new(cfg: &AuxDenoiserConfig, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm1: LayerNorm::new(cfg.d_model, vb.pp("norm1"))?,
            qkv: linear(cfg.d_model, 3 * cfg.d_model, vb.pp("qkv"))?,
            proj: linear(cfg.d_model, cfg.d_model, vb.pp("proj"))?,
            norm2: LayerNorm::new(cfg.d_model, vb.pp("norm2"))?,
            ff1: linear(cfg.d_model, cfg.ffn, vb.pp("ff1"))?,
            ff2: linear(cfg.ffn, cfg.d_model, vb.pp("ff2"))?,
            heads: cfg.heads,
        })
    }

    /// `x`: (B, tokens, d) → (B, tokens, d).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, n, d) = x.dims3()?;
        let dh = d / self.heads;
        let qkv = self.qkv.forward(&self.norm1.forward(x)?)?;
        let split = |i: usize| -> Result<Tensor> {
            qkv.narrow(D::Minus1, i * d, d)?.reshape((b, n, self.heads, dh))?.transpose(1, 2)?.contiguous()
        };
        let (q, k, v) = (split(0)?, split(1)?, split(2)?);
        let scores = (q.matmul(&k.t()?.contiguous()?)? / (dh as f64).sqrt())?;
        // candle_nn::ops::softmax is built from differentiable ops (softmax_last_dim is not).
        let attn = candle_nn::ops::softmax(&scores, D::Minus1)?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.contiguous()?.reshape((b, n, d))?;
        let x = (x + self.proj.forward(&out)?)?;
        let h = self.ff1.forward_act(&self.norm2.forward(&x)?, Some(Activation::GeluErf))?;
        x + self.ff2.forward(&h)?
    }
}

/// Transformer z_0-predictor over the tokens [state, z_j, step].
#[derive(Debug, Clone)]
pub struct AuxDenoiser {
    state_tok: Linear,
    latent_tok: Linear,
    time_tok: Linear,
    position: Tensor,
    blocks: Vec<Block>,
    norm: LayerNorm,
    output: Linear,
    cfg: AuxDenoiserConfig,
}

impl AuxDenoiser {
    /// Builds the network.
    pub fn new(cfg: &AuxDenoiserConfig, vb: VarBuilder) -> Result<Self> {
        if cfg.heads == 0 || cfg.d_model % cfg.heads != 0 {
            candle_core::bail!("d_model {} is not divisible by heads {}", cfg.d_model, cfg.heads)
        }
        let blocks = (0..cfg.layers).map(|i| Block::new(cfg, vb.pp(format!("blocks.{i}")))).collect::<Result<_>>()?;
        Ok(Self {
            state_tok: linear(cfg.obs_dim, cfg.d_model, vb.pp("state_tok"))?,
            latent_tok: linear(cfg.latent_dim, cfg.d_model, vb.pp("latent_tok"))?,
            time_tok: linear(cfg.time_sinusoid_dim, cfg.d_model, vb.pp("time_tok"))?,
            position: vb.get_with_hints((3, cfg.d_model), "position", Init::Randn { mean: 0.0, stdev: 0.02 })?,
            blocks,
            norm: LayerNorm::new(cfg.d_model, vb.pp("norm"))?,
            output: linear(cfg.d_model, cfg.latent_dim, vb.pp("output"))?,
            cfg: cfg.clone(),
        })
    }

    /// Predicts z_0.
    ///
    /// # Shapes
    /// `z`: (B, latent), `steps`: (B,) f32, `states`: (B, obs) → (B, latent).
    pub fn forward(&self, z: &Tensor, steps: &Tensor, states: &Tensor) -> Result<Tensor> {
        let t = sinusoidal_embedding(steps, self.cfg.time_sinusoid_dim)?;
        let tokens = Tensor::stack(
            &[self.state_tok.forward(states)?, self.latent_tok.forward(z)?, self.time_tok.forward(&t)?],
            1,
        )?;
        let mut x = tokens.broadcast_add(&self.position.unsqueeze(0)?)?;
        for block in &self.blocks {
            x = block.forward(&x)?;
        }
        let latent_token = x.narrow(1, 1, 1)?.squeeze(1)?;
        self.output.forward(&self.norm.forward(&latent_token)?)
    }
}

impl Denoise for AuxDenoiser {
    fn latent_dim(&self) -> usize {
        self.cfg.latent_dim
    }

    fn predict_z0_grouped(&self, z: &Tensor, step: usize, states: &Tensor, keep: Option<&Tensor>) -> Result<Tensor> {
        if keep.is_some() {
            candle_core::bail!("the transformer prior has no unconditional path")
        }
        let (k, obs) = states.dims2()?;
        let rows = z.dim(0)?;
        if k == 0 || rows % k != 0 {
            candle_core::bail!("{rows} latents cannot be split into {k} equal groups")
        }
        let rep = states.unsqueeze(1)?.broadcast_as((k, rows / k, obs))?.contiguous()?.reshape((rows, obs))?;
        let steps = Tensor::full(step as f32, rows, z.device())?;
        self.forward(z, &steps, &rep)
    }
}
