//! Run infrastructure shared by the stages: output layout, progress reporting, metric logs,
//! resumable checkpoints and seeded RNGs.
//!
//! ```text
//! OUT/
//!   bundle/                the servable bundle (updated after each stage)
//!   checkpoints/<stage>/   latest.safetensors, best.safetensors, optimizer*.safetensors, state.json
//!   metrics/<stage>.jsonl  one JSON object per logged step
//!   plots/<stage>.png      loss curves, drawn when the stage ends (feature `plot`)
//!   train_config.json      the resolved configuration
//! ```

use std::collections::HashMap;
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use crate::error::{Error, Result};

/// Receives progress events (the CLI draws progress bars; tests ignore them).
pub trait Progress {
    /// A stage begins: `total` steps, resuming at `start`.
    fn stage_start(&mut self, stage: &str, total: u64, start: u64);
    /// A step finished, with current metrics.
    fn step(&mut self, step: u64, metrics: &[(&str, f64)]);
    /// A free-form message.
    fn message(&mut self, msg: &str);
    /// The stage finished.
    fn stage_end(&mut self);
}

/// Ignores every event.
pub struct Silent;

impl Progress for Silent {
    fn stage_start(&mut self, _: &str, _: u64, _: u64) {}
    fn step(&mut self, _: u64, _: &[(&str, f64)]) {}
    fn message(&mut self, _: &str) {}
    fn stage_end(&mut self) {}
}

fn io(path: &Path) -> impl FnOnce(std::io::Error) -> Error + '_ {
    move |e| Error::Config(format!("{}: {e}", path.display()))
}

/// The output directory of a run.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Creates (or reopens) `root`.
    pub fn create(root: &Path) -> Result<Self> {
        for sub in ["checkpoints", "metrics", "bundle"] {
            std::fs::create_dir_all(root.join(sub)).map_err(io(root))?;
        }
        Ok(Self { root: root.to_path_buf() })
    }

    /// The run directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The bundle directory.
    pub fn bundle(&self) -> PathBuf {
        self.root.join("bundle")
    }

    /// A stage's checkpoint directory (created).
    pub fn checkpoints(&self, stage: &str) -> Result<PathBuf> {
        let p = self.root.join("checkpoints").join(stage);
        std::fs::create_dir_all(&p).map_err(io(&p))?;
        Ok(p)
    }

    /// A stage's metric log.
    pub fn metrics(&self, stage: &str) -> PathBuf {
        self.root.join("metrics").join(format!("{stage}.jsonl"))
    }
}

/// Append-only JSONL metric log; on resume, entries past the checkpoint are dropped.
pub struct MetricsLog {
    out: BufWriter<File>,
}

impl MetricsLog {
    /// Opens `path`, keeping only entries with `step ≤ keep_until` (all when starting fresh,
    /// `keep_until = 0` truncates).
    pub fn open(path: &Path, keep_until: u64) -> Result<Self> {
        let mut kept = Vec::new();
        if keep_until > 0 && path.exists() {
            let f = File::open(path).map_err(io(path))?;
            for line in BufReader::new(f).lines() {
                let line = line.map_err(io(path))?;
                let step = serde_json::from_str::<serde_json::Value>(&line)
                    .ok()
                    .and_then(|v| v.get("step").and_then(|s| s.as_u64()));
                if step.is_some_and(|s| s <= keep_until) {
                    kept.push(line);
                }
            }
        }
        let f = OpenOptions::new().create(true).write(true).truncate(true).open(path).map_err(io(path))?;
        let mut out = BufWriter::new(f);
        for line in kept {
            writeln!(out, "{line}").map_err(io(path))?;
        }
        Ok(Self { out })
    }

    /// Writes one entry.
    pub fn log(&mut self, step: u64, metrics: &[(&str, f64)]) -> Result<()> {
        let mut obj = serde_json::Map::new();
        obj.insert("step".into(), step.into());
        for (k, v) in metrics {
            obj.insert((*k).into(), serde_json::Value::from(*v));
        }
        writeln!(self.out, "{}", serde_json::Value::Object(obj)).map_err(|e| Error::Config(e.to_string()))?;
        self.out.flush().map_err(|e| Error::Config(e.to_string()))
    }
}

/// Reads a metric log back (for plots and summaries).
pub fn read_metrics(path: &Path) -> Result<Vec<serde_json::Map<String, serde_json::Value>>> {
    let f = File::open(path).map_err(io(path))?;
    let mut out = Vec::new();
    for line in BufReader::new(f).lines() {
        let line = line.map_err(io(path))?;
        if let Ok(serde_json::Value::Object(m)) = serde_json::from_str(&line) {
            out.push(m);
        }
    }
    Ok(out)
}

/// A stage's RNG: ChaCha8 keyed by the run seed and the stage, resumable by word position.
pub fn stage_rng(seed: u64, stage: &str) -> ChaCha8Rng {
    let mut key = seed;
    for b in stage.bytes() {
        key = key.wrapping_mul(0x100_0000_01b3).wrapping_add(u64::from(b));
    }
    ChaCha8Rng::seed_from_u64(key)
}

/// The non-tensor part of a stage checkpoint.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
pub struct CheckpointState {
    /// Optimiser steps completed.
    pub step: u64,
    /// Position of the stage RNG.
    pub rng_word_pos: u128,
    /// Best validation loss so far.
    pub best_val: Option<f64>,
    /// Step of the best validation loss.
    pub best_step: Option<u64>,
    /// Stage-specific extras (e.g. PER's max priority).
    pub extra: serde_json::Value,
}

/// Saves tensors (safetensors) atomically.
pub fn save_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let tmp = path.with_extension("tmp");
    candle_core::safetensors::save(tensors, &tmp)?;
    std::fs::rename(&tmp, path).map_err(io(path))
}

/// Loads tensors saved by [`save_tensors`].
pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    Ok(candle_core::safetensors::load(path, &Device::Cpu)?)
}

/// Writes a checkpoint: `latest.safetensors` per model group, optimiser states, `state.json`
/// (written last, so a checkpoint is complete iff its state.json names it).
pub fn save_checkpoint(
    dir: &Path,
    models: &[(&str, &VarMap)],
    optimizers: &[(&str, &Adam)],
    extra_tensors: &[(&str, HashMap<String, Tensor>)],
    state: &CheckpointState,
) -> Result<()> {
    for (name, vm) in models {
        save_tensors(&dir.join(format!("{name}.safetensors")), &crate::nn::init::varmap_tensors(vm))?;
    }
    let mut steps = serde_json::Map::new();
    for (name, opt) in optimizers {
        let (t, s) = opt.state();
        save_tensors(&dir.join(format!("optimizer-{name}.safetensors")), &t)?;
        steps.insert((*name).into(), s.into());
    }
    for (name, t) in extra_tensors {
        save_tensors(&dir.join(format!("{name}.safetensors")), t)?;
    }
    let mut st = serde_json::to_value(state).map_err(|e| Error::Config(e.to_string()))?;
    st["optimizer_steps"] = serde_json::Value::Object(steps);
    let path = dir.join("state.json");
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, serde_json::to_vec_pretty(&st).map_err(|e| Error::Config(e.to_string()))?).map_err(io(&tmp))?;
    std::fs::rename(&tmp, &path).map_err(io(&path))
}

/// Restores a checkpoint written by [`save_checkpoint`] into the given varmaps and optimisers;
/// `None` when the directory holds no complete checkpoint.
pub fn load_checkpoint(
    dir: &Path,
    models: &[(&str, &VarMap)],
    optimizers: &mut [(&str, &mut Adam)],
) -> Result<Option<CheckpointState>> {
    let path = dir.join("state.json");
    if !path.exists() {
        return Ok(None);
    }
    let raw: serde_json::Value =
        serde_json::from_slice(&std::fs::read(&path).map_err(io(&path))?).map_err(|e| Error::Config(e.to_string()))?;
    let state: CheckpointState = serde_json::from_value(raw.clone()).map_err(|e| Error::Config(e.to_string()))?;
    for (name, vm) in models {
        let t = load_tensors(&dir.join(format!("{name}.safetensors")))?;
        set_varmap(vm, &t)?;
    }
    for (name, opt) in optimizers.iter_mut() {
        let t = load_tensors(&dir.join(format!("optimizer-{name}.safetensors")))?;
        let step = raw["optimizer_steps"][*name].as_u64().unwrap_or(0);
        opt.load_state(&t, step)?;
    }
    Ok(Some(state))
}

/// Copies `tensors` into the variables of `vm` (names and shapes must match).
pub fn set_varmap(vm: &VarMap, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let vars = vm.data().lock().expect("varmap lock poisoned. This is a bug.");
    for (name, var) in vars.iter() {
        let t = tensors.get(name).ok_or_else(|| Error::Config(format!("checkpoint lacks {name}")))?;
        var.set(t)?;
    }
    Ok(())
}
