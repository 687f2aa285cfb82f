//! Stage 1: the β-VAE skill model with its auxiliary transformer denoiser (paper Algorithm 3).
//!
//! Per batch of H-step segments (per-timestep normalisation as LDCQ):
//! `L = −mean_{B,H} log π(a|s,z) + β·KL(q(z|s,a) ‖ p(z|s_t))/H − log f(s_{t+H}|s_t,z)/H + L4`,
//! with z = μ + σ·ε from the encoder, p(z|s_t) the skill model's state prior, and
//! L4 = mean_B min(SNR(j), γ)·‖z − aux(z_j, s_t, j)‖², z_j = √ᾱ_j z + √(1−ᾱ_j) ε′,
//! j ~ U{1..T_aux}, the auxiliary denoiser's loss.
//!
//! On disk the auxiliary denoiser keeps its first name, `prior`: `checkpoints/vae/prior.safetensors`,
//! `best-prior.safetensors`, `weights/prior.safetensors`, the `prior.` prefix of its variables
//! in `optimizer-joint.safetensors`, and the logged L4 metric `prior` (read by the Python
//! checks and benchmarks, and by every run directory written so far).

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand_chacha::ChaCha8Rng;

use super::adam::Adam;
use super::batch::gather;
use super::checkpoint::{CheckpointParts, set_varmap};
use super::ema;
use super::losses::weighted_x0_loss;
use super::random::{randn, sample_ids, sample_steps, stage_rng};
use super::stage::{Cadence, Metrics, Stage, StageContext, finite, run_stage, scalar};
use super::{StageOutcome, TrainConfig};
use crate::data::{SegmentIndex, SegmentTensors, Statistics};
use crate::diffusion::{Schedule, ScheduleConfig};
use crate::error::Result;
use crate::models::{AuxDenoiser, SkillModel};
use crate::nn::init::{reseed_varmap, varmap_tensors};

/// The auxiliary denoiser's name in files, optimiser keys and the metrics log (see the module
/// documentation).
const AUX_ON_DISK: &str = "prior";

/// The weight average's name in checkpoints (`vae.ema_decay` > 0); the stage hands it on as
/// `skill`.
const EMA_ON_DISK: &str = "ema-skill";

struct Nets {
    skill: SkillModel,
    aux: AuxDenoiser,
    skill_vm: VarMap,
    aux_vm: VarMap,
    aux_schedule: Schedule,
    /// The skill model over the weight average θ̄ and its variables (`vae.ema_decay` > 0).
    ema: Option<(SkillModel, VarMap)>,
}

/// The loss terms of one batch.
struct Terms {
    total: Tensor,
    action_nll: f64,
    kl: f64,
    state_nll: f64,
    aux: f64,
}

/// The loss terms with `skill` (the live model or its weight average) and the auxiliary denoiser.
/// `policy_noise` is the std of the noise on the policy decoder's states (`vae.policy_state_noise`
/// in training, 0 in validation); at 0 no noise is drawn, so the random stream is unchanged.
fn losses(
    skill: &SkillModel,
    n: &Nets,
    cfg: &TrainConfig,
    b: &SegmentTensors,
    policy_noise: f64,
    rng: &mut ChaCha8Rng,
    dev: &Device,
) -> Result<Terms> {
    let (bsz, h, _) = b.states.dims3()?;
    let c = &cfg.vae;
    let latent = cfg.models.skill.latent_dim;
    let post = skill.encode(&b.states, &b.actions)?;
    let z = post.sample_with(&randn(&[bsz, latent], rng, dev)?)?;
    let zz = z.unsqueeze(1)?.broadcast_as((bsz, h, latent))?.contiguous()?;
    let policy_states = if policy_noise > 0.0 {
        (&b.states + (randn(b.states.dims(), rng, dev)? * policy_noise)?)?
    } else {
        b.states.clone()
    };
    let action_nll = skill.policy(&policy_states, &zz)?.log_prob(&b.actions)?.mean_all()?.neg()?;
    let kl = (post.kl(&skill.state_prior(&b.s0)?)?.mean_all()? / h as f64)?;
    let z_dec = if c.detach_state_decoder { z.detach() } else { z.clone() };
    let state_nll = (skill.predict_future(&b.s0, &z_dec)?.log_prob(&b.next_state)?.mean_all()?.neg()? / h as f64)?;
    let z_aux = if c.aux_detach_z { z.detach() } else { z.clone() };
    let js = sample_steps(bsz, n.aux_schedule.steps(), rng);
    let zj = n.aux_schedule.add_noise(&z_aux, &randn(&[bsz, latent], rng, dev)?, &js)?;
    let steps = Tensor::from_vec(js.iter().map(|&j| j as f32).collect::<Vec<_>>(), bsz, dev)?;
    let w: Vec<f32> = js.iter().map(|&j| n.aux_schedule.min_snr_weight(j, c.min_snr_gamma) as f32).collect();
    let aux = weighted_x0_loss(&n.aux.forward(&zj, &steps, &b.s0)?, &z_aux, &Tensor::from_vec(w, bsz, dev)?)?;
    let total = (((&action_nll + (&kl * c.beta)?)? + &state_nll)? + &aux)?;
    Ok(Terms { action_nll: scalar(&action_nll)?, kl: scalar(&kl)?, state_nll: scalar(&state_nll)?, aux: scalar(&aux)?, total })
}

struct VaeTraining<'a> {
    cfg: &'a TrainConfig,
    seg: &'a SegmentIndex<'a>,
    stats: &'a Statistics,
    train_ids: &'a [usize],
    /// A fixed validation set: up to 8 batches, evaluated with fixed noise.
    val_batches: Vec<Vec<usize>>,
    device: Device,
    nets: Nets,
    adam: Adam,
    cadence: Cadence,
}

impl<'a> VaeTraining<'a> {
    fn new(ctx: &StageContext<'a>) -> Result<Self> {
        let (cfg, dev) = (ctx.cfg, ctx.device);
        let (c, m) = (&cfg.vae, &cfg.models);
        let skill_vm = VarMap::new();
        let aux_vm = VarMap::new();
        let skill = SkillModel::new(&m.skill, VarBuilder::from_varmap(&skill_vm, DType::F32, dev))?;
        let aux = AuxDenoiser::new(&m.aux_denoiser, VarBuilder::from_varmap(&aux_vm, DType::F32, dev))?;
        reseed_varmap(&skill_vm, |vb| SkillModel::new(&m.skill, vb), cfg.seed)?;
        reseed_varmap(&aux_vm, |vb| AuxDenoiser::new(&m.aux_denoiser, vb), cfg.seed ^ 0x51)?;
        let aux_schedule = Schedule::new(&ScheduleConfig { steps: m.aux_denoiser_steps, ..m.schedule.clone() })?;
        let ema = if c.ema_decay > 0.0 {
            let vm = VarMap::new();
            let avg = SkillModel::new(&m.skill, VarBuilder::from_varmap(&vm, DType::F32, dev))?;
            set_varmap(&vm, &varmap_tensors(&skill_vm), Path::new(EMA_ON_DISK))?;
            Some((avg, vm))
        } else {
            None
        };
        let nets = Nets { skill, aux, skill_vm, aux_vm, aux_schedule, ema };
        // One optimiser over both networks (the paper trains θ and the auxiliary denoiser jointly).
        let joint = VarMap::new();
        {
            let mut data = joint.data().lock().expect("varmap lock poisoned. This is a bug.");
            for (k, v) in nets.skill_vm.data().lock().expect("varmap lock poisoned. This is a bug.").iter() {
                data.insert(format!("skill.{k}"), v.clone());
            }
            for (k, v) in nets.aux_vm.data().lock().expect("varmap lock poisoned. This is a bug.").iter() {
                data.insert(format!("{AUX_ON_DISK}.{k}"), v.clone());
            }
        }
        let adam = Adam::new(&joint, c.adam.clone())?;
        let split = ctx.split;
        let total = Cadence::epoch_steps(split.train.len(), c.batch, c.epochs, c.max_steps);
        let val_batches = split.val.chunks(c.batch).take(8).map(|ch| ch.to_vec()).collect();
        Ok(Self {
            cfg,
            seg: ctx.seg,
            stats: ctx.stats,
            train_ids: &split.train,
            val_batches,
            device: dev.clone(),
            nets,
            adam,
            cadence: Cadence { total, eval_every: c.eval_every, checkpoint_every: c.checkpoint_every },
        })
    }
}

impl Stage for VaeTraining<'_> {
    const NAME: &'static str = "vae";

    fn cadence(&self) -> Cadence {
        self.cadence
    }

    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics> {
        let ids = sample_ids(self.train_ids, self.cfg.vae.batch, rng);
        let b = gather(self.seg, &ids, self.stats, &self.device)?;
        let t = losses(&self.nets.skill, &self.nets, self.cfg, &b, self.cfg.vae.policy_state_noise, rng, &self.device)?;
        let loss = finite(Self::NAME, "loss", scalar(&t.total)?, done + 1)?;
        let gnorm = self.adam.backward_step(&t.total)?;
        if let Some((_, avg)) = &self.nets.ema {
            ema::update(avg, &self.nets.skill_vm, ema::decay_at(self.cfg.vae.ema_decay, done + 1))?;
        }
        Ok(vec![
            ("loss", loss),
            ("action_nll", t.action_nll),
            ("kl", t.kl),
            ("state_nll", t.state_nll),
            (AUX_ON_DISK, t.aux),
            ("grad_norm", gnorm),
        ])
    }

    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>> {
        let mut vrng = stage_rng(self.cfg.seed, "vae-val");
        let skill = self.nets.ema.as_ref().map_or(&self.nets.skill, |(avg, _)| avg);
        let mut sum = 0.0;
        for ids in &self.val_batches {
            let b = gather(self.seg, ids, self.stats, &self.device)?;
            sum += scalar(&losses(skill, &self.nets, self.cfg, &b, 0.0, &mut vrng, &self.device)?.total)?;
        }
        Ok(Some(("val_loss", sum / self.val_batches.len().max(1) as f64)))
    }

    fn parts(&mut self) -> CheckpointParts<'_> {
        let mut networks = vec![("skill", &self.nets.skill_vm), (AUX_ON_DISK, &self.nets.aux_vm)];
        if let Some((_, avg)) = &self.nets.ema {
            networks.push((EMA_ON_DISK, avg));
        }
        CheckpointParts { networks, optimizers: vec![("joint", &mut self.adam)] }
    }
}

/// Trains stage 1 and returns the best (lowest validation loss) skill model and auxiliary
/// denoiser (`weights["skill"]`, `weights["prior"]`). With `vae.ema_decay` > 0 the skill model
/// is the weight average θ̄, validated and kept in place of θ.
pub fn train(ctx: &mut StageContext<'_>) -> Result<StageOutcome> {
    let mut stage = VaeTraining::new(ctx)?;
    let mut run = run_stage(ctx, &mut stage)?;
    if let Some(avg) = run.weights.remove(EMA_ON_DISK) {
        run.weights.insert("skill".into(), avg);
    }
    let summary = serde_json::json!({ "ema_decay": ctx.cfg.vae.ema_decay, "policy_state_noise": ctx.cfg.vae.policy_state_noise });
    Ok(run.outcome("best_val_loss", summary, ctx.device))
}
