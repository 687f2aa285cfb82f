//! Samplers that draw n latents per conditioning state in one batched network call per step.

use candle_core::{DType, Result, Tensor};
use serde::{Deserialize, Serialize};

use super::{Denoise, NoiseSource, Schedule};

/// Variance of the DDPM ancestral step.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Variance {
    /// σ² = β_j (what LDCQ's `sample_extra` uses).
    #[default]
    Beta,
    /// σ² = β̃_j = β_j (1 − ᾱ_{j−1}) / (1 − ᾱ_j).
    BetaTilde,
}

/// Which sampler to run and how.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SamplerConfig {
    /// Ancestral DDPM over all T steps, then `extra_steps` noise-free passes at j = 1 (the paper's
    /// "extra steps": T + extra network evaluations).
    Ddpm {
        /// Extra noise-free denoising passes at j = 1.
        #[serde(default)]
        extra_steps: usize,
        /// Step variance.
        #[serde(default)]
        variance: Variance,
    },
    /// DDIM over `steps` evenly spaced timesteps (see [`Schedule::ddim_timesteps`]).
    Ddim {
        /// Number of DDIM steps (1..=T).
        steps: usize,
        /// Stochasticity η (0 = deterministic).
        #[serde(default)]
        eta: f64,
        /// Extra noise-free passes at j = 1 after the last step.
        #[serde(default)]
        extra_steps: usize,
    },
}

impl Default for SamplerConfig {
    fn default() -> Self {
        Self::Ddim { steps: 10, eta: 0.0, extra_steps: 0 }
    }
}

impl SamplerConfig {
    /// The paper's sampler: full DDPM with 5 extra steps.
    pub fn paper() -> Self {
        Self::Ddpm { extra_steps: 5, variance: Variance::Beta }
    }

    /// Number of denoiser evaluations per sample (per guidance branch) under `schedule`.
    pub fn network_evaluations(&self, schedule: &Schedule) -> usize {
        match self {
            Self::Ddpm { extra_steps, .. } => schedule.steps() + extra_steps,
            Self::Ddim { steps, extra_steps, .. } => schedule.ddim_timesteps(*steps).len() + extra_steps,
        }
    }

    /// Checks the settings against a schedule.
    pub fn validate(&self, schedule: &Schedule) -> crate::Result<()> {
        if let Self::Ddim { steps, eta, .. } = self {
            if *steps == 0 || *steps > schedule.steps() {
                return Err(crate::Error::invalid(
                    "sampler_steps",
                    format!("DDIM steps must be in 1..={}, got {steps}", schedule.steps()),
                ));
            }
            if !eta.is_finite() || *eta < 0.0 || *eta > 1.0 {
                return Err(crate::Error::invalid("eta", format!("must be in [0, 1], got {eta}")));
            }
        }
        Ok(())
    }
}

/// Draws `n` latents for each of the `k` states.
///
/// `guidance` is the classifier-free guidance weight w: ẑ_0 = (1 + w)·ẑ_0(s) − w·ẑ_0(∅); with
/// w = 0 only the conditioned branch is evaluated. `noise` holds one stream per state: the latents
/// of state i depend only on `noise[i]`, whatever else is in the batch.
///
/// # Shapes
/// `states`: (k, obs) → (k, n, latent).
pub fn sample_latents<D: Denoise, N: NoiseSource>(
    denoiser: &D,
    schedule: &Schedule,
    sampler: &SamplerConfig,
    states: &Tensor,
    n: usize,
    guidance: f64,
    noise: &mut [N],
) -> crate::Result<Tensor> {
    sampler.validate(schedule)?;
    let (k, _obs) = states.dims2()?;
    if noise.len() != k {
        return Err(crate::Error::Config(format!("{k} states but {} noise streams", noise.len())));
    }
    if n == 0 || k == 0 {
        return Err(crate::Error::invalid("num_samples", "must be positive"));
    }
    let latent = denoiser.latent_dim();
    let device = states.device();
    let rows = k * n;
    let ctx = Ctx::new(denoiser, states, rows, guidance)?;

    let draw = |noise: &mut [N]| -> Result<Tensor> {
        let mut buf = vec![0f32; rows * latent];
        for (i, stream) in noise.iter_mut().enumerate() {
            stream.fill_standard_normal(&mut buf[i * n * latent..(i + 1) * n * latent]);
        }
        Tensor::from_vec(buf, (rows, latent), device)
    };

    let mut z = draw(noise)?;
    match sampler {
        SamplerConfig::Ddpm { extra_steps, variance } => {
            for j in (1..=schedule.steps()).rev() {
                let x0 = ctx.predict(&z, j)?;
                let c = schedule.ddpm_coefficients(j);
                let mut next = (x0.affine(c.c0, 0.0)? + z.affine(c.ct, 0.0)?)?;
                if j > 1 {
                    let var = match variance {
                        Variance::Beta => c.var_beta,
                        Variance::BetaTilde => c.var_beta_tilde,
                    };
                    next = (next + draw(noise)?.affine(var.sqrt(), 0.0)?)?;
                }
                z = next;
            }
            for _ in 0..*extra_steps {
                z = ctx.predict(&z, 1)?;
            }
        }
        SamplerConfig::Ddim { steps, eta, extra_steps } => {
            let ts = schedule.ddim_timesteps(*steps);
            for (idx, &t) in ts.iter().enumerate() {
                let t_prev = ts.get(idx + 1).copied().unwrap_or(0);
                let x0 = ctx.predict(&z, t)?;
                let c = schedule.ddim_coefficients(t, t_prev, *eta);
                let mut next = (x0.affine(c.a, 0.0)? + z.affine(c.b, 0.0)?)?;
                if c.sigma > 0.0 {
                    next = (next + draw(noise)?.affine(c.sigma, 0.0)?)?;
                }
                z = next;
            }
            for _ in 0..*extra_steps {
                z = ctx.predict(&z, 1)?;
            }
        }
    }
    Ok(z.reshape((k, n, latent))?)
}

/// Evaluates the denoiser for a whole batch, with or without guidance.
struct Ctx<'a, D: Denoise> {
    denoiser: &'a D,
    states: Tensor,
    keep: Option<Tensor>,
    guidance: f64,
    rows: usize,
}

impl<'a, D: Denoise> Ctx<'a, D> {
    fn new(denoiser: &'a D, states: &Tensor, rows: usize, guidance: f64) -> Result<Self> {
        if guidance == 0.0 {
            return Ok(Self { denoiser, states: states.clone(), keep: None, guidance, rows });
        }
        let k = states.dim(0)?;
        let device = states.device();
        let keep = Tensor::cat(
            &[Tensor::ones((k, 1), DType::F32, device)?, Tensor::zeros((k, 1), DType::F32, device)?],
            0,
        )?;
        let states = Tensor::cat(&[states, states], 0)?;
        Ok(Self { denoiser, states, keep: Some(keep), guidance, rows })
    }

    fn predict(&self, z: &Tensor, j: usize) -> Result<Tensor> {
        match &self.keep {
            None => self.denoiser.predict_z0_grouped(z, j, &self.states, None),
            Some(keep) => {
                let zz = Tensor::cat(&[z, z], 0)?;
                let out = self.denoiser.predict_z0_grouped(&zz, j, &self.states, Some(keep))?;
                let cond = out.narrow(0, 0, self.rows)?;
                let uncond = out.narrow(0, self.rows, self.rows)?;
                cond.affine(1.0 + self.guidance, 0.0)? - uncond.affine(self.guidance, 0.0)?
            }
        }
    }
}
