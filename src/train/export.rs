//! Writing the run's servable bundle (`OUT/bundle`) from the weights in `OUT/weights`.

use candle_core::Device;

use super::TrainConfig;
use super::checkpoint::load_tensors;
use super::run_dir::RunDir;
use crate::bundle::random::random_weights;
use crate::bundle::{
    BundleWeights, DatasetInfo, FORMAT_VERSION, Manifest, NetworkEntry, Networks, Provenance, REQUIRED_NETWORK_NAMES,
    save_bundle,
};
use crate::data::{Dataset, Statistics};
use crate::error::Result;

/// The manifest of the run's bundle, provenance and untrained networks left to fill in.
pub(super) fn manifest(cfg: &TrainConfig, stats: &Statistics, data: &Dataset, dataset_name: &str) -> Manifest {
    let m = &cfg.models;
    let (a_lo, a_hi) = action_bounds(data);
    Manifest {
        format_version: FORMAT_VERSION,
        name: cfg.name.clone(),
        version: format!("{}-seed{}", env!("CARGO_PKG_VERSION"), cfg.seed),
        obs_dim: data.obs_dim(),
        act_dim: data.act_dim(),
        horizon: cfg.data.horizon,
        latent_dim: m.skill.latent_dim,
        networks: Networks {
            skill: NetworkEntry { file: "skill.safetensors".into(), sha256: String::new(), config: m.skill.clone() },
            denoiser: NetworkEntry { file: "denoiser.safetensors".into(), sha256: String::new(), config: m.denoiser.clone() },
            q: NetworkEntry { file: "q.safetensors".into(), sha256: String::new(), config: m.q.clone() },
            value: NetworkEntry { file: "value.safetensors".into(), sha256: String::new(), config: m.value.clone() },
            aux_denoiser: None,
        },
        diffusion: m.schedule.clone(),
        planner: cfg.planner.clone(),
        normalization: crate::bundle::Normalization {
            act_mean: vec![0.0; data.act_dim()],
            act_std: vec![1.0; data.act_dim()],
            ..stats.to_normalization()
        },
        action_low: a_lo,
        action_high: a_hi,
        dataset: DatasetInfo { name: dataset_name.to_string(), transitions: data.len() as u64, sha256: None },
        provenance: Provenance::default(),
        untrained_networks: Vec::new(),
    }
}

/// Writes `OUT/bundle` from the trained weights present in `OUT/weights` (seeded-random for the
/// rest; the provenance lists the stages complete).
pub(super) fn write_bundle(
    cfg: &TrainConfig,
    run: &RunDir,
    stats: &Statistics,
    data: &Dataset,
    dataset_name: &str,
    summary: &serde_json::Value,
) -> Result<Manifest> {
    let mut manifest = manifest(cfg, stats, data, dataset_name);
    let mut w: BundleWeights = random_weights(&manifest, cfg.seed)?;
    let mut complete = Vec::new();
    let slots = [&mut w.skill, &mut w.denoiser, &mut w.q, &mut w.value];
    for (name, slot) in REQUIRED_NETWORK_NAMES.into_iter().zip(slots) {
        let p = run.weights(name);
        if p.exists() {
            // The bundle is written from the CPU, whatever device trained the networks.
            *slot = load_tensors(&p, &Device::Cpu)?;
            complete.push(name);
        }
    }
    let untrained: Vec<&str> = REQUIRED_NETWORK_NAMES.into_iter().filter(|n| !complete.contains(n)).collect();
    manifest.untrained_networks = untrained.iter().map(|n| n.to_string()).collect();
    let stages_done: Vec<&str> = ["vae", "diffusion", "qv"].into_iter().filter(|s| summary.get(*s).is_some()).collect();
    manifest.provenance = Provenance {
        created_by: format!("diar train {}", env!("CARGO_PKG_VERSION")),
        created_at: None,
        git_commit: std::env::var("DIAR_GIT_COMMIT").ok(),
        notes: if stages_done.len() == 3 {
            "trained: all three stages".into()
        } else if complete.len() == 4 {
            format!("trained: stages {stages_done:?} in this run, the other networks' weights taken from OUT/weights")
        } else {
            format!("PARTIAL: stages complete {stages_done:?}; seeded-random networks: {untrained:?}")
        },
        training: serde_json::json!({ "config": cfg, "stages": summary, "trained_networks": complete }),
    };
    Ok(save_bundle(&run.bundle(), &manifest, &w)?)
}

/// Per-dimension action bounds of the dataset, widened to [−1, 1] when inside it.
pub(super) fn action_bounds(data: &Dataset) -> (Vec<f32>, Vec<f32>) {
    let d = data.act_dim();
    let mut lo = vec![-1.0f32; d];
    let mut hi = vec![1.0f32; d];
    for row in data.actions().chunks_exact(d) {
        for i in 0..d {
            lo[i] = lo[i].min(row[i]);
            hi[i] = hi[i].max(row[i]);
        }
    }
    (lo, hi)
}
