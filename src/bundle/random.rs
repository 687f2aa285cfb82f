//! Seeded random-weight bundles, for tests, fixtures and benchmarks.

use std::path::Path;

use candle_core::Device;

use super::manifest::{FORMAT_VERSION, Manifest, NetworkEntry, Networks, Normalization, PlannerDefaults, Provenance};
use super::action::{
    ACTION_FORMAT_VERSION, ACTION_KIND, ACTION_NETWORK_NAMES, ActionDefaults, ActionManifest, ActionNetworks, ActionWeights,
    save_action_bundle,
};
use super::save::{BundleWeights, save_bundle};
use crate::diffusion::{SamplerConfig, ScheduleConfig};
use crate::error::BundleError;
use crate::models::{
    Actor, ActorConfig,     Denoiser, DenoiserConfig, AuxDenoiser, AuxDenoiserConfig, QConfig, SkillConfig, SkillModel, TwinQ,
    ValueConfig, ValueNet,
};
use crate::nn::init::seeded_parameters;

/// What to put in a random bundle.
#[derive(Debug, Clone)]
pub struct RandomBundleSpec {
    /// Model name.
    pub name: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Horizon H.
    pub horizon: usize,
    /// Diffusion steps T.
    pub diffusion_steps: usize,
    /// Use tiny widths (fast tests) instead of the paper's sizes.
    pub tiny: bool,
    /// Include the VAE's auxiliary transformer denoiser.
    pub with_aux_denoiser: bool,
}

impl RandomBundleSpec {
    /// A tiny maze2d-shaped bundle (obs 4, act 2, H 30, T 50).
    pub fn tiny(name: &str) -> Self {
        Self { name: name.into(), obs_dim: 4, act_dim: 2, horizon: 30, diffusion_steps: 50, tiny: true, with_aux_denoiser: false }
    }

    /// A maze2d-shaped bundle with the default (paper) network sizes and T = 500.
    pub fn paper_sized(name: &str) -> Self {
        Self { name: name.into(), obs_dim: 4, act_dim: 2, horizon: 30, diffusion_steps: 500, tiny: false, with_aux_denoiser: true }
    }

    /// The manifest (without hashes) such a bundle gets.
    pub fn manifest(&self) -> Manifest {
        let (o, a, l) = (self.obs_dim, self.act_dim, 16);
        let mut skill = SkillConfig { obs_dim: o, act_dim: a, latent_dim: l, horizon: self.horizon, ..Default::default() };
        let mut denoiser = DenoiserConfig { obs_dim: o, latent_dim: l, ..Default::default() };
        let mut q = QConfig { obs_dim: o, latent_dim: l, ..Default::default() };
        let mut value = ValueConfig { obs_dim: o, ..Default::default() };
        let mut aux = AuxDenoiserConfig { obs_dim: o, latent_dim: l, ..Default::default() };
        if self.tiny {
            skill.hidden = 16;
            skill.gru_hidden = 8;
            denoiser.widths = vec![16, 8];
            denoiser.time_sinusoid_dim = 8;
            denoiser.time_embed = 16;
            denoiser.state_embed = 16;
            q.state_embed = 16;
            q.latent_embed = 8;
            q.hidden = vec![16];
            value.state_embed = 16;
            value.hidden = vec![16];
            aux.d_model = 16;
            aux.heads = 2;
            aux.layers = 1;
            aux.ffn = 16;
            aux.time_sinusoid_dim = 8;
        }
        
        
        let mut manifest = Manifest {
            format_version: FORMAT_VERSION,
            name: self.name.clone(),
            version: "0.0.0-random".into(),
            obs_dim: o,
            act_dim: a,
            horizon: self.horizon,
            latent_dim: l,
            networks: Networks {
                skill: NetworkEntry { file: "skill.safetensors".into(), sha256: String::new(), config: skill },
                denoiser: NetworkEntry { file: "denoiser.safetensors".into(), sha256: String::new(), config: denoiser },
                q: NetworkEntry { file: "q.safetensors".into(), sha256: String::new(), config: q },
                value: NetworkEntry { file: "value.safetensors".into(), sha256: String::new(), config: value },
                aux_denoiser: self
                    .with_aux_denoiser
                    .then(|| NetworkEntry { file: "aux_denoiser.safetensors".into(), sha256: String::new(), config: aux }),
            },
            diffusion: ScheduleConfig { steps: self.diffusion_steps, ..Default::default() },
            planner: PlannerDefaults {
                num_samples: if self.tiny { 16 } else { 500 },
                sampler: SamplerConfig::Ddim { steps: 10.min(self.diffusion_steps), eta: 0.0, extra_steps: 0 },
                guidance_weight: 0.0,
                q_ascent: Default::default(),
                ranker: Default::default(),
                revaluation_margin: 0.0,
            },
            normalization: Normalization::identity(o, a),
            action_low: vec![-1.0; a],
            action_high: vec![1.0; a],
            dataset: Default::default(),
            provenance: Provenance {
                created_by: format!("diar {} (random weights)", env!("CARGO_PKG_VERSION")),
                notes: "random weights: for tests and benchmarks only, not a trained policy".into(),
                ..Default::default()
            },
            untrained_networks: Vec::new(),
        };
        manifest.untrained_networks = manifest.networks.names().into_iter().map(String::from).collect();
        manifest
    }
}

/// Seeded random weights for every network of `manifest`.
pub fn random_weights(manifest: &Manifest, seed: u64) -> candle_core::Result<BundleWeights> {
    let n = &manifest.networks;
    let dev = Device::Cpu;
    Ok(BundleWeights {
        skill: seeded_parameters(|vb| SkillModel::new(&n.skill.config, vb), seed, &dev)?,
        denoiser: seeded_parameters(|vb| Denoiser::new(&n.denoiser.config, vb), seed ^ 1, &dev)?,
        q: seeded_parameters(|vb| TwinQ::new(&n.q.config, vb), seed ^ 2, &dev)?,
        value: seeded_parameters(|vb| ValueNet::new(&n.value.config, vb), seed ^ 3, &dev)?,
        aux_denoiser: match &n.aux_denoiser {
            Some(p) => Some(seeded_parameters(|vb| AuxDenoiser::new(&p.config, vb), seed ^ 4, &dev)?),
            None => None,
        },
    })
}

/// Writes a random-weight bundle described by `spec` into `dir`.
pub fn write_random_bundle(dir: &Path, spec: &RandomBundleSpec, seed: u64) -> Result<Manifest, BundleError> {
    let manifest = spec.manifest();
    let weights = random_weights(&manifest, seed)
        .map_err(|source| BundleError::Candle { path: dir.to_path_buf(), source })?;
    save_bundle(dir, &manifest, &weights)
}

/// A tiny action-level manifest (the baselines' bundle kind) of `obs_dim` → `act_dim`, every
/// network listed as untrained.
pub fn tiny_action_manifest(name: &str, obs_dim: usize, act_dim: usize) -> ActionManifest {
    let entry = |file: &str| file.to_string();
    ActionManifest {
        format_version: ACTION_FORMAT_VERSION,
        kind: ACTION_KIND.into(),
        algorithm: "iql".into(),
        name: name.into(),
        version: "0.0.0-random".into(),
        obs_dim,
        act_dim,
        networks: ActionNetworks {
            actor: NetworkEntry {
                file: entry("actor.safetensors"),
                sha256: String::new(),
                config: ActorConfig { obs_dim, act_dim, hidden: vec![16, 16], ..Default::default() },
            },
            q: NetworkEntry {
                file: entry("q.safetensors"),
                sha256: String::new(),
                config: QConfig { obs_dim, latent_dim: act_dim, state_embed: 16, latent_embed: 8, hidden: vec![16], ..Default::default() },
            },
            value: NetworkEntry {
                file: entry("value.safetensors"),
                sha256: String::new(),
                config: ValueConfig { obs_dim, state_embed: 16, hidden: vec![16], ..Default::default() },
            },
        },
        policy: ActionDefaults::default(),
        normalization: Normalization::identity(obs_dim, act_dim),
        action_low: vec![-1.0; act_dim],
        action_high: vec![1.0; act_dim],
        dataset: Default::default(),
        provenance: Provenance {
            created_by: format!("diar {} (random weights)", env!("CARGO_PKG_VERSION")),
            notes: "random weights: for tests and benchmarks only, not a trained policy".into(),
            ..Default::default()
        },
        untrained_networks: ACTION_NETWORK_NAMES.iter().map(|s| s.to_string()).collect(),
    }
}

/// Writes a seeded random-weight action-level bundle with `manifest` into `dir`.
pub fn write_random_action_bundle(dir: &Path, manifest: &ActionManifest, seed: u64) -> Result<ActionManifest, BundleError> {
    let n = &manifest.networks;
    let dev = Device::Cpu;
    let weights = (|| -> candle_core::Result<ActionWeights> {
        Ok(ActionWeights {
            actor: seeded_parameters(|vb| Actor::new(&n.actor.config, vb), seed, &dev)?,
            q: seeded_parameters(|vb| TwinQ::new(&n.q.config, vb), seed ^ 2, &dev)?,
            value: seeded_parameters(|vb| ValueNet::new(&n.value.config, vb), seed ^ 3, &dev)?,
        })
    })()
    .map_err(|source| BundleError::Candle { path: dir.to_path_buf(), source })?;
    save_action_bundle(dir, manifest, &weights)
}
