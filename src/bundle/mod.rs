//! Model bundles: one directory holding `manifest.json` and one safetensors file per network.
//!
//! ```text
//! maze2d-umaze/
//!   manifest.json          format version, dims, network configs, schedule, planner defaults,
//!                          normalisation, action bounds, dataset, provenance, SHA-256 per file
//!   skill.safetensors      β-VAE: encoder, policy decoder, state decoder, state prior (tensor
//!                          prefix `prior.`)
//!   denoiser.safetensors   latent diffusion U-Net
//!   q.safetensors          twin Q (q1.*, q2.*)
//!   value.safetensors      V
//!   aux_denoiser.safetensors  (optional) the VAE's auxiliary transformer denoiser, training only
//! ```
//!
//! The action-level baselines (IQL, TD3+BC) have their own kind, [`ActionBundle`] (`"kind":
//! "action"` in the manifest); [`BundleKind::of`] tells the two apart.
//!
//! [`Bundle::load`] verifies everything before building any network: the manifest's schema and
//! internal consistency, every file's hash, and every tensor's name, shape, dtype and finiteness
//! against what the configured networks need. Each failure is a specific [`BundleError`].

mod action;
mod checks;
mod hash;
mod load;
mod manifest;
pub mod random;
mod save;
mod verify;

pub use action::{
    ACTION_FORMAT_VERSION, ACTION_KIND, ACTION_NETWORK_NAMES, ActionBundle, ActionDefaults, ActionManifest, ActionNetworks,
    ActionWeights, BundleKind, save_action_bundle,
};
pub use hash::sha256_hex;
pub use load::Bundle;
pub use manifest::{
    DatasetInfo, FORMAT_VERSION, MANIFEST_FILE, Manifest, NETWORK_NAMES, NetworkEntry, Networks, Normalization,
    PlannerDefaults, Provenance, REQUIRED_NETWORK_NAMES,
};
pub use save::{BundleWeights, save_bundle};
