//! The planner's hot path on the CPU, fused: the latent denoiser's sampling loop and the twin Q
//! ranking of a re-plan, computed on plain `f32` buffers with the same weights as the candle
//! networks ([`crate::models::Denoiser`], [`crate::models::TwinQ`]).
//!
//! Why: a re-plan evaluates the denoiser on n × 10 rows of narrow layers (widths 128 … 8), where
//! candle's one-op-per-tensor execution spends most of its time in element-wise passes and
//! allocations, not in the GEMMs. Here:
//! - every GEMM (the `gemm` crate, the kernel candle's CPU backend calls) is followed by one
//!   epilogue pass per row: bias or per-group term, LayerNorm, FiLM, activation, residual;
//! - state-only terms are computed once per plan and time-only terms once per step;
//! - rows are split across the rayon pool, one task running the whole network and the sampler
//!   update for its rows, so one re-plan uses every compute thread.
//!
//! The candle networks stay the reference: `tests/fused.rs` checks both paths agree (forward; the
//! fused path has no backward and is never used for training), and `tests/decisions.rs` checks
//! the shipped bundles still decide as before.

mod dense;
mod denoiser;
mod mlp;
mod q;
mod q_grad;
mod rows;
mod sampler;

use candle_core::{DType, Device};
use rayon::prelude::*;

use crate::error::{Error, Result};
use crate::models::{Denoiser, TwinQ};

/// The fused copies of a bundle's latent denoiser and twin Q.
#[derive(Debug, Clone)]
pub struct FusedNetworks {
    denoiser: denoiser::FusedDenoiser,
    q: q::FusedTwinQ,
}

impl FusedNetworks {
    /// Copies the weights, or `None` when the networks do not live on the CPU in f32 (the fused
    /// path is CPU-only; elsewhere the candle networks run).
    pub fn new(den: &Denoiser, q: &TwinQ, device: &Device, dtype: DType) -> Result<Option<Self>> {
        if !device.is_cpu() || dtype != DType::F32 {
            return Ok(None);
        }
        Ok(Some(Self { denoiser: denoiser::FusedDenoiser::new(den)?, q: q::FusedTwinQ::new(q)? }))
    }

    /// The (in, out) shape of every GEMM one latent row goes through in a re-plan of
    /// `evaluations` denoiser calls followed by the Q ranking: the floor a re-plan's per-latent
    /// work can approach (benches time these as plain GEMMs).
    pub fn per_latent_gemms(&self, evaluations: usize) -> Vec<(usize, usize)> {
        let mut v = Vec::new();
        for _ in 0..evaluations {
            v.extend(self.denoiser.per_latent_gemms());
        }
        v.extend(self.q.per_latent_gemms());
        v
    }

    /// min(Q1, Q2) of `n` latents per state.
    ///
    /// # Shapes
    /// `states`: (k, obs), `latents`: (k·n, latent), both row-major → (k·n,).
    pub fn min_q(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>> {
        self.per_latent_rows("min_q", states, latents, n, |zc, rows, group, cond| self.q.min_q(zc, rows, group, cond))
    }

    /// ∇_z min(Q1, Q2)(s, z) of `n` latents per state (the candle twins' autograd gives the same,
    /// `tests/fused.rs`), for Q-ascent.
    ///
    /// # Shapes
    /// `states`: (k, obs), `latents`: (k·n, latent), both row-major → (k·n·latent,).
    pub fn min_q_grad(&self, states: &[f32], latents: &[f32], n: usize) -> Result<Vec<f32>> {
        self.per_latent_rows("min_q_grad", states, latents, n, |zc, rows, group, cond| self.q.min_q_grad(zc, rows, group, cond))
    }

    /// Checks the shapes, conditions Q on the k states once, and runs `f` over chunks of latent
    /// rows on the rayon pool (row `r` of a chunk belongs to state `group(r)`), concatenated.
    fn per_latent_rows(
        &self,
        what: &str,
        states: &[f32],
        latents: &[f32],
        n: usize,
        f: impl Fn(&[f32], usize, &dyn Fn(usize) -> usize, &q::QCondition) -> Vec<f32> + Sync,
    ) -> Result<Vec<f32>> {
        let (obs, latent) = (self.denoiser.obs_dim(), self.denoiser.latent_dim());
        let k = states.len() / obs.max(1);
        if states.len() != k * obs || latents.len() != k * n * latent || n == 0 {
            return Err(Error::Config(format!(
                "{what}: {} state values and {} latent values are not {k} × {obs} and {k} × {n} × {latent}",
                states.len(),
                latents.len()
            )));
        }
        let cond = self.q.condition(states, k);
        let chunk = sampler::chunk_rows(k * n);
        let parts: Vec<Vec<f32>> = latents
            .par_chunks(chunk * latent)
            .enumerate()
            .map(|(c, zc)| {
                let first = c * chunk;
                f(zc, zc.len() / latent, &|r| (first + r) / n, &cond)
            })
            .collect();
        Ok(parts.concat())
    }
}
