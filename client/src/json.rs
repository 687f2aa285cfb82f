//! JSON views of the protocol messages (for the command-line tool's output).

use serde_json::{Value, json};

use crate::{pb, reason_name};

/// EpisodeOptions (unset fields omitted).
pub fn options(o: &pb::EpisodeOptions) -> Value {
    let mut m = serde_json::Map::new();
    macro_rules! put {
        ($($f:ident),*) => { $( if let Some(v) = &o.$f { m.insert(stringify!($f).into(), json!(v)); } )* };
    }
    put!(num_samples, sampler, sampler_steps, mode, guidance_weight, eta, extra_steps, revaluation_margin, max_resamples,
         check_after_plan, min_steps_between, reuse_steps, q_ascent_steps, q_ascent_step, ranker, q_ascent_when);
    Value::Object(m)
}

/// ModelInfo.
pub fn model(m: &pb::ModelInfo) -> Value {
    json!({
        "name": m.name, "version": m.version, "obs_dim": m.obs_dim, "act_dim": m.act_dim, "horizon": m.horizon,
        "latent_dim": m.latent_dim, "action_low": m.action_low, "action_high": m.action_high,
        "defaults": m.defaults.as_ref().map(options), "diffusion_steps": m.diffusion_steps, "is_default": m.is_default,
        "random_weights": m.random_weights, "dataset": m.dataset, "manifest_sha256": m.manifest_sha256,
        "loaded_at_unix_ms": m.loaded_at_unix_ms, "kind": m.kind, "algorithm": m.algorithm,
    })
}

/// ActResponse.
pub fn act(r: &pb::ActResponse) -> Value {
    json!({
        "episode_id": r.episode_id, "step": r.step, "action": r.action, "replanned": r.replanned,
        "replan_reason": reason_name(r.replan_reason), "v_current": r.v_current, "v_future": r.v_future,
        "q_best": r.q_best, "q_spread": r.q_spread, "plan_step": r.plan_step, "resamples": r.resamples,
        "server_time_us": r.server_time_us, "queue_time_us": r.queue_time_us, "batch_size": r.batch_size,
        "model_version": r.model_version, "replayed": r.replayed,
    })
}

fn latency(l: &Option<pb::LatencyStats>) -> Value {
    match l {
        Some(l) => json!({"count": l.count, "mean_us": l.mean_us, "min_us": l.min_us, "p50_us": l.p50_us,
                          "p90_us": l.p90_us, "p99_us": l.p99_us, "max_us": l.max_us}),
        None => Value::Null,
    }
}

/// EpisodeSummary.
pub fn summary(s: &pb::EpisodeSummary) -> Value {
    let r = s.replans_by_reason.unwrap_or_default();
    json!({
        "episode_id": s.episode_id, "model": s.model, "model_version": s.model_version, "seed": s.seed,
        "steps": s.steps, "replans": s.replans,
        "replans_by_reason": {"start": r.start, "horizon": r.horizon, "revaluation": r.revaluation},
        "resamples": s.resamples, "plans": s.plans, "latency": latency(&s.latency),
        "replan_latency": latency(&s.replan_latency), "plain_latency": latency(&s.plain_latency),
        "duration_ms": s.duration_ms,
    })
}
