//! `diar.v1.PolicyService`: each handler declares what it needs of the server, converts the
//! request ([`convert`]), calls the registry, the episode table or the [`step`] helpers, and
//! converts the answer back; [`unary`] maps errors to statuses.

use std::sync::Arc;

use tonic::{Request, Response, Status, Streaming};

use super::{Arrival, Needs, Shared, step, stream, unary};
use crate::convert;
use crate::pb;
use crate::pb::policy_service_server::PolicyService;
use crate::status::ServeError;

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

    /// The shared state, the call's arrival stamp and its message.
    fn open<T>(&self, req: Request<T>) -> (&Arc<Shared>, Arrival, T) {
        (&self.state, Arrival::of(&req), req.into_inner())
    }
}

#[tonic::async_trait]
impl PolicyService for PolicySvc {
    async fn list_models(
        &self,
        req: Request<pb::ListModelsRequest>,
    ) -> Result<Response<pb::ListModelsResponse>, Status> {
        let (state, arrival, _) = self.open(req);
        unary(state, "ListModels", arrival, Needs::Models, async move {
            Ok(convert::list_models(&state.registry.snapshot()))
        })
        .await
    }

    async fn get_model(&self, req: Request<pb::GetModelRequest>) -> Result<Response<pb::ModelInfo>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "GetModel", arrival, Needs::Models, async move {
            let model = state.registry.resolve(&r.name)?;
            Ok(convert::model_info(&model, state.registry.is_default(&model.name)))
        })
        .await
    }

    async fn start_episode(
        &self,
        req: Request<pb::StartEpisodeRequest>,
    ) -> Result<Response<pb::StartEpisodeResponse>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "StartEpisode", arrival, Needs::NewWork, async move {
            let entry = step::start(state, r, "options")?;
            Ok(convert::start_response(&entry, state.registry.is_default(&entry.model.name), state.episodes.ttl()))
        })
        .await
    }

    async fn resume_episode(
        &self,
        req: Request<pb::ResumeEpisodeRequest>,
    ) -> Result<Response<pb::StartEpisodeResponse>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "ResumeEpisode", arrival, Needs::NewWork, async move {
            let (entry, _) = step::resume(state, &r.resume_token)?;
            Ok(convert::start_response(&entry, state.registry.is_default(&entry.model.name), state.episodes.ttl()))
        })
        .await
    }

    async fn act(&self, req: Request<pb::ActRequest>) -> Result<Response<pb::ActResponse>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "Act", arrival, Needs::Models, async move {
            let (entry, out) = step::act_one(state, convert::act_request(&state.episodes, r)?, arrival).await?;
            Ok(convert::act_response(&entry, &out))
        })
        .await
    }

    async fn act_batch(&self, req: Request<pb::ActBatchRequest>) -> Result<Response<pb::ActBatchResponse>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "ActBatch", arrival, Needs::Models, async move {
            let steps = convert::act_batch_request(&state.episodes, r, state.cfg.max_act_batch)?;
            convert::act_batch_response(step::act(state, steps, arrival).await?)
        })
        .await
    }

    type StreamEpisodeStream = stream::ActStream;

    async fn stream_episode(
        &self,
        req: Request<Streaming<pb::EpisodeRequest>>,
    ) -> Result<Response<Self::StreamEpisodeStream>, Status> {
        stream::stream_episode(Arc::clone(&self.state), req)
    }

    async fn get_episode(&self, req: Request<pb::GetEpisodeRequest>) -> Result<Response<pb::EpisodeSummary>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "GetEpisode", arrival, Needs::Nothing, async move {
            Ok(convert::summary(&*state.episodes.get(&r.episode_id)?))
        })
        .await
    }

    async fn end_episode(&self, req: Request<pb::EndEpisodeRequest>) -> Result<Response<pb::EpisodeSummary>, Status> {
        let (state, arrival, r) = self.open(req);
        let id = r.episode_id;
        unary(state, "EndEpisode", arrival, Needs::Nothing, async move {
            match state.episodes.remove(&id, "ended") {
                Some(entry) => Ok(convert::summary(&entry)),
                None => Err(state.episodes.get(&id).err().unwrap_or(ServeError::EpisodeNotFound { id, why: "ended" })),
            }
        })
        .await
    }

    async fn plan(&self, req: Request<pb::PlanRequest>) -> Result<Response<pb::PlanResponse>, Status> {
        let (state, arrival, r) = self.open(req);
        unary(state, "Plan", arrival, Needs::NewWork, async move {
            let model = state.registry.resolve(&r.model)?;
            let p = convert::plan_request(&model, r)?;
            let (observation, options) = (p.observation, p.options);
            let worker = &state.worker;
            let outcome =
                worker.plan(Arc::clone(&model), observation, options, p.seed, arrival.at, arrival.deadline).await?;
            let elapsed = arrival.at.elapsed();
            state.metrics.plan(elapsed);
            Ok(convert::plan_response(&model, outcome.plan, p.top_k, p.seed, elapsed))
        })
        .await
    }
}
