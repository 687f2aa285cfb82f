//! A stacked bidirectional GRU with PyTorch's weight layout.
//!
//! candle-nn ships only a single-layer, one-direction GRU. [`BiGru`] stacks `layers` layers of
//! forward + backward GRUs; layer `k > 0` reads the concatenated `[forward | backward]` outputs of
//! layer `k − 1`. Parameter names and shapes match `torch.nn.GRU(bidirectional=True)`'s
//! `state_dict` (`weight_ih_l{k}[_reverse]` (3H, in), `weight_hh_l{k}[_reverse]` (3H, H),
//! `bias_ih_l{k}[_reverse]`, `bias_hh_l{k}[_reverse]` (3H)), gate order r, z, n:
//!
//! ```text
//! r = σ(W_ir x + b_ir + W_hr h + b_hr)
//! z = σ(W_iz x + b_iz + W_hz h + b_hz)
//! n = tanh(W_in x + b_in + r ⊙ (W_hn h + b_hn))
//! h' = (1 − z) ⊙ n + z ⊙ h,        h₀ = 0
//! ```
//!
//! Input projections for all timesteps are computed with one matmul per direction; the
//! recurrence runs as one fused op ([`super::gru::gru_recurrence`]) on CPU f32 tensors and step
//! by step from basic candle ops elsewhere (the reference formulation, also used by the tests).

use candle_core::{D, Result, Tensor};
use candle_nn::{Init, VarBuilder};
use serde::{Deserialize, Serialize};

use super::bias_act::{FusedAct, bias_act};
use super::gru::{gru_recurrence, supported};

/// Configuration of a [`BiGru`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct BiGruConfig {
    /// Width of each input vector.
    pub input_size: usize,
    /// Hidden width H of each direction.
    pub hidden_size: usize,
    /// Number of stacked bidirectional layers.
    pub layers: usize,
}

#[derive(Debug, Clone)]
struct Direction {
    w_ih_t: Tensor, // (in, 3H)
    w_hh: Tensor,   // (3H, H)
    b_ih: Tensor,   // (3H,)
    b_hh: Tensor,   // (3H,)
}

impl Direction {
    fn new(input: usize, hidden: usize, layer: usize, suffix: &str, vb: &VarBuilder) -> Result<Self> {
        let bound = 1.0 / (hidden as f64).sqrt();
        let init = Init::Uniform { lo: -bound, up: bound };
        let w_ih = vb.get_with_hints((3 * hidden, input), &format!("weight_ih_l{layer}{suffix}"), init)?;
        let w_hh = vb.get_with_hints((3 * hidden, hidden), &format!("weight_hh_l{layer}{suffix}"), init)?;
        let b_ih = vb.get_with_hints(3 * hidden, &format!("bias_ih_l{layer}{suffix}"), init)?;
        let b_hh = vb.get_with_hints(3 * hidden, &format!("bias_hh_l{layer}{suffix}"), init)?;
        Ok(Self { w_ih_t: w_ih.t()?, w_hh, b_ih, b_hh })
    }

    /// Input projections W_ih·x + b_ih of every timestep, the bias added by the fused op
    /// (`fused`) or by `broadcast_add`: (B, T, in) → (B, T, 3H).
    fn input_projections(&self, x: &Tensor, hidden: usize, fused: bool) -> Result<Tensor> {
        let (b, t, input) = x.dims3()?;
        let y = x.reshape((b * t, input))?.matmul(&self.w_ih_t)?;
        let y = if fused { bias_act(&y, &self.b_ih, FusedAct::Identity)? } else { y.broadcast_add(&self.b_ih)? };
        y.reshape((b, t, 3 * hidden))
    }

    /// Runs over `x` (B, T, in) with the fused recurrence; returns the outputs (B, T, H).
    fn run(&self, x: &Tensor, hidden: usize, reverse: bool) -> Result<Tensor> {
        gru_recurrence(&self.input_projections(x, hidden, true)?, &self.w_hh, &self.b_hh, reverse)
    }

    /// The reference formulation from basic candle ops, step by step: (B, T, in) → (B, T, H).
    fn run_unfused(&self, x: &Tensor, hidden: usize, reverse: bool) -> Result<Tensor> {
        let (b, t, _) = x.dims3()?;
        let gi = self.input_projections(x, hidden, false)?;
        let w_hh_t = self.w_hh.t()?;
        let mut h = Tensor::zeros((b, hidden), x.dtype(), x.device())?;
        let mut outs: Vec<Option<Tensor>> = vec![None; t];
        for step in 0..t {
            let idx = if reverse { t - 1 - step } else { step };
            let gi_t = gi.narrow(1, idx, 1)?.squeeze(1)?;
            let gh = h.matmul(&w_hh_t)?.broadcast_add(&self.b_hh)?;
            let r = candle_nn::ops::sigmoid(&(gi_t.narrow(1, 0, hidden)? + gh.narrow(1, 0, hidden)?)?)?;
            let z = candle_nn::ops::sigmoid(
                &(gi_t.narrow(1, hidden, hidden)? + gh.narrow(1, hidden, hidden)?)?,
            )?;
            let n = (gi_t.narrow(1, 2 * hidden, hidden)? + (r * gh.narrow(1, 2 * hidden, hidden)?)?)?
                .tanh()?;
            // h' = (1 − z)·n + z·h = n + z·(h − n)
            h = (&n + (z * (h - &n)?)?)?;
            outs[idx] = Some(h.clone());
        }
        let outs: Vec<Tensor> = outs.into_iter().flatten().collect();
        if outs.len() != t {
            candle_core::bail!("the GRU visited {} of {t} timesteps. This is a bug.", outs.len())
        }
        Tensor::stack(&outs, 1)
    }
}

/// Output of a [`BiGru`] run.
#[derive(Debug, Clone)]
pub struct BiGruOutput {
    /// Last layer's outputs, `[forward | backward]` per timestep: (B, T, 2H).
    pub output: Tensor,
    /// Final hidden states in PyTorch order (layer0 fwd, layer0 bwd, layer1 fwd, ...):
    /// (2·layers, B, H). The forward state is taken after t = T−1, the backward after t = 0.
    pub h_n: Tensor,
}

impl BiGruOutput {
    /// Summary vector of the sequence: the last layer's final forward and backward states
    /// concatenated, (B, 2H). Unlike the output at the last timestep, both halves have seen the
    /// whole sequence.
    pub fn summary(&self) -> Result<Tensor> {
        let n = self.h_n.dim(0)?;
        let fwd = self.h_n.get(n - 2)?;
        let bwd = self.h_n.get(n - 1)?;
        Tensor::cat(&[fwd, bwd], D::Minus1)
    }
}

/// Stacked bidirectional GRU (batch-first).
#[derive(Debug, Clone)]
pub struct BiGru {
    layers: Vec<(Direction, Direction)>,
    hidden: usize,
}

impl BiGru {
    /// Builds the GRU; parameters are created under `vb` with PyTorch's names.
    pub fn new(cfg: &BiGruConfig, vb: VarBuilder) -> Result<Self> {
        if cfg.layers == 0 || cfg.hidden_size == 0 || cfg.input_size == 0 {
            candle_core::bail!("BiGru needs positive sizes, got {cfg:?}")
        }
        let mut layers = Vec::with_capacity(cfg.layers);
        for k in 0..cfg.layers {
            let input = if k == 0 { cfg.input_size } else { 2 * cfg.hidden_size };
            let fwd = Direction::new(input, cfg.hidden_size, k, "", &vb)?;
            let bwd = Direction::new(input, cfg.hidden_size, k, "_reverse", &vb)?;
            layers.push((fwd, bwd));
        }
        Ok(Self { layers, hidden: cfg.hidden_size })
    }

    /// Runs the whole stack.
    ///
    /// # Shapes
    /// `x`: (B, T, input_size) → output (B, T, 2H), h_n (2·layers, B, H).
    pub fn forward(&self, x: &Tensor) -> Result<BiGruOutput> {
        self.forward_with(x, supported(x))
    }

    /// [`BiGru::forward`] with the fused recurrence (`fused`) or the reference formulation.
    fn forward_with(&self, x: &Tensor, fused: bool) -> Result<BiGruOutput> {
        let mut input = x.clone();
        let mut finals = Vec::with_capacity(2 * self.layers.len());
        for (fwd, bwd) in &self.layers {
            let (f, b) = if fused {
                (fwd.run(&input, self.hidden, false)?, bwd.run(&input, self.hidden, true)?)
            } else {
                (fwd.run_unfused(&input, self.hidden, false)?, bwd.run_unfused(&input, self.hidden, true)?)
            };
            let t = f.dim(1)?;
            finals.push(f.narrow(1, t - 1, 1)?.squeeze(1)?);
            finals.push(b.narrow(1, 0, 1)?.squeeze(1)?);
            input = Tensor::cat(&[&f, &b], 2)?;
        }
        Ok(BiGruOutput { output: input, h_n: Tensor::stack(&finals, 0)? })
    }
}

#[cfg(test)]
mod tests;
