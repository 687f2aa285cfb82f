//! Tensor files and resumable stage checkpoints.
//!
//! A stage's checkpoint directory holds `NAME.safetensors` per network (the latest weights),
//! `best-NAME.safetensors` (the weights of the best evaluation so far), `optimizer-NAME.safetensors`
//! per optimiser, stage-specific extras (Q/V's target network and PER priorities) and
//! `state.json`, written last: a checkpoint is complete iff its state.json exists.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

use super::adam::Adam;
use crate::error::{Error, Result};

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
    /// Seconds the step loop ran for the steps done, summed over every invocation that took
    /// them (0 in checkpoints written before this field existed).
    #[serde(default)]
    pub seconds: f64,
}

/// Saves tensors (safetensors, any device) atomically.
pub fn save_tensors(path: &Path, tensors: &HashMap<String, Tensor>) -> Result<()> {
    let bytes = safetensors::tensor::serialize(tensors.iter().map(|(k, t)| (k.as_str(), t)), None)
        .map_err(|e| Error::Artifact { path: path.to_path_buf(), reason: format!("cannot be serialised: {e}") })?;
    let tmp = path.with_extension("tmp");
    std::fs::write(&tmp, bytes).map_err(Error::io(&tmp))?;
    std::fs::rename(&tmp, path).map_err(Error::io(path))
}

/// Loads tensors saved by [`save_tensors`] onto `device`.
pub fn load_tensors(path: &Path, device: &Device) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, device).map_err(|e| Error::Artifact { path: path.to_path_buf(), reason: e.to_string() })
}

/// The tensor `name` of a file's tensors, or an [`Error::Artifact`] naming the file.
pub fn tensor<'t>(tensors: &'t HashMap<String, Tensor>, name: &str, path: &Path) -> Result<&'t Tensor> {
    tensors.get(name).ok_or_else(|| Error::Artifact { path: path.to_path_buf(), reason: format!("lacks tensor {name}") })
}

/// What a checkpoint holds besides its state: networks and optimisers by name (each borrowed
/// from the stage), and extra tensor files.
pub struct CheckpointParts<'s> {
    /// Networks: `NAME.safetensors`.
    pub networks: Vec<(&'static str, &'s VarMap)>,
    /// Optimisers: `optimizer-NAME.safetensors`, their step counts in state.json.
    pub optimizers: Vec<(&'static str, &'s mut Adam)>,
}

/// Writes a checkpoint: the networks' weights, the optimiser states, `extra_tensors`, and
/// `state.json` last.
pub fn save_checkpoint(
    dir: &Path,
    parts: &CheckpointParts<'_>,
    extra_tensors: &[(&str, HashMap<String, Tensor>)],
    state: &CheckpointState,
) -> Result<()> {
    for (name, vm) in &parts.networks {
        save_tensors(&dir.join(format!("{name}.safetensors")), &crate::nn::init::varmap_tensors(vm))?;
    }
    let mut steps = serde_json::Map::new();
    for (name, opt) in &parts.optimizers {
        let (t, s) = opt.state();
        save_tensors(&dir.join(format!("optimizer-{name}.safetensors")), &t)?;
        steps.insert((*name).into(), s.into());
    }
    for (name, t) in extra_tensors {
        save_tensors(&dir.join(format!("{name}.safetensors")), t)?;
    }
    let path = dir.join("state.json");
    let mut st = serde_json::to_value(state).map_err(Error::json(path.display()))?;
    st["optimizer_steps"] = serde_json::Value::Object(steps);
    let tmp = path.with_extension("tmp");
    super::run_dir::write_json(&tmp, &st)?;
    std::fs::rename(&tmp, &path).map_err(Error::io(&path))
}

/// A complete checkpoint on disk, read back.
pub struct SavedCheckpoint {
    dir: PathBuf,
    /// Its state.
    pub state: CheckpointState,
    optimizer_steps: serde_json::Value,
}

impl SavedCheckpoint {
    /// Reads the checkpoint of `dir`; `None` when the directory holds no complete checkpoint.
    pub fn read(dir: &Path) -> Result<Option<Self>> {
        let path = dir.join("state.json");
        if !path.exists() {
            return Ok(None);
        }
        let raw: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&path).map_err(Error::io(&path))?).map_err(Error::json(path.display()))?;
        let state: CheckpointState = serde_json::from_value(raw.clone()).map_err(Error::json(path.display()))?;
        Ok(Some(Self { dir: dir.to_path_buf(), state, optimizer_steps: raw["optimizer_steps"].clone() }))
    }

    /// The checkpoint's tensor file `NAME.safetensors` on `device`, with its path.
    pub fn tensors(&self, name: &str, device: &Device) -> Result<(PathBuf, HashMap<String, Tensor>)> {
        let path = self.dir.join(format!("{name}.safetensors"));
        let t = load_tensors(&path, device)?;
        Ok((path, t))
    }

    /// Copies the saved networks and optimiser states into `parts`.
    pub fn restore(&self, parts: &mut CheckpointParts<'_>, device: &Device) -> Result<()> {
        for (name, vm) in &parts.networks {
            let (path, t) = self.tensors(name, device)?;
            set_varmap(vm, &t, &path)?;
        }
        for (name, opt) in parts.optimizers.iter_mut() {
            let (_, t) = self.tensors(&format!("optimizer-{name}"), device)?;
            let step = self.optimizer_steps[*name].as_u64().unwrap_or(0);
            opt.load_state(&t, step)?;
        }
        Ok(())
    }
}

/// Copies `tensors` (read from `path`) into the variables of `vm` (names and shapes must match).
pub fn set_varmap(vm: &VarMap, tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    let vars = vm.data().lock().expect("varmap lock poisoned. This is a bug.");
    for (name, var) in vars.iter() {
        var.set(tensor(tensors, name, path)?)?;
    }
    Ok(())
}
