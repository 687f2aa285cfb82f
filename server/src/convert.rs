//! Wire ↔ core: requests are validated and converted in `request` (every error names its
//! field), responses are built here.
//!
//! No `pb::` type goes past this module into the inference workers or the episode table.

mod request;
mod resume;

pub use request::{
    MAX_OBSERVATION_Z, PlanRequest, StepRequest, act_batch_request, act_request, check_observation, plan_request,
    resolve_options, start_options, step_request,
};
pub use resume::{restore, resume_state};

use std::sync::Arc;
use std::time::{Duration, SystemTime};

use diar::diffusion::{SamplerConfig, Schedule};
use diar::planner::{EpisodeOptions, Mode, Plan, ReplanReason};

use crate::episodes::{EpisodeEntry, StepOutcome, lock};
use crate::latency::LatencySummary;
use crate::pb;
use crate::registry::{LoadedModel, ModelSet, Outcome, ReloadEntry, ReloadReport};
use crate::status::ServeError;

fn micros(d: Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}

/// `ModelInfo` of a loaded model.
pub fn model_info(m: &LoadedModel, is_default: bool) -> pb::ModelInfo {
    let man = m.card();
    pb::ModelInfo {
        name: m.name.clone(),
        version: m.version.clone(),
        obs_dim: man.obs_dim as u32,
        act_dim: man.act_dim as u32,
        horizon: man.horizon as u32,
        latent_dim: man.latent_dim as u32,
        action_low: man.action_low.clone(),
        action_high: man.action_high.clone(),
        defaults: Some(options_to_pb(m.planner.defaults(), m.planner.schedule())),
        diffusion_steps: m.planner.schedule().steps() as u32,
        is_default,
        random_weights: m.random_weights,
        dataset: man.dataset.clone(),
        manifest_sha256: m.manifest_sha256.clone(),
        kind: man.kind.into(),
        algorithm: man.algorithm.clone(),
        loaded_at_unix_ms: m
            .loaded_at
            .duration_since(SystemTime::UNIX_EPOCH)
            .map(|d| d.as_millis() as i64)
            .unwrap_or(0),
    }
}

/// The ListModels response.
pub fn list_models(set: &ModelSet) -> pb::ListModelsResponse {
    let default = set.default.clone().unwrap_or_default();
    pb::ListModelsResponse {
        models: set.models.values().map(|m| model_info(m, m.name == default)).collect(),
        default_model: default,
    }
}

/// The StartEpisode (and ResumeEpisode) response; a resumable episode's carries the token of its
/// state now.
pub fn start_response(entry: &EpisodeEntry, is_default: bool, idle_ttl: Duration) -> pb::StartEpisodeResponse {
    pb::StartEpisodeResponse {
        episode_id: entry.id.clone(),
        model: Some(model_info(&entry.model, is_default)),
        seed: entry.seed,
        options: Some(options_to_pb(&entry.options, entry.model.planner.schedule())),
        idle_ttl_ms: idle_ttl.as_millis() as u64,
        resume_token: entry.seal(&lock(&entry.core)).as_deref().map(<[u8]>::to_vec).unwrap_or_default(),
        resume_token_ttl_ms: entry.resume.as_ref().map_or(0, |r| r.ttl().as_millis() as u64),
    }
}

fn mode_name(m: Mode) -> &'static str {
    match m {
        Mode::Diar => "diar",
        Mode::NoRevaluation => "no_revaluation",
        Mode::Ldcq => "ldcq",
    }
}

/// Resolved options on the wire, every field set (η only for DDIM).
pub fn options_to_pb(o: &EpisodeOptions, schedule: &Schedule) -> pb::EpisodeOptions {
    let (sampler, steps, eta, extra) = match &o.sampler {
        SamplerConfig::Ddpm { extra_steps, .. } => ("ddpm", schedule.steps(), None, *extra_steps),
        SamplerConfig::Ddim { steps, eta, extra_steps } => ("ddim", *steps, Some(*eta), *extra_steps),
    };
    pb::EpisodeOptions {
        num_samples: Some(o.num_samples as u32),
        sampler: Some(sampler.into()),
        sampler_steps: Some(steps as u32),
        mode: Some(mode_name(o.mode).into()),
        guidance_weight: Some(o.guidance_weight),
        eta,
        extra_steps: Some(extra as u32),
        revaluation_margin: Some(o.revaluation.margin),
        max_resamples: Some(o.revaluation.max_resamples),
        check_after_plan: Some(o.revaluation.check_after_plan),
        min_steps_between: Some(o.revaluation.min_steps_between as u32),
        reuse_steps: Some(o.revaluation.reuse_steps),
        q_ascent_steps: Some(o.q_ascent.steps),
        q_ascent_step: Some(o.q_ascent.step_size),
        ranker: Some(o.ranker.name().into()),
        q_ascent_when: Some(o.q_ascent.when.name().into()),
    }
}

fn reason_to_pb(r: Option<ReplanReason>) -> pb::ReplanReason {
    match r {
        None => pb::ReplanReason::None,
        Some(ReplanReason::Start) => pb::ReplanReason::Start,
        Some(ReplanReason::Horizon) => pb::ReplanReason::Horizon,
        Some(ReplanReason::Revaluation) => pb::ReplanReason::Revaluation,
    }
}

/// The response for one decided (or replayed) step.
pub fn act_response(entry: &EpisodeEntry, out: &StepOutcome) -> pb::ActResponse {
    let d = &out.decision;
    pb::ActResponse {
        action: d.action.clone(),
        replanned: d.replanned.is_some(),
        replan_reason: reason_to_pb(d.replanned) as i32,
        v_current: d.v_now,
        v_future: d.v_future,
        q_best: d.q_best,
        plan_step: d.plan_step as u32,
        server_time_us: micros(out.server_time),
        resamples: d.resamples,
        q_spread: d.q_spread,
        step: out.step,
        episode_id: entry.id.clone(),
        model_version: entry.model.version.clone(),
        queue_time_us: micros(out.queue_time),
        batch_size: out.batch_size as u32,
        replayed: out.replayed,
        resume_token: out.resume_token.as_deref().map(<[u8]>::to_vec).unwrap_or_default(),
    }
}

/// The ActBatch response: one answer per request, in order, or the first failed step's error
/// (its fields named `requests[i].…`).
pub fn act_batch_response(
    results: Vec<(Arc<EpisodeEntry>, Result<StepOutcome, ServeError>)>,
) -> Result<pb::ActBatchResponse, ServeError> {
    let mut responses = Vec::with_capacity(results.len());
    for (i, (entry, res)) in results.into_iter().enumerate() {
        let out = res.map_err(|e| e.in_field(&format!("requests[{i}]")))?;
        responses.push(act_response(&entry, &out));
    }
    Ok(pb::ActBatchResponse { responses })
}

fn latency(s: LatencySummary) -> pb::LatencyStats {
    pb::LatencyStats {
        count: s.count,
        mean_us: s.mean_us,
        min_us: s.min_us,
        p50_us: s.p50_us,
        p90_us: s.p90_us,
        p99_us: s.p99_us,
        max_us: s.max_us,
    }
}

/// The episode's summary.
pub fn summary(entry: &EpisodeEntry) -> pb::EpisodeSummary {
    let st = lock(&entry.stats).clone();
    let c = st.counters;
    pb::EpisodeSummary {
        episode_id: entry.id.clone(),
        model: entry.model.name.clone(),
        model_version: entry.model.version.clone(),
        seed: entry.seed,
        steps: c.steps,
        replans: c.replans_start + c.replans_horizon + c.replans_revaluation,
        replans_by_reason: Some(pb::ReplanCounts {
            start: c.replans_start,
            horizon: c.replans_horizon,
            revaluation: c.replans_revaluation,
        }),
        resamples: c.resamples,
        plans: c.plans,
        latency: Some(latency(st.all.summary())),
        replan_latency: Some(latency(st.replan.summary())),
        plain_latency: Some(latency(st.plain.summary())),
        duration_ms: entry.started.elapsed().as_millis() as u64,
        resumes: entry.resumes,
    }
}

/// The Plan response: the `top_k` best candidates (all when unset), best first.
pub fn plan_response(
    model: &LoadedModel,
    plan: Plan,
    top_k: Option<u32>,
    seed: u64,
    server_time: Duration,
) -> pb::PlanResponse {
    let n = plan.q.len();
    let latent = plan.latents.len().checked_div(n).unwrap_or(0);
    let candidate = |i: usize| pb::Candidate {
        index: i as u32,
        latent: plan.latents[i * latent..(i + 1) * latent].to_vec(),
        q: plan.q[i],
    };
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| {
        let (qa, qb) = (plan.q[a], plan.q[b]);
        qb.partial_cmp(&qa).unwrap_or_else(|| qa.is_nan().cmp(&qb.is_nan())).then(a.cmp(&b))
    });
    let k = top_k.map_or(n, |k| (k as usize).min(n));
    pb::PlanResponse {
        candidates: order.iter().take(k).map(|&i| candidate(i)).collect(),
        best: Some(candidate(plan.best)),
        predicted_future_state: plan.predicted_future,
        v_future: plan.v_future,
        first_action: plan.first_action,
        q_spread: plan.q_spread,
        num_samples: n as u32,
        model: model.name.clone(),
        model_version: model.version.clone(),
        server_time_us: micros(server_time),
        seed,
    }
}

/// The ReloadModels response.
pub fn reload_response(report: &ReloadReport) -> pb::ReloadModelsResponse {
    use pb::model_reload::Outcome as O;
    pb::ReloadModelsResponse {
        results: report
            .entries
            .iter()
            .map(|e: &ReloadEntry| {
                let (outcome, error) = match &e.outcome {
                    Outcome::Loaded => (O::Loaded, String::new()),
                    Outcome::Unchanged => (O::Unchanged, String::new()),
                    Outcome::Removed => (O::Removed, String::new()),
                    Outcome::Failed(err) => (O::Failed, err.clone()),
                };
                pb::ModelReload {
                    name: e.name.clone(),
                    outcome: outcome as i32,
                    version: e.version.clone(),
                    previous_version: e.previous_version.clone(),
                    error,
                }
            })
            .collect(),
        default_model: report.default.clone().unwrap_or_default(),
    }
}
