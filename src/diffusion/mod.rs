//! Diffusion over skill latents: the linear β schedule, SNR / Min-SNR-γ weights, forward noising
//! q(z_j | z_0), and the DDPM (ancestral, with "extra" noise-free steps) and DDIM samplers.
//!
//! All networks here predict z_0 (the paper's x0-parameterisation). Steps are 1-based,
//! j ∈ {1, …, T}, and ᾱ_0 ≡ 1.

pub mod noise;
pub mod sampler;
pub mod schedule;

pub use noise::{NoiseSource, NoiseState, SeededNoise};
pub use sampler::{SamplerConfig, Variance, sample_latents};
pub use schedule::{Schedule, ScheduleConfig};

use candle_core::{Result, Tensor};

/// A network that predicts z_0 from noised latents, evaluated for groups of latents that share
/// a conditioning state and a diffusion step (the shape of every sampler call).
pub trait Denoise {
    /// Width of the latent.
    fn latent_dim(&self) -> usize;

    /// Predicts z_0 for `k` groups of `n` latents; group `i` (rows `i·n .. (i+1)·n` of `z`) is
    /// conditioned on `states[i]`, and every row is at diffusion step `step`.
    ///
    /// `keep` selects per group whether the state condition is used (1.0) or replaced by the
    /// learned unconditional path (0.0); `None` means every group is conditioned. Denoisers
    /// without an unconditional path return an error when given a `keep`.
    ///
    /// # Shapes
    /// `z`: (k·n, latent), `states`: (k, obs), `keep`: (k, 1) → (k·n, latent).
    fn predict_z0_grouped(
        &self,
        z: &Tensor,
        step: usize,
        states: &Tensor,
        keep: Option<&Tensor>,
    ) -> Result<Tensor>;
}
