//! `diar.v1.PolicyService`: thin handlers (validate → convert → worker → convert back).

use std::collections::HashMap;
use std::sync::Arc;

use tonic::{Request, Response, Status, Streaming};

use super::{Arrival, Shared, unary};
use crate::convert;
use crate::episodes::{EpisodeEntry, StepOutcome};
use crate::pb;
use crate::pb::policy_service_server::PolicyService;
use crate::status::ServeError;
use crate::inference::ActItem;

/// The PolicyService implementation.
#[derive(Debug, Clone)]
pub struct PolicySvc {
    pub(crate) state: Arc<Shared>,
}

impl PolicySvc {
    /// A service over the shared state.
    pub fn new(state: Arc<Shared>) -> Self {
        Self { state }
    }
}

/// Decides one step of `entry` (shared by Act and StreamEpisode).
pub(crate) async fn act_one(
    state: &Shared,
    entry: &Arc<EpisodeEntry>,
    observation: Vec<f32>,
    step: Option<u64>,
    arrival: Arrival,
) -> Result<StepOutcome, ServeError> {
    if !state.ready.load(std::sync::atomic::Ordering::Acquire) {
        return Err(ServeError::Loading);
    }
    convert::check_observation(&observation, entry.model.manifest(), "observation")?;
    tracing::Span::current().record("episode", entry.id.as_str());
    let item = ActItem { in_flight: entry.begin_step(&state.episodes), entry: Arc::clone(entry), observation, step };
    let mut results = state.worker.act(vec![item], arrival.at, arrival.deadline).await?;
    results.pop().ok_or_else(|| ServeError::Internal("no result for the step. This is a bug.".into()))?
}

#[tonic::async_trait]
impl PolicyService for PolicySvc {
    async fn list_models(
        &self,
        req: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let state = &self.state;
        unary(state, "ListModels", Arrival::of(&req), async move {
            if !state.ready.load(std::sync::atomic::Ordering::Acquire) {
                return Err(ServeError::Loading);
            }
            let set = state.registry.snapshot();
            let default = set.default.clone().unwrap_or_default();
            Ok(pb::ListModelsResponse {
                models: set.models.values().map(|m| convert::model_info(m, m.name == default)).collect(),
                default_model: default,
            })
        })
        .await
    }

    async fn get_model(&self, req: Request<pb::GetModelRequest>) -> Result<Response<pb::ModelInfo>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let name = req.into_inner().name;
        unary(state, "GetModel", arrival, async move {
            if !state.ready.load(std::sync::atomic::Ordering::Acquire) {
                return Err(ServeError::Loading);
            }
            let model = state.registry.resolve(&name)?;
            let is_default = state.registry.snapshot().default.as_deref() == Some(model.name.as_str());
            Ok(convert::model_info(&model, is_default))
        })
        .await
    }

    async fn start_episode(
        &self,
        req: Request<pb::StartEpisodeRequest>,
    ) -> Result<Response<pb::StartEpisodeResponse>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let r = req.into_inner();
        unary(state, "StartEpisode", arrival, async move { start_episode(state, r, "options") }).await
    }

    async fn act(&self, req: Request<pb::ActRequest>) -> Result<Response<pb::ActResponse>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let r = req.into_inner();
        unary(state, "Act", arrival, async move {
            let entry = state.episodes.get(&r.episode_id)?;
            let out = act_one(state, &entry, r.observation, r.step, arrival).await?;
            Ok(convert::act_response(&entry, &out))
        })
        .await
    }

    async fn act_batch(&self, req: Request<pb::ActBatchRequest>) -> Result<Response<pb::ActBatchResponse>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let r = req.into_inner();
        unary(state, "ActBatch", arrival, async move {
            if !state.ready.load(std::sync::atomic::Ordering::Acquire) {
                return Err(ServeError::Loading);
            }
            let n = r.requests.len();
            if n == 0 {
                return Err(ServeError::invalid("requests", "must not be empty"));
            }
            if n > state.cfg.max_act_batch {
                return Err(ServeError::invalid(
                    "requests",
                    format!("has {n} entries, the limit is {}", state.cfg.max_act_batch),
                ));
            }
            // Validate everything before deciding anything.
            let mut seen: HashMap<&str, usize> = HashMap::with_capacity(n);
            let mut entries = Vec::with_capacity(n);
            for (i, a) in r.requests.iter().enumerate() {
                let field = format!("requests[{i}]");
                if let Some(j) = seen.insert(a.episode_id.as_str(), i) {
                    return Err(ServeError::invalid(
                        format!("{field}.episode_id"),
                        format!("duplicates requests[{j}]"),
                    ));
                }
                let entry = state.episodes.get(&a.episode_id).map_err(|e| e.in_field(&field))?;
                convert::check_observation(&a.observation, entry.model.manifest(), &format!("{field}.observation"))?;
                entries.push(entry);
            }
            let items: Vec<ActItem> = r
                .requests
                .into_iter()
                .zip(&entries)
                .map(|(a, e)| ActItem {
                    in_flight: e.begin_step(&state.episodes),
                    entry: Arc::clone(e),
                    observation: a.observation,
                    step: a.step,
                })
                .collect();
            let results = state.worker.act(items, arrival.at, arrival.deadline).await?;
            let mut responses = Vec::with_capacity(n);
            for (i, (res, entry)) in results.into_iter().zip(&entries).enumerate() {
                let out = res.map_err(|e| e.in_field(&format!("requests[{i}]")))?;
                responses.push(convert::act_response(entry, &out));
            }
            Ok(pb::ActBatchResponse { responses })
        })
        .await
    }

    type StreamEpisodeStream = super::stream::ActStream;

    async fn stream_episode(
        &self,
        req: Request<Streaming<pb::EpisodeRequest>>,
    ) -> Result<Response<Self::StreamEpisodeStream>, Status> {
        super::stream::stream_episode(Arc::clone(&self.state), req)
    }

    async fn get_episode(&self, req: Request<pb::GetEpisodeRequest>) -> Result<Response<pb::EpisodeSummary>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let id = req.into_inner().episode_id;
        unary(state, "GetEpisode", arrival, async move { Ok(convert::summary(&*state.episodes.get(&id)?)) }).await
    }

    async fn end_episode(&self, req: Request<pb::EndEpisodeRequest>) -> Result<Response<pb::EpisodeSummary>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let id = req.into_inner().episode_id;
        unary(state, "EndEpisode", arrival, async move {
            match state.episodes.remove(&id, "ended") {
                Some(entry) => Ok(convert::summary(&entry)),
                None => Err(state.episodes.get(&id).err().unwrap_or(ServeError::EpisodeNotFound { id, why: "ended" })),
            }
        })
        .await
    }

    async fn plan(&self, req: Request<pb::PlanRequest>) -> Result<Response<pb::PlanResponse>, Status> {
        let state = &self.state;
        let arrival = Arrival::of(&req);
        let r = req.into_inner();
        unary(state, "Plan", arrival, async move {
            state.check_accepting()?;
            let model = state.registry.resolve(&r.model)?;
            convert::check_observation(&r.observation, model.manifest(), "observation")?;
            if let (Some(a), Some(b)) = (r.num_samples, r.options.as_ref().and_then(|o| o.num_samples))
                && a != b
            {
                return Err(ServeError::invalid(
                    "num_samples",
                    format!("is {a} but options.num_samples is {b}; set one"),
                ));
            }
            let mut options = r.options.clone().unwrap_or_default();
            if let Some(n) = r.num_samples {
                options.num_samples = Some(n);
            }
            let options =
                convert::resolve_options(Some(&options), model.planner.defaults(), model.planner.schedule(), "options")
                    .map_err(|e| match e {
                        ServeError::InvalidArgument { field, reason }
                            if field == "options.num_samples" && r.num_samples.is_some() =>
                        {
                            ServeError::invalid("num_samples", reason)
                        }
                        other => other,
                    })?;
            let seed = r.seed.unwrap_or_else(rand::random);
            let outcome = state
                .worker
                .plan(Arc::clone(&model), r.observation, options, seed, arrival.at, arrival.deadline)
                .await?;
            let elapsed = arrival.at.elapsed();
            state.metrics.plan(elapsed);
            Ok(convert::plan_response(&model, outcome.plan, r.top_k, seed, elapsed))
        })
        .await
    }
}

/// StartEpisode's body (shared with StreamEpisode's first message).
pub(crate) fn start_episode(
    state: &Shared,
    r: pb::StartEpisodeRequest,
    options_field: &str,
) -> Result<pb::StartEpisodeResponse, ServeError> {
    let (entry, info) = start_entry(state, r, options_field)?;
    Ok(pb::StartEpisodeResponse {
        episode_id: entry.id.clone(),
        model: Some(info),
        seed: entry.seed,
        options: Some(convert::options_to_pb(&entry.options, entry.model.planner.schedule())),
        idle_ttl_ms: state.episodes.ttl().as_millis() as u64,
    })
}

/// Starts an episode; returns it and its model's info.
pub(crate) fn start_entry(
    state: &Shared,
    r: pb::StartEpisodeRequest,
    options_field: &str,
) -> Result<(Arc<EpisodeEntry>, pb::ModelInfo), ServeError> {
    state.check_accepting()?;
    let model = state.registry.resolve(&r.model)?;
    let options = convert::resolve_options(
        r.options.as_ref(),
        model.planner.defaults(),
        model.planner.schedule(),
        options_field,
    )?;
    let seed = r.seed.unwrap_or_else(rand::random);
    let entry = state.episodes.start(Arc::clone(&model), options, seed)?;
    let is_default = state.registry.snapshot().default.as_deref() == Some(model.name.as_str());
    tracing::debug!(episode = %entry.id, model = %model.name, version = %model.version, seed, "episode started");
    Ok((entry, convert::model_info(&model, is_default)))
}
