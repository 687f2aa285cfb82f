//! Stage 3: twin Q and V trained together (paper Algorithm 1, Eq. 7–9).
//!
//! The replay buffer holds (s_t, z_t, R, s_{t+H}, done) for every `buffer_stride`-th segment
//! (with `keep_terminal_segments`, also every segment that ends at a terminal), z_t the
//! encoder's posterior mean. Each step:
//! * **V** (Eq. 7): for a batch of states with `num_latents` latents sampled from μψ at those
//!   states, `L_V = mean L_τ²(min(Q̄1, Q̄2)(s, z̃) − V(s))` with the target twins Q̄;
//! * **Q** (Eq. 8): for a prioritised batch, `y = R + γ_seg·(1 − done)·V(s_{t+H})` and
//!   `L_Q = mean w_IS·[(Q1 − y)² + (Q2 − y)²]`; new priorities are the mean |TD error|.
//!   With `q_target = max_q` (the LDCQ baseline) the bootstrap is instead
//!   `max_k min(Q̄1, Q̄2)(s_{t+H}, z'_k)` over `num_latents` latents sampled from μψ at every
//!   buffer segment's own s_{t+H}, drawn once before training like the pool below;
//! * Polyak: θ̄ ← ρ·θ̄ + (1 − ρ)·θ.
//!
//! Held out: every `buffer_stride`-th segment of the run's validation split (up to
//! `val_segments`) never enters the buffer; every `eval_every` steps the stage logs their mean
//! |TD error| against the current V (`val_td`), and with `select = best_val_td` keeps the weights
//! of the lowest one.
//!
//! Sampling hundreds of latents per state with a 500-step DDPM at every step is far too slow on
//! any machine, so the latents for V come from a pool: `pool_states` states, each with
//! `num_latents` latents drawn once with the configured sampler from the frozen μψ (the
//! denoiser does not change in this stage). Its cost is measured and reported. The `max_q`
//! table (`num_latents` latents for each of the buffer's s_{t+H}) is sampled the same way, in
//! parts of [`TABLE_PART`] states that a resumed run does not sample again.


pub(crate) mod buffer;
pub(crate) mod grouped;
mod latents;

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use self::buffer::Buffer;
use self::grouped::{CHUNK_ROWS, min_q_grouped_chunked};
use self::latents::{LatentSampler, Pool};
pub use self::latents::TABLE_PART;
use super::adam::Adam;
use super::batch::take_rows as take;
use super::checkpoint::{CheckpointParts, SavedCheckpoint, tensor};
use super::config::{QTarget, QvSelect, QvStage};
use super::ema::polyak;
use super::encode::SegmentEncoder;
use super::losses::expectile;
use super::per::PrioritizedReplay;
use super::stage::{Cadence, Metrics, Stage, StageContext, finite, run_stage, scalar};
use super::{StageOutcome, TrainConfig};
use crate::diffusion::Schedule;
use crate::error::{Error, Result};
use crate::models::{Denoiser, SkillModel, TwinQ, ValueNet};
use crate::nn::init::{reseed_varmap, varmap_tensors};

struct QvTraining<'a> {
    cfg: &'a TrainConfig,
    c: &'a QvStage,
    device: Device,
    buf: Buffer,
    /// Held-out segments (never in `buf`).
    val: Buffer,
    pool: Pool,
    q: TwinQ,
    v: ValueNet,
    q_vm: VarMap,
    v_vm: VarMap,
    adam_q: Adam,
    adam_v: Adam,
    /// The target twins θ̄.
    target: HashMap<String, Tensor>,
    /// The target twins the last step read (before its Polyak update); evaluation uses them.
    step_target: Option<TwinQ>,
    per: PrioritizedReplay,
    discount: f64,
    ema_td: f64,
    ema_v: f64,
    last_val_td: Option<f64>,
}

impl QvTraining<'_> {
    fn target_q(&self) -> Result<TwinQ> {
        Ok(TwinQ::new(&self.cfg.models.q, VarBuilder::from_tensors(self.target.clone(), DType::F32, &self.device))?)
    }
}

impl Stage for QvTraining<'_> {
    const NAME: &'static str = "qv";

    fn cadence(&self) -> Cadence {
        Cadence { total: self.c.steps, eval_every: self.c.eval_every, checkpoint_every: self.c.checkpoint_every }
    }

    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics> {
        let (c, dev) = (self.c, &self.device);
        let (obs, latent) = (self.buf.obs, self.buf.latent);
        let lr0 = c.adam.lr;
        let lr = if c.lr_step_every > 0 { lr0 * c.lr_gamma.powi((done / c.lr_step_every) as i32) } else { lr0 };
        self.adam_q.set_lr(lr);
        self.adam_v.set_lr(lr);
        let target_q = self.target_q()?;

        // V step on pool states.
        let pids: Vec<usize> = (0..c.batch).map(|_| rng.random_range(0..self.pool.len)).collect();
        let s_v = take(&self.pool.states, obs, &pids, dev)?;
        let z_v = take(&self.pool.latents, c.num_latents * latent, &pids, dev)?.reshape((c.batch, c.num_latents, latent))?;
        let q_t = min_q_grouped_chunked(&target_q, &s_v, &z_v, CHUNK_ROWS)?.detach();
        let v_s = self.v.forward(&s_v)?;
        let u = q_t.broadcast_sub(&v_s.unsqueeze(1)?)?;
        let loss_v = expectile(&u, c.expectile)?.mean_all()?;
        self.adam_v.backward_step(&loss_v)?;

        // Q step on a prioritised batch.
        let beta = c.per_beta_start + (c.per_beta_end - c.per_beta_start) * (done as f64 / c.steps.max(1) as f64);
        let (idx, w) = self.per.sample(c.batch, beta, rng);
        let (s, z) = self.buf.rows(&idx, dev)?;
        let y = self.buf.target(&self.v, &target_q, &idx, self.discount, dev)?;
        let w = Tensor::from_vec(w, c.batch, dev)?;
        let (q1, q2) = self.q.forward(&s, &z)?;
        let e1 = (&q1 - &y)?;
        let e2 = (&q2 - &y)?;
        let loss_q = ((e1.sqr()? + e2.sqr()?)? * &w)?.mean_all()?;
        self.adam_q.backward_step(&loss_q)?;
        let td: Vec<f32> = ((e1.abs()? + e2.abs()?)? * 0.5)?.to_vec1::<f32>()?;
        self.per.update(&idx, &td);
        self.target = polyak(&self.target, &self.q_vm, c.polyak)?;

        let step = done + 1;
        let lv = finite(Self::NAME, "loss_v", scalar(&loss_v)?, step)?;
        let lq = finite(Self::NAME, "loss_q", scalar(&loss_q)?, step)?;
        let td_mean = td.iter().map(|&x| x as f64).sum::<f64>() / td.len() as f64;
        let v_mean = scalar(&v_s.mean_all()?)?;
        self.ema_td = if step == 1 { td_mean } else { 0.99 * self.ema_td + 0.01 * td_mean };
        self.ema_v = if step == 1 { v_mean } else { 0.99 * self.ema_v + 0.01 * v_mean };
        self.step_target = Some(target_q);
        Ok(vec![
            ("loss_q", lq),
            ("loss_v", lv),
            ("td_abs", td_mean),
            ("v_mean", v_mean),
            ("q_mean", scalar(&q1.mean_all()?)?),
            ("lr", lr),
            ("per_beta", beta),
        ])
    }

    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>> {
        if self.val.len == 0 {
            return Ok(None);
        }
        let target_q = match self.step_target.take() {
            Some(t) => t,
            None => self.target_q()?,
        };
        let val_td = self.val.mean_td(&self.q, &self.v, &target_q, self.discount, &self.device)?;
        self.step_target = Some(target_q);
        self.last_val_td = Some(val_td);
        Ok(Some(("val_td", val_td)))
    }

    fn keeps_best(&self) -> bool {
        self.c.select == QvSelect::BestValTd
    }

    fn parts(&mut self) -> CheckpointParts<'_> {
        CheckpointParts {
            networks: vec![("q", &self.q_vm), ("value", &self.v_vm)],
            optimizers: vec![("q", &mut self.adam_q), ("value", &mut self.adam_v)],
        }
    }

    fn extra_state(&self) -> Result<(Vec<(&'static str, HashMap<String, Tensor>)>, serde_json::Value)> {
        let pr = HashMap::from([("priorities".to_string(), Tensor::from_vec(self.per.priorities(), self.buf.len, &self.device)?)]);
        let extra = serde_json::json!({ "per_max_priority": self.per.max_priority() });
        Ok((vec![("target", self.target.clone()), ("per", pr)], extra))
    }

    fn restore_extra(&mut self, saved: &SavedCheckpoint) -> Result<()> {
        let (path, target) = saved.tensors("target", &self.device)?;
        let online = varmap_tensors(&self.q_vm);
        if let Some(k) = online.keys().find(|k| target.get(*k).is_none_or(|t| t.dims() != online[*k].dims())) {
            return Err(Error::Artifact { path, reason: format!("lacks {k} of the online Q, or holds it in another shape") });
        }
        if let Some(k) = target.keys().find(|k| !online.contains_key(*k)) {
            return Err(Error::Artifact { path, reason: format!("holds {k}, which the online Q lacks") });
        }
        self.target = target;
        let (path, pr) = saved.tensors("per", &self.device)?;
        let pri = tensor(&pr, "priorities", &path)?.to_vec1::<f64>()?;
        if pri.len() != self.buf.len {
            return Err(Error::Artifact { path, reason: format!("holds {} priorities for a buffer of {}", pri.len(), self.buf.len) });
        }
        self.per.restore(&pri, saved.state.extra["per_max_priority"].as_f64().unwrap_or(100.0));
        Ok(())
    }
}

/// Trains stage 3 from the stage-1 skill and stage-2 denoiser weights; returns the twin-Q and V
/// weights (`weights["q"]`, `weights["value"]`: the last step's, or with `select = best_val_td`
/// the best evaluation's).
pub fn train(ctx: &mut StageContext<'_>, skill_weights: &HashMap<String, Tensor>, denoiser_weights: &HashMap<String, Tensor>) -> Result<StageOutcome> {
    let (cfg, dev) = (ctx.cfg, ctx.device);
    let c = &cfg.qv;
    let m = &cfg.models;
    let ckpt = ctx.run.checkpoints(QvTraining::NAME)?;

    // Replay buffer (training split) and held-out segments (validation split).
    let t0 = std::time::Instant::now();
    let skill = SkillModel::new(&m.skill, VarBuilder::from_tensors(skill_weights.clone(), DType::F32, dev))?;
    let strided = |ids: &[usize]| -> Vec<usize> {
        let mut ids = ids.to_vec();
        ids.sort_unstable();
        buffer::strided_ids(&ids, c.buffer_stride, |id| c.keep_terminal_segments && ctx.seg.done(id) == Some(true))
    };
    let encoder = SegmentEncoder { skill: &skill, seg: ctx.seg, stats: ctx.stats, device: dev };
    let mut buf = Buffer::build(&encoder, &strided(&ctx.split.train), ctx.progress)?;
    let val_ids: Vec<usize> = strided(&ctx.split.val).into_iter().take(c.val_segments).collect();
    let mut val = Buffer::build(&encoder, &val_ids, ctx.progress)?;
    let buffer_seconds = t0.elapsed().as_secs_f64();
    let reward_segments = buf.returns.iter().filter(|&&r| r > ctx.seg.shift_return()).count();
    ctx.progress.message(&format!(
        "replay buffer: {} segments ({} with reward), {} held out, in {buffer_seconds:.1} s",
        buf.len, reward_segments, val.len
    ));

    // Latent pool for the V target; with `max_q`, latents at every buffer row's own s_{t+H}.
    let schedule = Schedule::new(&m.schedule)?;
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_tensors(denoiser_weights.clone(), DType::F32, dev))?;
    let sampler = LatentSampler { den: &den, schedule: &schedule, c, device: dev };
    let pool = sampler.pool(&buf, cfg.seed, &ckpt.join("pool.safetensors"), ctx.resume, ctx.progress)?;
    let t2 = std::time::Instant::now();
    if c.q_target == QTarget::MaxQ {
        for (b, name, base) in [(&mut buf, "next-latents", cfg.seed ^ 0x6e78_7400), (&mut val, "next-latents-val", cfg.seed ^ 0x6e78_7401)] {
            let table = sampler.next_latent_table(b, base, &ckpt, name, ctx.progress)?;
            b.next_latents = Some((c.num_latents, table));
        }
    }
    let table_seconds = t2.elapsed().as_secs_f64();

    // Networks.
    let q_vm = VarMap::new();
    let v_vm = VarMap::new();
    let q = TwinQ::new(&m.q, VarBuilder::from_varmap(&q_vm, DType::F32, dev))?;
    let v = ValueNet::new(&m.value, VarBuilder::from_varmap(&v_vm, DType::F32, dev))?;
    reseed_varmap(&q_vm, |vb| TwinQ::new(&m.q, vb), cfg.seed ^ 0x0a)?;
    reseed_varmap(&v_vm, |vb| ValueNet::new(&m.value, vb), cfg.seed ^ 0x0b)?;
    let adam_q = Adam::new(&q_vm, c.adam.clone())?;
    let adam_v = Adam::new(&v_vm, c.adam.clone())?;
    let target = varmap_tensors(&q_vm);
    let per = PrioritizedReplay::new(buf.len, c.per_alpha, 100.0);
    let discount = cfg.segment_discount();
    let (buffer_len, held_out, pool_len, pool_seconds) = (buf.len, val.len, pool.len, pool.seconds);
    let mut stage = QvTraining {
        cfg,
        c,
        device: dev.clone(),
        buf,
        val,
        pool,
        q,
        v,
        q_vm,
        v_vm,
        adam_q,
        adam_v,
        target,
        step_target: None,
        per,
        discount,
        ema_td: 0.0,
        ema_v: 0.0,
        last_val_td: None,
    };
    let run = run_stage(ctx, &mut stage)?;
    let summary = serde_json::json!({
        "buffer_segments": buffer_len,
        "buffer_segments_with_reward": reward_segments,
        "buffer_seconds": buffer_seconds,
        "pool_states": pool_len,
        "pool_latents_per_state": c.num_latents,
        "pool_sampler": c.sampler,
        "pool_seconds": pool_seconds,
        "segment_discount": discount,
        "q_target": c.q_target,
        "next_latent_table_seconds": (c.q_target == QTarget::MaxQ).then_some(table_seconds),
        "value_states": c.value_states,
        "final_td_abs_ema": stage.ema_td,
        "final_v_mean_ema": stage.ema_v,
        "held_out_segments": held_out,
        "final_val_td": stage.last_val_td,
        "select": c.select,
    });
    Ok(run.outcome("best_val_td", summary, dev))
}
