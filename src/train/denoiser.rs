//! Stage 2: the latent denoiser μψ(z | s), the latent diffusion model (paper Algorithm 4).
//!
//! Every `encode_stride`-th segment is encoded with the trained encoder's posterior mean (as
//! LDCQ), giving pairs (s_t, z_t). The denoiser is trained to predict z_0 from
//! z_j = √ᾱ_j z_0 + √(1−ᾱ_j) ε with loss min(SNR(j), γ)·‖z_0 − ẑ_0‖², j ~ U{1..T}; with
//! probability `drop_prob` a row's state is replaced by the learned null embedding
//! (classifier-free guidance). With `diffusion.advantage_temperature > 0` (an option, off by
//! default) each pair's loss is also weighted by its advantage ([`super::advantage`]). The stage
//! is named `diffusion` (CLI, run directory, summary).

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::{VarBuilder, VarMap};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::adam::Adam;
use super::advantage;
use super::batch::take_rows as rows;
use super::checkpoint::CheckpointParts;
use super::encode::{Encoded, SegmentEncoder};
use super::losses::weighted_x0_loss;
use super::random::{randn, sample_ids, sample_steps, stage_rng};
use super::split::DataSplit;
use super::stage::{Cadence, Metrics, Stage, StageContext, finite, run_stage, scalar};
use super::{StageOutcome, TrainConfig};
use crate::diffusion::{SamplerConfig, Schedule, SeededNoise, sample_latents};
use crate::error::{Error, Result};
use crate::models::{Denoiser, SkillModel};
use crate::nn::init::reseed_varmap;

struct DenoiserTraining<'a> {
    cfg: &'a TrainConfig,
    enc: Encoded,
    /// Split of the encoded pairs (indices into `enc`).
    split: DataSplit,
    val_batches: Vec<Vec<usize>>,
    device: Device,
    den: Denoiser,
    vm: VarMap,
    adam: Adam,
    schedule: Schedule,
    cadence: Cadence,
    /// Per-pair advantage weights (mean 1), when the option is on.
    advantage: Option<Vec<f32>>,
}

impl DenoiserTraining<'_> {
    /// The weighted z_0 loss of encoded pairs `ids`, the condition dropped with probability `drop`.
    fn loss_on(&self, ids: &[usize], rng: &mut ChaCha8Rng, drop: f64) -> Result<Tensor> {
        let (c, dev, schedule) = (&self.cfg.diffusion, &self.device, &self.schedule);
        let (obs, latent) = (self.cfg.models.denoiser.obs_dim, self.cfg.models.denoiser.latent_dim);
        let b = ids.len();
        let s = rows(&self.enc.states, obs, ids, dev)?;
        let z0 = rows(&self.enc.latents, latent, ids, dev)?;
        let js = sample_steps(b, schedule.steps(), rng);
        let zj = schedule.add_noise(&z0, &randn(&[b, latent], rng, dev)?, &js)?;
        let steps = Tensor::from_vec(js.iter().map(|&j| j as f32).collect::<Vec<_>>(), b, dev)?;
        let keep: Vec<f32> = (0..b).map(|_| if rng.random::<f64>() < drop { 0.0 } else { 1.0 }).collect();
        let keep = Tensor::from_vec(keep, (b, 1), dev)?;
        let pair = |k: usize| self.advantage.as_ref().map_or(1.0, |a| a[ids[k]]);
        let w: Vec<f32> = js.iter().enumerate().map(|(k, &j)| schedule.min_snr_weight(j, c.min_snr_gamma) as f32 * pair(k)).collect();
        Ok(weighted_x0_loss(&self.den.forward(&zj, &steps, &s, Some(&keep))?, &z0, &Tensor::from_vec(w, b, dev)?)?)
    }
}

impl Stage for DenoiserTraining<'_> {
    const NAME: &'static str = "diffusion";

    fn cadence(&self) -> Cadence {
        self.cadence
    }

    fn step(&mut self, done: u64, rng: &mut ChaCha8Rng) -> Result<Metrics> {
        let c = &self.cfg.diffusion;
        let ids = sample_ids(&self.split.train, c.batch, rng);
        let loss = self.loss_on(&ids, rng, c.drop_prob)?;
        let l = finite(Self::NAME, "loss", scalar(&loss)?, done + 1)?;
        let gnorm = self.adam.backward_step(&loss)?;
        Ok(vec![("loss", l), ("grad_norm", gnorm)])
    }

    fn evaluate(&mut self) -> Result<Option<(&'static str, f64)>> {
        let mut vrng = stage_rng(self.cfg.seed, "diffusion-val");
        let mut sum = 0.0;
        for ids in &self.val_batches {
            sum += scalar(&self.loss_on(ids, &mut vrng, 0.0)?)?;
        }
        Ok(Some(("val_loss", sum / self.val_batches.len().max(1) as f64)))
    }

    fn parts(&mut self) -> CheckpointParts<'_> {
        CheckpointParts { networks: vec![("denoiser", &self.vm)], optimizers: vec![("denoiser", &mut self.adam)] }
    }
}

/// Trains stage 2 from the stage-1 skill weights (and, for the advantage weighting, stage 3's
/// `q` and `value` weights); returns the best denoiser weights (`weights["denoiser"]`).
pub fn train(
    ctx: &mut StageContext<'_>,
    skill_weights: &HashMap<String, Tensor>,
    critic: Option<(&HashMap<String, Tensor>, &HashMap<String, Tensor>)>,
) -> Result<StageOutcome> {
    let (cfg, dev) = (ctx.cfg, ctx.device);
    let c = &cfg.diffusion;
    let m = &cfg.models;
    let skill = SkillModel::new(&m.skill, VarBuilder::from_tensors(skill_weights.clone(), DType::F32, dev))?;
    let ids: Vec<usize> = (0..ctx.seg.len()).step_by(c.encode_stride.max(1)).collect();
    let t0 = std::time::Instant::now();
    let enc = SegmentEncoder { skill: &skill, seg: ctx.seg, stats: ctx.stats, device: dev }.encode(&ids, ctx.progress)?;
    let encode_seconds = t0.elapsed().as_secs_f64();
    let n = enc.ids.len();
    if n < 2 {
        return Err(Error::invalid(
            "diffusion.encode_stride",
            format!("{} leaves {n} of {} segments to train the latent denoiser on (at least 2 needed)", c.encode_stride, ctx.seg.len()),
        ));
    }

    let advantage = match critic {
        Some(critic) if c.advantage_temperature > 0.0 => Some(advantage::weights(cfg, ctx.seg, ctx.stats, &enc, critic, dev)?),
        _ => None,
    };
    if let Some(a) = &advantage {
        ctx.progress.message(&format!("advantage weights: {}", a.summary));
    }

    let vm = VarMap::new();
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_varmap(&vm, DType::F32, dev))?;
    reseed_varmap(&vm, |vb| Denoiser::new(&m.denoiser, vb), cfg.seed ^ 0xd1)?;
    let adam = Adam::new(&vm, c.adam.clone())?;
    let schedule = Schedule::new(&m.schedule)?;
    let split = DataSplit::new(n, cfg.data.val_fraction, &mut stage_rng(cfg.seed, "diffusion-split"));
    let total = Cadence::epoch_steps(split.train.len(), c.batch, c.epochs, c.max_steps);
    let cadence = Cadence { total, eval_every: c.eval_every, checkpoint_every: c.checkpoint_every };
    let val_batches = split.val.chunks(c.batch).take(8).map(|ch| ch.to_vec()).collect();
    let advantage_summary = advantage.as_ref().map(|a| a.summary.clone());
    let advantage = advantage.map(|a| a.weights);
    let mut stage = DenoiserTraining { cfg, enc, split, val_batches, device: dev.clone(), den, vm, adam, schedule, cadence, advantage };
    let run = run_stage(ctx, &mut stage)?;

    // Sanity check: latents sampled for validation states against their encoder latents.
    let best = &run.weights["denoiser"];
    let check = latent_statistics_check(best, cfg, &stage.enc, &stage.split.val, &stage.schedule, dev)?;
    let summary = serde_json::json!({
        "segments_encoded": n,
        "encode_seconds": encode_seconds,
        "sample_check": check,
        "advantage_weights": advantage_summary,
    });
    Ok(run.outcome("best_val_loss", summary, dev))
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
    dev: &Device,
) -> Result<serde_json::Value> {
    let m = &cfg.models;
    let den = Denoiser::new(&m.denoiser, VarBuilder::from_tensors(weights.clone(), DType::F32, dev))?;
    let ids: Vec<usize> = val.iter().copied().take(64).collect();
    let (obs, latent, per) = (m.denoiser.obs_dim, m.denoiser.latent_dim, 64);
    let states = rows(&enc.states, obs, &ids, dev)?;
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
