//! The latent denoiser μψ on the fused CPU path ([`crate::models::Denoiser`]'s U-Net, same
//! weights, same arithmetic up to float rounding).
//!
//! The work is split by what it depends on:
//! - per plan ([`Condition`]): the state embedding and, per block, the state's share of `fc1`,
//!   `LN(W_s·s_emb)·W_{1,s}ᵀ + b_1`, one (k, d) term per block;
//! - per diffusion step ([`StepTerms`]): the time embedding and each block's FiLM factors;
//! - per latent row: the GEMMs of the latent path, each followed by one fused epilogue pass.

use candle_core::{DType, Result};

use super::dense::Dense;
use super::mlp::FusedMlp;
use super::rows::{Epilogue, Film, Norm, RowAdd};
use crate::models::Denoiser;
use crate::models::denoiser::{ResBlock, Resize};
use crate::nn::Activation;

#[derive(Debug, Clone)]
struct Block {
    /// `fc1` over the running activation, with `fc1`'s bias (added in [`Condition`]).
    x_part: Dense,
    /// `fc1` over the block's state input.
    s_part: Dense,
    state_proj: Dense,
    state_norm: Norm,
    norm1: Norm,
    film: Dense,
    fc2: Dense,
    norm2: Norm,
    width: usize,
}

impl Block {
    fn new(b: &ResBlock) -> Result<Self> {
        let (x_part, s_part) = Dense::from_linear(&b.fc1)?.split_inputs(b.width);
        Ok(Self {
            x_part,
            s_part,
            state_proj: Dense::from_linear(&b.state_proj)?,
            state_norm: Norm::from_layer_norm(&b.state_norm)?,
            norm1: Norm::from_layer_norm(&b.norm1)?,
            film: Dense::from_linear(&b.film)?,
            fc2: Dense::from_linear(&b.fc2)?,
            norm2: Norm::from_layer_norm(&b.norm2)?,
            width: b.width,
        })
    }
}

#[derive(Debug, Clone)]
struct Level {
    dense: Dense,
    norm: Norm,
}

impl Level {
    fn new(r: &Resize) -> Result<Self> {
        Ok(Self { dense: Dense::from_linear(&r.fc)?, norm: Norm::from_layer_norm(&r.norm)? })
    }
}

/// The per-plan state terms of every block, in block order (down…, up…, final); block `b`'s
/// term is (groups, width_b).
#[derive(Debug, Clone)]
pub(crate) struct Condition {
    terms: Vec<Vec<f32>>,
}

/// The per-step FiLM factors of every block, in block order: (1 + scale, shift), (width_b,) each.
#[derive(Debug, Clone)]
pub(crate) struct StepTerms {
    films: Vec<(Vec<f32>, Vec<f32>)>,
}

/// The fused twin of a [`Denoiser`].
#[derive(Debug, Clone)]
pub(crate) struct FusedDenoiser {
    time: FusedMlp,
    state: FusedMlp,
    null_state: Vec<f32>,
    input: Dense,
    /// down (L), up (L − 1), final: block `i` of `down` is `i`, of `up` is `L + i`.
    blocks: Vec<Block>,
    down_proj: Vec<Level>,
    up_proj: Vec<Level>,
    output: Dense,
    act: Activation,
    sinusoid_dim: usize,
    latent: usize,
    obs: usize,
}

impl FusedDenoiser {
    /// Copies the weights of `d`.
    pub fn new(d: &Denoiser) -> Result<Self> {
        let mut blocks = d.down.iter().map(Block::new).collect::<Result<Vec<_>>>()?;
        for b in &d.up {
            blocks.push(Block::new(b)?);
        }
        blocks.push(Block::new(&d.final_block)?);
        Ok(Self {
            time: FusedMlp::new(&d.time)?,
            state: FusedMlp::new(&d.state)?,
            null_state: d.null_state.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?,
            input: Dense::from_linear(&d.input)?,
            blocks,
            down_proj: d.down_proj.iter().map(Level::new).collect::<Result<_>>()?,
            up_proj: d.up_proj.iter().map(Level::new).collect::<Result<_>>()?,
            output: Dense::from_linear(&d.output)?,
            act: d.cfg.activation,
            sinusoid_dim: d.cfg.time_sinusoid_dim,
            latent: d.cfg.latent_dim,
            obs: d.cfg.obs_dim,
        })
    }

    /// Latent width.
    pub fn latent_dim(&self) -> usize {
        self.latent
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs
    }

    /// The state terms of `k` states, (k, obs) row-major.
    pub fn condition(&self, states: &[f32], k: usize) -> Condition {
        self.condition_from_embedding(&self.state.forward(states, k), k)
    }

    /// The terms of the learned unconditional embedding ∅ (one group).
    pub fn null_condition(&self) -> Condition {
        self.condition_from_embedding(&self.null_state, 1)
    }

    fn condition_from_embedding(&self, s_emb: &[f32], k: usize) -> Condition {
        let terms = self
            .blocks
            .iter()
            .map(|b| {
                let mut s = vec![0.0; k * b.width];
                b.state_proj.matmul(s_emb, k, &mut s);
                let ep = Epilogue { norm: Some(&b.state_norm), film: None, act: None };
                ep.apply_rows(&mut s, b.width, RowAdd::Same(&b.state_proj.bias), None);
                b.s_part.forward(&s, k) // + fc1's bias
            })
            .collect();
        Condition { terms }
    }

    /// (in, out) of each GEMM of one latent row's pass, in order.
    pub fn per_latent_gemms(&self) -> Vec<(usize, usize)> {
        let mut v = vec![(self.input.input, self.input.output)];
        for b in &self.blocks {
            v.push((b.x_part.input, b.x_part.output));
            v.push((b.fc2.input, b.fc2.output));
        }
        for l in self.down_proj.iter().chain(&self.up_proj) {
            v.push((l.dense.input, l.dense.output));
        }
        v.push((self.output.input, self.output.output));
        v
    }

    /// The FiLM factors at diffusion step `j` (the sinusoid of j, the time MLP, each block's FiLM).
    pub fn step_terms(&self, j: usize) -> StepTerms {
        let half = self.sinusoid_dim / 2;
        let mut sinusoid = vec![0.0f32; self.sinusoid_dim];
        for k in 0..half {
            let freq = (-(10000f64.ln()) * k as f64 / half as f64).exp() as f32;
            let arg = j as f32 * freq;
            sinusoid[k] = arg.sin();
            sinusoid[half + k] = arg.cos();
        }
        let t_emb = self.time.forward(&sinusoid, 1);
        let films = self
            .blocks
            .iter()
            .map(|b| {
                let f = b.film.forward(&t_emb, 1);
                let scale1p = f[..b.width].iter().map(|s| s + 1.0).collect();
                (scale1p, f[b.width..].to_vec())
            })
            .collect();
        StepTerms { films }
    }

    /// ẑ_0 for `rows` latents, (rows, latent) row-major; row `r` uses group `group(r)` of `cond`.
    pub fn predict(&self, z: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, cond: &Condition, step: &StepTerms) -> Vec<f32> {
        let levels = self.down_proj.len() + 1;
        let x_in = self.input.forward(z, rows);
        let mut x = x_in.clone();
        let mut skips = Vec::with_capacity(levels);
        for i in 0..levels {
            let h = self.block(i, &x, rows, group, cond, step);
            x = match self.down_proj.get(i) {
                Some(level) => self.resize(level, &h, rows, None),
                None => h.clone(),
            };
            skips.push(h);
        }
        for i in (0..levels - 1).rev() {
            x = self.resize(&self.up_proj[i], &x, rows, Some(&skips[i]));
            x = self.block(levels + i, &x, rows, group, cond, step);
        }
        super::rows::add_to(&mut x, &x_in);
        let x = self.block(self.blocks.len() - 1, &x, rows, group, cond, step);
        self.output.forward(&x, rows)
    }

    /// Residual block `b`: `x + act(LN2(W2·act(FiLM(LN1(W1x·x + term_g))) + b2))`.
    fn block(&self, b: usize, x: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, cond: &Condition, step: &StepTerms) -> Vec<f32> {
        let blk = &self.blocks[b];
        let d = blk.width;
        let term = &cond.terms[b];
        let (scale1p, shift) = &step.films[b];
        let film = Film { scale1p, shift };
        let mut h = vec![0.0; rows * d];
        blk.x_part.matmul(x, rows, &mut h);
        let ep1 = Epilogue { norm: Some(&blk.norm1), film: Some(&film), act: Some(self.act) };
        ep1.apply_rows(&mut h, d, RowAdd::Grouped { terms: term, group }, None);
        let mut out = vec![0.0; rows * d];
        blk.fc2.matmul(&h, rows, &mut out);
        let ep2 = Epilogue { norm: Some(&blk.norm2), film: None, act: Some(self.act) };
        ep2.apply_rows(&mut out, d, RowAdd::Same(&blk.fc2.bias), Some(&x[..rows * d]));
        out
    }

    /// A width change `act(LN(W·x + b))` (+ `skip`).
    fn resize(&self, level: &Level, x: &[f32], rows: usize, skip: Option<&[f32]>) -> Vec<f32> {
        let d = level.dense.output;
        let mut out = vec![0.0; rows * d];
        level.dense.matmul(x, rows, &mut out);
        let ep = Epilogue { norm: Some(&level.norm), film: None, act: Some(self.act) };
        ep.apply_rows(&mut out, d, RowAdd::Same(&level.dense.bias), skip);
        out
    }
}
