//! What the unary handlers and the stream share: starting an episode and deciding validated
//! steps through the inference workers. Imported by [`policy`](super::policy) and
//! [`stream`](super::stream); imports neither.

use std::sync::Arc;

use super::{Arrival, Shared};
use crate::convert::{self, StepRequest};
use crate::episodes::{EpisodeEntry, StepOutcome};
use crate::inference::ActItem;
use crate::pb;
use crate::status::ServeError;

/// Starts an episode as `r` asks (the caller has checked that new work is accepted); errors
/// about its options name `{options_field}.…`.
pub(crate) fn start(
    state: &Shared,
    r: pb::StartEpisodeRequest,
    options_field: &str,
) -> Result<Arc<EpisodeEntry>, ServeError> {
    let resume = match (r.resumable, &state.resumer) {
        (false, _) => None,
        (true, Some(r)) => Some(Arc::clone(r)),
        (true, None) => return Err(ServeError::ResumeDisabled),
    };
    let model = state.registry.resolve(&r.model)?;
    let (options, seed) = convert::start_options(&model, r.options.as_ref(), r.seed, options_field)?;
    let entry = state.episodes.start(Arc::clone(&model), options, seed, resume)?;
    tracing::debug!(episode = %entry.id, model = %model.name, version = %model.version, seed, "episode started");
    Ok(entry)
}

/// Resumes the episode `token` holds (the caller has checked that new work is accepted); `true`
/// when it was live here already in that state. Every attempt is counted by outcome.
pub(crate) fn resume(state: &Shared, token: &[u8]) -> Result<(Arc<EpisodeEntry>, bool), ServeError> {
    let result = (|| {
        let resumer = state.resumer.as_ref().ok_or(ServeError::ResumeDisabled)?;
        let st = resumer.open(token)?;
        let model = state.registry.resolve(&st.model).map_err(|_| ServeError::VersionNotLoaded {
            model: st.model.clone(),
            version: st.model_version.clone(),
            serving: "no model by that name".into(),
        })?;
        let parts = convert::restore(&model, st, token)?;
        state.episodes.resume(model, parts, Arc::clone(resumer))
    })();
    state.metrics.resume(crate::resume::outcome_of(&result));
    if let Ok((entry, live)) = &result {
        tracing::info!(episode = %entry.id, model = %entry.model.name, version = %entry.model.version,
            step = crate::episodes::lock(&entry.stats).counters.steps, already_live = live, "episode resumed");
    }
    result
}

/// Decides one call's steps; each step's episode with its result, in order.
pub(crate) async fn act(
    state: &Shared,
    steps: Vec<StepRequest>,
    arrival: Arrival,
) -> Result<Vec<(Arc<EpisodeEntry>, Result<StepOutcome, ServeError>)>, ServeError> {
    let entries: Vec<Arc<EpisodeEntry>> = steps.iter().map(|s| Arc::clone(&s.entry)).collect();
    let items = steps
        .into_iter()
        .map(|s| ActItem {
            in_flight: s.entry.begin_step(&state.episodes),
            entry: s.entry,
            observation: s.observation,
            step: s.step,
        })
        .collect();
    let results = state.worker.act(items, arrival.at, arrival.deadline).await?;
    Ok(entries.into_iter().zip(results).collect())
}

/// Decides one step (Act, and each StreamEpisode message); records its episode in the call's span.
pub(crate) async fn act_one(
    state: &Shared,
    step: StepRequest,
    arrival: Arrival,
) -> Result<(Arc<EpisodeEntry>, StepOutcome), ServeError> {
    tracing::Span::current().record("episode", step.entry.id.as_str());
    let mut results = act(state, vec![step], arrival).await?;
    let (entry, result) =
        results.pop().ok_or_else(|| ServeError::Internal("no result for the step. This is a bug.".into()))?;
    Ok((entry, result?))
}
