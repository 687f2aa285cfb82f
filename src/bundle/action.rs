//! The action-level bundle kind: an actor π(a | s), twin Q(s, a) and V(s), as the IQL and TD3+BC
//! baselines train them (`diar train iql|td3bc`). It is served by the same server, with the same
//! RPCs and metrics, through [`crate::planner::Policy`].
//!
//! ```text
//! maze2d-umaze-iql/
//!   manifest.json          "kind": "action", the algorithm, dims, network configs, policy
//!                          defaults, normalisation, action bounds, dataset, provenance, SHA-256s
//!   actor.safetensors      π: net.*, log_std
//!   q.safetensors          twin Q over (s, a): q1.*, q2.* (the DIAR Q with the action as latent)
//!   value.safetensors      V
//! ```
//!
//! Loading verifies it exactly as a skill bundle: schema, hashes, tensor names, shapes, dtypes and
//! finiteness before any network is built.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::checks::{self, invalid};
use super::load::read_manifest_bytes;
use super::manifest::{DatasetInfo, MANIFEST_FILE, NetworkEntry, Normalization, Provenance};
use super::save::{write_atomic, write_weights};
use super::verify::load_network;
use crate::error::BundleError;
use crate::models::{Actor, ActorConfig, QConfig, TwinQ, ValueConfig, ValueNet};

/// The `kind` an action-level manifest carries (a skill bundle's manifest has no `kind`).
pub const ACTION_KIND: &str = "action";
/// The action-level manifest format this build reads and writes.
pub const ACTION_FORMAT_VERSION: u32 = 1;
/// The networks an action-level manifest may name in `untrained_networks`.
pub const ACTION_NETWORK_NAMES: [&str; 3] = ["actor", "q", "value"];

/// Which bundle kind a directory holds, from its manifest's `kind` field.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BundleKind {
    /// DIAR's skill model, latent denoiser, Q and V ([`super::Bundle`]).
    Skills,
    /// An action-level baseline ([`ActionBundle`]).
    Action,
}

impl BundleKind {
    /// Reads `dir/manifest.json` far enough to tell its kind.
    pub fn of(dir: &Path) -> Result<Self, BundleError> {
        #[derive(Deserialize)]
        struct Kind {
            #[serde(default)]
            kind: Option<String>,
        }
        let (path, bytes) = read_manifest_bytes(dir)?;
        let k: Kind = serde_json::from_slice(&bytes).map_err(|source| BundleError::Manifest { path: path.clone(), source })?;
        match k.kind.as_deref() {
            None | Some("skills") => Ok(Self::Skills),
            Some(ACTION_KIND) => Ok(Self::Action),
            Some(other) => Err(invalid(&path, "kind", format!("unknown bundle kind {other:?} (\"skills\" or \"action\")"))),
        }
    }
}

/// The networks of an action-level bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionNetworks {
    /// π(a | s).
    pub actor: NetworkEntry<ActorConfig>,
    /// Twin Q(s, a); its `latent_dim` is the action width.
    pub q: NetworkEntry<QConfig>,
    /// V(s).
    pub value: NetworkEntry<ValueConfig>,
}

/// How the served policy picks an action (episode options may override `num_samples`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct ActionDefaults {
    /// Candidate actions per step: π's mean, plus `num_samples − 1` draws from π(· | s) (IQL's
    /// Gaussian), the best by min(Q1, Q2) is taken. 1 = the mean action, as the baselines are
    /// evaluated.
    pub num_samples: usize,
}

impl Default for ActionDefaults {
    fn default() -> Self {
        Self { num_samples: 1 }
    }
}

/// The manifest of an action-level bundle.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ActionManifest {
    /// [`ACTION_FORMAT_VERSION`].
    pub format_version: u32,
    /// Always [`ACTION_KIND`].
    pub kind: String,
    /// The training algorithm, e.g. `iql`, `td3bc`.
    pub algorithm: String,
    /// Model name (`[A-Za-z0-9._-]+`).
    pub name: String,
    /// Model version string.
    pub version: String,
    /// Observation width.
    pub obs_dim: usize,
    /// Action width.
    pub act_dim: usize,
    /// The networks.
    pub networks: ActionNetworks,
    /// Serving defaults.
    #[serde(default)]
    pub policy: ActionDefaults,
    /// Normalisation statistics: π and Q see normalised observations; actions are in the
    /// environment's units when `act_mean` = 0 and `act_std` = 1, as the trainers write them.
    pub normalization: Normalization,
    /// Lower action bound per dimension.
    pub action_low: Vec<f32>,
    /// Upper action bound per dimension.
    pub action_high: Vec<f32>,
    /// Training data.
    #[serde(default)]
    pub dataset: DatasetInfo,
    /// Provenance.
    #[serde(default)]
    pub provenance: Provenance,
    /// Seeded-random networks (names from [`ACTION_NETWORK_NAMES`]).
    #[serde(default)]
    pub untrained_networks: Vec<String>,
}

impl ActionManifest {
    /// Everything [`ActionManifest::validate`] checks but the hashes (used before writing).
    pub fn validate_structure(&self, path: &Path) -> Result<(), BundleError> {
        if self.format_version != ACTION_FORMAT_VERSION {
            return Err(BundleError::UnsupportedFormat {
                path: path.to_path_buf(),
                found: self.format_version,
                supported: ACTION_FORMAT_VERSION,
            });
        }
        if self.kind != ACTION_KIND {
            return Err(invalid(path, "kind", format!("must be {ACTION_KIND:?}, got {:?}", self.kind)));
        }
        if let Some(n) = self.untrained_networks.iter().find(|n| !ACTION_NETWORK_NAMES.contains(&n.as_str())) {
            return Err(invalid(path, "untrained_networks", format!("unknown network {n:?} (one of {ACTION_NETWORK_NAMES:?})")));
        }
        checks::name(path, &self.name)?;
        checks::dims(path, &[("obs_dim", self.obs_dim), ("act_dim", self.act_dim)])?;
        let n = &self.networks;
        checks::agree(path, &[
            ("networks.actor.config.obs_dim", n.actor.config.obs_dim, self.obs_dim),
            ("networks.actor.config.act_dim", n.actor.config.act_dim, self.act_dim),
            ("networks.q.config.obs_dim", n.q.config.obs_dim, self.obs_dim),
            ("networks.q.config.latent_dim", n.q.config.latent_dim, self.act_dim),
            ("networks.value.config.obs_dim", n.value.config.obs_dim, self.obs_dim),
        ])?;
        checks::config_sizes(path, vec![
            ("networks.actor.config", serde_json::to_value(&n.actor.config)),
            ("networks.q.config", serde_json::to_value(&n.q.config)),
            ("networks.value.config", serde_json::to_value(&n.value.config)),
        ])?;
        checks::files(path, &[
            ("networks.actor.file", &n.actor.file),
            ("networks.q.file", &n.q.file),
            ("networks.value.file", &n.value.file),
        ])?;
        checks::normalization(path, &self.normalization, &self.action_low, &self.action_high, self.obs_dim, self.act_dim)?;
        if self.policy.num_samples == 0 || self.policy.num_samples > 100_000 {
            return Err(invalid(path, "policy.num_samples", format!("must be in 1..=100000, got {}", self.policy.num_samples)));
        }
        Ok(())
    }

    /// Internal consistency and a SHA-256 for every network.
    pub fn validate(&self, path: &Path) -> Result<(), BundleError> {
        self.validate_structure(path)?;
        let n = &self.networks;
        checks::hashes(path, &[
            ("networks.actor.sha256", &n.actor.sha256),
            ("networks.q.sha256", &n.q.sha256),
            ("networks.value.sha256", &n.value.sha256),
        ])
    }
}

/// A loaded action-level bundle.
#[derive(Debug, Clone)]
pub struct ActionBundle {
    /// Directory it was loaded from.
    pub dir: PathBuf,
    /// The verified manifest.
    pub manifest: ActionManifest,
    /// π(a | s).
    pub actor: Actor,
    /// Twin Q(s, a).
    pub q: TwinQ,
    /// V(s).
    pub value: ValueNet,
    /// The device every network was built on.
    pub device: Device,
}

impl ActionBundle {
    /// Reads and validates `dir/manifest.json` without loading weights.
    pub fn read_manifest(dir: &Path) -> Result<ActionManifest, BundleError> {
        let (path, text) = read_manifest_bytes(dir)?;
        let m: ActionManifest = serde_json::from_slice(&text).map_err(|source| BundleError::Manifest { path: path.clone(), source })?;
        m.validate(&path)?;
        Ok(m)
    }

    /// Loads and verifies the bundle in `dir`, building its networks on `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, BundleError> {
        let manifest = Self::read_manifest(dir)?;
        let n = &manifest.networks;
        let actor = load_network(dir, &n.actor.file, &n.actor.sha256, device, |vb| Actor::new(&n.actor.config, vb))?;
        let q = load_network(dir, &n.q.file, &n.q.sha256, device, |vb| TwinQ::new(&n.q.config, vb))?;
        let value = load_network(dir, &n.value.file, &n.value.sha256, device, |vb| ValueNet::new(&n.value.config, vb))?;
        Ok(Self { dir: dir.to_path_buf(), manifest, actor, q, value, device: device.clone() })
    }
}

/// The weights of an action-level bundle, by network and parameter name.
#[derive(Debug, Clone, Default)]
pub struct ActionWeights {
    /// π's parameters.
    pub actor: HashMap<String, Tensor>,
    /// Twin Q's parameters.
    pub q: HashMap<String, Tensor>,
    /// V's parameters.
    pub value: HashMap<String, Tensor>,
}

/// Writes the weights, then the manifest with their hashes, into `dir` (each file atomically,
/// the manifest last); returns the manifest as written.
pub fn save_action_bundle(dir: &Path, manifest: &ActionManifest, weights: &ActionWeights) -> Result<ActionManifest, BundleError> {
    let mpath = dir.join(MANIFEST_FILE);
    manifest.validate_structure(&mpath)?;
    std::fs::create_dir_all(dir).map_err(|source| BundleError::Io { path: dir.to_path_buf(), source })?;
    let mut m = manifest.clone();
    m.networks.actor.sha256 = write_weights(dir, &m.networks.actor.file, &weights.actor)?;
    m.networks.q.sha256 = write_weights(dir, &m.networks.q.file, &weights.q)?;
    m.networks.value.sha256 = write_weights(dir, &m.networks.value.file, &weights.value)?;
    let json = serde_json::to_vec_pretty(&m).map_err(|source| BundleError::Manifest { path: mpath.clone(), source })?;
    write_atomic(&mpath, &json)?;
    Ok(m)
}
