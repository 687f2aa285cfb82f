//! Stage 2: the latent diffusion model μψ(z | s) (paper Algorithm 4).
//!
//! Every `encode_stride`-th segment is encoded with the trained encoder's posterior mean (as
//! LDCQ), giving pairs (s_t, z_t). The denoiser is trained to predict z_0 from
//! z_j = √ᾱ_j z_0 + √(1−ᾱ_j) ε with loss min(SNR(j), γ)·‖z_0 − ẑ_0‖², j ~ U{1..T}; with
//! probability `drop_prob` a row's state is replaced by the learned null embedding
//! (classifier-free guidance).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;

use super::adam::Adam;
use super::batch::{DataSplit, gather, randn, sample_ids, sample_steps, take_rows as rows};
use super::losses::weighted_x0_loss;
use super::run::{CheckpointState, MetricsLog, Progress, RunDir, load_checkpoint, load_tensors, save_checkpoint, save_tensors, stage_rng};
use super::{StageOutcome, TrainConfig};
use crate::data::{SegmentIndex, Statistics};
use crate::diffusion::{SamplerConfig, Schedule, SeededNoise, sample_latents};
use crate::error::{Error, Result};
use crate::models::{Denoiser, SkillModel};
use crate::nn::init::{reseed_varmap, varmap_tensors};

const STAGE: &str = "diffusion";

/// Encoded (state, latent) pairs.
pub struct Encoded {
    /// Segment ids encoded.
    pub ids: Vec<usize>,
    /// Normalised s_t, (N, obs).
    pub states: Vec<f32>,
    /// Posterior means, (N, latent).
    pub latents: Vec<f32>,
}

/// Encodes segments `ids` (posterior means) in batches of 512.
pub fn encode(skill: &SkillModel, seg: &SegmentIndex<'_>, stats: &Statistics, ids: &[usize], progress: &mut dyn Progress) -> Result<Encoded> {
    let dev = Device::Cpu;
    let mut states = Vec::with_capacity(ids.len() * seg.dataset().obs_dim());
    let mut latents = Vec::new();
    progress.message(&format!("encoding {} segments", ids.len()));
    for chunk in ids.chunks(512) {
        let b = gather(seg, chunk, stats, &dev)?;
        let post = skill.encode(&b.states, &b.actions)?;
        states.extend(b.s0.flatten_all()?.to_vec1::<f32>()?);
        latents.extend(post.mean.flatten_all()?.to_vec1::<f32>()?);
    }
    Ok(Encoded { ids: ids.to_vec(), states, latents })
}

/// Trains stage 2 from the stage-1 skill weights; returns the best denoiser weights.
#[allow(clippy::too_many_arguments)]
pub fn train(
    cfg: &TrainConfig,
    skill_weights: &HashMap<String, Tensor>,
    seg: &SegmentIndex<'_>,
    stats: &Statistics,
    run: &RunDir,
    resume: bool,
    progress: &mut dyn Progress,
) -> Result<StageOutcome> {
    let dev = Device::Cpu;
    let c = &cfg.diffusion;
    let m = &cfg.models;
    let skill = SkillModel::new(&m.skill, VarBuilder::from_tensors(skill_weights.clone(), DType::F32, &dev))?;
    let ids: Vec<usize> = (0..seg.len()).step_by(c.encode_stride.max(1)).collect();
    let t0 = std::time::Instant::now();
    let enc = encode(&skill, seg, stats, &ids, progress)?;
    let encode_seconds = t0.elapsed().as_secs_f64();
    let (obs, latent) = (m.denoiser.obs_dim, m.denoiser.latent_dim);
    let n = enc.ids.len();
    if n < 2 {
        return Err(Error::Config(format!("only {n} segments to train the diffusion model on")));
    }

    let vm = VarMap::new();
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_varmap(&vm, DType::F32, &dev))?;
    reseed_varmap(&vm, |vb| Denoiser::new(&m.denoiser, vb), cfg.seed ^ 0xd1)?;
    let mut adam = Adam::new(&vm, c.adam.clone())?;
    let schedule = Schedule::new(&m.schedule)?;
    let ckpt = run.checkpoints(STAGE)?;
    let mut rng = stage_rng(cfg.seed, STAGE);
    let split = DataSplit::new(n, cfg.data.val_fraction, &mut stage_rng(cfg.seed, "diffusion-split"));
    let mut state = CheckpointState::default();
    if resume {
        if let Some(s) = load_checkpoint(&ckpt, &[("denoiser", &vm)], &mut [("denoiser", &mut adam)])? {
            rng.set_word_pos(s.rng_word_pos);
            state = s;
        }
    }
    let per_epoch = (split.train.len() as f64 / c.batch as f64).ceil();
    let mut total = (c.epochs * per_epoch).ceil() as u64;
    if c.max_steps > 0 {
        total = total.min(c.max_steps);
    }
    let mut log = MetricsLog::open(&run.metrics(STAGE), state.step)?;
    progress.stage_start(STAGE, total, state.step);

    let loss_on = |ids: &[usize], rng: &mut rand_chacha::ChaCha8Rng, drop: f64| -> Result<Tensor> {
        let b = ids.len();
        let s = rows(&enc.states, obs, ids, &dev)?;
        let z0 = rows(&enc.latents, latent, ids, &dev)?;
        let js = sample_steps(b, schedule.steps(), rng);
        let zj = schedule.add_noise(&z0, &randn(&[b, latent], rng, &dev)?, &js)?;
        let steps = Tensor::from_vec(js.iter().map(|&j| j as f32).collect::<Vec<_>>(), b, &dev)?;
        let keep: Vec<f32> = (0..b).map(|_| if rng.random::<f64>() < drop { 0.0 } else { 1.0 }).collect();
        let keep = Tensor::from_vec(keep, (b, 1), &dev)?;
        let w: Vec<f32> = js.iter().map(|&j| schedule.min_snr_weight(j, c.min_snr_gamma) as f32).collect();
        Ok(weighted_x0_loss(&den.forward(&zj, &steps, &s, Some(&keep))?, &z0, &Tensor::from_vec(w, b, &dev)?)?)
    };
    let val_batches: Vec<Vec<usize>> = split.val.chunks(c.batch).take(8).map(|ch| ch.to_vec()).collect();

    let started = std::time::Instant::now();
    while state.step < total {
        let ids = sample_ids(&split.train, c.batch, &mut rng);
        let loss = loss_on(&ids, &mut rng, c.drop_prob)?;
        let l = loss.to_scalar::<f32>()? as f64;
        if !l.is_finite() {
            return Err(Error::Config(format!("diffusion loss became {l} at step {}", state.step)));
        }
        let gnorm = adam.backward_step(&loss)?;
        state.step += 1;
        let mut metrics = vec![("loss", l), ("grad_norm", gnorm)];
        if state.step % c.eval_every == 0 || state.step == total {
            let mut vrng = stage_rng(cfg.seed, "diffusion-val");
            let mut sum = 0.0;
            for ids in &val_batches {
                sum += loss_on(ids, &mut vrng, 0.0)?.to_scalar::<f32>()? as f64;
            }
            let val = sum / val_batches.len().max(1) as f64;
            metrics.push(("val_loss", val));
            if state.best_val.is_none_or(|b| val < b) {
                state.best_val = Some(val);
                state.best_step = Some(state.step);
                save_tensors(&ckpt.join("best-denoiser.safetensors"), &varmap_tensors(&vm))?;
            }
        }
        if state.step % 10 == 0 || metrics.len() > 2 {
            metrics.push(("elapsed_s", started.elapsed().as_secs_f64()));
            log.log(state.step, &metrics)?;
        }
        progress.step(state.step, &metrics);
        if state.step % c.checkpoint_every == 0 || state.step == total {
            state.rng_word_pos = rng.get_word_pos();
            save_checkpoint(&ckpt, &[("denoiser", &vm)], &[("denoiser", &adam)], &[], &state)?;
        }
    }
    progress.stage_end();
    let best = if ckpt.join("best-denoiser.safetensors").exists() {
        load_tensors(&ckpt.join("best-denoiser.safetensors"))?
    } else {
        varmap_tensors(&vm)
    };

    // Sanity check: latents sampled for validation states against their encoder latents.
    let check = latent_statistics_check(&best, cfg, &enc, &split.val, &schedule)?;
    let mut weights = HashMap::new();
    weights.insert("denoiser".to_string(), best);
    Ok(StageOutcome {
        weights,
        summary: serde_json::json!({
            "steps": state.step,
            "segments_encoded": n,
            "encode_seconds": encode_seconds,
            "best_val_loss": state.best_val,
            "best_step": state.best_step,
            "seconds": started.elapsed().as_secs_f64(),
            "sample_check": check,
        }),
    })
}

/// Compares per-dimension mean/std of DDIM-10 samples (64 per state, up to 64 validation
/// states) with those of the same states' encoder latents, and the mean distance from each
/// state's samples to its own encoder latent against the distance to other states' latents.
fn latent_statistics_check(
    weights: &HashMap<String, Tensor>,
    cfg: &TrainConfig,
    enc: &Encoded,
    val: &[usize],
    schedule: &Schedule,
) -> Result<serde_json::Value> {
    let dev = Device::Cpu;
    let m = &cfg.models;
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_tensors(weights.clone(), DType::F32, &dev))?;
    let ids: Vec<usize> = val.iter().copied().take(64).collect();
    let (obs, latent, per) = (m.denoiser.obs_dim, m.denoiser.latent_dim, 64);
    let states = rows(&enc.states, obs, &ids, &dev)?;
    let mut noise: Vec<SeededNoise> = (0..ids.len()).map(|i| SeededNoise::new(cfg.seed ^ i as u64)).collect();
    let sampler = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
    let samples = sample_latents(&den, schedule, &sampler, &states, per, 0.0, &mut noise)?.to_vec3::<f32>()?;
    let enc_z: Vec<&[f32]> = ids.iter().map(|&i| &enc.latents[i * latent..(i + 1) * latent]).collect();
    let (mut sm, mut ss, mut em, mut es) = (vec![0f64; latent], vec![0f64; latent], vec![0f64; latent], vec![0f64; latent]);
    let count = (ids.len() * per) as f64;
    for (i, s) in samples.iter().enumerate() {
        for z in s {
            for d in 0..latent {
                sm[d] += z[d] as f64 / count;
            }
        }
        for d in 0..latent {
            em[d] += enc_z[i][d] as f64 / ids.len() as f64;
        }
    }
    let mut own = 0.0;
    let mut other = 0.0;
    for (i, s) in samples.iter().enumerate() {
        for z in s {
            for d in 0..latent {
                ss[d] += (z[d] as f64 - sm[d]).powi(2) / count;
            }
            let dist = |e: &[f32]| -> f64 { z.iter().zip(e).map(|(a, b)| (*a as f64 - *b as f64).powi(2)).sum::<f64>().sqrt() };
            own += dist(enc_z[i]) / count;
            other += dist(enc_z[(i + 1) % enc_z.len()]) / count;
        }
        for d in 0..latent {
            es[d] += (enc_z[i][d] as f64 - em[d]).powi(2) / ids.len() as f64;
        }
    }
    let mean_gap = sm.iter().zip(&em).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
    let std_ratio: Vec<f64> = ss.iter().zip(&es).map(|(a, b)| a.sqrt() / b.sqrt().max(1e-9)).collect();
    Ok(serde_json::json!({
        "states": ids.len(),
        "samples_per_state": per,
        "max_abs_mean_gap": mean_gap,
        "encoder_std_mean": es.iter().map(|v| v.sqrt()).sum::<f64>() / latent as f64,
        "sample_std_over_encoder_std": std_ratio,
        "mean_dist_to_own_latent": own,
        "mean_dist_to_other_state_latent": other,
    }))
}
