//! gRPC service implementations and what they share: the server state, readiness ([`Needs`],
//! checked in one place, [`Shared::check`]), the per-call gate (bearer token, arrival time,
//! deadline) and call instrumentation ([`unary`]: readiness, deadline, metrics, the error
//! mapping).
//!
//! Imports run one way: `policy` (the PolicyService handlers) uses `stream` (StreamEpisode) and
//! `step` (starting episodes, deciding steps); `stream` uses `step`; `step` uses neither.

mod admin;
mod policy;
mod step;
mod stream;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tonic::metadata::MetadataMap;
use tonic::service::Interceptor;
use tonic::{Code, Request, Response, Status};

pub use admin::AdminSvc;
pub use policy::PolicySvc;

use crate::config::{Config, Secret};
use crate::episodes::EpisodeStore;
use crate::inference::WorkerPool;
use crate::metrics::Metrics;
use crate::registry::Registry;
use crate::resume::Resumer;
use crate::status::ServeError;

/// Everything the services share.
#[derive(Debug)]
pub struct Shared {
    /// The configuration.
    pub cfg: Config,
    /// Loaded models.
    pub registry: Registry,
    /// Live episodes.
    pub episodes: EpisodeStore,
    /// Inference workers.
    pub worker: WorkerPool,
    /// Seals and opens resume tokens (`None` without `--resume-key-file`).
    pub resumer: Option<Arc<Resumer>>,
    /// Metrics.
    pub metrics: Metrics,
    /// Set once the first model load finished.
    pub ready: AtomicBool,
    /// Set when shutdown begins: no new episodes, streams end.
    pub draining: AtomicBool,
    /// Turns true when shutdown begins (for open streams).
    pub drain_signal: tokio::sync::watch::Receiver<bool>,
}

/// What a call needs of the server's state before it runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Needs {
    /// Nothing (episode lookups and ends).
    Nothing,
    /// Loaded models (model queries and steps of running episodes, which go on while draining).
    Models,
    /// Loaded models and no shutdown under way (new episodes, streams, plans, reloads).
    NewWork,
}

impl Shared {
    /// UNAVAILABLE unless the server is in a state to take a call that `needs` this.
    pub fn check(&self, needs: Needs) -> Result<(), ServeError> {
        if needs == Needs::NewWork && self.draining.load(Ordering::Acquire) {
            return Err(ServeError::ShuttingDown);
        }
        if needs != Needs::Nothing && !self.ready.load(Ordering::Acquire) {
            return Err(ServeError::Loading);
        }
        Ok(())
    }
}

/// When a call arrived and when its deadline (from `grpc-timeout`) falls.
#[derive(Debug, Clone, Copy)]
pub struct Arrival {
    /// Arrival time.
    pub at: Instant,
    /// Deadline for the answer, slightly ahead of the transport's own timer so the call ends
    /// with DEADLINE_EXCEEDED from the handler rather than the transport's CANCELLED.
    pub deadline: Option<Instant>,
}

impl Arrival {
    fn now(metadata: &MetadataMap) -> Self {
        let at = Instant::now();
        // A fifth of the budget, at most 10 ms, is left for the answer to reach the client
        // before tonic's own timer (the same `grpc-timeout`, on both ends) gives up.
        let deadline = grpc_timeout(metadata).map(|d| at + d.saturating_sub((d / 5).min(Duration::from_millis(10))));
        Self { at, deadline }
    }

    /// The call's arrival stamp (set by the [`Gate`]; taken now when absent).
    pub fn of<T>(req: &Request<T>) -> Self {
        req.extensions().get::<Self>().copied().unwrap_or_else(|| Self::now(req.metadata()))
    }
}

/// Parses the `grpc-timeout` header (`<digits><H|M|S|m|u|n>`).
fn grpc_timeout(metadata: &MetadataMap) -> Option<Duration> {
    let v = metadata.get("grpc-timeout")?.to_str().ok()?;
    if v.len() < 2 || v.len() > 9 {
        return None;
    }
    let (num, unit) = v.split_at(v.len() - 1);
    let n: u64 = num.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n.saturating_mul(3600)),
        "M" => Duration::from_secs(n.saturating_mul(60)),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// Per-call interceptor: stamps the arrival time and deadline, and checks the bearer token when
/// one is configured.
#[derive(Clone, Debug)]
pub struct Gate {
    token: Option<Secret>,
    metrics: Metrics,
}

impl Gate {
    /// A gate requiring `token` (if any).
    pub fn new(token: Option<Secret>, metrics: Metrics) -> Self {
        Self { token, metrics }
    }
}

impl Interceptor for Gate {
    fn call(&mut self, mut req: Request<()>) -> Result<Request<()>, Status> {
        let arrival = Arrival::now(req.metadata());
        if let Some(token) = &self.token {
            let given = req
                .metadata()
                .get("authorization")
                .and_then(|v| v.to_str().ok())
                .and_then(|v| v.strip_prefix("Bearer ").or_else(|| v.strip_prefix("bearer ")));
            let ok = given.is_some_and(|g| constant_time_eq(g.trim().as_bytes(), token.expose().as_bytes()));
            if !ok {
                self.metrics.auth_failure();
                return Err(ServeError::Unauthenticated.into());
            }
        }
        req.extensions_mut().insert(arrival);
        Ok(req)
    }
}

fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    if a.len() != b.len() {
        return false;
    }
    a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Records a call's outcome in the metrics, including calls the client abandoned (CANCELLED).
struct CallRecord {
    metrics: Metrics,
    method: &'static str,
    start: Instant,
    code: Option<Code>,
}

impl Drop for CallRecord {
    fn drop(&mut self) {
        self.metrics.request(self.method, self.code.unwrap_or(Code::Cancelled), self.start.elapsed());
    }
}

/// Runs a unary call body once the server has what it `needs`: metrics, the deadline, and the
/// error mapping.
pub(crate) async fn unary<T, F>(
    state: &Arc<Shared>,
    method: &'static str,
    arrival: Arrival,
    needs: Needs,
    body: F,
) -> Result<Response<T>, Status>
where
    F: Future<Output = Result<T, ServeError>>,
{
    let mut record = CallRecord { metrics: state.metrics.clone(), method, start: arrival.at, code: None };
    let result = match state.check(needs) {
        Ok(()) => with_deadline(arrival, body).await,
        Err(e) => Err(e),
    };
    record.code = Some(match &result {
        Ok(_) => Code::Ok,
        Err(e) => e.code(),
    });
    result.map(Response::new).map_err(Status::from)
}

/// Runs `body` until the call's deadline.
async fn with_deadline<T, F>(arrival: Arrival, body: F) -> Result<T, ServeError>
where
    F: Future<Output = Result<T, ServeError>>,
{
    match arrival.deadline {
        None => body.await,
        Some(d) => match tokio::time::timeout_at(d.into(), body).await {
            Ok(r) => r,
            Err(_) => Err(ServeError::DeadlineExceeded(arrival.at.elapsed())),
        },
    }
}
