//! IQL (Kostrikov, Nair & Levine, ICLR 2022), as CORL implements it. Each step, on one uniform
//! batch of transitions (s, a, r, s', done):
//! * **V**: `L_V = mean L_τ²(min(Q̄1, Q̄2)(s, a) − V(s))`, the dataset's own action in place of
//!   DIAR's sampled latents;
//! * **Q**: `y = r + γ·(1 − done)·V(s')` (the updated V; DIAR's [`Buffer::target`]),
//!   `L_Q = ½·mean[(Q1 − y)² + (Q2 − y)²]`;
//! * **π** (advantage-weighted regression): `L_π = −mean[min(exp(β·(Q̄ − V)), w_max)·log π(a | s)]`
//!   with the advantage from before this step's V update;
//! * Polyak: θ̄ ← ρ·θ̄ + (1 − ρ)·θ.

use candle_core::{Module, Tensor};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::nets::{Nets, restore_target};
use crate::error::Result;
use crate::models::TwinQ;
use crate::train::TrainConfig;
use crate::train::checkpoint::{CheckpointParts, SavedCheckpoint};
use crate::train::losses::expectile;
use crate::train::qv::buffer::Buffer;
use crate::train::ema::polyak;
use crate::train::stage::{Cadence, Metrics, Stage, finite, scalar};

/// The IQL stage.
pub(super) struct Iql<'a> {
    cfg: &'a TrainConfig,
    nets: Nets,
    buf: Buffer,
    val: Buffer,
    ema: [f64; 4],
    last_val_td: Option<f64>,
}

impl<'a> Iql<'a> {
    pub(super) fn new(cfg: &'a TrainConfig, nets: Nets, buf: Buffer, val: Buffer) -> Self {
        Self { cfg, nets, buf, val, ema: [0.0; 4], last_val_td: None }
    }

    /// Smoothed final losses and values, for the run summary.
    pub(super) fn summary(&self) -> serde_json::Value {
        serde_json::json!({
            "algorithm": "iql",
            "final_loss_q_ema": self.ema[0],
            "final_loss_v_ema": self.ema[1],
            "final_v_mean_ema": self.ema[2],
            "final_adv_weight_mean_ema": self.ema[3],
            "final_val_td": self.last_val_td,
        })
    }

    fn target(&self) -> Result<TwinQ> {
        self.nets.target_twins(self.cfg)
    }
}

impl Stage for Iql<'_> {
    const NAME: &'static str = "iql";

    fn cadence(&self) -> Cadence {
        let b = &self.cfg.baseline;
        Cadence { total: b.steps, eval_every: b.eval_every, checkpoint_every: b.checkpoint_every }
    }

    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics> {
        let b = &self.cfg.baseline;
        let dev = self.nets.device.clone();
        let target = self.target()?;
        let idx: Vec<usize> = (0..b.batch).map(|_| rng.random_range(0..self.buf.len)).collect();
        let (s, a) = self.buf.rows(&idx, &dev)?;

        // V: expectile of the target twins' Q at the data's action.
        let q_t = target.min_q(&s, &a)?.detach();
        let v_s = self.nets.v.forward(&s)?;
        let adv = (&q_t - &v_s.detach())?;
        let loss_v = expectile(&(&q_t - &v_s)?, b.expectile)?.mean_all()?;
        self.nets.adam_v.backward_step(&loss_v)?;

        // Q: Bellman target through the updated V.
        let y = self.buf.target(&self.nets.v, &target, &idx, b.gamma, &dev)?;
        let (q1, q2) = self.nets.q.forward(&s, &a)?;
        let loss_q = (((&q1 - &y)?.sqr()? + (&q2 - &y)?.sqr()?)?.mean_all()? * 0.5)?;
        self.nets.adam_q.backward_step(&loss_q)?;

        // π: advantage-weighted log-likelihood of the data's action.
        let w = (adv * b.temperature)?.exp()?.clamp(0.0, b.max_weight)?.detach();
        let logp = self.nets.actor.distribution(&s)?.log_prob(&a)?;
        let loss_pi = (w.mul(&logp)?.mean_all()? * -1.0)?;
        self.nets.adam_actor.backward_step(&loss_pi)?;
        self.nets.target_q = polyak(&self.nets.target_q, &self.nets.q_vm, b.polyak)?;

        let step = done + 1;
        let lq = finite(Self::NAME, "loss_q", scalar(&loss_q)?, step)?;
        let lv = finite(Self::NAME, "loss_v", scalar(&loss_v)?, step)?;
        let lp = finite(Self::NAME, "loss_pi", scalar(&loss_pi)?, step)?;
        let v_mean = scalar(&v_s.mean_all()?)?;
        let w_mean = scalar(&w.mean_all()?)?;
        for (e, x) in self.ema.iter_mut().zip([lq, lv, v_mean, w_mean]) {
            *e = if step == 1 { x } else { 0.99 * *e + 0.01 * x };
        }
        Ok(vec![
            ("loss_q", lq),
            ("loss_v", lv),
            ("loss_pi", lp),
            ("v_mean", v_mean),
            ("q_mean", scalar(&q1.mean_all()?)?),
            ("adv_weight_mean", w_mean),
            ("pi_std_mean", scalar(&self.nets.actor.std()?.mean_all()?)?),
        ])
    }

    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>> {
        if self.val.len == 0 {
            return Ok(None);
        }
        let target = self.target()?;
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

    fn extra_state(&self) -> Result<(Vec<(&'static str, std::collections::HashMap<String, Tensor>)>, serde_json::Value)> {
        Ok((vec![("target_q", self.nets.target_q.clone())], serde_json::Value::Null))
    }

    fn restore_extra(&mut self, saved: &SavedCheckpoint) -> Result<()> {
        self.nets.target_q = restore_target(saved, "target_q", &self.nets.q_vm, &self.nets.device)?;
        Ok(())
    }
}
