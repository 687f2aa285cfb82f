//! The samplers of [`crate::diffusion::sample_latents`] on the fused CPU path: the same DDPM and
//! DDIM updates and the same noise draws (one stream per state, in the same order), with each
//! step's rows split across the rayon pool. Each task runs the whole denoiser and the update for
//! its rows, so a step has one fork/join and no intermediate tensors.

use rayon::prelude::*;

use super::FusedNetworks;
use super::denoiser::{Condition, StepTerms};
use crate::diffusion::{NoiseSource, SamplerConfig, Schedule, Variance};
use crate::error::{Error, Result};

/// Rows per task: as many tasks as threads, at most this many rows each (so that one task's
/// activations stay in a core's L2).
const MAX_CHUNK_ROWS: usize = 256;

/// Rows per task for `rows` rows on the current rayon pool.
pub(crate) fn chunk_rows(rows: usize) -> usize {
    rows.div_ceil(rayon::current_num_threads().max(1)).clamp(1, MAX_CHUNK_ROWS)
}

/// One update `z ← c_x0·ẑ_0 + c_z·z (+ c_eps·ε)`.
#[derive(Debug, Clone, Copy)]
struct Update {
    c_x0: f32,
    c_z: f32,
    c_eps: f32,
}

impl FusedNetworks {
    /// Draws `n` latents for each of the `k` states, as [`crate::diffusion::sample_latents`]
    /// does (same arguments, same noise draws, same updates).
    ///
    /// # Shapes
    /// `states`: (k, obs) row-major → (k·n, latent) row-major.
    pub fn sample<N: NoiseSource>(
        &self,
        schedule: &Schedule,
        sampler: &SamplerConfig,
        states: &[f32],
        n: usize,
        guidance: f64,
        noise: &mut [N],
    ) -> Result<Vec<f32>> {
        sampler.validate(schedule)?;
        let den = &self.denoiser;
        let (latent, obs) = (den.latent_dim(), den.obs_dim());
        let k = states.len() / obs.max(1);
        if states.len() != k * obs {
            return Err(Error::Config(format!("{} state values are not rows of {obs}", states.len())));
        }
        if noise.len() != k {
            return Err(Error::Config(format!("{k} states but {} noise streams", noise.len())));
        }
        if n == 0 || k == 0 {
            return Err(Error::invalid("num_samples", "must be positive"));
        }
        let rows = k * n;
        let cond = den.condition(states, k);
        let uncond = (guidance != 0.0).then(|| den.null_condition());
        let draw = |noise: &mut [N], buf: &mut [f32]| {
            for (i, stream) in noise.iter_mut().enumerate() {
                stream.fill_standard_normal(&mut buf[i * n * latent..(i + 1) * n * latent]);
            }
        };
        let mut z = vec![0f32; rows * latent];
        draw(noise, &mut z);
        let mut eps = Vec::new();
        let mut step = |z: &mut [f32], j: usize, u: Update, noise: &mut [N]| {
            if u.c_eps != 0.0 {
                eps.resize(rows * latent, 0.0);
                draw(noise, &mut eps);
            }
            let guide = uncond.as_ref().map(|c| (c, guidance as f32));
            self.denoise_step(z, n, &cond, guide, &den.step_terms(j), u, (u.c_eps != 0.0).then_some(&eps[..]));
        };
        let denoise = Update { c_x0: 1.0, c_z: 0.0, c_eps: 0.0 };
        match sampler {
            SamplerConfig::Ddpm { extra_steps, variance } => {
                for j in (1..=schedule.steps()).rev() {
                    let c = schedule.ddpm_coefficients(j);
                    let var = match variance {
                        Variance::Beta => c.var_beta,
                        Variance::BetaTilde => c.var_beta_tilde,
                    };
                    let c_eps = if j > 1 { var.sqrt() as f32 } else { 0.0 };
                    step(&mut z, j, Update { c_x0: c.c0 as f32, c_z: c.ct as f32, c_eps }, noise);
                }
                for _ in 0..*extra_steps {
                    step(&mut z, 1, denoise, noise);
                }
            }
            SamplerConfig::Ddim { steps, eta, extra_steps } => {
                let ts = schedule.ddim_timesteps(*steps);
                for (idx, &t) in ts.iter().enumerate() {
                    let t_prev = ts.get(idx + 1).copied().unwrap_or(0);
                    let c = schedule.ddim_coefficients(t, t_prev, *eta);
                    step(&mut z, t, Update { c_x0: c.a as f32, c_z: c.b as f32, c_eps: c.sigma as f32 }, noise);
                }
                for _ in 0..*extra_steps {
                    step(&mut z, 1, denoise, noise);
                }
            }
        }
        Ok(z)
    }

    /// One sampler step over every row, in parallel row chunks: ẑ_0 (guided when `guide` is
    /// given: (1 + w)·ẑ_0(s) − w·ẑ_0(∅)), then the update in place.
    #[allow(clippy::too_many_arguments)]
    fn denoise_step(
        &self,
        z: &mut [f32],
        n: usize,
        cond: &Condition,
        guide: Option<(&Condition, f32)>,
        terms: &StepTerms,
        u: Update,
        eps: Option<&[f32]>,
    ) {
        let den = &self.denoiser;
        let latent = den.latent_dim();
        let chunk = chunk_rows(z.len() / latent);
        z.par_chunks_mut(chunk * latent).enumerate().for_each(|(c, zc)| {
            let rows = zc.len() / latent;
            let first = c * chunk;
            let group = |r: usize| (first + r) / n;
            let mut x0 = den.predict(zc, rows, &group, cond, terms);
            if let Some((null, w)) = guide {
                let u0 = den.predict(zc, rows, &|_| 0, null, terms);
                for (x, &v) in x0.iter_mut().zip(&u0) {
                    *x = *x * (1.0 + w) - v * w;
                }
            }
            for (i, (zv, &x)) in zc.iter_mut().zip(&x0).enumerate() {
                let mut next = x * u.c_x0 + *zv * u.c_z;
                if let Some(e) = eps {
                    next += e[first * latent + i] * u.c_eps;
                }
                *zv = next;
            }
        });
    }
}
