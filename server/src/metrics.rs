//! Prometheus metrics: names, buckets, one recorder per server, and the `/metrics` endpoint.
//!
//! Each server owns its recorder (no process-global one), so several servers in one process
//! (the tests) keep separate counts. Labels are low-cardinality by construction: method, code,
//! reason, model name and version; never an episode id.

use std::convert::Infallible;
use std::sync::Arc;
use std::time::Duration;

use http_body_util::Full;
use hyper::body::{Bytes, Incoming};
use hyper::{Method, Request, Response, StatusCode};
use hyper_util::rt::{TokioExecutor, TokioIo};
use metrics::{Counter, Gauge, Histogram, Key, Label, Metadata, Recorder, Unit};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder, PrometheusHandle, PrometheusRecorder};
use tokio::net::TcpListener;
use tokio::sync::watch;

/// Step latency inside the server, arrival to answer (label `replanned`).
pub const ACT_DURATION: &str = "diar_act_duration_seconds";
/// Stateless Plan call latency inside the server.
pub const PLAN_DURATION: &str = "diar_plan_duration_seconds";
/// Re-plans (label `reason`: start, horizon, revaluation).
pub const REPLANS: &str = "diar_replans_total";
/// Re-samples right after a plan (Adaptive Revaluation at h = 0).
pub const RESAMPLES: &str = "diar_resamples_total";
/// Live episodes.
pub const EPISODES_ACTIVE: &str = "diar_episodes_active";
/// Episodes started.
pub const EPISODES_STARTED: &str = "diar_episodes_started_total";
/// Episodes ended (label `reason`: ended, expired, stream_closed, stream_dropped, shutdown).
pub const EPISODES_ENDED: &str = "diar_episodes_ended_total";
/// Steps per batched forward pass.
pub const BATCH_SIZE: &str = "diar_batch_size";
/// Steps and plans waiting for a worker.
pub const QUEUE_DEPTH: &str = "diar_queue_depth";
/// Time a step or plan waited for a worker.
pub const QUEUE_DURATION: &str = "diar_queue_duration_seconds";
/// gRPC calls (labels `method`, `code`).
pub const REQUESTS: &str = "diar_requests_total";
/// gRPC call latency (label `method`).
pub const REQUEST_DURATION: &str = "diar_request_duration_seconds";
/// 1 for each model version that serves new episodes, 0 for replaced ones (labels `name`,
/// `version`).
pub const MODEL_INFO: &str = "diar_model_info";
/// Bundle load plus warm-up time.
pub const MODEL_LOAD_DURATION: &str = "diar_model_load_seconds";
/// Model reloads (label `outcome`: loaded, unchanged, removed, failed).
pub const MODEL_RELOADS: &str = "diar_model_reloads_total";
/// Q spread (std of the candidates' Q) at each plan.
pub const Q_SPREAD: &str = "diar_q_spread";
/// Calls refused for a missing or wrong bearer token.
pub const AUTH_FAILURES: &str = "diar_auth_failures_total";
/// ResumeEpisode attempts (label `outcome`: resumed, already_live, live_conflict, no_key,
/// malformed, forged, expired, unknown_version, invalid_state).
pub const RESUMES: &str = "diar_episode_resumes_total";
/// Size of each resume token sealed (bytes).
pub const RESUME_TOKEN_BYTES: &str = "diar_resume_token_bytes";

const LATENCY_BUCKETS: &[f64] =
    &[0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.033, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0, 5.0, 10.0, 30.0];
const BATCH_BUCKETS: &[f64] = &[1.0, 2.0, 4.0, 8.0, 16.0, 32.0, 64.0, 128.0, 256.0, 512.0];
const SPREAD_BUCKETS: &[f64] = &[0.001, 0.01, 0.03, 0.1, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0];
const TOKEN_BUCKETS: &[f64] = &[256.0, 512.0, 1024.0, 2048.0, 4096.0, 8192.0, 16384.0, 65536.0, 262144.0];

const METADATA: Metadata<'static> = Metadata::new("diar_server", metrics::Level::INFO, Some(module_path!()));

/// The server's metrics. Cheap to clone.
#[derive(Clone)]
pub struct Metrics {
    inner: Arc<Inner>,
}

struct Inner {
    recorder: PrometheusRecorder,
    handle: PrometheusHandle,
    act_plain: Histogram,
    act_replan: Histogram,
    plan: Histogram,
    replans: [Counter; 3],
    resamples: Counter,
    episodes_active: Gauge,
    episodes_started: Counter,
    batch_size: Histogram,
    queue_depth: Gauge,
    queue_duration: Histogram,
    q_spread: Histogram,
    model_load: Histogram,
    auth_failures: Counter,
    token_bytes: Histogram,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str("Metrics")
    }
}

impl Metrics {
    /// A fresh recorder with every metric described.
    pub fn new() -> anyhow::Result<Self> {
        let recorder = PrometheusBuilder::new()
            .set_buckets(LATENCY_BUCKETS)?
            .set_buckets_for_metric(Matcher::Full(BATCH_SIZE.into()), BATCH_BUCKETS)?
            .set_buckets_for_metric(Matcher::Full(Q_SPREAD.into()), SPREAD_BUCKETS)?
            .set_buckets_for_metric(Matcher::Full(RESUME_TOKEN_BYTES.into()), TOKEN_BUCKETS)?
            .build_recorder();
        let handle = recorder.handle();
        let describe = |name: &'static str, unit: Option<Unit>, help: &'static str| {
            match name {
                n if n.ends_with("_total") => recorder.describe_counter(n.into(), unit, help.into()),
                EPISODES_ACTIVE | QUEUE_DEPTH | MODEL_INFO => recorder.describe_gauge(name.into(), unit, help.into()),
                _ => recorder.describe_histogram(name.into(), unit, help.into()),
            };
        };
        describe(ACT_DURATION, Some(Unit::Seconds), "Episode step latency inside the server, arrival to answer.");
        describe(PLAN_DURATION, Some(Unit::Seconds), "Stateless Plan call latency inside the server.");
        describe(REPLANS, None, "Steps that made a new plan, by reason.");
        describe(RESAMPLES, None, "Re-samples right after a plan (revaluation at h = 0).");
        describe(EPISODES_ACTIVE, None, "Episodes held in memory.");
        describe(EPISODES_STARTED, None, "Episodes started.");
        describe(EPISODES_ENDED, None, "Episodes ended, by reason.");
        describe(BATCH_SIZE, None, "Episode steps decided per batched forward pass.");
        describe(QUEUE_DEPTH, None, "Steps and plans waiting for an inference worker.");
        describe(QUEUE_DURATION, Some(Unit::Seconds), "Time a step or plan waited for an inference worker.");
        describe(REQUESTS, None, "gRPC calls by method and status code.");
        describe(REQUEST_DURATION, Some(Unit::Seconds), "gRPC call latency by method.");
        describe(MODEL_INFO, None, "1 for the model versions serving new episodes.");
        describe(MODEL_LOAD_DURATION, Some(Unit::Seconds), "Bundle load and warm-up time.");
        describe(MODEL_RELOADS, None, "Model (re)load attempts by outcome.");
        describe(Q_SPREAD, None, "Standard deviation of the candidates' Q at each plan.");
        describe(AUTH_FAILURES, None, "Calls refused for a missing or wrong bearer token.");
        describe(RESUMES, None, "ResumeEpisode attempts by outcome.");
        describe(RESUME_TOKEN_BYTES, Some(Unit::Bytes), "Size of each resume token sealed.");

        let c = |name: &'static str, labels: Vec<Label>| {
            recorder.register_counter(&Key::from_parts(name, labels), &METADATA)
        };
        let h = |name: &'static str, labels: Vec<Label>| {
            recorder.register_histogram(&Key::from_parts(name, labels), &METADATA)
        };
        let g = |name: &'static str| recorder.register_gauge(&Key::from_name(name), &METADATA);
        let reason = |r: &'static str| vec![Label::new("reason", r)];
        let inner = Inner {
            act_plain: h(ACT_DURATION, vec![Label::new("replanned", "false")]),
            act_replan: h(ACT_DURATION, vec![Label::new("replanned", "true")]),
            plan: h(PLAN_DURATION, vec![]),
            replans: [c(REPLANS, reason("start")), c(REPLANS, reason("horizon")), c(REPLANS, reason("revaluation"))],
            resamples: c(RESAMPLES, vec![]),
            episodes_active: g(EPISODES_ACTIVE),
            episodes_started: c(EPISODES_STARTED, vec![]),
            batch_size: h(BATCH_SIZE, vec![]),
            queue_depth: g(QUEUE_DEPTH),
            queue_duration: h(QUEUE_DURATION, vec![]),
            q_spread: h(Q_SPREAD, vec![]),
            model_load: h(MODEL_LOAD_DURATION, vec![]),
            auth_failures: c(AUTH_FAILURES, vec![]),
            token_bytes: h(RESUME_TOKEN_BYTES, vec![]),
            recorder,
            handle,
        };
        inner.episodes_active.set(0.0);
        inner.queue_depth.set(0.0);
        Ok(Self { inner: Arc::new(inner) })
    }

    /// The Prometheus text exposition of every metric.
    pub fn render(&self) -> String {
        self.inner.handle.render()
    }

    /// Drains histogram samples into their buckets (call periodically).
    pub fn upkeep(&self) {
        self.inner.handle.run_upkeep();
    }

    fn counter(&self, name: &'static str, labels: Vec<Label>) -> Counter {
        self.inner.recorder.register_counter(&Key::from_parts(name, labels), &METADATA)
    }

    /// One finished gRPC call.
    pub fn request(&self, method: &'static str, code: tonic::Code, elapsed: Duration) {
        let code = crate::status::code_name(code);
        self.counter(REQUESTS, vec![Label::new("method", method), Label::new("code", code)]).increment(1);
        self.inner
            .recorder
            .register_histogram(&Key::from_parts(REQUEST_DURATION, vec![Label::new("method", method)]), &METADATA)
            .record(elapsed.as_secs_f64());
    }

    /// One decided episode step.
    pub fn step(
        &self,
        replan_reason: Option<diar::planner::ReplanReason>,
        resamples: u32,
        q_spread: f32,
        elapsed: Duration,
    ) {
        use diar::planner::ReplanReason;
        match replan_reason {
            None => self.inner.act_plain.record(elapsed.as_secs_f64()),
            Some(r) => {
                self.inner.act_replan.record(elapsed.as_secs_f64());
                let i = match r {
                    ReplanReason::Start => 0,
                    ReplanReason::Horizon => 1,
                    ReplanReason::Revaluation => 2,
                };
                self.inner.replans[i].increment(1);
                self.inner.resamples.increment(u64::from(resamples));
                if q_spread.is_finite() {
                    self.inner.q_spread.record(f64::from(q_spread));
                }
            }
        }
    }

    /// One stateless plan.
    pub fn plan(&self, elapsed: Duration) {
        self.inner.plan.record(elapsed.as_secs_f64());
    }

    /// One batched forward pass over `steps` episode steps.
    pub fn batch(&self, steps: usize) {
        self.inner.batch_size.record(steps as f64);
    }

    /// `n` steps or plans entered the queue.
    pub fn queued(&self, n: usize) {
        self.inner.queue_depth.increment(n as f64);
    }

    /// `n` steps or plans left the queue.
    pub fn dequeued(&self, n: usize) {
        self.inner.queue_depth.decrement(n as f64);
    }

    /// Time one job waited in the queue.
    pub fn queue_wait(&self, waited: Duration) {
        self.inner.queue_duration.record(waited.as_secs_f64());
    }

    /// An episode started.
    pub fn episode_started(&self) {
        self.inner.episodes_started.increment(1);
    }

    /// An episode ended for `reason`.
    pub fn episode_ended(&self, reason: &'static str) {
        self.counter(EPISODES_ENDED, vec![Label::new("reason", reason)]).increment(1);
    }

    /// `active` episodes are live. Set while the episode table is locked, so that concurrent
    /// changes set it in the order they happened and the last one leaves the true size.
    pub fn episodes_active(&self, active: usize) {
        self.inner.episodes_active.set(active as f64);
    }

    /// Marks a model version as serving (1) or replaced (0).
    pub fn model_info(&self, name: &str, version: &str, serving: bool) {
        let labels = vec![Label::new("name", name.to_string()), Label::new("version", version.to_string())];
        self.inner.recorder.register_gauge(&Key::from_parts(MODEL_INFO, labels), &METADATA).set(if serving {
            1.0
        } else {
            0.0
        });
    }

    /// One bundle load attempt.
    pub fn model_load(&self, outcome: &'static str, elapsed: Option<Duration>) {
        self.counter(MODEL_RELOADS, vec![Label::new("outcome", outcome)]).increment(1);
        if let Some(e) = elapsed {
            self.inner.model_load.record(e.as_secs_f64());
        }
    }

    /// A call refused for its token.
    pub fn auth_failure(&self) {
        self.inner.auth_failures.increment(1);
    }

    /// One ResumeEpisode attempt and how it ended.
    pub fn resume(&self, outcome: &'static str) {
        self.counter(RESUMES, vec![Label::new("outcome", outcome)]).increment(1);
    }

    /// A resume token of `bytes` was sealed.
    pub fn resume_token(&self, bytes: usize) {
        self.inner.token_bytes.record(bytes as f64);
    }
}

/// Serves `GET /metrics` (Prometheus text format), `GET /healthz` (200 while the process runs)
/// and `GET /readyz` (200 while the gRPC health status is SERVING) until `stop` turns true.
pub async fn serve_http(
    listener: TcpListener,
    metrics: Metrics,
    ready: watch::Receiver<bool>,
    mut stop: watch::Receiver<bool>,
) {
    loop {
        let (stream, _) = tokio::select! {
            r = listener.accept() => match r {
                Ok(s) => s,
                Err(e) => {
                    tracing::warn!(error = %e, "metrics listener accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            _ = crate::shutdown::raised(&mut stop) => return,
        };
        let metrics = metrics.clone();
        let ready = ready.clone();
        tokio::spawn(async move {
            let svc = hyper::service::service_fn(move |req: Request<Incoming>| {
                let metrics = metrics.clone();
                let ready = *ready.borrow();
                async move { Ok::<_, Infallible>(route(&req, &metrics, ready)) }
            });
            let conn = hyper_util::server::conn::auto::Builder::new(TokioExecutor::new());
            let served =
                tokio::time::timeout(Duration::from_secs(30), conn.serve_connection(TokioIo::new(stream), svc));
            if let Ok(Err(e)) = served.await {
                tracing::debug!(error = %e, "metrics connection ended with an error");
            }
        });
    }
}

fn route(req: &Request<Incoming>, metrics: &Metrics, ready: bool) -> Response<Full<Bytes>> {
    let text = |status: StatusCode, content_type: &'static str, body: String| {
        let mut resp = Response::new(Full::new(Bytes::from(body)));
        *resp.status_mut() = status;
        resp.headers_mut().insert(hyper::header::CONTENT_TYPE, hyper::header::HeaderValue::from_static(content_type));
        resp
    };
    if req.method() != Method::GET && req.method() != Method::HEAD {
        return text(StatusCode::METHOD_NOT_ALLOWED, "text/plain", "method not allowed\n".into());
    }
    match req.uri().path() {
        "/metrics" => text(StatusCode::OK, "text/plain; version=0.0.4; charset=utf-8", metrics.render()),
        "/healthz" => text(StatusCode::OK, "text/plain", "ok\n".into()),
        "/readyz" if ready => text(StatusCode::OK, "text/plain", "ready\n".into()),
        "/readyz" => text(StatusCode::SERVICE_UNAVAILABLE, "text/plain", "not ready\n".into()),
        _ => text(StatusCode::NOT_FOUND, "text/plain", "not found (try /metrics)\n".into()),
    }
}
