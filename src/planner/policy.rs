//! [`Policy`]: either bundle kind behind one [`PolicyNetworks`], so one server, one planner and
//! one episode type serve DIAR and the action-level baselines alike.
//!
//! An action-level bundle is planned as a one-step skill whose "latent" is the action itself:
//! H = 1, the candidates are π's mean action plus `n − 1` draws from π(· | s), min(Q1, Q2)(s, a)
//! ranks them, and the decoder returns the chosen action. It has no dynamics model, so its
//! "predicted" ŝ_{t+1} is the current state. With H = 1 every step plans; with n = 1 (the
//! default) the action is π's mean, exactly how IQL and TD3+BC are evaluated.

use std::path::Path;

use candle_core::{Device, Module, Tensor};

use super::{EpisodeOptions, Mode, Normalizer, Planner, PolicyNetworks, RevaluationOptions};
use crate::bundle::{ActionBundle, Bundle, BundleKind, Normalization};
use crate::diffusion::{NoiseSource, SamplerConfig, Schedule, ScheduleConfig, SeededNoise};
use crate::error::{BundleError, Error, Result};

/// The networks of a loaded bundle of either kind.
#[derive(Debug, Clone)]
pub enum Policy {
    /// DIAR: skill model, latent denoiser, Q(s, z), V.
    Skills(Bundle),
    /// An action-level baseline: π(a | s), Q(s, a), V.
    Action(ActionBundle),
}

/// What a server reports about a loaded bundle of either kind.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCard {
    /// `skills` or `action`.
    pub kind: &'static str,
    /// `diar` for skill bundles; the baseline's algorithm (`iql`, `td3bc`) otherwise.
    pub algorithm: String,
    /// Model name.
    pub name: String,
    /// Model version.
    pub version: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Steps per plan (H; 1 for action-level bundles).
    pub horizon: usize,
    /// Latent width (the action width for action-level bundles).
    pub latent_dim: usize,
    /// Normalisation statistics.
    pub normalization: Normalization,
    /// Lower action bounds.
    pub action_low: Vec<f32>,
    /// Upper action bounds.
    pub action_high: Vec<f32>,
    /// Training dataset's name.
    pub dataset: String,
    /// Some network's weights are seeded-random.
    pub random_weights: bool,
}

impl Policy {
    /// Loads and verifies the bundle in `dir`, whichever its kind.
    pub fn load(dir: &Path, device: &Device) -> std::result::Result<Self, BundleError> {
        Ok(match BundleKind::of(dir)? {
            BundleKind::Skills => Self::Skills(Bundle::load(dir, device)?),
            BundleKind::Action => Self::Action(ActionBundle::load(dir, device)?),
        })
    }

    /// The bundle's card.
    pub fn card(&self) -> ModelCard {
        match self {
            Self::Skills(b) => {
                let m = &b.manifest;
                ModelCard {
                    kind: "skills",
                    algorithm: "diar".into(),
                    name: m.name.clone(),
                    version: m.version.clone(),
                    obs_dim: m.obs_dim,
                    act_dim: m.act_dim,
                    horizon: m.horizon,
                    latent_dim: m.latent_dim,
                    normalization: m.normalization.clone(),
                    action_low: m.action_low.clone(),
                    action_high: m.action_high.clone(),
                    dataset: m.dataset.name.clone(),
                    random_weights: m.has_untrained_networks(),
                }
            }
            Self::Action(b) => {
                let m = &b.manifest;
                ModelCard {
                    kind: "action",
                    algorithm: m.algorithm.clone(),
                    name: m.name.clone(),
                    version: m.version.clone(),
                    obs_dim: m.obs_dim,
                    act_dim: m.act_dim,
                    horizon: 1,
                    latent_dim: m.act_dim,
                    normalization: m.normalization.clone(),
                    action_low: m.action_low.clone(),
                    action_high: m.action_high.clone(),
                    dataset: m.dataset.name.clone(),
                    random_weights: !m.untrained_networks.is_empty(),
                }
            }
        }
    }
}

impl Planner<Policy> {
    /// A planner over a loaded bundle of either kind, with its manifest's defaults. Skill
    /// bundles plan in `diar` mode; action-level bundles in `no_revaluation` mode (each plan
    /// lasts one step, so there is nothing to revaluate).
    pub fn from_policy(policy: Policy) -> Result<Self> {
        let card = policy.card();
        let normalizer = Normalizer::new(&card.normalization, &card.action_low, &card.action_high);
        let (defaults, schedule, device) = match &policy {
            Policy::Skills(b) => {
                let defaults = EpisodeOptions::from_manifest(&b.manifest.planner);
                (defaults, b.schedule.clone(), b.device.clone())
            }
            Policy::Action(b) => {
                // A placeholder schedule: the sampler options are validated against it and
                // otherwise ignored by this kind.
                let schedule = Schedule::new(&ScheduleConfig::default())?;
                let defaults = EpisodeOptions {
                    num_samples: b.manifest.policy.num_samples,
                    sampler: SamplerConfig::default(),
                    guidance_weight: 0.0,
                    mode: Mode::NoRevaluation,
                    revaluation: RevaluationOptions::default(),
                    q_ascent: Default::default(),
                    ranker: Default::default(),
                };
                (defaults, schedule, b.device.clone())
            }
        };
        Self::new(policy, normalizer, defaults, schedule, device)
    }
}

impl PolicyNetworks for Policy {
    fn obs_dim(&self) -> usize {
        match self {
            Self::Skills(b) => b.obs_dim(),
            Self::Action(b) => b.manifest.obs_dim,
        }
    }
    fn act_dim(&self) -> usize {
        match self {
            Self::Skills(b) => b.act_dim(),
            Self::Action(b) => b.manifest.act_dim,
        }
    }
    fn latent_dim(&self) -> usize {
        match self {
            Self::Skills(b) => b.latent_dim(),
            Self::Action(b) => b.manifest.act_dim,
        }
    }
    fn horizon(&self) -> usize {
        match self {
            Self::Skills(b) => b.horizon(),
            Self::Action(_) => 1,
        }
    }

    fn sample_latents(
        &self,
        states: &Tensor,
        n: usize,
        sampler: &SamplerConfig,
        guidance: f64,
        noise: &mut [SeededNoise],
    ) -> Result<Tensor> {
        let b = match self {
            Self::Skills(b) => return b.sample_latents(states, n, sampler, guidance, noise),
            Self::Action(b) => b,
        };
        let k = states.dim(0)?;
        if noise.len() != k {
            return Err(Error::Config(format!("{k} states but {} noise streams", noise.len())));
        }
        if n == 0 {
            return Err(Error::invalid("num_samples", "must be positive"));
        }
        let act = b.manifest.act_dim;
        let mean = b.actor.forward(states)?;
        if n == 1 {
            return Ok(mean.unsqueeze(1)?);
        }
        // π's mean first, then n − 1 draws from π(· | s), each stream one state's.
        let std = b.actor.std()?.to_vec1::<f32>()?;
        let means = mean.to_vec2::<f32>()?;
        let mut out = Vec::with_capacity(k * n * act);
        let mut eps = vec![0f32; (n - 1) * act];
        for (m, stream) in means.iter().zip(noise.iter_mut()) {
            out.extend_from_slice(m);
            stream.fill_standard_normal(&mut eps);
            for row in eps.chunks(act) {
                out.extend(row.iter().zip(m).zip(&std).map(|((e, mu), s)| (mu + s * e).clamp(-1.0, 1.0)));
            }
        }
        Ok(Tensor::from_vec(out, (k, n, act), &b.device)?)
    }

    fn min_q(&self, states: &Tensor, latents: &Tensor) -> Result<Tensor> {
        match self {
            Self::Skills(b) => b.min_q(states, latents),
            Self::Action(b) => Ok(b.q.min_q_grouped(states, latents)?),
        }
    }

    fn min_q_grad(&self, states: &Tensor, latents: &Tensor) -> Result<Tensor> {
        match self {
            Self::Skills(b) => b.min_q_grad(states, latents),
            Self::Action(b) => super::networks::min_q_grad(&b.q, states, latents),
        }
    }

    fn value(&self, states: &Tensor) -> Result<Tensor> {
        match self {
            Self::Skills(b) => PolicyNetworks::value(b, states),
            Self::Action(b) => Ok(b.value.forward(states)?),
        }
    }

    fn predict_future(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        match self {
            Self::Skills(b) => b.predict_future(states, z),
            // No dynamics model: the one-step plan "ends" where it starts.
            Self::Action(_) => Ok(states.clone()),
        }
    }

    fn policy_mean(&self, states: &Tensor, z: &Tensor) -> Result<Tensor> {
        match self {
            Self::Skills(b) => b.policy_mean(states, z),
            Self::Action(_) => Ok(z.clone()),
        }
    }
}
