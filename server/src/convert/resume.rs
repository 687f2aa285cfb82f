//! Episode ↔ `ResumeState` (the payload of a resume token): [`resume_state`] reads a live episode,
//! [`restore`] checks a token's state against the model it names and rebuilds the episode.

use std::sync::Arc;
use std::time::Duration;

use diar::diffusion::NoiseState;
use diar::planner::{Decision, EpisodeCounters, EpisodeSnapshot, KeptSnapshot, PlanSnapshot, ReplanReason};

use super::{act_response, options_to_pb, resolve_options};
use crate::episodes::{EpisodeCore, EpisodeEntry, Restored, StepOutcome};
use crate::pb;
use crate::registry::LoadedModel;
use crate::status::ServeError;

/// The state of `entry` with its core `core` (locked by the caller), between two steps.
/// `issued_at_unix_ms` is left for the sealer.
pub fn resume_state(entry: &EpisodeEntry, core: &EpisodeCore) -> pb::ResumeState {
    let snap = core.episode.snapshot();
    let c = snap.counters;
    let (last_observation, last_response) = match &core.last {
        Some((obs, out)) => {
            (obs.clone(), Some(pb::ActResponse { resume_token: Vec::new(), ..act_response(entry, out) }))
        }
        None => (Vec::new(), None),
    };
    pb::ResumeState {
        episode_id: entry.id.clone(),
        model: entry.model.name.clone(),
        model_version: entry.model.version.clone(),
        manifest_sha256: entry.model.manifest_sha256.clone(),
        seed: entry.seed,
        options: Some(options_to_pb(&snap.options, entry.model.planner.schedule())),
        noise_seed: snap.noise.key.to_vec(),
        noise_stream: snap.noise.stream,
        noise_word_pos: snap.noise.word_pos.to_le_bytes().to_vec(),
        plan: snap.plan.map(|p| pb::PlanState {
            latent: p.latent,
            future: p.future,
            v_future: p.v_future,
            q_best: p.q_best,
            q_spread: p.q_spread,
            executed: p.executed as u32,
        }),
        counters: Some(pb::EpisodeCountersState {
            steps: c.steps,
            replans_start: c.replans_start,
            replans_horizon: c.replans_horizon,
            replans_revaluation: c.replans_revaluation,
            resamples: c.resamples,
            plans: c.plans,
            value_evaluations: c.value_evaluations,
        }),
        kept: snap.kept.map(|k| pb::KeptDrawsState {
            step: k.step,
            draws: k.draws.into_iter().map(|values| pb::LatentBlock { values }).collect(),
        }),
        last_observation,
        last_response,
        issued_at_unix_ms: 0,
        started_at_unix_ms: entry.started_unix_ms,
        resumes: entry.resumes,
    }
}

/// The episode `state` describes, on `model` (which must be the version it names, manifest hash
/// included: FAILED_PRECONDITION otherwise). `token` is the token `state` came from: a replay of
/// the last step answers with it. Everything else is checked as a request would be
/// (INVALID_ARGUMENT naming the field).
pub fn restore(model: &Arc<LoadedModel>, state: pb::ResumeState, token: &[u8]) -> Result<Restored, ServeError> {
    if model.version != state.model_version || model.manifest_sha256 != state.manifest_sha256 {
        let short = |h: &str| h.chars().take(12).collect::<String>();
        let serving = if model.version == state.model_version {
            format!(
                "it serves a bundle of that version with another manifest, sha256 {}…, the token's is {}…",
                short(&model.manifest_sha256),
                short(&state.manifest_sha256)
            )
        } else {
            format!("it serves version {:?}", model.version)
        };
        return Err(ServeError::VersionNotLoaded { model: state.model, version: state.model_version, serving });
    }
    let bad = |field: &str, why: &str| ServeError::invalid(format!("resume_token.{field}"), why);
    let options = resolve_options(
        Some(state.options.as_ref().ok_or_else(|| bad("options", "missing"))?),
        model.planner.defaults(),
        model.planner.schedule(),
        "resume_token.options",
    )?;
    let key: [u8; 32] = state.noise_seed.as_slice().try_into().map_err(|_| bad("noise_seed", "needs 32 bytes"))?;
    let word_pos: [u8; 16] =
        state.noise_word_pos.as_slice().try_into().map_err(|_| bad("noise_word_pos", "needs 16 bytes"))?;
    let c = state.counters.ok_or_else(|| bad("counters", "missing"))?;
    let snapshot = EpisodeSnapshot {
        options: options.clone(),
        noise: NoiseState { key, stream: state.noise_stream, word_pos: u128::from_le_bytes(word_pos) },
        plan: state.plan.map(|p| PlanSnapshot {
            latent: p.latent,
            future: p.future,
            v_future: p.v_future,
            q_best: p.q_best,
            q_spread: p.q_spread,
            executed: p.executed as usize,
        }),
        counters: EpisodeCounters {
            steps: c.steps,
            replans_start: c.replans_start,
            replans_horizon: c.replans_horizon,
            replans_revaluation: c.replans_revaluation,
            resamples: c.resamples,
            plans: c.plans,
            value_evaluations: c.value_evaluations,
        },
        kept: state.kept.map(|k| KeptSnapshot { step: k.step, draws: k.draws.into_iter().map(|b| b.values).collect() }),
    };
    let episode = model.planner.resume_episode(snapshot).map_err(|e| ServeError::from(e).in_field("resume_token"))?;
    let last = match state.last_response {
        None => None,
        Some(r) => {
            if r.step + 1 != c.steps {
                return Err(bad("last_response.step", "is not the step before the next one"));
            }
            Some((state.last_observation, last_outcome(r, token)?))
        }
    };
    Ok(Restored {
        id: state.episode_id,
        seed: state.seed,
        options,
        episode,
        last,
        started_unix_ms: state.started_at_unix_ms,
        resumes: state.resumes + 1,
    })
}

/// The cached outcome of the last step, from its answer; a replay answers with `token`.
fn last_outcome(r: pb::ActResponse, token: &[u8]) -> Result<StepOutcome, ServeError> {
    let replanned = match pb::ReplanReason::try_from(r.replan_reason) {
        Ok(pb::ReplanReason::None) => None,
        Ok(pb::ReplanReason::Start) => Some(ReplanReason::Start),
        Ok(pb::ReplanReason::Horizon) => Some(ReplanReason::Horizon),
        Ok(pb::ReplanReason::Revaluation) => Some(ReplanReason::Revaluation),
        Err(_) => return Err(ServeError::invalid("resume_token.last_response.replan_reason", "unknown reason")),
    };
    Ok(StepOutcome {
        step: r.step,
        decision: Decision {
            action: r.action,
            replanned,
            resamples: r.resamples,
            v_now: r.v_current,
            v_future: r.v_future,
            q_best: r.q_best,
            q_spread: r.q_spread,
            plan_step: r.plan_step as usize,
        },
        server_time: Duration::from_micros(r.server_time_us),
        queue_time: Duration::from_micros(r.queue_time_us),
        batch_size: r.batch_size as usize,
        replayed: false,
        resume_token: Some(token.into()),
    })
}
