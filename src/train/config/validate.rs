//! [`TrainConfig::validate`]: every setting that would make a run fail, panic or train nothing,
//! refused before any work starts, with the dotted key of the field at fault.

use super::{AdamConfig, TrainConfig};
use crate::diffusion::{Schedule, ScheduleConfig};
use crate::error::{Error, Result};
use crate::models::{Actor, AuxDenoiser, Denoiser, SkillModel, TwinQ, ValueNet};
use crate::nn::init::record_parameters;

fn at_least_one(field: &str, v: u64) -> Result<()> {
    if v == 0 { Err(Error::invalid(field, "must be at least 1, got 0")) } else { Ok(()) }
}

/// `v` finite and in the interval from `lo` to `hi`, each end closed or open as the flags say.
fn within(field: &str, v: f64, (lo, lo_closed): (f64, bool), (hi, hi_closed): (f64, bool)) -> Result<()> {
    let above = if lo_closed { v >= lo } else { v > lo };
    let below = if hi_closed { v <= hi } else { v < hi };
    if v.is_finite() && above && below {
        return Ok(());
    }
    let (open, close) = (if lo_closed { '[' } else { '(' }, if hi_closed { ']' } else { ')' });
    Err(Error::invalid(field, format!("must be finite and in {open}{lo}, {hi}{close}, got {v}")))
}

fn positive(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v > 0.0 { Ok(()) } else { Err(Error::invalid(field, format!("must be finite and positive, got {v}"))) }
}

fn non_negative(field: &str, v: f64) -> Result<()> {
    if v.is_finite() && v >= 0.0 { Ok(()) } else { Err(Error::invalid(field, format!("must be finite and at least 0, got {v}"))) }
}

fn fraction(field: &str, v: f64) -> Result<()> {
    within(field, v, (0.0, true), (1.0, true))
}

fn adam(prefix: &str, a: &AdamConfig) -> Result<()> {
    positive(&format!("{prefix}.lr"), a.lr)?;
    within(&format!("{prefix}.beta1"), a.beta1, (0.0, true), (1.0, false))?;
    within(&format!("{prefix}.beta2"), a.beta2, (0.0, true), (1.0, false))?;
    positive(&format!("{prefix}.eps"), a.eps)?;
    non_negative(&format!("{prefix}.weight_decay"), a.weight_decay)?;
    non_negative(&format!("{prefix}.clip_grad_norm"), a.clip_grad_norm)
}

/// The settings every stage has: batch size, optimiser, evaluation and checkpoint intervals.
fn stage_loop(stage: &str, batch: usize, adam_cfg: &AdamConfig, eval_every: u64, checkpoint_every: u64) -> Result<()> {
    at_least_one(&format!("{stage}.batch"), batch as u64)?;
    adam(&format!("{stage}.adam"), adam_cfg)?;
    at_least_one(&format!("{stage}.eval_every"), eval_every)?;
    at_least_one(&format!("{stage}.checkpoint_every"), checkpoint_every)
}

fn same_dim(field: &str, got: usize, source: &str, want: usize) -> Result<()> {
    if got == want {
        return Ok(());
    }
    Err(Error::invalid(field, format!("is {got} but {source} is {want} (TrainConfig::set_dims makes them agree)")))
}

fn schedule(field: &str, cfg: &ScheduleConfig) -> Result<Schedule> {
    Schedule::new(cfg).map_err(|e| Error::invalid(field, e.to_string()))
}

fn builds<T>(field: &str, build: impl FnOnce(candle_nn::VarBuilder) -> candle_core::Result<T>) -> Result<()> {
    record_parameters(build).map(|_| ()).map_err(|e| Error::invalid(field, e.to_string()))
}

impl TrainConfig {
    /// Checks the configuration: names, intervals, batch sizes and step budgets, probabilities
    /// and rates, the diffusion schedules and samplers, that every network can be built, and that
    /// the networks' dimensions agree (`obs_dim`/`act_dim` with the skill model's, `latent_dim`
    /// with `models.skill.latent_dim`, the skill model's horizon with `data.horizon`: what
    /// [`TrainConfig::set_dims`] fills in). The error is [`Error::InvalidInput`] naming the
    /// dotted key at fault (`vae.eval_every`, `data.val_fraction`, `models.q.latent_dim`, ...).
    /// [`crate::train::train`] calls it before any work starts.
    pub fn validate(&self) -> Result<()> {
        let name_ok = !self.name.is_empty()
            && self.name.len() <= 128
            && self.name.chars().all(|c| c.is_ascii_alphanumeric() || "._-".contains(c));
        if !name_ok {
            return Err(Error::invalid("name", format!("must match [A-Za-z0-9._-]{{1,128}} (it names the bundle), got {:?}", self.name)));
        }

        let d = &self.data;
        at_least_one("data.horizon", d.horizon as u64)?;
        fraction("data.gamma", d.gamma)?;
        // An empty training split is impossible below 1 (at least one segment stays for training).
        within("data.val_fraction", d.val_fraction, (0.0, true), (1.0, false))?;
        if !d.reward_shift.is_finite() {
            return Err(Error::invalid("data.reward_shift", format!("must be finite, got {}", d.reward_shift)));
        }

        let m = &self.models;
        let s = &m.skill;
        for (field, v) in [("models.skill.obs_dim", s.obs_dim), ("models.skill.act_dim", s.act_dim), ("models.skill.latent_dim", s.latent_dim)] {
            at_least_one(field, v as u64)?;
        }
        same_dim("models.skill.horizon", s.horizon, "data.horizon", d.horizon)?;
        for (field, got) in [
            ("models.aux_denoiser.obs_dim", m.aux_denoiser.obs_dim),
            ("models.denoiser.obs_dim", m.denoiser.obs_dim),
            ("models.q.obs_dim", m.q.obs_dim),
            ("models.value.obs_dim", m.value.obs_dim),
        ] {
            same_dim(field, got, "models.skill.obs_dim", s.obs_dim)?;
        }
        for (field, got) in [
            ("models.aux_denoiser.latent_dim", m.aux_denoiser.latent_dim),
            ("models.denoiser.latent_dim", m.denoiser.latent_dim),
            ("models.q.latent_dim", m.q.latent_dim),
        ] {
            same_dim(field, got, "models.skill.latent_dim", s.latent_dim)?;
        }
        builds("models.skill", |vb| SkillModel::new(s, vb))?;
        builds("models.aux_denoiser", |vb| AuxDenoiser::new(&m.aux_denoiser, vb))?;
        builds("models.denoiser", |vb| Denoiser::new(&m.denoiser, vb))?;
        builds("models.q", |vb| TwinQ::new(&m.q, vb))?;
        m.value.check_inputs().map_err(|e| Error::invalid("models.value.inputs", e))?;
        builds("models.value", |vb| ValueNet::new(&m.value, vb))?;
        let latent_schedule = schedule("models.schedule", &m.schedule)?;
        schedule("models.aux_denoiser_steps", &ScheduleConfig { steps: m.aux_denoiser_steps, ..m.schedule.clone() })?;

        let v = &self.vae;
        stage_loop("vae", v.batch, &v.adam, v.eval_every, v.checkpoint_every)?;
        positive("vae.epochs", v.epochs)?;
        non_negative("vae.beta", v.beta)?;
        positive("vae.min_snr_gamma", v.min_snr_gamma)?;
        within("vae.ema_decay", v.ema_decay, (0.0, true), (1.0, false))?;
        non_negative("vae.policy_state_noise", v.policy_state_noise)?;

        let g = &self.diffusion;
        stage_loop("diffusion", g.batch, &g.adam, g.eval_every, g.checkpoint_every)?;
        positive("diffusion.epochs", g.epochs)?;
        fraction("diffusion.drop_prob", g.drop_prob)?;
        positive("diffusion.min_snr_gamma", g.min_snr_gamma)?;
        at_least_one("diffusion.encode_stride", g.encode_stride as u64)?;
        non_negative("diffusion.advantage_temperature", g.advantage_temperature)?;
        within("diffusion.advantage_max_weight", g.advantage_max_weight, (1.0, true), (f64::INFINITY, false))?;

        let q = &self.qv;
        stage_loop("qv", q.batch, &q.adam, q.eval_every, q.checkpoint_every)?;
        at_least_one("qv.steps", q.steps)?;
        fraction("qv.gamma", q.gamma)?;
        fraction("qv.polyak", q.polyak)?;
        within("qv.expectile", q.expectile, (0.0, false), (1.0, false))?;
        non_negative("qv.per_alpha", q.per_alpha)?;
        fraction("qv.per_beta_start", q.per_beta_start)?;
        fraction("qv.per_beta_end", q.per_beta_end)?;
        at_least_one("qv.num_latents", q.num_latents as u64)?;
        q.sampler.validate(&latent_schedule).map_err(|e| Error::invalid("qv.sampler", e.to_string()))?;
        at_least_one("qv.buffer_stride", q.buffer_stride as u64)?;
        if q.lr_step_every > 0 {
            positive("qv.lr_gamma", q.lr_gamma)?;
        }

        let p = &self.planner;
        at_least_one("planner.num_samples", p.num_samples as u64)?;
        p.sampler.validate(&latent_schedule).map_err(|e| Error::invalid("planner.sampler", e.to_string()))?;
        non_negative("planner.guidance_weight", p.guidance_weight)?;
        within("planner.revaluation_margin", p.revaluation_margin, (f64::NEG_INFINITY, false), (f64::INFINITY, false))?;
        self.validate_baseline()
    }

    fn validate_baseline(&self) -> Result<()> {
        let b = &self.baseline;
        stage_loop("baseline", b.batch, &b.adam, b.eval_every, b.checkpoint_every)?;
        at_least_one("baseline.steps", b.steps)?;
        fraction("baseline.gamma", b.gamma)?;
        fraction("baseline.polyak", b.polyak)?;
        within("baseline.expectile", b.expectile, (0.0, false), (1.0, false))?;
        non_negative("baseline.temperature", b.temperature)?;
        positive("baseline.max_weight", b.max_weight)?;
        non_negative("baseline.alpha", b.alpha)?;
        non_negative("baseline.policy_noise", b.policy_noise)?;
        non_negative("baseline.noise_clip", b.noise_clip)?;
        at_least_one("baseline.policy_delay", b.policy_delay)?;
        let m = &b.models;
        same_dim("baseline.models.q.latent_dim", m.q.latent_dim, "baseline.models.actor.act_dim", m.actor.act_dim)?;
        builds("baseline.models.actor", |vb| Actor::new(&m.actor, vb))?;
        builds("baseline.models.q", |vb| TwinQ::new(&m.q, vb))?;
        m.value.check_inputs().map_err(|e| Error::invalid("baseline.models.value.inputs", e))?;
        builds("baseline.models.value", |vb| ValueNet::new(&m.value, vb))
    }
}
