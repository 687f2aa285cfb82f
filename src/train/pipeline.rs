//! A training run: the requested stages in order, each stage's weights and summary saved and the
//! bundle rewritten after it.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};

use super::checkpoint::{load_tensors, save_tensors};
use super::export::{self, write_bundle};
use super::progress::Progress;
use super::random::stage_rng;
use super::run_dir::{RunDir, write_json};
use super::split::DataSplit;
use super::stage::StageContext;
use super::{TrainConfig, denoiser, qv, vae};
use crate::bundle::{MANIFEST_FILE, Manifest};
use crate::data::{Dataset, SegmentIndex, Statistics};
use crate::error::{Error, Result};

/// What a stage returns: its weights by network, and a JSON summary for the manifest.
pub struct StageOutcome {
    /// Network name → parameters.
    pub weights: HashMap<String, HashMap<String, Tensor>>,
    /// Stage summary (steps, losses, timings, checks).
    pub summary: serde_json::Value,
    /// Optimiser steps this invocation took (0 when a resumed stage was already finished).
    pub steps_run: u64,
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

/// Where and how a run trains: everything but the hyper-parameters.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The run directory (layout in [`super::run_dir`]).
    pub out: PathBuf,
    /// The dataset's name, recorded in the bundle.
    pub dataset_name: String,
    /// The stages to train.
    pub stages: Stages,
    /// Continue each stage from its checkpoint, if it has one.
    pub resume: bool,
    /// The device the networks train on (the bundle is written from the CPU either way).
    pub device: Device,
    /// Normalisation to train with instead of the dataset's own (a run seeded from a bundle:
    /// [`super::from_bundle`]).
    pub statistics: Option<Statistics>,
    /// Where the run's earlier-stage weights came from, recorded in the summary as `seeded_from`.
    pub seeded_from: Option<serde_json::Value>,
}

impl TrainOptions {
    /// All stages into `out`, from scratch, on the CPU, for a dataset named `dataset`.
    pub fn new(out: impl Into<PathBuf>) -> Self {
        Self {
            out: out.into(),
            dataset_name: "dataset".into(),
            stages: Stages::All,
            resume: false,
            device: Device::Cpu,
            statistics: None,
            seeded_from: None,
        }
    }

    /// The dataset's name.
    pub fn dataset_name(mut self, name: impl Into<String>) -> Self {
        self.dataset_name = name.into();
        self
    }

    /// The stages to train.
    pub fn stages(mut self, stages: Stages) -> Self {
        self.stages = stages;
        self
    }

    /// Whether to resume from checkpoints.
    pub fn resume(mut self, resume: bool) -> Self {
        self.resume = resume;
        self
    }

    /// The training device.
    pub fn device(mut self, device: Device) -> Self {
        self.device = device;
        self
    }

    /// Trains with a bundle's normalisation and records it as the run's seed (see
    /// [`super::from_bundle::seed_run`], which also writes the bundle's weights into `out`).
    pub fn seeded(mut self, seed: &super::from_bundle::BundleSeed) -> Self {
        self.statistics = Some(seed.statistics.clone());
        self.seeded_from = Some(seed.record.clone());
        self
    }
}

/// Trains the stages of `opts` with the hyper-parameters `cfg` on `data`; returns the manifest
/// of the bundle written to `OUT/bundle`. The configuration is checked ([`TrainConfig::validate`],
/// and against the bundle manifest's limits) and the dataset's segments indexed before anything
/// is written.
pub fn train(cfg: &TrainConfig, data: &Dataset, opts: &TrainOptions, progress: &mut dyn Progress) -> Result<Manifest> {
    let mut cfg = cfg.clone();
    cfg.set_dims(data.obs_dim(), data.act_dim());
    cfg.validate()?;
    let t0 = std::time::Instant::now();
    let seg = SegmentIndex::build(data, cfg.data.horizon, cfg.data.gamma, cfg.data.split.into())?
        .with_reward_shift(cfg.data.reward_shift)?;
    if seg.is_empty() {
        let reason = format!("{} leaves no segment in a dataset of {} transitions", cfg.data.horizon, data.len());
        return Err(Error::invalid("data.horizon", reason));
    }
    progress.message(&format!("{} segments of H = {} indexed in {:.2} s", seg.len(), cfg.data.horizon, t0.elapsed().as_secs_f64()));
    // Every segment but the validation ones trains (at least one of each from two segments on).
    let split = DataSplit::new(seg.len(), cfg.data.val_fraction, &mut stage_rng(cfg.seed, "split"));
    let stats = match &opts.statistics {
        Some(s) if s.obs_mean.len() != data.obs_dim() || s.act_mean.len() != data.act_dim() => {
            let reason = format!(
                "the given normalisation is for obs {} / act {}, the dataset has {} / {}",
                s.obs_mean.len(),
                s.act_mean.len(),
                data.obs_dim(),
                data.act_dim()
            );
            return Err(Error::invalid("dataset", reason));
        }
        Some(s) => s.clone(),
        None => Statistics::compute(data),
    };
    let out = opts.out.as_path();
    // The bundle written after each stage must pass the manifest's checks (name, sizes).
    export::manifest(&cfg, &stats, data, &opts.dataset_name).validate_structure(&out.join("bundle").join(MANIFEST_FILE))?;
    let run = RunDir::create(out)?;
    // Stage 2's advantage weights read stage 3's networks: refuse before stage 1 spends its time.
    if matches!(opts.stages, Stages::Diffusion | Stages::All) && cfg.diffusion.advantage_temperature > 0.0 {
        if let Some(p) = ["q", "value"].map(|n| run.weights(n)).into_iter().find(|p| !p.exists()) {
            let reason = "missing: diffusion.advantage_temperature > 0 weights stage 2 by stage 3's Q and V; seed the run from a bundle (diar train diffusion --from-bundle)";
            return Err(Error::Artifact { path: p, reason: reason.into() });
        }
    }
    write_json(&out.join("train_config.json"), &cfg)?;

    let summary_path = out.join("summary.json");
    let mut summary: serde_json::Value = std::fs::read(&summary_path)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or_else(|| serde_json::json!({}));
    if let Some(seed) = &opts.seeded_from {
        summary["seeded_from"] = seed.clone();
    }
    let finish = |o: StageOutcome, stage: &str, summary: &mut serde_json::Value, progress: &mut dyn Progress| -> Result<Manifest> {
        for (name, w) in &o.weights {
            save_tensors(&run.weights(name), w)?;
        }
        // A resumed stage that was already finished keeps the summary of the run that trained it
        // (its timings, and checks that ran on the same weights).
        if o.steps_run > 0 || !summary[stage].is_object() {
            summary[stage] = o.summary;
        }
        write_json(&summary_path, summary)?;
        plot_stage(&run, stage, progress);
        write_bundle(&cfg, &run, &stats, data, &opts.dataset_name, summary)
    };
    let load = |name: &str| -> Result<HashMap<String, Tensor>> {
        let p = run.weights(name);
        if !p.exists() {
            return Err(Error::Artifact { path: p, reason: "missing: train the stage that writes it first, or seed the run from a bundle (--from-bundle)".into() });
        }
        load_tensors(&p, &opts.device)
    };

    let mut ctx = StageContext {
        cfg: &cfg,
        seg: &seg,
        stats: &stats,
        split: &split,
        run: &run,
        device: &opts.device,
        resume: opts.resume,
        progress,
    };
    let mut manifest = None;
    if matches!(opts.stages, Stages::Vae | Stages::All) {
        let o = vae::train(&mut ctx)?;
        manifest = Some(finish(o, "vae", &mut summary, ctx.progress)?);
    }
    if matches!(opts.stages, Stages::Diffusion | Stages::All) {
        let critic = if cfg.diffusion.advantage_temperature > 0.0 { Some((load("q")?, load("value")?)) } else { None };
        let o = denoiser::train(&mut ctx, &load("skill")?, critic.as_ref().map(|(q, v)| (q, v)))?;
        manifest = Some(finish(o, "diffusion", &mut summary, ctx.progress)?);
    }
    if matches!(opts.stages, Stages::Qv | Stages::All) {
        let o = qv::train(&mut ctx, &load("skill")?, &load("denoiser")?)?;
        manifest = Some(finish(o, "qv", &mut summary, ctx.progress)?);
    }
    match manifest {
        Some(m) => Ok(m),
        None => write_bundle(&cfg, &run, &stats, data, &opts.dataset_name, &summary),
    }
}

/// Draws `OUT/plots/STAGE.png` from the stage's metrics log (with the `plot` feature); a plot
/// that cannot be drawn is reported, not an error: the trained weights matter more.
fn plot_stage(run: &RunDir, stage: &str, progress: &mut dyn Progress) {
    #[cfg(feature = "plot")]
    {
        let out = run.root().join("plots").join(format!("{stage}.png"));
        match super::plot::loss_curves(stage, &run.metrics(stage), &out) {
            Ok(n) => progress.message(&format!("loss curves: {} ({n} panels)", out.display())),
            Err(e) => progress.message(&format!("loss curves of {stage} not drawn: {e}")),
        }
    }
    #[cfg(not(feature = "plot"))]
    let _ = (run, stage, progress);
}
