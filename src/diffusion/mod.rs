//! Diffusion over skill latents: the linear β schedule, SNR / Min-SNR-γ weights, forward noising
//! q(z_j | z_0), and the DDPM (ancestral, with "extra" noise-free steps) and DDIM samplers.
//!
//! All networks here predict z_0 (the paper's x0-parameterisation). Steps are 1-based,
//! j ∈ {1, …, T}, and ᾱ_0 ≡ 1.

pub mod noise;
pub mod sampler;
pub mod schedule;

pub use noise::{NoiseSource, SeededNoise};
pub use sampler::{SamplerConfig, Variance, sample_latents};
pub use schedule::{Schedule, ScheduleConfig};

use candle_core::{Result, Tensor};

/// A network that predicts z_0 from a noised latent.
pub trait Denoise {
    /// Width of the latent.
    fn latent_dim(&self) -> usize;

    /// Predicts z_0.
    ///
    /// `keep` selects per row whether the state condition is used (1.0) or replaced by the
    /// learned unconditional path (0.0); `None` means every row is conditioned. Denoisers without
    /// an unconditional path must return an error when a row is dropped.
    ///
    /// # Shapes
    /// `z`: (B, latent), `steps`: (B,) f32 integer steps, `states`: (B, obs), `keep`: (B, 1)
    /// → (B, latent).
    fn predict_z0(
        &self,
        z: &Tensor,
        steps: &Tensor,
        states: &Tensor,
        keep: Option<&Tensor>,
    ) -> Result<Tensor>;
}
