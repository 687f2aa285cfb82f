//! Sinusoidal embeddings of the diffusion step.

use candle_core::{Device, Result, Tensor};

/// Sinusoidal embedding of integer diffusion steps `j` (as f32), `dim` even:
/// `freq_k = exp(−ln(10000)·k/(dim/2))`, `emb = [sin(j·freq), cos(j·freq)]`.
///
/// # Shapes
/// `steps`: (B,) f32 → (B, dim).
pub fn sinusoidal_embedding(steps: &Tensor, dim: usize) -> Result<Tensor> {
    if dim % 2 != 0 || dim == 0 {
        candle_core::bail!("sinusoidal embedding dim must be even and positive, got {dim}")
    }
    let half = dim / 2;
    let freqs: Vec<f32> =
        (0..half).map(|k| (-(10000f64.ln()) * k as f64 / half as f64).exp() as f32).collect();
    let freqs = Tensor::from_vec(freqs, (1, half), steps.device())?;
    let args = steps.unsqueeze(1)?.broadcast_mul(&freqs)?;
    Tensor::cat(&[args.sin()?, args.cos()?], 1)
}

/// Builds a (B,) f32 tensor of diffusion steps, all equal to `j`.
pub fn steps_tensor(j: usize, batch: usize, device: &Device) -> Result<Tensor> {
    Tensor::full(j as f32, batch, device)
}
