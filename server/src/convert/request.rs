//! Request validation and conversion: each wire request becomes the core values a handler
//! passes on (a [`StepRequest`], a [`PlanRequest`], resolved [`EpisodeOptions`]), or an
//! INVALID_ARGUMENT error naming the offending field.

use std::collections::HashMap;
use std::sync::Arc;

use diar::planner::ModelCard;
use diar::diffusion::{SamplerConfig, Schedule, Variance};
use diar::planner::{AscentWhen, EpisodeOptions, Mode, Ranker};

use crate::episodes::{EpisodeEntry, EpisodeStore};
use crate::pb;
use crate::registry::LoadedModel;
use crate::status::ServeError;

/// Largest `extra_steps` accepted.
const MAX_EXTRA_STEPS: u32 = 1000;

/// One validated episode step: the live episode, an observation it accepts, the expected index.
#[derive(Debug)]
pub struct StepRequest {
    /// The episode.
    pub entry: Arc<EpisodeEntry>,
    /// The observation (length, finiteness and range checked against the episode's model).
    pub observation: Vec<f32>,
    /// The step index the caller expects, if it said.
    pub step: Option<u64>,
}

/// A step of `entry`; errors name `field` (the observation's path in the request).
pub fn step_request(
    entry: Arc<EpisodeEntry>,
    observation: Vec<f32>,
    step: Option<u64>,
    field: &str,
) -> Result<StepRequest, ServeError> {
    check_observation(&observation, entry.model.card(), field)?;
    Ok(StepRequest { entry, observation, step })
}

/// An Act request: its live episode and checked observation.
pub fn act_request(episodes: &EpisodeStore, r: pb::ActRequest) -> Result<StepRequest, ServeError> {
    step_request(episodes.get(&r.episode_id)?, r.observation, r.step, "observation")
}

/// An ActBatch request, every entry validated before anything is decided: 1 to `max` entries,
/// distinct live episodes, checked observations; errors name `requests[i].…`.
pub fn act_batch_request(
    episodes: &EpisodeStore,
    r: pb::ActBatchRequest,
    max: usize,
) -> Result<Vec<StepRequest>, ServeError> {
    let n = r.requests.len();
    if n == 0 {
        return Err(ServeError::invalid("requests", "must not be empty"));
    }
    if n > max {
        return Err(ServeError::invalid("requests", format!("has {n} entries, the limit is {max}")));
    }
    let mut seen: HashMap<String, usize> = HashMap::with_capacity(n);
    let mut steps = Vec::with_capacity(n);
    for (i, a) in r.requests.into_iter().enumerate() {
        let field = format!("requests[{i}]");
        if let Some(j) = seen.insert(a.episode_id.clone(), i) {
            return Err(ServeError::invalid(format!("{field}.episode_id"), format!("duplicates requests[{j}]")));
        }
        let entry = episodes.get(&a.episode_id).map_err(|e| e.in_field(&field))?;
        steps.push(step_request(entry, a.observation, a.step, &format!("{field}.observation"))?);
    }
    Ok(steps)
}

/// A validated stateless plan.
#[derive(Debug)]
pub struct PlanRequest {
    /// The checked observation.
    pub observation: Vec<f32>,
    /// The resolved options.
    pub options: EpisodeOptions,
    /// The sampling seed (drawn when the request set none).
    pub seed: u64,
    /// How many candidates to return (all when unset).
    pub top_k: Option<u32>,
}

/// A Plan request against `model`. The top-level `num_samples` is shorthand for
/// `options.num_samples` (setting both to different values is an error); errors about it name
/// the field the caller set.
pub fn plan_request(model: &LoadedModel, r: pb::PlanRequest) -> Result<PlanRequest, ServeError> {
    check_observation(&r.observation, model.card(), "observation")?;
    if let (Some(a), Some(b)) = (r.num_samples, r.options.as_ref().and_then(|o| o.num_samples))
        && a != b
    {
        return Err(ServeError::invalid("num_samples", format!("is {a} but options.num_samples is {b}; set one")));
    }
    let mut options = r.options.unwrap_or_default();
    let shorthand = r.num_samples.is_some();
    if let Some(n) = r.num_samples {
        options.num_samples = Some(n);
    }
    let planner = &model.planner;
    let options =
        resolve_options(Some(&options), planner.defaults(), planner.schedule(), "options").map_err(|e| match e {
            ServeError::InvalidArgument { field, reason } if shorthand && field == "options.num_samples" => {
                ServeError::invalid("num_samples", reason)
            }
            other => other,
        })?;
    Ok(PlanRequest { observation: r.observation, options, seed: r.seed.unwrap_or_else(rand::random), top_k: r.top_k })
}

/// A new episode's options over `model`'s defaults (errors name `{options_field}.…`) and its seed
/// (drawn when unset).
pub fn start_options(
    model: &LoadedModel,
    options: Option<&pb::EpisodeOptions>,
    seed: Option<u64>,
    options_field: &str,
) -> Result<(EpisodeOptions, u64), ServeError> {
    let options = resolve_options(options, model.planner.defaults(), model.planner.schedule(), options_field)?;
    Ok((options, seed.unwrap_or_else(rand::random)))
}

/// Applies the set fields of `req` over `defaults` and validates the result; errors name
/// `{prefix}.{field}`.
pub fn resolve_options(
    req: Option<&pb::EpisodeOptions>,
    defaults: &EpisodeOptions,
    schedule: &Schedule,
    prefix: &str,
) -> Result<EpisodeOptions, ServeError> {
    let mut o = defaults.clone();
    let Some(r) = req else { return Ok(o) };
    let bad = |field: &str, reason: String| ServeError::invalid(format!("{prefix}.{field}"), reason);
    if let Some(n) = r.num_samples {
        o.num_samples = n as usize;
    }
    if let Some(name) = &r.sampler {
        o.sampler = match name.to_ascii_lowercase().as_str() {
            "ddpm" => match &defaults.sampler {
                s @ SamplerConfig::Ddpm { .. } => s.clone(),
                SamplerConfig::Ddim { extra_steps, .. } => {
                    SamplerConfig::Ddpm { extra_steps: *extra_steps, variance: Variance::Beta }
                }
            },
            "ddim" => match &defaults.sampler {
                s @ SamplerConfig::Ddim { .. } => s.clone(),
                SamplerConfig::Ddpm { extra_steps, .. } => {
                    SamplerConfig::Ddim { steps: 10.min(schedule.steps()), eta: 0.0, extra_steps: *extra_steps }
                }
            },
            other => return Err(bad("sampler", format!("unknown sampler {other:?} (ddpm, ddim)"))),
        };
    }
    if let Some(steps) = r.sampler_steps {
        match &mut o.sampler {
            SamplerConfig::Ddim { steps: s, .. } => *s = steps as usize,
            SamplerConfig::Ddpm { .. } if steps as usize == schedule.steps() => {}
            SamplerConfig::Ddpm { .. } => {
                return Err(bad(
                    "sampler_steps",
                    format!(
                        "DDPM runs all {} steps of the schedule; use sampler \"ddim\" for {steps}",
                        schedule.steps()
                    ),
                ));
            }
        }
    }
    if let Some(eta) = r.eta {
        match &mut o.sampler {
            SamplerConfig::Ddim { eta: e, .. } => *e = eta,
            SamplerConfig::Ddpm { .. } => return Err(bad("eta", "only the DDIM sampler has eta".into())),
        }
    }
    if let Some(extra) = r.extra_steps {
        if extra > MAX_EXTRA_STEPS {
            return Err(bad("extra_steps", format!("must be at most {MAX_EXTRA_STEPS}, got {extra}")));
        }
        match &mut o.sampler {
            SamplerConfig::Ddim { extra_steps, .. } | SamplerConfig::Ddpm { extra_steps, .. } => {
                *extra_steps = extra as usize
            }
        }
    }
    if let Some(m) = &r.mode {
        o.mode = Mode::parse(m).map_err(|e| ServeError::from(e).in_field(prefix))?;
    }
    if let Some(g) = r.guidance_weight {
        o.guidance_weight = g;
    }
    if let Some(m) = r.revaluation_margin {
        o.revaluation.margin = m;
    }
    if let Some(m) = r.max_resamples {
        o.revaluation.max_resamples = m;
    }
    if let Some(c) = r.check_after_plan {
        o.revaluation.check_after_plan = c;
    }
    if let Some(m) = r.min_steps_between {
        o.revaluation.min_steps_between = m as usize;
    }
    if let Some(k) = r.reuse_steps {
        o.revaluation.reuse_steps = k;
    }
    if let Some(k) = r.q_ascent_steps {
        o.q_ascent.steps = k;
    }
    if let Some(x) = r.q_ascent_step {
        o.q_ascent.step_size = x;
    }
    if let Some(name) = &r.q_ascent_when {
        o.q_ascent.when = AscentWhen::parse(name).map_err(|e| ServeError::from(e).in_field(prefix))?;
    }
    if let Some(name) = &r.ranker {
        o.ranker = Ranker::parse(name).map_err(|e| ServeError::from(e).in_field(prefix))?;
    }
    o.validate(schedule).map_err(|e| ServeError::from(e).in_field(prefix))?;
    Ok(o)
}

/// Largest accepted distance of an observation value from the training mean, in the model's
/// standard deviations. Far beyond any real state, yet small enough that the networks stay
/// finite: an unbounded finite value (1e27) overflows them to NaN.
pub const MAX_OBSERVATION_Z: f64 = 1e4;

/// Checks an observation's length, finiteness and range (at most [`MAX_OBSERVATION_Z`] standard
/// deviations from the manifest's mean); errors name `field`.
pub fn check_observation(obs: &[f32], manifest: &ModelCard, field: &str) -> Result<(), ServeError> {
    let obs_dim = manifest.obs_dim;
    if obs.is_empty() {
        return Err(ServeError::invalid(field, format!("is empty, the model expects {obs_dim} values")));
    }
    if obs.len() != obs_dim {
        return Err(ServeError::invalid(field, format!("has {} values, the model expects {obs_dim}", obs.len())));
    }
    if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
        return Err(ServeError::invalid(format!("{field}[{i}]"), format!("is not finite ({})", obs[i])));
    }
    let norm = &manifest.normalization;
    for (i, ((&x, &mean), &std)) in obs.iter().zip(&norm.obs_mean).zip(&norm.obs_std).enumerate() {
        let z = ((f64::from(x) - f64::from(mean)) / f64::from(std)).abs();
        if !z.is_finite() || z > MAX_OBSERVATION_Z {
            return Err(ServeError::invalid(
                format!("{field}[{i}]"),
                format!(
                    "is {x}, {z:.3e} standard deviations from the training mean (the limit is {MAX_OBSERVATION_Z})"
                ),
            ));
        }
    }
    Ok(())
}
