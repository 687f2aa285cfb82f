//! Adam with inspectable state, so training can resume exactly.
//!
//! candle-nn's `AdamW` keeps its moments private; resuming a run needs them. This is the
//! standard Adam update (Kingma & Ba), with optional decoupled weight decay and global-norm
//! gradient clipping:
//! `m ← β₁m + (1−β₁)g`, `v ← β₂v + (1−β₂)g²`, `θ ← θ − lr·(m/(1−β₁ᵗ)) / (√(v/(1−β₂ᵗ)) + ε)`.

use std::collections::HashMap;

use candle_core::backprop::GradStore;
use candle_core::{Result, Tensor, Var};
use candle_nn::VarMap;
use serde::{Deserialize, Serialize};

/// Adam hyper-parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// β₁.
    pub beta1: f64,
    /// β₂.
    pub beta2: f64,
    /// ε.
    pub eps: f64,
    /// Decoupled weight decay (0 = plain Adam, as the paper).
    pub weight_decay: f64,
    /// Clip the global gradient norm to this value (0 = off).
    pub clip_grad_norm: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0, clip_grad_norm: 0.0 }
    }
}

/// Adam over the variables of one `VarMap`, keyed by variable name.
pub struct Adam {
    cfg: AdamConfig,
    vars: Vec<(String, Var)>,
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    step: u64,
}

impl Adam {
    /// Creates the optimiser for every variable of `varmap` (sorted by name).
    pub fn new(varmap: &VarMap, cfg: AdamConfig) -> Result<Self> {
        let data = varmap.data().lock().expect("varmap lock poisoned. This is a bug.");
        let mut vars: Vec<(String, Var)> = data.iter().map(|(k, v)| (k.clone(), v.clone())).collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        let m = vars.iter().map(|(_, v)| v.zeros_like()).collect::<Result<_>>()?;
        let v = vars.iter().map(|(_, v)| v.zeros_like()).collect::<Result<_>>()?;
        Ok(Self { cfg, vars, m, v, step: 0 })
    }

    /// Current learning rate.
    pub fn lr(&self) -> f64 {
        self.cfg.lr
    }

    /// Sets the learning rate (schedulers).
    pub fn set_lr(&mut self, lr: f64) {
        self.cfg.lr = lr;
    }

    /// Steps taken.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Back-propagates `loss` and applies one update; returns the global gradient norm (before
    /// clipping). Variables without a gradient are left unchanged.
    pub fn backward_step(&mut self, loss: &Tensor) -> Result<f64> {
        let grads = loss.backward()?;
        self.step_with(&grads)
    }

    /// Applies one update from precomputed gradients.
    pub fn step_with(&mut self, grads: &GradStore) -> Result<f64> {
        let mut sq = 0f64;
        for (_, var) in &self.vars {
            if let Some(g) = grads.get(var.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        let scale = if self.cfg.clip_grad_norm > 0.0 && norm > self.cfg.clip_grad_norm {
            self.cfg.clip_grad_norm / (norm + 1e-12)
        } else {
            1.0
        };
        self.step += 1;
        let (b1, b2) = (self.cfg.beta1, self.cfg.beta2);
        let bc1 = 1.0 - b1.powi(self.step as i32);
        let bc2 = 1.0 - b2.powi(self.step as i32);
        for (i, (_, var)) in self.vars.iter().enumerate() {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let g = if scale != 1.0 { (g * scale)? } else { g.clone() };
            let m = ((&self.m[i] * b1)? + (&g * (1.0 - b1))?)?;
            let v = ((&self.v[i] * b2)? + (g.sqr()? * (1.0 - b2))?)?;
            let update = ((&m / bc1)? / ((&v / bc2)?.sqrt()? + self.cfg.eps)?)?;
            let mut theta = var.as_tensor().clone();
            if self.cfg.weight_decay > 0.0 {
                theta = (theta * (1.0 - self.cfg.lr * self.cfg.weight_decay))?;
            }
            var.set(&(theta - (update * self.cfg.lr)?)?.detach())?;
            self.m[i] = m.detach();
            self.v[i] = v.detach();
        }
        Ok(norm)
    }

    /// The optimiser state as named tensors (`m.<var>`, `v.<var>`) plus the step count.
    pub fn state(&self) -> (HashMap<String, Tensor>, u64) {
        let mut out = HashMap::new();
        for (i, (name, _)) in self.vars.iter().enumerate() {
            out.insert(format!("m.{name}"), self.m[i].clone());
            out.insert(format!("v.{name}"), self.v[i].clone());
        }
        (out, self.step)
    }

    /// Restores a state saved by [`Adam::state`].
    pub fn load_state(&mut self, state: &HashMap<String, Tensor>, step: u64) -> Result<()> {
        for (i, (name, var)) in self.vars.iter().enumerate() {
            let m = state.get(&format!("m.{name}")).ok_or_else(|| candle_core::Error::Msg(format!("optimizer state lacks m.{name}")))?;
            let v = state.get(&format!("v.{name}")).ok_or_else(|| candle_core::Error::Msg(format!("optimizer state lacks v.{name}")))?;
            if m.dims() != var.dims() || v.dims() != var.dims() {
                candle_core::bail!("optimizer state for {name} has the wrong shape")
            }
            self.m[i] = m.to_device(var.device())?;
            self.v[i] = v.to_device(var.device())?;
        }
        self.step = step;
        Ok(())
    }
}
