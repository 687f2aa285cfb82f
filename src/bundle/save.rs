//! Writing a bundle.

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;

use super::manifest::{MANIFEST_FILE, Manifest};
use super::sha256_hex;
use crate::error::BundleError;

/// The weights of every network, by parameter name.
#[derive(Debug, Clone, Default)]
pub struct BundleWeights {
    /// Skill model parameters.
    pub skill: HashMap<String, Tensor>,
    /// Denoiser parameters.
    pub denoiser: HashMap<String, Tensor>,
    /// Twin Q parameters.
    pub q: HashMap<String, Tensor>,
    /// V parameters.
    pub value: HashMap<String, Tensor>,
    /// The auxiliary transformer denoiser's parameters, if the manifest lists it.
    pub aux_denoiser: Option<HashMap<String, Tensor>>,
}

pub(super) fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), BundleError> {
    let io = |source| BundleError::Io { path: path.to_path_buf(), source };
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(io)?;
    std::fs::rename(&tmp, path).map_err(io)
}

pub(super) fn write_weights(dir: &Path, file: &str, tensors: &HashMap<String, Tensor>) -> Result<String, BundleError> {
    let path = dir.join(file);
    let f32_tensors: Vec<(String, Tensor)> = tensors
        .iter()
        .map(|(k, t)| Ok((k.clone(), t.to_dtype(candle_core::DType::F32)?.to_device(&candle_core::Device::Cpu)?)))
        .collect::<candle_core::Result<_>>()
        .map_err(|source| BundleError::Candle { path: path.clone(), source })?;
    let bytes = safetensors::tensor::serialize(f32_tensors.iter().map(|(k, t)| (k.as_str(), t)), None)
        .map_err(|e| BundleError::Safetensors { path: path.clone(), reason: e.to_string() })?;
    write_atomic(&path, &bytes)?;
    Ok(sha256_hex(&bytes))
}

/// Writes the weights and the manifest (with hashes filled in) into `dir`, creating it if
/// needed; the manifest is validated first and written last, each file atomically.
pub fn save_bundle(dir: &Path, manifest: &Manifest, weights: &BundleWeights) -> Result<Manifest, BundleError> {
    let mpath = dir.join(MANIFEST_FILE);
    manifest.validate_structure(&mpath)?;
    if manifest.networks.aux_denoiser.is_some() != weights.aux_denoiser.is_some() {
        return Err(BundleError::Invalid {
            path: mpath,
            field: "networks.aux_denoiser".into(),
            reason: "the manifest and the weights disagree on whether the auxiliary denoiser is included".into(),
        });
    }
    std::fs::create_dir_all(dir).map_err(|source| BundleError::Io { path: dir.to_path_buf(), source })?;
    let mut m = manifest.clone();
    m.networks.skill.sha256 = write_weights(dir, &m.networks.skill.file, &weights.skill)?;
    m.networks.denoiser.sha256 = write_weights(dir, &m.networks.denoiser.file, &weights.denoiser)?;
    m.networks.q.sha256 = write_weights(dir, &m.networks.q.file, &weights.q)?;
    m.networks.value.sha256 = write_weights(dir, &m.networks.value.file, &weights.value)?;
    if let (Some(entry), Some(w)) = (m.networks.aux_denoiser.as_mut(), weights.aux_denoiser.as_ref()) {
        entry.sha256 = write_weights(dir, &entry.file, w)?;
    }
    let json = serde_json::to_vec_pretty(&m).map_err(|source| BundleError::Manifest { path: mpath.clone(), source })?;
    write_atomic(&mpath, &json)?;
    Ok(m)
}
