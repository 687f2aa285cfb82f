//! TD3+BC (Fujimoto & Gu, NeurIPS 2021), as CORL implements it. Each step, on one uniform batch
//! of transitions (s, a, r, s', done):
//! * **Q**: `a' = clip(π̄(s') + clip(ε, ±c), −1, 1)`, ε ~ N(0, σ²),
//!   `y = r + γ·(1 − done)·min(Q̄1, Q̄2)(s', a')`, `L_Q = ½·mean[(Q1 − y)² + (Q2 − y)²]`;
//! * every `policy_delay` steps, **π**: `L_π = −λ·mean Q1(s, π(s)) + mean ‖π(s) − a‖²` with
//!   λ = α / mean|Q1(s, π(s))| (not differentiated), then Polyak on Q̄ and π̄;
//! * **V** (not part of TD3+BC; the served policy reports V and the bundle kind carries one):
//!   `L_V = mean (min(Q̄1, Q̄2)(s, π(s)) − V(s))²`.

use std::collections::HashMap;

use candle_core::{DType, Module, Tensor};
use candle_nn::VarBuilder;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use super::nets::{Nets, restore_target};
use crate::error::Result;
use crate::models::Actor;
use crate::nn::init::varmap_tensors;
use crate::train::TrainConfig;
use crate::train::batch::take_rows as take;
use crate::train::checkpoint::{CheckpointParts, SavedCheckpoint};
use crate::train::qv::buffer::Buffer;
use crate::train::ema::polyak;
use crate::train::stage::{Cadence, Metrics, Stage, finite, scalar};

/// The TD3+BC stage.
pub(super) struct Td3bc<'a> {
    cfg: &'a TrainConfig,
    nets: Nets,
    buf: Buffer,
    val: Buffer,
    /// Target actor π̄.
    target_actor: HashMap<String, Tensor>,
    last_pi: (f64, f64),
    ema: [f64; 3],
    last_val_td: Option<f64>,
}

impl<'a> Td3bc<'a> {
    pub(super) fn new(cfg: &'a TrainConfig, nets: Nets, buf: Buffer, val: Buffer) -> Self {
        let target_actor = varmap_tensors(&nets.actor_vm);
        Self { cfg, nets, buf, val, target_actor, last_pi: (0.0, 0.0), ema: [0.0; 3], last_val_td: None }
    }

    /// Smoothed final losses and values, for the run summary.
    pub(super) fn summary(&self) -> serde_json::Value {
        serde_json::json!({
            "algorithm": "td3bc",
            "final_loss_q_ema": self.ema[0],
            "final_loss_v_ema": self.ema[1],
            "final_v_mean_ema": self.ema[2],
            "final_bc_mse": self.last_pi.1,
            "final_val_td": self.last_val_td,
        })
    }
}

impl Stage for Td3bc<'_> {
    const NAME: &'static str = "td3bc";

    fn cadence(&self) -> Cadence {
        let b = &self.cfg.baseline;
        Cadence { total: b.steps, eval_every: b.eval_every, checkpoint_every: b.checkpoint_every }
    }

    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics> {
        let b = &self.cfg.baseline;
        let dev = self.nets.device.clone();
        let target_q = self.nets.target_twins(self.cfg)?;
        let target_pi = Actor::new(&b.models.actor, VarBuilder::from_tensors(self.target_actor.clone(), DType::F32, &dev))?;
        let n = b.batch;
        let idx: Vec<usize> = (0..n).map(|_| rng.random_range(0..self.buf.len)).collect();
        let (s, a) = self.buf.rows(&idx, &dev)?;
        let next = take(&self.buf.next, self.buf.obs, &idx, &dev)?;
        let r = take(&self.buf.returns, 1, &idx, &dev)?.squeeze(1)?;
        let d = take(&self.buf.done, 1, &idx, &dev)?.squeeze(1)?;

        // Q: clipped double-Q at the smoothed target action.
        let act = self.buf.latent;
        let eps: Vec<f32> = (0..n * act)
            .map(|_| {
                let e: f64 = StandardNormal.sample(rng);
                (e * b.policy_noise).clamp(-b.noise_clip, b.noise_clip) as f32
            })
            .collect();
        let eps = Tensor::from_vec(eps, (n, act), &dev)?;
        let a_next = (target_pi.forward(&next)? + eps)?.clamp(-1.0, 1.0)?;
        let q_next = target_q.min_q(&next, &a_next)?;
        let y = (r + ((d.affine(-1.0, 1.0)? * q_next)? * b.gamma)?)?.detach();
        let (q1, q2) = self.nets.q.forward(&s, &a)?;
        let loss_q = (((&q1 - &y)?.sqr()? + (&q2 - &y)?.sqr()?)?.mean_all()? * 0.5)?;
        self.nets.adam_q.backward_step(&loss_q)?;

        // V at the current policy's action, for reporting and revaluation-free serving.
        let pi_s = self.nets.actor.forward(&s)?;
        let v_t = target_q.min_q(&s, &pi_s.detach())?.detach();
        let v_s = self.nets.v.forward(&s)?;
        let loss_v = (&v_t - &v_s)?.sqr()?.mean_all()?;
        self.nets.adam_v.backward_step(&loss_v)?;

        // π and the targets, every `policy_delay` steps.
        if (done + 1) % b.policy_delay == 0 {
            let q_pi = self.nets.q.q1.forward(&s, &pi_s)?;
            let lambda = b.alpha / (scalar(&q_pi.abs()?.mean_all()?)?.max(1e-6));
            let bc = (&pi_s - &a)?.sqr()?.sum(1)?.mean_all()?;
            let loss_pi = ((q_pi.mean_all()? * -lambda)? + &bc)?;
            self.nets.adam_actor.backward_step(&loss_pi)?;
            self.nets.target_q = polyak(&self.nets.target_q, &self.nets.q_vm, b.polyak)?;
            self.target_actor = polyak(&self.target_actor, &self.nets.actor_vm, b.polyak)?;
            self.last_pi = (scalar(&loss_pi)?, scalar(&bc)?);
        }

        let step = done + 1;
        let lq = finite(Self::NAME, "loss_q", scalar(&loss_q)?, step)?;
        let lv = finite(Self::NAME, "loss_v", scalar(&loss_v)?, step)?;
        let lp = finite(Self::NAME, "loss_pi", self.last_pi.0, step)?;
        let v_mean = scalar(&v_s.mean_all()?)?;
        for (e, x) in self.ema.iter_mut().zip([lq, lv, v_mean]) {
            *e = if step == 1 { x } else { 0.99 * *e + 0.01 * x };
        }
        Ok(vec![
            ("loss_q", lq),
            ("loss_v", lv),
            ("loss_pi", lp),
            ("bc_mse", self.last_pi.1),
            ("v_mean", v_mean),
            ("q_mean", scalar(&q1.mean_all()?)?),
        ])
    }

    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>> {
        if self.val.len == 0 {
            return Ok(None);
        }
        // Held-out TD error of Q against r + γ·V(s'), V tracking min(Q̄1, Q̄2)(s, π(s)).
        let target = self.nets.target_twins(self.cfg)?;
        let td = self.val.mean_td(&self.nets.q, &self.nets.v, &target, self.cfg.baseline.gamma, &self.nets.device)?;
        self.last_val_td = Some(td);
        Ok(Some(("val_td", td)))
    }

    fn keeps_best(&self) -> bool {
        false
    }

    fn parts(&mut self) -> CheckpointParts<'_> {
        self.nets.parts()
    }

    fn extra_state(&self) -> Result<(Vec<(&'static str, HashMap<String, Tensor>)>, serde_json::Value)> {
        Ok((vec![("target_q", self.nets.target_q.clone()), ("target_actor", self.target_actor.clone())], serde_json::Value::Null))
    }

    fn restore_extra(&mut self, saved: &SavedCheckpoint) -> Result<()> {
        self.nets.target_q = restore_target(saved, "target_q", &self.nets.q_vm, &self.nets.device)?;
        self.target_actor = restore_target(saved, "target_actor", &self.nets.actor_vm, &self.nets.device)?;
        Ok(())
    }
}
