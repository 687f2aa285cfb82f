//! The variance schedule and the quantities derived from it, in f64.

use candle_core::{Result, Tensor};
use serde::{Deserialize, Serialize};

/// Configuration of a linear β schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ScheduleConfig {
    /// Number of diffusion steps T (the paper: 500; LDCQ's code: 100).
    pub steps: usize,
    /// β_1.
    pub beta_start: f64,
    /// β_T.
    pub beta_end: f64,
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self { steps: 500, beta_start: 1e-4, beta_end: 0.02 }
    }
}

/// A linear schedule `β_j = β_1 + (β_T − β_1)·(j − 1)/(T − 1)`, with `α_j = 1 − β_j` and
/// `ᾱ_j = Π_{i≤j} α_i`. Indices are 1-based; `alpha_bar(0) = 1`.
#[derive(Debug, Clone)]
pub struct Schedule {
    cfg: ScheduleConfig,
    betas: Vec<f64>,
    alpha_bars: Vec<f64>,
}

impl Schedule {
    /// Builds the schedule; `steps ≥ 2` and `0 < β_1 ≤ β_T < 1`.
    pub fn new(cfg: &ScheduleConfig) -> crate::Result<Self> {
        let t = cfg.steps;
        if t < 2 || !(cfg.beta_start > 0.0 && cfg.beta_start <= cfg.beta_end && cfg.beta_end < 1.0) {
            return Err(crate::Error::Config(format!("invalid diffusion schedule {cfg:?}")));
        }
        let betas: Vec<f64> = (1..=t)
            .map(|j| cfg.beta_start + (cfg.beta_end - cfg.beta_start) * (j - 1) as f64 / (t - 1) as f64)
            .collect();
        let mut alpha_bars = Vec::with_capacity(t);
        let mut acc = 1.0;
        for b in &betas {
            acc *= 1.0 - b;
            alpha_bars.push(acc);
        }
        Ok(Self { cfg: cfg.clone(), betas, alpha_bars })
    }

    /// The configuration.
    pub fn config(&self) -> &ScheduleConfig {
        &self.cfg
    }

    /// T.
    pub fn steps(&self) -> usize {
        self.cfg.steps
    }

    /// β_j, j ∈ 1..=T.
    pub fn beta(&self, j: usize) -> f64 {
        self.betas[j - 1]
    }

    /// α_j = 1 − β_j.
    pub fn alpha(&self, j: usize) -> f64 {
        1.0 - self.beta(j)
    }

    /// ᾱ_j, with ᾱ_0 = 1.
    pub fn alpha_bar(&self, j: usize) -> f64 {
        if j == 0 { 1.0 } else { self.alpha_bars[j - 1] }
    }

    /// Signal-to-noise ratio ᾱ_j / (1 − ᾱ_j).
    pub fn snr(&self, j: usize) -> f64 {
        let ab = self.alpha_bar(j);
        ab / (1.0 - ab)
    }

    /// Min-SNR-γ loss weight for z_0 prediction: min(SNR(j), γ).
    pub fn min_snr_weight(&self, j: usize, gamma: f64) -> f64 {
        self.snr(j).min(gamma)
    }

    /// DDPM reverse-step coefficients for z_0 prediction at step j:
    /// `mean = c0·ẑ_0 + ct·z_j` (the posterior mean of q(z_{j−1} | z_j, z_0)),
    /// returned with the two variance choices (β_j, β̃_j).
    pub fn ddpm_coefficients(&self, j: usize) -> DdpmCoefficients {
        let ab = self.alpha_bar(j);
        let ab_prev = self.alpha_bar(j - 1);
        let beta = self.beta(j);
        DdpmCoefficients {
            c0: ab_prev.sqrt() * beta / (1.0 - ab),
            ct: self.alpha(j).sqrt() * (1.0 - ab_prev) / (1.0 - ab),
            var_beta: beta,
            var_beta_tilde: beta * (1.0 - ab_prev) / (1.0 - ab),
        }
    }

    /// DDIM update from step `t` to `t_prev < t` (t_prev = 0 is the clean latent) with
    /// stochasticity η, written as `z_prev = a·ẑ_0 + b·z_t + σ·ε`.
    pub fn ddim_coefficients(&self, t: usize, t_prev: usize, eta: f64) -> DdimCoefficients {
        let ab = self.alpha_bar(t);
        let ab_prev = self.alpha_bar(t_prev);
        let sigma = eta * ((1.0 - ab_prev) / (1.0 - ab)).sqrt() * (1.0 - ab / ab_prev).sqrt();
        let d = (1.0 - ab_prev - sigma * sigma).max(0.0).sqrt();
        let inv = 1.0 / (1.0 - ab).sqrt();
        DdimCoefficients { a: ab_prev.sqrt() - d * ab.sqrt() * inv, b: d * inv, sigma }
    }

    /// Forward noising z_j = √ᾱ_j·z_0 + √(1 − ᾱ_j)·ε, one step per row.
    ///
    /// # Shapes
    /// `z0`, `eps`: (B, latent), `steps`: one j per row → (B, latent).
    pub fn add_noise(&self, z0: &Tensor, eps: &Tensor, steps: &[usize]) -> Result<Tensor> {
        let (signal, noise): (Vec<f32>, Vec<f32>) = steps
            .iter()
            .map(|&j| (self.alpha_bar(j).sqrt() as f32, (1.0 - self.alpha_bar(j)).sqrt() as f32))
            .unzip();
        let b = steps.len();
        let signal = Tensor::from_vec(signal, (b, 1), z0.device())?;
        let noise = Tensor::from_vec(noise, (b, 1), z0.device())?;
        z0.broadcast_mul(&signal)? + eps.broadcast_mul(&noise)?
    }

    /// The DDIM timestep sequence with `s` steps, descending: τ_k = ⌊k·T/s⌋ (k = s..1, each ≥ 1),
    /// deduplicated.
    pub fn ddim_timesteps(&self, s: usize) -> Vec<usize> {
        let t = self.steps();
        let s = s.clamp(1, t);
        let mut v: Vec<usize> = (1..=s).rev().map(|k| ((k * t) / s).max(1)).collect();
        v.dedup();
        v
    }
}

/// See [`Schedule::ddpm_coefficients`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DdpmCoefficients {
    /// Weight of ẑ_0 in the posterior mean.
    pub c0: f64,
    /// Weight of z_j in the posterior mean.
    pub ct: f64,
    /// Variance β_j (DDPM's "fixed large", used by LDCQ).
    pub var_beta: f64,
    /// Variance β̃_j (the true posterior variance, "fixed small").
    pub var_beta_tilde: f64,
}

/// See [`Schedule::ddim_coefficients`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DdimCoefficients {
    /// Weight of ẑ_0.
    pub a: f64,
    /// Weight of z_t.
    pub b: f64,
    /// Standard deviation of the fresh noise.
    pub sigma: f64,
}
