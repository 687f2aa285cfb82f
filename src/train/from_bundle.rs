//! Seeding a run from a finished bundle, so a later stage can be retrained on a shipped skill
//! model (and denoiser, or Q and V) without their run directory: `diar train {qv|diffusion}
//! --from-bundle DIR`.
//!
//! The bundle is loaded and verified first (hashes, shapes, finiteness). Its networks of the
//! earlier stages are written to `OUT/weights/`, its training configuration becomes the run's
//! base configuration, and its normalisation statistics replace the ones [`super::train`] would
//! compute from the dataset: the seeded networks were trained on those exact units, and a
//! regenerated dataset can move a near-constant column's mean by many of its stds.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};

use super::checkpoint::{load_tensors, save_tensors};
use super::run_dir::RunDir;
use super::{Stages, TrainConfig};
use crate::bundle::{Bundle, MANIFEST_FILE};
use crate::data::Statistics;
use crate::error::{Error, Result};

/// What a run seeded from a bundle starts from.
#[derive(Debug, Clone)]
pub struct BundleSeed {
    /// The bundle's training configuration (`provenance.training.config`).
    pub config: TrainConfig,
    /// The bundle's normalisation (what its networks were trained on).
    pub statistics: Statistics,
    /// A record for the run's summary: the bundle's name, version, dataset and the seeded
    /// networks' hashes.
    pub record: serde_json::Value,
}

/// The networks a stage needs from the bundle: the earlier stages', and for stage 2 also stage 3's
/// Q and V (its optional advantage weights use them, and the run's bundle stays servable with the
/// bundle's own Q and V until stage 3 is retrained).
fn seeded_networks(stages: Stages) -> Result<&'static [&'static str]> {
    match stages {
        Stages::Diffusion => Ok(&["skill", "q", "value"]),
        Stages::Qv => Ok(&["skill", "denoiser"]),
        Stages::Vae | Stages::All => {
            Err(Error::invalid("from_bundle", "only stage diffusion or qv can start from a bundle (stage 1 has no earlier stage)"))
        }
    }
}

/// Verifies the bundle in `bundle`, writes the weights `stages` needs into the run directory
/// `out` and returns the configuration and statistics to train with. A run directory that
/// already holds other weights for those networks (seeded from another bundle, or trained) is
/// refused rather than overwritten.
pub fn seed_run(bundle: &Path, out: &Path, stages: Stages) -> Result<BundleSeed> {
    let names = seeded_networks(stages)?;
    let b = Bundle::load(bundle, &Device::Cpu)?;
    let m = &b.manifest;
    let unreadable = |reason: String| Error::Artifact { path: bundle.join(MANIFEST_FILE), reason };
    let cfg_json = m.provenance.training.get("config").cloned().ok_or_else(|| {
        unreadable("provenance.training.config is missing: the bundle was not written by `diar train`".into())
    })?;
    let config: TrainConfig = serde_json::from_value(cfg_json)
        .map_err(|e| unreadable(format!("provenance.training.config is not a training configuration: {e}")))?;
    let n = &m.normalization;
    let statistics =
        Statistics { obs_mean: n.obs_mean.clone(), obs_std: n.obs_std.clone(), act_mean: n.act_mean.clone(), act_std: n.act_std.clone() };

    let run = RunDir::create(out)?;
    let mut hashes = serde_json::Map::new();
    for &name in names {
        let n = &m.networks;
        let entry = match name {
            "skill" => (&n.skill.file, &n.skill.sha256),
            "denoiser" => (&n.denoiser.file, &n.denoiser.sha256),
            "q" => (&n.q.file, &n.q.sha256),
            _ => (&n.value.file, &n.value.sha256),
        };
        let tensors = load_tensors(&bundle.join(entry.0), &Device::Cpu)?;
        let dest = run.weights(name);
        if !dest.exists() {
            save_tensors(&dest, &tensors)?;
        } else if !same_tensors(&load_tensors(&dest, &Device::Cpu)?, &tensors)? {
            let reason = format!("holds other {name} weights than {}: use a fresh --out", bundle.display());
            return Err(Error::Artifact { path: dest, reason });
        }
        hashes.insert(name.to_string(), entry.1.clone().into());
    }
    let record = serde_json::json!({
        "bundle": bundle.display().to_string(),
        "name": m.name,
        "version": m.version,
        "dataset": m.dataset,
        "networks_sha256": hashes,
    });
    Ok(BundleSeed { config, statistics, record })
}

/// Whether `a` and `b` hold the same tensors, bit for bit.
fn same_tensors(a: &HashMap<String, Tensor>, b: &HashMap<String, Tensor>) -> Result<bool> {
    if a.len() != b.len() {
        return Ok(false);
    }
    for (k, x) in a {
        let Some(y) = b.get(k) else { return Ok(false) };
        if x.dims() != y.dims() || x.flatten_all()?.to_vec1::<f32>()? != y.flatten_all()?.to_vec1::<f32>()? {
            return Ok(false);
        }
    }
    Ok(true)
}
