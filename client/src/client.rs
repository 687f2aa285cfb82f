//! [`DiarClient`]: the connection (one lazily connected HTTP/2 channel shared by clones) and one
//! method per RPC of `grpc.health.v1`, `PolicyService` and `AdminService`. Unary calls go through
//! the retry policy (module `retry`); the episode handles built on top ([`crate::Episode`],
//! [`crate::StreamSession`], [`crate::BatchEpisodes`]) have a module each.

use std::time::{Duration, Instant};

use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Channel, Endpoint};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::pb::admin_service_client::AdminServiceClient;
use crate::pb::policy_service_client::PolicyServiceClient;
use crate::{ClientConfig, ClientError, Result, pb};

/// The client. Cheap to clone (clones share one HTTP/2 connection).
#[derive(Clone, Debug)]
pub struct DiarClient {
    pub(crate) policy: PolicyServiceClient<Channel>,
    admin: AdminServiceClient<Channel>,
    health: HealthClient<Channel>,
    pub(crate) auth: Option<MetadataValue<Ascii>>,
    pub(crate) cfg: ClientConfig,
    target: String,
}

/// `host:port` → `http://host:port`; URLs pass through.
pub fn normalize_target(target: &str) -> String {
    if target.contains("://") { target.to_string() } else { format!("http://{target}") }
}

impl DiarClient {
    /// A client for `target` (`host:port` or `http://host:port`). Connects on first use, so a
    /// server that is not up yet shows as UNAVAILABLE (and is retried) rather than failing here.
    pub fn connect_lazy(target: &str, cfg: ClientConfig) -> Result<Self> {
        let url = normalize_target(target);
        let endpoint = Endpoint::from_shared(url.clone())
            .map_err(|e| ClientError::InvalidTarget { target: target.into(), reason: e.to_string() })?
            .connect_timeout(cfg.connect_timeout)
            .tcp_nodelay(true)
            .http2_keep_alive_interval(Duration::from_secs(60))
            .keep_alive_timeout(Duration::from_secs(20));
        let channel = endpoint.connect_lazy();
        Self::from_channel(channel, url, cfg)
    }

    /// A client over an existing channel.
    pub fn from_channel(channel: Channel, target: String, cfg: ClientConfig) -> Result<Self> {
        let auth = match &cfg.token {
            Some(t) => Some(format!("Bearer {t}").parse::<MetadataValue<Ascii>>().map_err(|_| ClientError::InvalidToken)?),
            None => None,
        };
        let limit = 16 << 20;
        Ok(Self {
            policy: PolicyServiceClient::new(channel.clone()).max_decoding_message_size(limit).max_encoding_message_size(limit),
            admin: AdminServiceClient::new(channel.clone()),
            health: HealthClient::new(channel),
            auth,
            cfg,
            target,
        })
    }

    /// The target URL.
    pub fn target(&self) -> &str {
        &self.target
    }

    /// The settings.
    pub fn config(&self) -> &ClientConfig {
        &self.cfg
    }

    // ---- health ----

    /// `grpc.health.v1` status of `service` (`""`: the whole server). Not retried.
    pub async fn health(&self, service: &str) -> Result<ServingStatus> {
        let mut h = self.health.clone();
        let r = h
            .check(self.request(HealthCheckRequest { service: service.into() }, None))
            .await
            .map_err(|s| ClientError::from_status("Health/Check", &s))?;
        Ok(r.into_inner().status())
    }

    /// Waits until the server reports SERVING; UNAVAILABLE after `timeout`.
    pub async fn wait_for_serving(&self, timeout: Duration) -> Result<()> {
        let until = Instant::now() + timeout;
        let mut last;
        loop {
            match self.health("").await {
                Ok(ServingStatus::Serving) => return Ok(()),
                Ok(s) => last = s.as_str_name().to_string(),
                Err(e) => last = e.to_string(),
            }
            if Instant::now() >= until {
                return Err(ClientError::Unavailable {
                    method: "Health/Check",
                    message: format!("{} not SERVING after {:.1} s (last: {last})", self.target, timeout.as_secs_f64()),
                });
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    // ---- PolicyService ----

    /// Every loaded model.
    pub async fn list_models(&self) -> Result<pb::ListModelsResponse> {
        let req = pb::ListModelsRequest {};
        self.call("ListModels", &self.policy, req, None, |mut c, r| async move { c.list_models(r).await }).await
    }

    /// One model (`""`: the default).
    pub async fn get_model(&self, name: &str) -> Result<pb::ModelInfo> {
        let req = pb::GetModelRequest { name: name.into() };
        self.call("GetModel", &self.policy, req, None, |mut c, r| async move { c.get_model(r).await }).await
    }

    /// Starts an episode.
    pub async fn start_episode(&self, req: pb::StartEpisodeRequest) -> Result<pb::StartEpisodeResponse> {
        self.call("StartEpisode", &self.policy, req, None, |mut c, r| async move { c.start_episode(r).await }).await
    }

    /// Continues a resumable episode from its latest resume token (on any server with its bundle
    /// version and the same resume key).
    pub async fn resume_episode(&self, resume_token: Vec<u8>) -> Result<pb::StartEpisodeResponse> {
        let req = pb::ResumeEpisodeRequest { resume_token };
        self.call("ResumeEpisode", &self.policy, req, None, |mut c, r| async move { c.resume_episode(r).await }).await
    }

    /// One step of an episode (`timeout` overrides the deadline).
    pub async fn act(&self, req: pb::ActRequest, timeout: Option<Duration>) -> Result<pb::ActResponse> {
        self.call("Act", &self.policy, req, timeout, |mut c, r| async move { c.act(r).await }).await
    }

    /// One step of each of several distinct episodes (all or nothing), in request order.
    pub async fn act_batch(&self, requests: Vec<pb::ActRequest>, timeout: Option<Duration>) -> Result<Vec<pb::ActResponse>> {
        let n = requests.len();
        let batch = pb::ActBatchRequest { requests };
        let r = self.call("ActBatch", &self.policy, batch, timeout, |mut c, r| async move { c.act_batch(r).await }).await?;
        if r.responses.len() != n {
            return Err(ClientError::Protocol {
                method: "ActBatch",
                message: format!("{} responses for {n} requests", r.responses.len()),
            });
        }
        Ok(r.responses)
    }

    /// Episode counters so far.
    pub async fn get_episode(&self, episode_id: &str) -> Result<pb::EpisodeSummary> {
        let req = pb::GetEpisodeRequest { episode_id: episode_id.into() };
        self.call("GetEpisode", &self.policy, req, None, |mut c, r| async move { c.get_episode(r).await }).await
    }

    /// Ends an episode.
    pub async fn end_episode(&self, episode_id: &str) -> Result<pb::EpisodeSummary> {
        let req = pb::EndEpisodeRequest { episode_id: episode_id.into() };
        self.call("EndEpisode", &self.policy, req, None, |mut c, r| async move { c.end_episode(r).await }).await
    }

    /// Stateless planning for one observation.
    pub async fn plan(&self, req: pb::PlanRequest) -> Result<pb::PlanResponse> {
        self.call("Plan", &self.policy, req, None, |mut c, r| async move { c.plan(r).await }).await
    }

    /// AdminService.ReloadModels (with the client's token).
    pub async fn reload_models(&self) -> Result<pb::ReloadModelsResponse> {
        let req = pb::ReloadModelsRequest {};
        self.call("ReloadModels", &self.admin, req, None, |mut c, r| async move { c.reload_models(r).await }).await
    }
}
