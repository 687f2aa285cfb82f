//! The bundle manifest (`manifest.json`) and its consistency checks.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::diffusion::{SamplerConfig, ScheduleConfig};
use super::checks::{self, invalid};
use crate::error::BundleError;
use crate::planner::{QAscent, Ranker};
use crate::models::{DenoiserConfig, AuxDenoiserConfig, QConfig, SkillConfig, ValueConfig};

/// The manifest format this build writes.
///
/// - 2: `networks.aux_denoiser` (format 1: `networks.prior`) and the typed `untrained_networks`.
/// - 1: read and upgraded in memory on load (see [`Manifest::upgrade`]); nothing else changed, so
///   a format-1 bundle's weights load as they are.
pub const FORMAT_VERSION: u32 = 2;
/// The networks a manifest may name in `untrained_networks`.
pub const NETWORK_NAMES: [&str; 5] = ["skill", "denoiser", "q", "value", "aux_denoiser"];
/// File name of the manifest inside a bundle directory.
pub const MANIFEST_FILE: &str = "manifest.json";

/// One network's weights and configuration.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NetworkEntry<C> {
    /// File name inside the bundle directory (no path separators).
    pub file: String,
    /// Lower-case hex SHA-256 of the file (filled in by [`super::save_bundle`]).
    #[serde(default)]
    pub sha256: String,
    /// The network's configuration.
    pub config: C,
}

/// The networks every bundle holds, in manifest order (the auxiliary denoiser is optional).
pub const REQUIRED_NETWORK_NAMES: [&str; 4] = ["skill", "denoiser", "q", "value"];

/// All networks of a bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Networks {
    /// β-VAE skill model.
    pub skill: NetworkEntry<SkillConfig>,
    /// Latent diffusion denoiser.
    pub denoiser: NetworkEntry<DenoiserConfig>,
    /// Twin Q.
    pub q: NetworkEntry<QConfig>,
    /// V.
    pub value: NetworkEntry<ValueConfig>,
    /// The VAE's auxiliary transformer denoiser (loss L4; training only). Format 1 called it
    /// `prior`.
    #[serde(default, alias = "prior", skip_serializing_if = "Option::is_none")]
    pub aux_denoiser: Option<NetworkEntry<AuxDenoiserConfig>>,
}

impl Networks {
    /// The names (from [`NETWORK_NAMES`]) of the networks this bundle holds.
    pub fn names(&self) -> Vec<&'static str> {
        let mut names = REQUIRED_NETWORK_NAMES.to_vec();
        if self.aux_denoiser.is_some() {
            names.push("aux_denoiser");
        }
        names
    }
}

/// Default planner settings shipped with a bundle (per-episode options override them).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct PlannerDefaults {
    /// Latents sampled per plan (paper: 500).
    pub num_samples: usize,
    /// Sampler used for plans.
    pub sampler: SamplerConfig,
    /// Classifier-free guidance weight.
    pub guidance_weight: f64,
    /// Q-guided latent refinement ([`crate::planner::QAscent`]; off unless the manifest sets it).
    #[serde(skip_serializing_if = "QAscent::is_off")]
    pub q_ascent: QAscent,
    /// How plans pick their latent ([`crate::planner::Ranker`]; min(Q1, Q2) unless the manifest
    /// says otherwise).
    #[serde(skip_serializing_if = "Ranker::is_q")]
    pub ranker: Ranker,
    /// Adaptive Revaluation re-plans only when V(s_now) > V(ŝ_{t+H}) + this margin (V's units;
    /// [`crate::planner::RevaluationOptions::margin`]). 0, the paper's rule, unless the manifest
    /// says otherwise.
    #[serde(skip_serializing_if = "is_zero")]
    pub revaluation_margin: f64,
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

impl Default for PlannerDefaults {
    fn default() -> Self {
        Self {
            num_samples: 500,
            sampler: SamplerConfig::default(),
            guidance_weight: 0.0,
            q_ascent: QAscent::default(),
            ranker: Ranker::Q,
            revaluation_margin: 0.0,
        }
    }
}

/// Normalisation statistics. The networks see `(obs − obs_mean) / obs_std` and emit normalised
/// actions, de-normalised as `act_mean + act_std · a`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Normalization {
    /// Per-dimension observation mean, length obs_dim.
    pub obs_mean: Vec<f32>,
    /// Per-dimension observation std (> 0), length obs_dim.
    pub obs_std: Vec<f32>,
    /// Per-dimension action mean, length act_dim.
    pub act_mean: Vec<f32>,
    /// Per-dimension action std (> 0), length act_dim.
    pub act_std: Vec<f32>,
}

impl Normalization {
    /// The identity normalisation.
    pub fn identity(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_mean: vec![0.0; obs_dim],
            obs_std: vec![1.0; obs_dim],
            act_mean: vec![0.0; act_dim],
            act_std: vec![1.0; act_dim],
        }
    }
}

/// Where the training data came from.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct DatasetInfo {
    /// Dataset name, e.g. `maze2d-umaze-v1`.
    pub name: String,
    /// Number of transitions.
    pub transitions: u64,
    /// SHA-256 of the dataset file, when known.
    pub sha256: Option<String>,
}

/// How the bundle was produced.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default)]
pub struct Provenance {
    /// Tool and version that wrote the bundle.
    pub created_by: String,
    /// Creation time (RFC 3339), when known.
    pub created_at: Option<String>,
    /// Source revision, when known.
    pub git_commit: Option<String>,
    /// Free-form notes (e.g. "short training run, not the paper's budget").
    pub notes: String,
    /// The resolved training configuration and per-stage summaries.
    pub training: serde_json::Value,
}

/// The bundle manifest.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Manifest {
    /// Format version: [`FORMAT_VERSION`], or an older readable one that [`Manifest::upgrade`]
    /// brings up to it on load.
    pub format_version: u32,
    /// Model name (`[A-Za-z0-9._-]+`), e.g. `maze2d-umaze`.
    pub name: String,
    /// Model version string.
    pub version: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// Skill horizon H (steps per latent).
    pub horizon: usize,
    /// Latent width.
    pub latent_dim: usize,
    /// The networks.
    pub networks: Networks,
    /// Diffusion schedule the denoiser was trained with.
    pub diffusion: ScheduleConfig,
    /// Default planner settings.
    #[serde(default)]
    pub planner: PlannerDefaults,
    /// Normalisation statistics.
    pub normalization: Normalization,
    /// Lower action bound per dimension (after de-normalisation).
    pub action_low: Vec<f32>,
    /// Upper action bound per dimension.
    pub action_high: Vec<f32>,
    /// Training data.
    #[serde(default)]
    pub dataset: DatasetInfo,
    /// Provenance.
    #[serde(default)]
    pub provenance: Provenance,
    /// Networks whose weights are seeded-random rather than trained (names from
    /// [`NETWORK_NAMES`]); empty for a fully trained bundle. A server reports a bundle that lists
    /// any as serving random weights.
    #[serde(default)]
    pub untrained_networks: Vec<String>,
}

/// Largest integer a network config may hold (a width, a layer count, an embedding size).
pub const MAX_CONFIG_SIZE: u64 = 1 << 16;

/// Longest list a network config may hold (e.g. the denoiser's widths).
pub const MAX_CONFIG_LIST: usize = 64;

impl Manifest {
    /// Brings a manifest of an older readable format up to [`FORMAT_VERSION`] in memory. Format 1
    /// had no `untrained_networks`: a bundle written by the random-bundle tool (its `created_by`
    /// says `random weights`) lists every network; any other lists none. Other versions are left
    /// for [`Manifest::validate`] to refuse.
    pub fn upgrade(&mut self) {
        if self.format_version == 1 {
            if self.untrained_networks.is_empty() && self.provenance.created_by.to_ascii_lowercase().contains("random weights")
            {
                self.untrained_networks = self.networks.names().into_iter().map(String::from).collect();
            }
            self.format_version = FORMAT_VERSION;
        }
    }

    /// Whether any network's weights are seeded-random (untrained).
    pub fn has_untrained_networks(&self) -> bool {
        !self.untrained_networks.is_empty()
    }

    /// Checks the manifest's internal consistency and that every network lists a SHA-256;
    /// `path` names the file in errors.
    pub fn validate(&self, path: &Path) -> Result<(), BundleError> {
        self.validate_structure(path)?;
        let n = &self.networks;
        let mut hashes = vec![
            ("networks.skill.sha256", &n.skill.sha256),
            ("networks.denoiser.sha256", &n.denoiser.sha256),
            ("networks.q.sha256", &n.q.sha256),
            ("networks.value.sha256", &n.value.sha256),
        ];
        if let Some(p) = &n.aux_denoiser {
            hashes.push(("networks.aux_denoiser.sha256", &p.sha256));
        }
        checks::hashes(path, &hashes)
    }

    /// Checks everything [`Manifest::validate`] does except the presence of hashes (used before
    /// the weights are written).
    pub fn validate_structure(&self, path: &Path) -> Result<(), BundleError> {
        if self.format_version != FORMAT_VERSION {
            return Err(BundleError::UnsupportedFormat {
                path: path.to_path_buf(),
                found: self.format_version,
                supported: FORMAT_VERSION,
            });
        }
        if let Some(n) = self.untrained_networks.iter().find(|n| !NETWORK_NAMES.contains(&n.as_str())) {
            return Err(invalid(path, "untrained_networks", format!("unknown network {n:?} (one of {NETWORK_NAMES:?})")));
        }
        checks::name(path, &self.name)?;
        checks::dims(path, &[("obs_dim", self.obs_dim), ("act_dim", self.act_dim), ("horizon", self.horizon), ("latent_dim", self.latent_dim)])?;
        let n = &self.networks;
        checks::agree(path, &[
            ("networks.skill.config.obs_dim", n.skill.config.obs_dim, self.obs_dim),
            ("networks.skill.config.act_dim", n.skill.config.act_dim, self.act_dim),
            ("networks.skill.config.latent_dim", n.skill.config.latent_dim, self.latent_dim),
            ("networks.skill.config.horizon", n.skill.config.horizon, self.horizon),
            ("networks.denoiser.config.obs_dim", n.denoiser.config.obs_dim, self.obs_dim),
            ("networks.denoiser.config.latent_dim", n.denoiser.config.latent_dim, self.latent_dim),
            ("networks.q.config.obs_dim", n.q.config.obs_dim, self.obs_dim),
            ("networks.q.config.latent_dim", n.q.config.latent_dim, self.latent_dim),
            ("networks.value.config.obs_dim", n.value.config.obs_dim, self.obs_dim),
        ])?;
        let mut configs = vec![
            ("networks.skill.config", serde_json::to_value(&n.skill.config)),
            ("networks.denoiser.config", serde_json::to_value(&n.denoiser.config)),
            ("networks.q.config", serde_json::to_value(&n.q.config)),
            ("networks.value.config", serde_json::to_value(&n.value.config)),
        ];
        if let Some(p) = &n.aux_denoiser {
            configs.push(("networks.aux_denoiser.config", serde_json::to_value(&p.config)));
        }
        checks::config_sizes(path, configs)?;
        if let Some(p) = &n.aux_denoiser {
            if p.config.obs_dim != self.obs_dim || p.config.latent_dim != self.latent_dim {
                return Err(invalid(path, "networks.aux_denoiser.config", "obs_dim/latent_dim disagree with the manifest".into()));
            }
        }
        let mut files = vec![
            ("networks.skill.file", &n.skill.file),
            ("networks.denoiser.file", &n.denoiser.file),
            ("networks.q.file", &n.q.file),
            ("networks.value.file", &n.value.file),
        ];
        if let Some(p) = &n.aux_denoiser {
            files.push(("networks.aux_denoiser.file", &p.file));
        }
        checks::files(path, &files)?;
        if self.diffusion.steps < 2 || self.diffusion.steps > 10_000 {
            return Err(invalid(path, "diffusion.steps", format!("must be in 2..=10000, got {}", self.diffusion.steps)));
        }
        checks::normalization(path, &self.normalization, &self.action_low, &self.action_high, self.obs_dim, self.act_dim)?;
        if self.planner.num_samples == 0 || self.planner.num_samples > 100_000 {
            return Err(invalid(path, "planner.num_samples", format!("must be in 1..=100000, got {}", self.planner.num_samples)));
        }
        if !self.planner.guidance_weight.is_finite() {
            return Err(invalid(path, "planner.guidance_weight", "must be finite".into()));
        }
        Ok(())
    }
}
