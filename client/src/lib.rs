//! # diar-client — typed async client of the DIAR policy server
//!
//! The messages and client stubs of `proto/diar/v1/policy.proto` come from the `diar-proto` crate
//! (feature `client` only), re-exported as [`pb`]; it does not depend on the `diar` core crate or
//! on `diar-server`.
//!
//! ```no_run
//! # async fn demo() -> Result<(), diar_client::ClientError> {
//! use diar_client::{ClientConfig, DiarClient, pb};
//!
//! let client = DiarClient::connect_lazy("127.0.0.1:50051", ClientConfig::default())?;
//! client.wait_for_serving(std::time::Duration::from_secs(30)).await?;
//! let mut ep = client.episode(pb::StartEpisodeRequest { seed: Some(0), ..Default::default() }).await?;
//! let r = ep.act(&[0.1, 0.2, 0.0, 0.0]).await?;
//! println!("action {:?}, replanned {}", r.action, r.replanned);
//! let summary = ep.end().await?;
//! # let _ = summary; Ok(()) }
//! ```
//!
//! * **Deadlines**: each attempt of a call carries [`ClientConfig::deadline`] (or the call's own).
//! * **Retries**: UNAVAILABLE is retried up to [`ClientConfig::retries`] times with exponential
//!   backoff and jitter; RESOURCE_EXHAUSTED at most [`ClientConfig::resource_exhausted_retries`]
//!   times, with a 4× longer backoff. Session steps carry their step index, so a retried step is
//!   answered from the server's replay slot, never decided twice. Streams are not retried.
//! * **Errors**: [`ClientError`], one variant per status code the server uses.

#![warn(missing_docs)]

pub mod bench;
pub mod dataset;
pub mod error;
pub mod json;
pub mod replay;
pub mod stats;

use std::future::Future;
use std::time::{Duration, Instant};

use rand::Rng;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::transport::{Channel, Endpoint};
use tonic::{Request, Status, Streaming};
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;
use tonic_health::pb::HealthCheckRequest;

pub use error::ClientError;

/// Types and client stubs of `proto/diar/v1/policy.proto` (package `diar.v1`), from `diar-proto`.
pub use diar_proto::v1 as pb;

use pb::admin_service_client::AdminServiceClient;
use pb::policy_service_client::PolicyServiceClient;

/// Result alias.
pub type Result<T, E = ClientError> = std::result::Result<T, E>;

/// Connection, deadline and retry settings.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Per-attempt deadline (`None`: none).
    pub deadline: Option<Duration>,
    /// Most retries of an UNAVAILABLE call.
    pub retries: u32,
    /// Most retries of a RESOURCE_EXHAUSTED call (also bounded by `retries`).
    pub resource_exhausted_retries: u32,
    /// First retry delay; doubles per retry, with jitter in [½, 1].
    pub backoff: Duration,
    /// Longest retry delay.
    pub max_backoff: Duration,
    /// Bearer token (`authorization: Bearer <token>`).
    pub token: Option<String>,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            deadline: Some(Duration::from_secs(10)),
            retries: 3,
            resource_exhausted_retries: 2,
            backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
            token: None,
            connect_timeout: Duration::from_secs(5),
        }
    }
}

/// The client. Cheap to clone (clones share one HTTP/2 connection).
#[derive(Clone, Debug)]
pub struct DiarClient {
    policy: PolicyServiceClient<Channel>,
    admin: AdminServiceClient<Channel>,
    health: HealthClient<Channel>,
    auth: Option<MetadataValue<Ascii>>,
    cfg: ClientConfig,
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

    fn request<T>(&self, msg: T, timeout: Option<Duration>) -> Request<T> {
        let mut r = Request::new(msg);
        if let Some(d) = timeout.or(self.cfg.deadline) {
            r.set_timeout(d);
        }
        if let Some(a) = &self.auth {
            r.metadata_mut().insert("authorization", a.clone());
        }
        r
    }

    fn backoff(&self, attempt: u32, exhausted: bool) -> Duration {
        let base = self.cfg.backoff.mul_f64(if exhausted { 4.0 } else { 1.0 });
        let d = base.mul_f64(2f64.powi(attempt.min(30) as i32)).min(self.cfg.max_backoff);
        d.mul_f64(rand::rng().random_range(0.5..=1.0))
    }

    /// Runs `f` with the deadline, the token and the retry policy.
    async fn call<Req, Resp, F, Fut>(&self, method: &'static str, req: Req, timeout: Option<Duration>, mut f: F) -> Result<Resp>
    where
        Req: Clone,
        F: FnMut(Request<Req>) -> Fut,
        Fut: Future<Output = std::result::Result<tonic::Response<Resp>, Status>>,
    {
        let (mut attempt, mut exhausted) = (0u32, 0u32);
        loop {
            let status = match f(self.request(req.clone(), timeout)).await {
                Ok(r) => return Ok(r.into_inner()),
                Err(s) => s,
            };
            let delay = match status.code() {
                tonic::Code::Unavailable if attempt < self.cfg.retries => self.backoff(attempt, false),
                tonic::Code::ResourceExhausted
                    if attempt < self.cfg.retries && exhausted < self.cfg.resource_exhausted_retries =>
                {
                    exhausted += 1;
                    self.backoff(attempt, true)
                }
                _ => return Err(ClientError::from_status(method, &status)),
            };
            attempt += 1;
            tokio::time::sleep(delay).await;
        }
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
        let c = self.policy.clone();
        self.call("ListModels", pb::ListModelsRequest {}, None, move |r| {
            let mut c = c.clone();
            async move { c.list_models(r).await }
        })
        .await
    }

    /// One model (`""`: the default).
    pub async fn get_model(&self, name: &str) -> Result<pb::ModelInfo> {
        let c = self.policy.clone();
        self.call("GetModel", pb::GetModelRequest { name: name.into() }, None, move |r| {
            let mut c = c.clone();
            async move { c.get_model(r).await }
        })
        .await
    }

    /// Starts an episode.
    pub async fn start_episode(&self, req: pb::StartEpisodeRequest) -> Result<pb::StartEpisodeResponse> {
        let c = self.policy.clone();
        self.call("StartEpisode", req, None, move |r| {
            let mut c = c.clone();
            async move { c.start_episode(r).await }
        })
        .await
    }

    /// One step of an episode (`timeout` overrides the deadline).
    pub async fn act(&self, req: pb::ActRequest, timeout: Option<Duration>) -> Result<pb::ActResponse> {
        let c = self.policy.clone();
        self.call("Act", req, timeout, move |r| {
            let mut c = c.clone();
            async move { c.act(r).await }
        })
        .await
    }

    /// One step of each of several distinct episodes (all or nothing), in request order.
    pub async fn act_batch(&self, requests: Vec<pb::ActRequest>, timeout: Option<Duration>) -> Result<Vec<pb::ActResponse>> {
        let n = requests.len();
        let c = self.policy.clone();
        let r = self
            .call("ActBatch", pb::ActBatchRequest { requests }, timeout, move |r| {
                let mut c = c.clone();
                async move { c.act_batch(r).await }
            })
            .await?;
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
        let c = self.policy.clone();
        self.call("GetEpisode", pb::GetEpisodeRequest { episode_id: episode_id.into() }, None, move |r| {
            let mut c = c.clone();
            async move { c.get_episode(r).await }
        })
        .await
    }

    /// Ends an episode.
    pub async fn end_episode(&self, episode_id: &str) -> Result<pb::EpisodeSummary> {
        let c = self.policy.clone();
        self.call("EndEpisode", pb::EndEpisodeRequest { episode_id: episode_id.into() }, None, move |r| {
            let mut c = c.clone();
            async move { c.end_episode(r).await }
        })
        .await
    }

    /// Stateless planning for one observation.
    pub async fn plan(&self, req: pb::PlanRequest) -> Result<pb::PlanResponse> {
        let c = self.policy.clone();
        self.call("Plan", req, None, move |r| {
            let mut c = c.clone();
            async move { c.plan(r).await }
        })
        .await
    }

    /// AdminService.ReloadModels (with the client's token).
    pub async fn reload_models(&self) -> Result<pb::ReloadModelsResponse> {
        let c = self.admin.clone();
        self.call("ReloadModels", pb::ReloadModelsRequest {}, None, move |r| {
            let mut c = c.clone();
            async move { c.reload_models(r).await }
        })
        .await
    }

    // ---- sessions ----

    /// Starts an episode and returns its handle (steps carry their index).
    pub async fn episode(&self, start: pb::StartEpisodeRequest) -> Result<Episode> {
        let started = self.start_episode(start).await?;
        Ok(Episode { client: self.clone(), id: started.episode_id.clone(), started, next_step: 0, ended: false })
    }

    /// Opens a StreamEpisode call for a new episode; the start message goes with the first
    /// observation. `step_timeout` bounds the wait for each answer (default: the deadline).
    pub async fn stream(&self, start: pb::StartEpisodeRequest, step_timeout: Option<Duration>) -> Result<StreamSession> {
        let (tx, rx) = mpsc::channel::<pb::EpisodeRequest>(4);
        let mut req = Request::new(ReceiverStream::new(rx));
        if let Some(a) = &self.auth {
            req.metadata_mut().insert("authorization", a.clone());
        }
        let mut c = self.policy.clone();
        let inbound = c.stream_episode(req).await.map_err(|s| ClientError::from_status("StreamEpisode", &s))?.into_inner();
        Ok(StreamSession {
            tx: Some(tx),
            rx: inbound,
            start: Some(start),
            step: 0,
            episode_id: None,
            step_timeout: step_timeout.or(self.cfg.deadline),
            client: self.clone(),
        })
    }
}

/// One episode driven over unary `Act` calls. Dropped without [`Episode::end`], it ends the
/// episode in the background (when a tokio runtime is current); the server's idle TTL frees it
/// otherwise.
#[derive(Debug)]
pub struct Episode {
    client: DiarClient,
    /// The episode id.
    pub id: String,
    /// The StartEpisode answer (model, seed, resolved options).
    pub started: pb::StartEpisodeResponse,
    next_step: u64,
    ended: bool,
}

impl Episode {
    /// Index of the next step.
    pub fn step(&self) -> u64 {
        self.next_step
    }

    /// Decides the next step.
    pub async fn act(&mut self, observation: &[f32]) -> Result<pb::ActResponse> {
        let req = pb::ActRequest { episode_id: self.id.clone(), observation: observation.to_vec(), step: Some(self.next_step) };
        let r = self.client.act(req, None).await?;
        self.next_step += 1;
        Ok(r)
    }

    /// Counters so far.
    pub async fn summary(&self) -> Result<pb::EpisodeSummary> {
        self.client.get_episode(&self.id).await
    }

    /// Ends the episode.
    pub async fn end(mut self) -> Result<pb::EpisodeSummary> {
        self.ended = true;
        self.client.end_episode(&self.id).await
    }
}

impl Drop for Episode {
    fn drop(&mut self) {
        if self.ended {
            return;
        }
        if let Ok(handle) = tokio::runtime::Handle::try_current() {
            let (client, id) = (self.client.clone(), std::mem::take(&mut self.id));
            handle.spawn(async move {
                let _ = client.end_episode(&id).await;
            });
        }
    }
}

/// One episode over one StreamEpisode call, in lockstep (each observation waits for its
/// answer). [`StreamSession::finish`] half-closes the stream, which ends the episode; dropping
/// the session drops the stream, which frees it.
#[derive(Debug)]
pub struct StreamSession {
    tx: Option<mpsc::Sender<pb::EpisodeRequest>>,
    rx: Streaming<pb::ActResponse>,
    start: Option<pb::StartEpisodeRequest>,
    step: u64,
    /// The episode id (known after the first answer).
    pub episode_id: Option<String>,
    step_timeout: Option<Duration>,
    client: DiarClient,
}

impl StreamSession {
    /// Index of the next step.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Sends one observation and waits for its action.
    pub async fn act(&mut self, observation: &[f32]) -> Result<pb::ActResponse> {
        const M: &str = "StreamEpisode";
        let tx = self.tx.as_ref().ok_or(ClientError::Protocol { method: M, message: "the stream is closed".into() })?;
        let msg = pb::EpisodeRequest { start: self.start.take(), observation: observation.to_vec(), step: Some(self.step), ..Default::default() };
        if tx.send(msg).await.is_err() {
            self.tx = None;
            return Err(self.closed_error().await);
        }
        let next = self.rx.message();
        let got = match self.step_timeout {
            Some(d) => match tokio::time::timeout(d, next).await {
                Ok(r) => r,
                Err(_) => {
                    self.tx = None;
                    return Err(ClientError::DeadlineExceeded {
                        method: M,
                        message: format!("no answer within {:.3} s (stream dropped)", d.as_secs_f64()),
                    });
                }
            },
            None => next.await,
        };
        match got {
            Ok(Some(r)) => {
                self.step += 1;
                if self.episode_id.is_none() {
                    self.episode_id = Some(r.episode_id.clone());
                }
                Ok(r)
            }
            Ok(None) => {
                self.tx = None;
                Err(ClientError::Protocol { method: M, message: "the server closed the stream".into() })
            }
            Err(s) => {
                self.tx = None;
                Err(ClientError::from_status(M, &s))
            }
        }
    }

    async fn closed_error(&mut self) -> ClientError {
        match self.rx.message().await {
            Err(s) => ClientError::from_status("StreamEpisode", &s),
            _ => ClientError::Protocol { method: "StreamEpisode", message: "the stream is closed".into() },
        }
    }

    /// Counters so far (GetEpisode).
    pub async fn summary(&self) -> Result<pb::EpisodeSummary> {
        match &self.episode_id {
            Some(id) => self.client.get_episode(id).await,
            None => Err(ClientError::Protocol { method: "GetEpisode", message: "no step was decided yet".into() }),
        }
    }

    /// Reads the summary (when a step was decided), then half-closes the stream, which ends the
    /// episode, and waits (at most 5 s) for the server to close its side.
    pub async fn finish(mut self) -> Result<Option<pb::EpisodeSummary>> {
        let summary = if self.episode_id.is_some() { Some(self.summary().await?) } else { None };
        self.tx = None;
        let drain = async {
            loop {
                match self.rx.message().await {
                    Ok(Some(_)) => continue,
                    Ok(None) => return Ok(()),
                    Err(s) if s.code() == tonic::Code::Cancelled => return Ok(()),
                    Err(s) => return Err(ClientError::from_status("StreamEpisode", &s)),
                }
            }
        };
        // On a timeout the stream is dropped here, and the server frees the episode.
        if let Ok(r) = tokio::time::timeout(Duration::from_secs(5), drain).await {
            r?;
        }
        Ok(summary)
    }
}

/// `n` episodes stepped together, one ActBatch call per step.
#[derive(Debug)]
pub struct BatchEpisodes {
    client: DiarClient,
    /// Episode ids, one per slot.
    pub ids: Vec<String>,
    /// Next step index, per slot.
    pub steps: Vec<u64>,
    /// The StartEpisode answers, per slot.
    pub started: Vec<pb::StartEpisodeResponse>,
    template: pb::StartEpisodeRequest,
}

impl BatchEpisodes {
    /// Starts one episode per seed (`None`: the server draws one) from `template`.
    pub async fn start(client: &DiarClient, template: pb::StartEpisodeRequest, seeds: &[Option<u64>]) -> Result<Self> {
        let mut b = Self { client: client.clone(), ids: vec![], steps: vec![], started: vec![], template };
        for &seed in seeds {
            match client.start_episode(pb::StartEpisodeRequest { seed, ..b.template.clone() }).await {
                Ok(r) => {
                    b.ids.push(r.episode_id.clone());
                    b.steps.push(0);
                    b.started.push(r);
                }
                Err(e) => {
                    b.end_quietly().await;
                    return Err(e);
                }
            }
        }
        Ok(b)
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// No slots.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// One step for every slot; `observations[i]` goes to slot `i`.
    pub async fn act(&mut self, observations: &[Vec<f32>]) -> Result<Vec<pb::ActResponse>> {
        if observations.len() != self.ids.len() {
            return Err(ClientError::Protocol {
                method: "ActBatch",
                message: format!("{} observations for {} episodes", observations.len(), self.ids.len()),
            });
        }
        let reqs = self
            .ids
            .iter()
            .zip(observations)
            .zip(&self.steps)
            .map(|((id, o), &s)| pb::ActRequest { episode_id: id.clone(), observation: o.clone(), step: Some(s) })
            .collect();
        let rs = self.client.act_batch(reqs, None).await?;
        for s in &mut self.steps {
            *s += 1;
        }
        Ok(rs)
    }

    /// Ends slot `i`'s episode and starts a new one there.
    pub async fn restart(&mut self, i: usize, seed: Option<u64>) -> Result<()> {
        let _ = self.client.end_episode(&self.ids[i]).await;
        let r = self.client.start_episode(pb::StartEpisodeRequest { seed, ..self.template.clone() }).await?;
        self.ids[i] = r.episode_id.clone();
        self.steps[i] = 0;
        self.started[i] = r;
        Ok(())
    }

    /// Ends every episode; returns their summaries.
    pub async fn end(self) -> Result<Vec<pb::EpisodeSummary>> {
        let mut out = Vec::with_capacity(self.ids.len());
        for id in &self.ids {
            out.push(self.client.end_episode(id).await?);
        }
        Ok(out)
    }

    /// Ends every episode, ignoring errors.
    pub async fn end_quietly(&self) {
        for id in &self.ids {
            let _ = self.client.end_episode(id).await;
        }
    }
}

/// Short name of a replan reason (`none`, `start`, `horizon`, `revaluation`).
pub fn reason_name(reason: i32) -> &'static str {
    match pb::ReplanReason::try_from(reason) {
        Ok(pb::ReplanReason::None) => "none",
        Ok(pb::ReplanReason::Start) => "start",
        Ok(pb::ReplanReason::Horizon) => "horizon",
        Ok(pb::ReplanReason::Revaluation) => "revaluation",
        Err(_) => "unknown",
    }
}
