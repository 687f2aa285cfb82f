//! The network calls the planner makes, as a trait so tests can substitute hand-built doubles.

use candle_core::{Module, Tensor};

use crate::bundle::Bundle;
use crate::diffusion::{SamplerConfig, SeededNoise, sample_latents};
use crate::error::Result;

/// What the planner needs from the trained networks. Every input and output is in the
/// networks' (normalised) units.
pub trait PolicyNetworks: Send + Sync {
    /// Observation width.
    fn obs_dim(&self) -> usize;
    /// Action width.
    fn act_dim(&self) -> usize;
    /// Latent width.
    fn latent_dim(&self) -> usize;
    /// Skill horizon H.
    fn horizon(&self) -> usize;

    /// Samples `n` latents per state from μψ(z | s), one noise stream per state.
    ///
    /// # Shapes
    /// `states`: (k, obs) → (k, n, latent).
    fn sample_latents(
        &self,
        states: &Tensor,
        n: usize,
        sampler: &SamplerConfig,
        guidance: f64,
        noise: &mut [SeededNoise],
    ) -> Result<Tensor>;

    /// min(Q1, Q2) of every latent. (k, obs), (k, n, latent) → (k, n).
    fn min_q(&self, states: &Tensor, latents: &Tensor) -> Result<Tensor>;

    /// ∇_z min(Q1, Q2)(s, z) of every latent. (k, obs), (k, n, latent) → (k, n, latent).
    /// Networks without gradients (test doubles) refuse it, and the Q-ascent option with them.
    fn min_q_grad(&self, _states: &Tensor, _latents: &Tensor) -> Result<Tensor> {
        Err(crate::Error::Planning("these networks have no Q gradient (q_ascent needs one)".into()))
    }

    /// V(s). (B, obs) → (B,).
    fn value(&self, states: &Tensor) -> Result<Tensor>;

    /// Mean of the state decoder f(s_{t+H} | s_t, z). (B, obs), (B, latent) → (B, obs).
    fn predict_future(&self, states: &Tensor, z: &Tensor) -> Result<Tensor>;

    /// Mean of the policy decoder π(a | s, z). (B, obs), (B, latent) → (B, act).
    fn policy_mean(&self, states: &Tensor, z: &Tensor) -> Result<Tensor>;
}

impl PolicyNetworks for Bundle {
    fn obs_dim(&self) -> usize {
        self.manifest.obs_dim
    }
    fn act_dim(&self) -> usize {
        self.manifest.act_dim
    }
    fn latent_dim(&self) -> usize {
        self.manifest.latent_dim
    }
    fn horizon(&self) -> usize {
        self.manifest.horizon
    }

    fn sample_latents(
        &self,
        states: &Tensor,
        n: usize,
        sampler: &SamplerConfig,
        guidance: f64,
        noise: &mut [SeededNoise],
    ) -> Result<Tensor> {
        match &self.fused {
            Some(f) => {
                let k = states.dim(0)?;
                let flat = states.flatten_all()?.to_vec1::<f32>()?;
                let z = f.sample(&self.schedule, sampler, &flat, n, guidance, noise)?;
                Ok(Tensor::from_vec(z, (k, n, self.manifest.latent_dim), &self.device)?)
            }
            None => sample_latents(&self.denoiser, &self.schedule, sampler, states, n, guidance, noise),
        }
    }

    fn min_q(&self, states: &Tensor, latents: &Tensor) -> Result<Tensor> {
        match &self.fused {
            Some(f) => {
                let (k, n, _) = latents.dims3()?;
                let q = f.min_q(&states.flatten_all()?.to_vec1::<f32>()?, &latents.flatten_all()?.to_vec1::<f32>()?, n)?;
                Ok(Tensor::from_vec(q, (k, n), &self.device)?)
            }
            None => Ok(self.q.min_q_grouped(states, latents)?),
        }
    }

    fn min_q_grad(&self, states: &Tensor, latents: &Tensor) -> Result<Tensor> {
        match &self.fused {
            Some(f) => {
                let (k, n, latent) = latents.dims3()?;
                let g = f.min_q_grad(&states.flatten_all()?.to_vec1::<f32>()?, &latents.flatten_all()?.to_vec1::<f32>()?, n)?;
                Ok(Tensor::from_vec(g, (k, n, latent), &self.device)?)
            }
            None => min_q_grad(&self.q, states, latents),
        }
    }

    fn value(&self, states: &Tensor) -> Result<Tensor> {
        Ok(self.value.forward(states)?)
    }

    fn predict_future(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        Ok(self.skill.predict_future(states, z)?.mean)
    }

    fn policy_mean(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        Ok(self.skill.policy(states, z)?.mean)
    }
}

/// ∇_z Σ min(Q1, Q2)(s, z) through the candle twins (each latent's gradient is its own Q's).
/// (k, obs), (k, n, latent) → (k, n, latent).
pub(crate) fn min_q_grad(q: &crate::models::TwinQ, states: &Tensor, latents: &Tensor) -> Result<Tensor> {
    let z = candle_core::Var::from_tensor(&latents.detach())?;
    let grads = q.min_q_grouped(states, z.as_tensor())?.sum_all()?.backward()?;
    Ok(grads.get(z.as_tensor()).cloned().ok_or_else(|| crate::Error::Planning("Q has no gradient in z".into()))?)
}
