//! Loading a verified bundle.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device};

use super::manifest::{MANIFEST_FILE, Manifest};
use super::verify::load_network;
use crate::diffusion::Schedule;
use crate::error::BundleError;
use crate::fused::FusedNetworks;
use crate::models::{Denoiser, AuxDenoiser, SkillModel, TwinQ, ValueNet};

/// Largest manifest accepted (bytes); a manifest is a few KB.
const MAX_MANIFEST_BYTES: u64 = 4 << 20;

/// A loaded model bundle: the manifest and every network, ready for inference.
#[derive(Debug, Clone)]
pub struct Bundle {
    /// Directory the bundle was loaded from.
    pub dir: PathBuf,
    /// The verified manifest.
    pub manifest: Manifest,
    /// β-VAE skill model.
    pub skill: SkillModel,
    /// Latent diffusion denoiser.
    pub denoiser: Denoiser,
    /// Twin Q.
    pub q: TwinQ,
    /// V.
    pub value: ValueNet,
    /// The VAE's auxiliary transformer denoiser, when the bundle carries it (training only).
    pub aux_denoiser: Option<AuxDenoiser>,
    /// The diffusion schedule.
    pub schedule: Schedule,
    /// The device every network was built on (the planner computes there).
    pub device: Device,
    /// The fused CPU copies of `denoiser` and `q` that the planner samples and ranks with (see
    /// [`crate::fused`]); `None` off the CPU, or after [`Bundle::without_fused`]. Built from the
    /// weights at load time: replace it if you replace those networks.
    pub fused: Option<FusedNetworks>,
}

/// The path and bytes of `dir/manifest.json`, refused above [`MAX_MANIFEST_BYTES`].
pub(super) fn read_manifest_bytes(dir: &Path) -> Result<(PathBuf, Vec<u8>), BundleError> {
    let path = dir.join(MANIFEST_FILE);
    let io = |source| BundleError::Io { path: path.clone(), source };
    let meta = std::fs::metadata(&path).map_err(io)?;
    if meta.len() > MAX_MANIFEST_BYTES {
        return Err(BundleError::Invalid {
            path: path.clone(),
            field: "<file>".into(),
            reason: format!("manifest is {} bytes, the limit is {MAX_MANIFEST_BYTES}", meta.len()),
        });
    }
    let text = std::fs::read(&path).map_err(io)?;
    Ok((path, text))
}

impl Bundle {
    /// Reads and validates `dir/manifest.json` without loading any weights.
    pub fn read_manifest(dir: &Path) -> Result<Manifest, BundleError> {
        let (path, text) = read_manifest_bytes(dir)?;
        let mut manifest: Manifest =
            serde_json::from_slice(&text).map_err(|source| BundleError::Manifest { path: path.clone(), source })?;
        manifest.upgrade();
        manifest.validate(&path)?;
        Ok(manifest)
    }

    /// Loads and verifies the bundle in `dir`: manifest, hashes, tensor names/shapes/dtypes and
    /// finiteness, then builds every network on `device`.
    pub fn load(dir: &Path, device: &Device) -> Result<Self, BundleError> {
        let manifest = Self::read_manifest(dir)?;
        let mpath = dir.join(MANIFEST_FILE);
        let schedule = Schedule::new(&manifest.diffusion).map_err(|e| BundleError::Invalid {
            path: mpath.clone(),
            field: "diffusion".into(),
            reason: e.to_string(),
        })?;
        manifest.planner.sampler.validate(&schedule).map_err(|e| BundleError::Invalid {
            path: mpath.clone(),
            field: "planner.sampler".into(),
            reason: e.to_string(),
        })?;
        let n = &manifest.networks;
        let skill = load_network(dir, &n.skill.file, &n.skill.sha256, device, |vb| SkillModel::new(&n.skill.config, vb))?;
        let denoiser =
            load_network(dir, &n.denoiser.file, &n.denoiser.sha256, device, |vb| Denoiser::new(&n.denoiser.config, vb))?;
        let q = load_network(dir, &n.q.file, &n.q.sha256, device, |vb| TwinQ::new(&n.q.config, vb))?;
        let value = load_network(dir, &n.value.file, &n.value.sha256, device, |vb| ValueNet::new(&n.value.config, vb))?;
        let aux_denoiser = match &n.aux_denoiser {
            Some(p) => Some(load_network(dir, &p.file, &p.sha256, device, |vb| AuxDenoiser::new(&p.config, vb))?),
            None => None,
        };
        let fused = FusedNetworks::new(&denoiser, &q, device, DType::F32).map_err(|e| BundleError::Invalid {
            path: mpath.clone(),
            field: "networks".into(),
            reason: format!("building the fused CPU networks: {e}"),
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
            manifest,
            skill,
            denoiser,
            q,
            value,
            aux_denoiser,
            schedule,
            device: device.clone(),
            fused,
        })
    }

    /// The same bundle planning with the candle networks only (the reference path; benches and
    /// tests compare the two).
    pub fn without_fused(mut self) -> Self {
        self.fused = None;
        self
    }
}
