//! The three networks both baselines train, their optimisers and target copies, and the
//! checkpoint plumbing they share.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};

use crate::error::{Error, Result};
use crate::models::{Actor, TwinQ, ValueNet};
use crate::nn::init::{reseed_varmap, varmap_tensors};
use crate::train::TrainConfig;
use crate::train::adam::Adam;
use crate::train::checkpoint::{CheckpointParts, SavedCheckpoint};

/// π, twin Q and V with their Adams, and the target twins θ̄.
pub(super) struct Nets {
    pub(super) device: Device,
    pub(super) actor: Actor,
    pub(super) q: TwinQ,
    pub(super) v: ValueNet,
    pub(super) actor_vm: VarMap,
    pub(super) q_vm: VarMap,
    pub(super) v_vm: VarMap,
    pub(super) adam_actor: Adam,
    pub(super) adam_q: Adam,
    pub(super) adam_v: Adam,
    /// Target twins θ̄ (Polyak-averaged).
    pub(super) target_q: HashMap<String, Tensor>,
}

impl Nets {
    /// Seeded networks of `cfg.baseline.models` on `device`.
    pub(super) fn new(cfg: &TrainConfig, device: &Device) -> Result<Self> {
        let m = &cfg.baseline.models;
        let (actor_vm, q_vm, v_vm) = (VarMap::new(), VarMap::new(), VarMap::new());
        let actor = Actor::new(&m.actor, VarBuilder::from_varmap(&actor_vm, DType::F32, device))?;
        let q = TwinQ::new(&m.q, VarBuilder::from_varmap(&q_vm, DType::F32, device))?;
        let v = ValueNet::new(&m.value, VarBuilder::from_varmap(&v_vm, DType::F32, device))?;
        reseed_varmap(&actor_vm, |vb| Actor::new(&m.actor, vb), cfg.seed ^ 0x1a)?;
        reseed_varmap(&q_vm, |vb| TwinQ::new(&m.q, vb), cfg.seed ^ 0x1b)?;
        reseed_varmap(&v_vm, |vb| ValueNet::new(&m.value, vb), cfg.seed ^ 0x1c)?;
        let adam = &cfg.baseline.adam;
        Ok(Self {
            device: device.clone(),
            adam_actor: Adam::new(&actor_vm, adam.clone())?,
            adam_q: Adam::new(&q_vm, adam.clone())?,
            adam_v: Adam::new(&v_vm, adam.clone())?,
            target_q: varmap_tensors(&q_vm),
            actor,
            q,
            v,
            actor_vm,
            q_vm,
            v_vm,
        })
    }

    /// The target twins as a network.
    pub(super) fn target_twins(&self, cfg: &TrainConfig) -> Result<TwinQ> {
        Ok(TwinQ::new(&cfg.baseline.models.q, VarBuilder::from_tensors(self.target_q.clone(), DType::F32, &self.device))?)
    }

    /// The networks and optimisers a checkpoint holds.
    pub(super) fn parts(&mut self) -> CheckpointParts<'_> {
        CheckpointParts {
            networks: vec![("actor", &self.actor_vm), ("q", &self.q_vm), ("value", &self.v_vm)],
            optimizers: vec![("actor", &mut self.adam_actor), ("q", &mut self.adam_q), ("value", &mut self.adam_v)],
        }
    }
}

/// Restores the target copy `name` of `online` from a checkpoint, refusing one whose tensors
/// are not exactly the online network's.
pub(super) fn restore_target(saved: &SavedCheckpoint, name: &str, online: &VarMap, device: &Device) -> Result<HashMap<String, Tensor>> {
    let (path, target) = saved.tensors(name, device)?;
    let online = varmap_tensors(online);
    if let Some(k) = online.keys().find(|k| target.get(*k).is_none_or(|t| t.dims() != online[*k].dims())) {
        return Err(Error::Artifact { path, reason: format!("lacks {k} of the online network, or holds it in another shape") });
    }
    if let Some(k) = target.keys().find(|k| !online.contains_key(*k)) {
        return Err(Error::Artifact { path, reason: format!("holds {k}, which the online network lacks") });
    }
    Ok(target)
}
