//! Stage 3: twin Q and V trained together (paper Algorithm 1, Eq. 7–9).
//!
//! The replay buffer holds (s_t, z_t, R, s_{t+H}, done) for every `buffer_stride`-th segment, z_t
//! the encoder's posterior mean. Each step:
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

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use rand::seq::index::sample;

use super::adam::Adam;
use super::batch::{DataSplit, take_rows as take};
use super::config::{QTarget, QvSelect, QvStage, SegmentDiscount, ValueStates};
use super::diffusion::encode;
use super::losses::expectile;
use super::per::PrioritizedReplay;
use super::run::{CheckpointState, MetricsLog, Progress, RunDir, load_checkpoint, load_tensors, save_checkpoint, save_tensors, stage_rng};
use super::{StageOutcome, TrainConfig};
use crate::data::{SegmentIndex, Statistics};
use crate::diffusion::{Schedule, SeededNoise, sample_latents};
use crate::error::{Error, Result};
use crate::models::{Denoiser, SkillModel, TwinQ, ValueNet};
use crate::nn::init::{reseed_varmap, varmap_tensors};

const STAGE: &str = "qv";

/// States per saved part of the `max_q` next-state latent table.
pub const TABLE_PART: usize = 16_384;

/// The offline replay buffer, in network (normalised) units.
struct Buffer {
    s0: Vec<f32>,
    z: Vec<f32>,
    returns: Vec<f32>,
    next: Vec<f32>,
    done: Vec<f32>,
    len: usize,
    /// `q_target = max_q` only: `k` latents sampled at each row's s_{t+H}, (len·k·latent).
    next_latents: Option<(usize, Vec<f32>)>,
}

impl Buffer {
    /// Encodes segments `ids` (posterior means) and gathers their returns, s_{t+H} and done flags.
    fn build(skill: &SkillModel, seg: &SegmentIndex<'_>, stats: &Statistics, ids: &[usize], progress: &mut dyn Progress) -> Result<Self> {
        let enc = encode(skill, seg, stats, ids, progress)?;
        let mut buf = Buffer {
            s0: enc.states,
            z: enc.latents,
            returns: Vec::new(),
            next: Vec::new(),
            done: Vec::new(),
            len: ids.len(),
            next_latents: None,
        };
        for chunk in ids.chunks(4096) {
            let mut b = seg.gather(chunk)?;
            stats.normalize_observations(&mut b.next_state);
            buf.returns.extend(b.returns);
            buf.next.extend(b.next_state);
            buf.done.extend(b.done);
        }
        Ok(buf)
    }
}

/// The bootstrap value at s_{t+H} of buffer rows `ids`, shape (n,): `V(s_{t+H})`, or with a
/// next-latent table the max over its latents of `min(Q̄1, Q̄2)(s_{t+H}, z')`.
fn bootstrap(v: &ValueNet, target_q: &TwinQ, buf: &Buffer, ids: &[usize], obs: usize, latent: usize, dev: &Device) -> Result<Tensor> {
    let next = take(&buf.next, obs, ids, dev)?;
    Ok(match &buf.next_latents {
        None => v.forward(&next)?,
        Some((k, table)) => {
            let z = take(table, k * latent, ids, dev)?.reshape((ids.len(), *k, latent))?;
            target_q.min_q_grouped(&next, &z)?.max(1)?
        }
    })
}

/// Mean over `buf` of the twin heads' mean |Q_i(s, z) − (R + γ_seg·(1 − done)·bootstrap)|, in
/// chunks of 1024 rows (no gradients are taken).
#[allow(clippy::too_many_arguments)]
fn mean_td(q: &TwinQ, v: &ValueNet, target_q: &TwinQ, buf: &Buffer, obs: usize, latent: usize, discount: f64, dev: &Device) -> Result<f64> {
    let mut sum = 0.0f64;
    let ids: Vec<usize> = (0..buf.len).collect();
    for chunk in ids.chunks(1024) {
        let s = take(&buf.s0, obs, chunk, dev)?;
        let z = take(&buf.z, latent, chunk, dev)?;
        let r = take(&buf.returns, 1, chunk, dev)?.squeeze(1)?;
        let d = take(&buf.done, 1, chunk, dev)?.squeeze(1)?;
        let v_next = bootstrap(v, target_q, buf, chunk, obs, latent, dev)?;
        let y = (r + ((d.affine(-1.0, 1.0)? * v_next)? * discount)?)?;
        let (q1, q2) = q.forward(&s, &z)?;
        let td = (((&q1 - &y)?.abs()? + (&q2 - &y)?.abs()?)? * 0.5)?;
        sum += td.sum_all()?.to_scalar::<f32>()? as f64;
    }
    Ok(sum / buf.len.max(1) as f64)
}

fn polyak(target: &HashMap<String, Tensor>, online: &VarMap, rho: f64) -> Result<HashMap<String, Tensor>> {
    let online = varmap_tensors(online);
    target
        .iter()
        .map(|(k, t)| {
            let o = online.get(k).ok_or_else(|| Error::Config(format!("online Q lacks {k}")))?;
            Ok((k.clone(), ((t * rho)? + (o * (1.0 - rho))?)?))
        })
        .collect()
}

/// Trains stage 3 from the stage-1 skill and stage-2 denoiser weights; returns the final twin-Q
/// and V weights.
#[allow(clippy::too_many_arguments)]
pub fn train(
    cfg: &TrainConfig,
    skill_weights: &HashMap<String, Tensor>,
    denoiser_weights: &HashMap<String, Tensor>,
    seg: &SegmentIndex<'_>,
    stats: &Statistics,
    split: &DataSplit,
    run: &RunDir,
    resume: bool,
    progress: &mut dyn Progress,
) -> Result<StageOutcome> {
    let dev = Device::Cpu;
    let c = &cfg.qv;
    let m = &cfg.models;
    let (obs, latent) = (m.q.obs_dim, m.q.latent_dim);
    let ckpt = run.checkpoints(STAGE)?;

    // Replay buffer (training split) and held-out segments (validation split).
    let t0 = std::time::Instant::now();
    let skill = SkillModel::new(&m.skill, VarBuilder::from_tensors(skill_weights.clone(), DType::F32, &dev))?;
    let strided = |ids: &[usize]| -> Vec<usize> {
        let mut ids = ids.to_vec();
        ids.sort_unstable();
        ids.into_iter().step_by(c.buffer_stride.max(1)).collect()
    };
    let mut buf = Buffer::build(&skill, seg, stats, &strided(&split.train), progress)?;
    let val_ids: Vec<usize> = strided(&split.val).into_iter().take(c.val_segments).collect();
    let mut val = Buffer::build(&skill, seg, stats, &val_ids, progress)?;
    let buffer_seconds = t0.elapsed().as_secs_f64();
    let reward_segments = buf.returns.iter().filter(|&&r| r > 0.0).count();
    progress.message(&format!(
        "replay buffer: {} segments ({} with reward), {} held out, in {buffer_seconds:.1} s",
        buf.len, reward_segments, val.len
    ));

    // Latent pool for the V target.
    let schedule = Schedule::new(&m.schedule)?;
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_tensors(denoiser_weights.clone(), DType::F32, &dev))?;
    let pool_path = ckpt.join("pool.safetensors");
    let t1 = std::time::Instant::now();
    let (pool_states, pool_latents, pool_seconds) = if resume && pool_path.exists() {
        let t = load_tensors(&pool_path)?;
        let get = |k: &str| t.get(k).cloned().ok_or_else(|| Error::Config(format!("pool checkpoint lacks {k}")));
        (get("states")?.to_vec2::<f32>()?.concat(), get("latents")?.flatten_all()?.to_vec1::<f32>()?, 0.0)
    } else {
        let p = if c.pool_states == 0 { buf.len } else { c.pool_states.min(buf.len) };
        let mut prng = stage_rng(cfg.seed, "qv-pool");
        let chosen = sample(&mut prng, buf.len, p).into_vec();
        let source = match c.value_states {
            ValueStates::Current => &buf.s0,
            ValueStates::Next => &buf.next,
        };
        let states: Vec<f32> = chosen.iter().flat_map(|&i| source[i * obs..(i + 1) * obs].iter().copied()).collect();
        progress.message(&format!("sampling {} latents for each of {p} pool states ({:?})", c.num_latents, c.sampler));
        let latents = sample_states(&den, &schedule, c, &states, obs, cfg.seed, 0)?;
        let mut t = HashMap::new();
        t.insert("states".to_string(), Tensor::from_vec(states.clone(), (p, obs), &dev)?);
        t.insert("latents".to_string(), Tensor::from_vec(latents.clone(), (p, c.num_latents, latent), &dev)?);
        save_tensors(&pool_path, &t)?;
        (states, latents, t1.elapsed().as_secs_f64())
    };
    let pool_len = pool_states.len() / obs;
    progress.message(&format!("latent pool ready: {pool_len} states in {pool_seconds:.1} s"));

    // LDCQ's target: latents at every buffer row's own s_{t+H}.
    let t2 = std::time::Instant::now();
    if c.q_target == QTarget::MaxQ {
        for (b, name, base) in [(&mut buf, "next-latents", cfg.seed ^ 0x6e78_7400), (&mut val, "next-latents-val", cfg.seed ^ 0x6e78_7401)] {
            let table = next_latent_table(&den, &schedule, c, &b.next, obs, latent, base, &ckpt, name, progress)?;
            b.next_latents = Some((c.num_latents, table));
        }
    }
    let table_seconds = t2.elapsed().as_secs_f64();

    // Networks.
    let q_vm = VarMap::new();
    let v_vm = VarMap::new();
    let q = TwinQ::new(&m.q, VarBuilder::from_varmap(&q_vm, DType::F32, &dev))?;
    let v = ValueNet::new(&m.value, VarBuilder::from_varmap(&v_vm, DType::F32, &dev))?;
    reseed_varmap(&q_vm, |vb| TwinQ::new(&m.q, vb), cfg.seed ^ 0x0a)?;
    reseed_varmap(&v_vm, |vb| ValueNet::new(&m.value, vb), cfg.seed ^ 0x0b)?;
    let mut adam_q = Adam::new(&q_vm, c.adam.clone())?;
    let mut adam_v = Adam::new(&v_vm, c.adam.clone())?;
    let mut target: HashMap<String, Tensor> = varmap_tensors(&q_vm);
    let mut per = PrioritizedReplay::new(buf.len, c.per_alpha, 100.0);
    let mut rng = stage_rng(cfg.seed, STAGE);
    let mut state = CheckpointState::default();
    if resume {
        if let Some(s) = load_checkpoint(&ckpt, &[("q", &q_vm), ("value", &v_vm)], &mut [("q", &mut adam_q), ("value", &mut adam_v)])? {
            rng.set_word_pos(s.rng_word_pos);
            target = load_tensors(&ckpt.join("target.safetensors"))?;
            let pr = load_tensors(&ckpt.join("per.safetensors"))?;
            let pri = pr.get("priorities").ok_or_else(|| Error::Config("per checkpoint lacks priorities".into()))?;
            per.restore(&pri.to_vec1::<f64>()?, s.extra["per_max_priority"].as_f64().unwrap_or(100.0));
            state = s;
        }
    }
    let lr0 = c.adam.lr;
    let discount = match c.discount {
        SegmentDiscount::PerSegment => c.gamma,
        SegmentDiscount::PerStep => c.gamma.powi(cfg.data.horizon as i32),
    };
    let mut log = MetricsLog::open(&run.metrics(STAGE), state.step)?;
    progress.stage_start(STAGE, c.steps, state.step);
    let started = std::time::Instant::now();
    let (mut ema_td, mut ema_v) = (0.0f64, 0.0f64);
    let mut last_val_td = None;
    while state.step < c.steps {
        let lr = if c.lr_step_every > 0 { lr0 * c.lr_gamma.powi((state.step / c.lr_step_every) as i32) } else { lr0 };
        adam_q.set_lr(lr);
        adam_v.set_lr(lr);
        let target_q = TwinQ::new(&m.q, VarBuilder::from_tensors(target.clone(), DType::F32, &dev))?;

        // V step on pool states.
        let pids: Vec<usize> = (0..c.batch).map(|_| rng.random_range(0..pool_len)).collect();
        let s_v = take(&pool_states, obs, &pids, &dev)?;
        let z_v = take(&pool_latents, c.num_latents * latent, &pids, &dev)?.reshape((c.batch, c.num_latents, latent))?;
        let q_t = target_q.min_q_grouped(&s_v, &z_v)?.detach();
        let v_s = v.forward(&s_v)?;
        let u = q_t.broadcast_sub(&v_s.unsqueeze(1)?)?;
        let loss_v = expectile(&u, c.expectile)?.mean_all()?;
        adam_v.backward_step(&loss_v)?;

        // Q step on a prioritised batch.
        let beta = c.per_beta_start + (c.per_beta_end - c.per_beta_start) * (state.step as f64 / c.steps.max(1) as f64);
        let (idx, w) = per.sample(c.batch, beta, &mut rng);
        let s = take(&buf.s0, obs, &idx, &dev)?;
        let z = take(&buf.z, latent, &idx, &dev)?;
        let r = take(&buf.returns, 1, &idx, &dev)?.squeeze(1)?;
        let d = take(&buf.done, 1, &idx, &dev)?.squeeze(1)?;
        let v_next = bootstrap(&v, &target_q, &buf, &idx, obs, latent, &dev)?.detach();
        let y = (r + ((d.affine(-1.0, 1.0)? * v_next)? * discount)?)?;
        let w = Tensor::from_vec(w, c.batch, &dev)?;
        let (q1, q2) = q.forward(&s, &z)?;
        let e1 = (&q1 - &y)?;
        let e2 = (&q2 - &y)?;
        let loss_q = ((e1.sqr()? + e2.sqr()?)? * &w)?.mean_all()?;
        adam_q.backward_step(&loss_q)?;
        let td: Vec<f32> = ((e1.abs()? + e2.abs()?)? * 0.5)?.to_vec1::<f32>()?;
        per.update(&idx, &td);
        target = polyak(&target, &q_vm, c.polyak)?;

        state.step += 1;
        let (lv, lq) = (loss_v.to_scalar::<f32>()? as f64, loss_q.to_scalar::<f32>()? as f64);
        if !lv.is_finite() || !lq.is_finite() {
            return Err(Error::Config(format!("q/v loss became non-finite at step {}", state.step)));
        }
        let td_mean = td.iter().map(|&x| x as f64).sum::<f64>() / td.len() as f64;
        let v_mean = v_s.mean_all()?.to_scalar::<f32>()? as f64;
        ema_td = if state.step == 1 { td_mean } else { 0.99 * ema_td + 0.01 * td_mean };
        ema_v = if state.step == 1 { v_mean } else { 0.99 * ema_v + 0.01 * v_mean };
        let mut metrics = vec![
            ("loss_q", lq),
            ("loss_v", lv),
            ("td_abs", td_mean),
            ("v_mean", v_mean),
            ("q_mean", q1.mean_all()?.to_scalar::<f32>()? as f64),
            ("lr", lr),
            ("per_beta", beta),
            ("elapsed_s", started.elapsed().as_secs_f64()),
        ];
        let evaluate = val.len > 0 && (state.step % c.eval_every.max(1) == 0 || state.step == c.steps);
        if evaluate {
            let val_td = mean_td(&q, &v, &target_q, &val, obs, latent, discount, &dev)?;
            metrics.push(("val_td", val_td));
            last_val_td = Some(val_td);
            if c.select == QvSelect::BestValTd && state.best_val.is_none_or(|b| val_td < b) {
                state.best_val = Some(val_td);
                state.best_step = Some(state.step);
                save_tensors(&ckpt.join("best-q.safetensors"), &varmap_tensors(&q_vm))?;
                save_tensors(&ckpt.join("best-value.safetensors"), &varmap_tensors(&v_vm))?;
            }
        }
        if state.step % 10 == 0 || state.step == c.steps || evaluate {
            log.log(state.step, &metrics)?;
        }
        progress.step(state.step, &metrics);
        if state.step % c.checkpoint_every == 0 || state.step == c.steps {
            state.rng_word_pos = rng.get_word_pos();
            state.extra = serde_json::json!({ "per_max_priority": per.max_priority() });
            let mut pr = HashMap::new();
            pr.insert("priorities".to_string(), Tensor::from_vec(per.priorities(), buf.len, &dev)?);
            save_checkpoint(
                &ckpt,
                &[("q", &q_vm), ("value", &v_vm)],
                &[("q", &adam_q), ("value", &adam_v)],
                &[("target", target.clone()), ("per", pr)],
                &state,
            )?;
        }
    }
    progress.stage_end();
    let (best_q, best_v) = (ckpt.join("best-q.safetensors"), ckpt.join("best-value.safetensors"));
    let mut weights = HashMap::new();
    if c.select == QvSelect::BestValTd && best_q.exists() && best_v.exists() {
        weights.insert("q".to_string(), load_tensors(&best_q)?);
        weights.insert("value".to_string(), load_tensors(&best_v)?);
    } else {
        weights.insert("q".to_string(), varmap_tensors(&q_vm));
        weights.insert("value".to_string(), varmap_tensors(&v_vm));
    }
    Ok(StageOutcome {
        weights,
        summary: serde_json::json!({
            "steps": state.step,
            "buffer_segments": buf.len,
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
            "final_td_abs_ema": ema_td,
            "final_v_mean_ema": ema_v,
            "held_out_segments": val.len,
            "final_val_td": last_val_td,
            "select": c.select,
            "best_val_td": state.best_val,
            "best_step": state.best_step,
            "seconds": started.elapsed().as_secs_f64(),
        }),
    })
}

/// `c.num_latents` latents from the frozen μψ for each state of `states` (n·obs, normalised),
/// 64 states per call, state `i` with its own noise stream seeded `base ^ ((first + i) << 1)`;
/// returns (n·num_latents·latent_dim) values.
fn sample_states(den: &Denoiser, schedule: &Schedule, c: &QvStage, states: &[f32], obs: usize, base: u64, first: usize) -> Result<Vec<f32>> {
    let dev = Device::Cpu;
    let mut latents = Vec::new();
    for (k, chunk) in states.chunks(64 * obs).enumerate() {
        let n_states = chunk.len() / obs;
        let st = Tensor::from_vec(chunk.to_vec(), (n_states, obs), &dev)?;
        let mut noise: Vec<SeededNoise> = (0..n_states).map(|i| SeededNoise::new(base ^ ((first + k * 64 + i) as u64) << 1)).collect();
        let z = sample_latents(den, schedule, &c.sampler, &st, c.num_latents, 0.0, &mut noise)?;
        latents.extend(z.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(latents)
}

/// The `max_q` table for `next` (n·obs): `num_latents` latents per state, sampled in parts of
/// [`TABLE_PART`] states saved as `ckpt/NAME-PART.safetensors`; a part already on disk with the
/// right shape is read back instead of sampled again, so a stopped run loses at most one part.
#[allow(clippy::too_many_arguments)]
fn next_latent_table(
    den: &Denoiser,
    schedule: &Schedule,
    c: &QvStage,
    next: &[f32],
    obs: usize,
    latent: usize,
    base: u64,
    ckpt: &std::path::Path,
    name: &str,
    progress: &mut dyn Progress,
) -> Result<Vec<f32>> {
    let n = next.len() / obs;
    let mut table = Vec::with_capacity(n * c.num_latents * latent);
    let t0 = std::time::Instant::now();
    for part in 0..n.div_ceil(TABLE_PART) {
        let (lo, hi) = (part * TABLE_PART, ((part + 1) * TABLE_PART).min(n));
        let path = ckpt.join(format!("{name}-{part:04}.safetensors"));
        let shape = [hi - lo, c.num_latents, latent];
        let saved = path.exists().then(|| load_tensors(&path)).transpose()?.and_then(|t| t.get("latents").cloned()).filter(|t| t.dims() == shape);
        let z = match saved {
            Some(t) => t.flatten_all()?.to_vec1::<f32>()?,
            None => {
                // Row i of the whole table keeps the noise stream it would have unsplit.
                let z = sample_states(den, schedule, c, &next[lo * obs..hi * obs], obs, base, lo)?;
                let t = HashMap::from([("latents".to_string(), Tensor::from_vec(z.clone(), (hi - lo, c.num_latents, latent), &Device::Cpu)?)]);
                save_tensors(&path, &t)?;
                z
            }
        };
        table.extend(z);
        progress.message(&format!("{name}: {hi}/{n} states x {} latents ({:.0} s)", c.num_latents, t0.elapsed().as_secs_f64()));
    }
    Ok(table)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::{QConfig, ValueConfig};

    fn nets() -> (TwinQ, ValueNet) {
        let (qm, vm) = (VarMap::new(), VarMap::new());
        let qc = QConfig { state_embed: 16, latent_embed: 8, hidden: vec![16], ..Default::default() };
        let vc = ValueConfig { state_embed: 16, hidden: vec![16], ..Default::default() };
        let q = TwinQ::new(&qc, VarBuilder::from_varmap(&qm, DType::F32, &Device::Cpu)).unwrap();
        let v = ValueNet::new(&vc, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        reseed_varmap(&qm, |vb| TwinQ::new(&qc, vb), 7).unwrap();
        (q, v)
    }

    fn buffer(n: usize, k: Option<usize>) -> Buffer {
        let wave = |len: usize, f: f32| (0..len).map(|i| (i as f32 * f).sin()).collect::<Vec<f32>>();
        Buffer {
            s0: wave(n * 4, 0.3),
            z: wave(n * 16, 0.7),
            returns: vec![0.0; n],
            next: wave(n * 4, 1.1),
            done: vec![0.0; n],
            len: n,
            next_latents: k.map(|k| (k, wave(n * k * 16, 0.9))),
        }
    }

    #[test]
    fn the_ldcq_bootstrap_is_the_best_latents_clipped_twin_value() {
        let (q, v) = nets();
        let (n, k) = (5, 3);
        let buf = buffer(n, Some(k));
        let ids = [4, 0, 2];
        let got = bootstrap(&v, &q, &buf, &ids, 4, 16, &Device::Cpu).unwrap().to_vec1::<f32>().unwrap();
        let (_, table) = buf.next_latents.as_ref().unwrap();
        for (row, &i) in ids.iter().enumerate() {
            // One latent at a time: min over the twins, then max over the k latents.
            let s = Tensor::from_vec(buf.next[i * 4..(i + 1) * 4].to_vec(), (1, 4), &Device::Cpu).unwrap();
            let best = (0..k)
                .map(|j| {
                    let o = (i * k + j) * 16;
                    let z = Tensor::from_vec(table[o..o + 16].to_vec(), (1, 16), &Device::Cpu).unwrap();
                    let (a, b) = q.forward(&s, &z).unwrap();
                    a.to_vec1::<f32>().unwrap()[0].min(b.to_vec1::<f32>().unwrap()[0])
                })
                .fold(f32::NEG_INFINITY, f32::max);
            assert!((got[row] - best).abs() < 1e-5, "row {row}: {} vs {best}", got[row]);
        }
    }

    #[test]
    fn without_a_table_the_bootstrap_is_v_of_the_next_state() {
        let (q, v) = nets();
        let buf = buffer(4, None);
        let got = bootstrap(&v, &q, &buf, &[1, 3], 4, 16, &Device::Cpu).unwrap().to_vec1::<f32>().unwrap();
        let next = take(&buf.next, 4, &[1, 3], &Device::Cpu).unwrap();
        assert_eq!(got, v.forward(&next).unwrap().to_vec1::<f32>().unwrap());
    }
}
