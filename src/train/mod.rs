//! Training: the paper's three stages, each resumable, producing a servable bundle.
//!
//! 1. [`vae`] — β-VAE skill model + auxiliary transformer denoiser (Algorithm 3);
//! 2. [`diffusion`] — latent diffusion model on encoded segments (Algorithm 4);
//! 3. [`qv`] — twin Q and V with a prioritised replay buffer (Algorithm 1).
//!
//! [`run`] trains the requested stages into an output directory (layout in [`run`]); every stage
//! saves its weights under `OUT/weights/` and rewrites `OUT/bundle/`, so a finished run is
//! directly servable. Networks of stages not trained yet are seeded-random and the manifest's
//! provenance says which stages are complete.

pub mod adam;
pub mod batch;
pub mod config;
pub mod diffusion;
pub mod losses;
pub mod per;
#[cfg(feature = "plot")]
pub mod plot;
pub mod qv;
pub mod run;
pub mod vae;

use std::collections::HashMap;
use std::path::Path;

use candle_core::Tensor;

pub use config::TrainConfig;
use run::{Progress, RunDir, load_tensors, save_tensors};

use crate::bundle::random::random_weights;
use crate::bundle::{
    BundleWeights, DatasetInfo, FORMAT_VERSION, Manifest, NetworkEntry, Networks, Provenance, save_bundle,
};
use crate::data::{Dataset, SegmentIndex, Statistics};
use crate::error::{Error, Result};

/// What a stage returns: its weights by network, and a JSON summary for the manifest.
pub struct StageOutcome {
    /// Network name → parameters.
    pub weights: HashMap<String, HashMap<String, Tensor>>,
    /// Stage summary (steps, losses, timings, checks).
    pub summary: serde_json::Value,
}

/// Which stages to train.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stages {
    /// Stage 1 only.
    Vae,
    /// Stage 2 only (needs stage 1's weights in the run directory).
    Diffusion,
    /// Stage 3 only (needs stages 1 and 2).
    Qv,
    /// All three in order.
    All,
}

/// Trains `stages` of `cfg` on `data` into `out`, resuming from checkpoints when `resume`.
/// Returns the manifest of the bundle written to `out/bundle`.
pub fn train(
    cfg: &TrainConfig,
    data: &Dataset,
    dataset_name: &str,
    out: &Path,
    stages: Stages,
    resume: bool,
    progress: &mut dyn Progress,
) -> Result<Manifest> {
    let mut cfg = cfg.clone();
    cfg.set_dims(data.obs_dim(), data.act_dim());
    let run = RunDir::create(out)?;
    let config_path = out.join("train_config.json");
    std::fs::write(&config_path, serde_json::to_vec_pretty(&cfg).map_err(|e| Error::Config(e.to_string()))?)
        .map_err(|e| Error::Config(format!("{}: {e}", config_path.display())))?;
    let stats = Statistics::compute(data);
    let t0 = std::time::Instant::now();
    let seg = SegmentIndex::build(data, cfg.data.horizon, cfg.data.gamma, cfg.data.split.into())?;
    progress.message(&format!("{} segments of H = {} indexed in {:.2} s", seg.len(), cfg.data.horizon, t0.elapsed().as_secs_f64()));
    let split = batch::DataSplit::new(seg.len(), cfg.data.val_fraction, &mut run::stage_rng(cfg.seed, "split"));

    let weights_dir = out.join("weights");
    std::fs::create_dir_all(&weights_dir).map_err(|e| Error::Config(e.to_string()))?;
    let summary_path = out.join("summary.json");
    let mut summary: serde_json::Value = std::fs::read(&summary_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_else(|| serde_json::json!({}));
    let save_outcome = |o: &StageOutcome, stage: &str, summary: &mut serde_json::Value| -> Result<()> {
        for (name, w) in &o.weights {
            save_tensors(&weights_dir.join(format!("{name}.safetensors")), w)?;
        }
        summary[stage] = o.summary.clone();
        std::fs::write(&summary_path, serde_json::to_vec_pretty(summary).map_err(|e| Error::Config(e.to_string()))?)
            .map_err(|e| Error::Config(e.to_string()))
    };
    let load = |name: &str| -> Result<HashMap<String, Tensor>> {
        let p = weights_dir.join(format!("{name}.safetensors"));
        if !p.exists() {
            return Err(Error::Config(format!("{} is missing: train the earlier stage first", p.display())));
        }
        load_tensors(&p)
    };

    if matches!(stages, Stages::Vae | Stages::All) {
        let o = vae::train(&cfg, &seg, &stats, &split, &run, resume, progress)?;
        save_outcome(&o, "vae", &mut summary)?;
        plot_stage(&run, "vae", progress);
        write_bundle(&cfg, &run, &stats, data, dataset_name, &summary)?;
    }
    if matches!(stages, Stages::Diffusion | Stages::All) {
        let o = diffusion::train(&cfg, &load("skill")?, &seg, &stats, &run, resume, progress)?;
        save_outcome(&o, "diffusion", &mut summary)?;
        plot_stage(&run, "diffusion", progress);
        write_bundle(&cfg, &run, &stats, data, dataset_name, &summary)?;
    }
    if matches!(stages, Stages::Qv | Stages::All) {
        let o = qv::train(&cfg, &load("skill")?, &load("denoiser")?, &seg, &stats, &split, &run, resume, progress)?;
        save_outcome(&o, "qv", &mut summary)?;
        plot_stage(&run, "qv", progress);
    }
    write_bundle(&cfg, &run, &stats, data, dataset_name, &summary)
}

/// Draws `OUT/plots/STAGE.png` from the stage's metrics log (with the `plot` feature); a plot
/// that cannot be drawn is reported, not an error: the trained weights matter more.
fn plot_stage(run: &RunDir, stage: &str, progress: &mut dyn Progress) {
    #[cfg(feature = "plot")]
    {
        let out = run.root().join("plots").join(format!("{stage}.png"));
        match plot::loss_curves(stage, &run.metrics(stage), &out) {
            Ok(n) => progress.message(&format!("loss curves: {} ({n} panels)", out.display())),
            Err(e) => progress.message(&format!("loss curves of {stage} not drawn: {e}")),
        }
    }
    #[cfg(not(feature = "plot"))]
    let _ = (run, stage, progress);
}

/// Writes `OUT/bundle` from the trained weights present in `OUT/weights` (seeded-random for the
/// rest; the provenance lists the stages complete).
fn write_bundle(
    cfg: &TrainConfig,
    run: &RunDir,
    stats: &Statistics,
    data: &Dataset,
    dataset_name: &str,
    summary: &serde_json::Value,
) -> Result<Manifest> {
    let m = &cfg.models;
    let entry = |file: &str| (file.to_string(), String::new());
    let (a_lo, a_hi) = action_bounds(data);
    let mut manifest = Manifest {
        format_version: FORMAT_VERSION,
        name: cfg.name.clone(),
        version: format!("{}-seed{}", env!("CARGO_PKG_VERSION"), cfg.seed),
        obs_dim: data.obs_dim(),
        act_dim: data.act_dim(),
        horizon: cfg.data.horizon,
        latent_dim: m.skill.latent_dim,
        networks: Networks {
            skill: NetworkEntry { file: entry("skill.safetensors").0, sha256: String::new(), config: m.skill.clone() },
            denoiser: NetworkEntry { file: entry("denoiser.safetensors").0, sha256: String::new(), config: m.denoiser.clone() },
            q: NetworkEntry { file: entry("q.safetensors").0, sha256: String::new(), config: m.q.clone() },
            value: NetworkEntry { file: entry("value.safetensors").0, sha256: String::new(), config: m.value.clone() },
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
    };
    let mut w: BundleWeights = random_weights(&manifest, cfg.seed)?;
    let weights_dir = run.root().join("weights");
    let mut complete = Vec::new();
    for (name, slot) in [("skill", &mut w.skill), ("denoiser", &mut w.denoiser), ("q", &mut w.q), ("value", &mut w.value)] {
        let p = weights_dir.join(format!("{name}.safetensors"));
        if p.exists() {
            *slot = load_tensors(&p)?;
            complete.push(name);
        }
    }
    manifest.untrained_networks =
        ["skill", "denoiser", "q", "value"].into_iter().filter(|n| !complete.contains(n)).map(String::from).collect();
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
            let random: Vec<&str> = ["skill", "denoiser", "q", "value"].into_iter().filter(|n| !complete.contains(n)).collect();
            format!("PARTIAL: stages complete {stages_done:?}; seeded-random networks: {random:?}")
        },
        training: serde_json::json!({ "config": cfg, "stages": summary, "trained_networks": complete }),
    };
    Ok(save_bundle(&run.bundle(), &manifest, &w)?)
}

/// Per-dimension action bounds of the dataset, widened to [−1, 1] when inside it.
fn action_bounds(data: &Dataset) -> (Vec<f32>, Vec<f32>) {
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
