//! Stage 1: the β-VAE skill model with its transformer diffusion prior (paper Algorithm 3).
//!
//! Per batch of H-step segments (per-timestep normalisation as LDCQ):
//! `L = −mean_{B,H} log π(a|s,z) + β·KL(q(z|s,a) ‖ p(z|s_t))/H − log f(s_{t+H}|s_t,z)/H + L4`,
//! with z = μ + σ·ε from the encoder and L4 = mean_B min(SNR(j), γ)·‖z − μ_prior(z_j, s_t, j)‖²,
//! z_j = √ᾱ_j z + √(1−ᾱ_j) ε′, j ~ U{1..T_prior}.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand_chacha::ChaCha8Rng;

use super::adam::Adam;
use super::batch::{DataSplit, gather, randn, sample_ids, sample_steps};
use super::losses::weighted_x0_loss;
use super::run::{CheckpointState, MetricsLog, Progress, RunDir, load_checkpoint, load_tensors, save_checkpoint, save_tensors, stage_rng};
use super::{StageOutcome, TrainConfig};
use crate::data::{SegmentIndex, SegmentTensors, Statistics};
use crate::diffusion::{Schedule, ScheduleConfig};
use crate::error::Result;
use crate::models::{AuxDenoiser, SkillModel};
use crate::nn::init::{reseed_varmap, varmap_tensors};

const STAGE: &str = "vae";

struct Nets {
    skill: SkillModel,
    prior: AuxDenoiser,
    skill_vm: VarMap,
    prior_vm: VarMap,
    prior_schedule: Schedule,
}

/// The loss terms of one batch.
struct Terms {
    total: Tensor,
    action_nll: f64,
    kl: f64,
    state_nll: f64,
    prior: f64,
}

fn losses(n: &Nets, cfg: &TrainConfig, b: &SegmentTensors, rng: &mut ChaCha8Rng, dev: &Device) -> Result<Terms> {
    let (bsz, h, _) = b.states.dims3()?;
    let c = &cfg.vae;
    let latent = cfg.models.skill.latent_dim;
    let post = n.skill.encode(&b.states, &b.actions)?;
    let z = post.sample_with(&randn(&[bsz, latent], rng, dev)?)?;
    let zz = z.unsqueeze(1)?.broadcast_as((bsz, h, latent))?.contiguous()?;
    let action_nll = n.skill.policy(&b.states, &zz)?.log_prob(&b.actions)?.mean_all()?.neg()?;
    let kl = (post.kl(&n.skill.state_prior(&b.s0)?)?.mean_all()? / h as f64)?;
    let z_dec = if c.detach_state_decoder { z.detach() } else { z.clone() };
    let state_nll = (n.skill.predict_future(&b.s0, &z_dec)?.log_prob(&b.next_state)?.mean_all()?.neg()? / h as f64)?;
    let z_prior = if c.aux_detach_z { z.detach() } else { z.clone() };
    let js = sample_steps(bsz, n.prior_schedule.steps(), rng);
    let zj = n.prior_schedule.add_noise(&z_prior, &randn(&[bsz, latent], rng, dev)?, &js)?;
    let steps = Tensor::from_vec(js.iter().map(|&j| j as f32).collect::<Vec<_>>(), bsz, dev)?;
    let w: Vec<f32> = js.iter().map(|&j| n.prior_schedule.min_snr_weight(j, c.min_snr_gamma) as f32).collect();
    let prior = weighted_x0_loss(&n.prior.forward(&zj, &steps, &b.s0)?, &z_prior, &Tensor::from_vec(w, bsz, dev)?)?;
    let total = (((&action_nll + (&kl * c.beta)?)? + &state_nll)? + &prior)?;
    let f = |t: &Tensor| -> Result<f64> { Ok(t.to_scalar::<f32>()? as f64) };
    Ok(Terms { action_nll: f(&action_nll)?, kl: f(&kl)?, state_nll: f(&state_nll)?, prior: f(&prior)?, total })
}

/// Trains stage 1 and returns the best (lowest validation loss) weights.
pub fn train(
    cfg: &TrainConfig,
    seg: &SegmentIndex<'_>,
    stats: &Statistics,
    split: &DataSplit,
    run: &RunDir,
    resume: bool,
    progress: &mut dyn Progress,
) -> Result<StageOutcome> {
    let dev = Device::Cpu;
    let c = &cfg.vae;
    let m = &cfg.models;
    let skill_vm = VarMap::new();
    let prior_vm = VarMap::new();
    let skill = SkillModel::new(&m.skill, VarBuilder::from_varmap(&skill_vm, DType::F32, &dev))?;
    let prior = AuxDenoiser::new(&m.aux_denoiser, VarBuilder::from_varmap(&prior_vm, DType::F32, &dev))?;
    reseed_varmap(&skill_vm, |vb| SkillModel::new(&m.skill, vb), cfg.seed)?;
    reseed_varmap(&prior_vm, |vb| AuxDenoiser::new(&m.aux_denoiser, vb), cfg.seed ^ 0x51)?;
    let prior_schedule = Schedule::new(&ScheduleConfig { steps: m.aux_denoiser_steps, ..m.schedule.clone() })?;
    let nets = Nets { skill, prior, skill_vm, prior_vm, prior_schedule };
    // One optimiser over both networks (the paper trains θ and the prior jointly).
    let joint = VarMap::new();
    {
        let mut data = joint.data().lock().expect("varmap lock poisoned. This is a bug.");
        for (k, v) in nets.skill_vm.data().lock().expect("varmap lock poisoned. This is a bug.").iter() {
            data.insert(format!("skill.{k}"), v.clone());
        }
        for (k, v) in nets.prior_vm.data().lock().expect("varmap lock poisoned. This is a bug.").iter() {
            data.insert(format!("prior.{k}"), v.clone());
        }
    }
    let mut adam = Adam::new(&joint, c.adam.clone())?;

    let ckpt = run.checkpoints(STAGE)?;
    let mut rng = stage_rng(cfg.seed, STAGE);
    let mut state = CheckpointState::default();
    if resume {
        if let Some(s) = load_checkpoint(&ckpt, &[("skill", &nets.skill_vm), ("prior", &nets.prior_vm)], &mut [("joint", &mut adam)])? {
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

    // A fixed validation set: up to 8 batches, with fixed noise.
    let val_ids: Vec<Vec<usize>> = split.val.chunks(c.batch).take(8).map(|ch| ch.to_vec()).collect();
    let evaluate = |nets: &Nets| -> Result<f64> {
        let mut vrng = stage_rng(cfg.seed, "vae-val");
        let mut sum = 0.0;
        for ids in &val_ids {
            let b = gather(seg, ids, stats, &dev)?;
            sum += losses(nets, cfg, &b, &mut vrng, &dev)?.total.to_scalar::<f32>()? as f64;
        }
        Ok(sum / val_ids.len().max(1) as f64)
    };

    let started = std::time::Instant::now();
    while state.step < total {
        let ids = sample_ids(&split.train, c.batch, &mut rng);
        let b = gather(seg, &ids, stats, &dev)?;
        let t = losses(&nets, cfg, &b, &mut rng, &dev)?;
        let loss = t.total.to_scalar::<f32>()? as f64;
        if !loss.is_finite() {
            return Err(crate::Error::Config(format!("vae loss became {loss} at step {}", state.step)));
        }
        let gnorm = adam.backward_step(&t.total)?;
        state.step += 1;
        let mut metrics = vec![
            ("loss", loss),
            ("action_nll", t.action_nll),
            ("kl", t.kl),
            ("state_nll", t.state_nll),
            ("prior", t.prior),
            ("grad_norm", gnorm),
        ];
        if state.step % c.eval_every == 0 || state.step == total {
            let val = evaluate(&nets)?;
            metrics.push(("val_loss", val));
            if state.best_val.is_none_or(|b| val < b) {
                state.best_val = Some(val);
                state.best_step = Some(state.step);
                save_tensors(&ckpt.join("best-skill.safetensors"), &varmap_tensors(&nets.skill_vm))?;
                save_tensors(&ckpt.join("best-prior.safetensors"), &varmap_tensors(&nets.prior_vm))?;
            }
        }
        if state.step % 10 == 0 || metrics.len() > 6 {
            metrics.push(("elapsed_s", started.elapsed().as_secs_f64()));
            log.log(state.step, &metrics)?;
        }
        progress.step(state.step, &metrics);
        if state.step % c.checkpoint_every == 0 || state.step == total {
            state.rng_word_pos = rng.get_word_pos();
            save_checkpoint(&ckpt, &[("skill", &nets.skill_vm), ("prior", &nets.prior_vm)], &[("joint", &adam)], &[], &state)?;
        }
    }
    progress.stage_end();
    let (skill, prior) = if ckpt.join("best-skill.safetensors").exists() {
        (load_tensors(&ckpt.join("best-skill.safetensors"))?, load_tensors(&ckpt.join("best-prior.safetensors"))?)
    } else {
        (varmap_tensors(&nets.skill_vm), varmap_tensors(&nets.prior_vm))
    };
    let mut weights = HashMap::new();
    weights.insert("skill".to_string(), skill);
    weights.insert("prior".to_string(), prior);
    Ok(StageOutcome {
        weights,
        summary: serde_json::json!({
            "steps": state.step,
            "best_val_loss": state.best_val,
            "best_step": state.best_step,
            "seconds": started.elapsed().as_secs_f64(),
        }),
    })
}
