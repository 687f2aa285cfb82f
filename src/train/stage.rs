//! The loop every training stage runs in: resume, steps, evaluation and best weights, metric
//! logs, progress and checkpoints. A stage supplies its step, its evaluation and what its
//! checkpoint holds ([`Stage`]); [`run_stage`] does the rest, the same way for all three.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;

use super::checkpoint::{CheckpointParts, CheckpointState, SavedCheckpoint, load_tensors, save_checkpoint, save_tensors};
use super::progress::Progress;
use super::random::stage_rng;
use super::run_dir::{MetricsLog, RunDir};
use super::split::DataSplit;
use super::{StageOutcome, TrainConfig};
use crate::data::{SegmentIndex, Statistics};
use crate::error::{Error, Result};
use crate::nn::init::varmap_tensors;

/// Everything a stage trains from and writes to.
pub struct StageContext<'a> {
    /// The resolved configuration (dimensions filled in, validated).
    pub cfg: &'a TrainConfig,
    /// The dataset's H-step segments.
    pub seg: &'a SegmentIndex<'a>,
    /// Observation statistics (networks see normalised observations).
    pub stats: &'a Statistics,
    /// The run's training/validation split of the segments.
    pub split: &'a DataSplit,
    /// The output directory.
    pub run: &'a RunDir,
    /// Where the networks live and compute.
    pub device: &'a Device,
    /// Continue from the stage's checkpoint, if it has one.
    pub resume: bool,
    /// Progress events.
    pub progress: &'a mut dyn Progress,
}

/// Metrics of one step, by name.
pub type Metrics = Vec<(&'static str, f64)>;

/// How long a stage runs and how often it evaluates and checkpoints (it also does both at the
/// last step).
#[derive(Debug, Clone, Copy)]
pub struct Cadence {
    /// Optimiser steps in all.
    pub total: u64,
    /// Evaluate every this many steps.
    pub eval_every: u64,
    /// Checkpoint every this many steps.
    pub checkpoint_every: u64,
}

impl Cadence {
    /// The steps of `epochs` passes over `items` training items in batches of `batch`, capped
    /// at `max_steps` (0 = no cap).
    pub fn epoch_steps(items: usize, batch: usize, epochs: f64, max_steps: u64) -> u64 {
        let per_epoch = (items as f64 / batch as f64).ceil();
        let total = (epochs * per_epoch).ceil() as u64;
        if max_steps > 0 { total.min(max_steps) } else { total }
    }
}

/// A training stage as [`run_stage`] drives it.
pub trait Stage {
    /// The stage's name: its checkpoint folder, metrics log, RNG stream and summary key.
    const NAME: &'static str;

    /// Steps and intervals.
    fn cadence(&self) -> Cadence;

    /// One optimiser step, `done` steps having been taken before it; returns the step's metrics.
    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics>;

    /// The validation metric (lower is better), or `None` when there is nothing to evaluate.
    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>>;

    /// Whether the stage keeps the weights of its best evaluation (`best-NAME.safetensors`)
    /// instead of its last ones.
    fn keeps_best(&self) -> bool {
        true
    }

    /// The networks and optimisers a checkpoint holds.
    fn parts(&mut self) -> CheckpointParts<'_>;

    /// Extra tensor files of a checkpoint and the JSON extra of its state.
    fn extra_state(&self) -> Result<(Vec<(&'static str, HashMap<String, Tensor>)>, serde_json::Value)> {
        Ok((Vec::new(), serde_json::Value::Null))
    }

    /// Restores what [`Stage::extra_state`] saved.
    fn restore_extra(&mut self, _saved: &SavedCheckpoint) -> Result<()> {
        Ok(())
    }
}

/// What a finished [`run_stage`] leaves.
pub struct StageRun {
    /// The final checkpoint state (steps, best evaluation).
    pub state: CheckpointState,
    /// The kept weights by network: the best evaluation's where the stage keeps them and has
    /// them, else the last step's.
    pub weights: HashMap<String, HashMap<String, Tensor>>,
    /// When this invocation's step loop began.
    pub started: Instant,
    /// Steps this invocation took (0: the checkpoint was already at the last step).
    pub steps_run: u64,
    /// Step-loop seconds of the steps before this invocation (from the checkpoint).
    pub seconds_before: f64,
}

impl StageRun {
    /// The stage outcome with the summary fields every stage reports (`steps`, `best_step`,
    /// `seconds`, `device`) added to `summary`, the best evaluation under `best_key`. `seconds`
    /// is the step loop's time over every invocation that took the steps, not just this one.
    pub fn outcome(self, best_key: &str, mut summary: serde_json::Value, device: &Device) -> StageOutcome {
        summary["steps"] = self.state.step.into();
        summary[best_key] = self.state.best_val.into();
        summary["best_step"] = self.state.best_step.into();
        summary["seconds"] = (self.seconds_before + self.started.elapsed().as_secs_f64()).into();
        summary["device"] = device_name(device).into();
        StageOutcome { weights: self.weights, summary, steps_run: self.steps_run }
    }
}

/// `cpu`, `cuda:N` or `metal:N`.
pub fn device_name(device: &Device) -> String {
    match device.location() {
        candle_core::DeviceLocation::Cpu => "cpu".into(),
        candle_core::DeviceLocation::Cuda { gpu_id } => format!("cuda:{gpu_id}"),
        candle_core::DeviceLocation::Metal { gpu_id } => format!("metal:{gpu_id}"),
    }
}

/// `value`, or [`Error::Diverged`] when it is not finite.
pub fn finite(stage: &'static str, what: &str, value: f64, step: u64) -> Result<f64> {
    if value.is_finite() { Ok(value) } else { Err(Error::Diverged { stage, what: what.into(), value, step }) }
}

/// A scalar tensor's value.
pub fn scalar(t: &Tensor) -> Result<f64> {
    Ok(f64::from(t.to_scalar::<f32>()?))
}

/// Runs `stage` to its last step: resumes from its checkpoint when asked, logs every 10th step
/// and every evaluation, keeps the best evaluation's weights, checkpoints on its cadence.
pub fn run_stage<S: Stage>(ctx: &mut StageContext<'_>, stage: &mut S) -> Result<StageRun> {
    let ckpt = ctx.run.checkpoints(S::NAME)?;
    let best_path = |name: &str| ckpt.join(format!("best-{name}.safetensors"));
    let mut rng = stage_rng(ctx.cfg.seed, S::NAME);
    let mut state = CheckpointState::default();
    if ctx.resume
        && let Some(saved) = SavedCheckpoint::read(&ckpt)?
    {
        saved.restore(&mut stage.parts(), ctx.device)?;
        stage.restore_extra(&saved)?;
        rng.set_word_pos(saved.state.rng_word_pos);
        state = saved.state;
    }
    let cadence = stage.cadence();
    let mut log = MetricsLog::open(&ctx.run.metrics(S::NAME), state.step)?;
    ctx.progress.stage_start(S::NAME, cadence.total, state.step);
    let started = Instant::now();
    let (first_step, seconds_before) = (state.step, state.seconds);
    while state.step < cadence.total {
        let mut metrics = stage.step(state.step, &mut rng)?;
        state.step += 1;
        let due = |every: u64| state.step % every == 0 || state.step == cadence.total;
        let mut evaluated = false;
        if due(cadence.eval_every)
            && let Some((name, val)) = stage.evaluate()?
        {
            evaluated = true;
            metrics.push((name, val));
            if stage.keeps_best() && state.best_val.is_none_or(|b| val < b) {
                state.best_val = Some(val);
                state.best_step = Some(state.step);
                for (name, vm) in stage.parts().networks {
                    save_tensors(&best_path(name), &varmap_tensors(vm))?;
                }
            }
        }
        metrics.push(("elapsed_s", started.elapsed().as_secs_f64()));
        if state.step % 10 == 0 || evaluated || state.step == cadence.total {
            log.log(state.step, &metrics)?;
        }
        ctx.progress.step(state.step, &metrics);
        if due(cadence.checkpoint_every) {
            state.rng_word_pos = rng.get_word_pos();
            state.seconds = seconds_before + started.elapsed().as_secs_f64();
            let (tensors, extra) = stage.extra_state()?;
            state.extra = extra;
            save_checkpoint(&ckpt, &stage.parts(), &tensors, &state)?;
        }
    }
    ctx.progress.stage_end();
    let keeps_best = stage.keeps_best();
    let networks = stage.parts().networks;
    let use_best = keeps_best && networks.iter().all(|(name, _)| best_path(name).exists());
    let mut weights = HashMap::new();
    for (name, vm) in networks {
        let w = if use_best { load_tensors(&best_path(name), ctx.device)? } else { varmap_tensors(vm) };
        weights.insert(name.to_string(), w);
    }
    Ok(StageRun { steps_run: state.step - first_step, state, weights, started, seconds_before })
}
