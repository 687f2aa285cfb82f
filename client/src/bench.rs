//! `diar-client bench`: a bounded load generator.
//!
//! `episodes` episodes run at once, each `steps_per_episode` steps long and then replaced by a
//! fresh one, until `duration` has passed or `max_calls` step calls were made (whichever comes
//! first). Observations are uniform in [-1.5, 1.5]^obs_dim from a seeded generator.
//!
//! * unary (default): one task per episode, one `Act` call per step;
//! * `stream`: one task per episode, one StreamEpisode call per episode;
//! * `batch`: one task per group of episodes, one `ActBatch` call per step for the group.
//!
//! [`LoadShape`] adds pacing (a steady per-episode step rate instead of a closed loop), a ramp
//! (episodes start spread over a period), a warm-up window kept out of the statistics, several
//! HTTP/2 connections, and abandoned episodes (neither ended nor stepped again, for the server's
//! idle TTL to reap), and resumable episodes that fail over to other servers. [`Probes`] samples the server's resident memory and `/metrics` gauges.
//!
//! A step refused with RESOURCE_EXHAUSTED (shedding) or DEADLINE_EXCEEDED is counted as an error
//! and retried with the same step index (the server answers a retry of a step it decided late
//! from its replay slot); other errors end the episode and start a new one.
//!
//! Reported: step-call latency percentiles (client-observed; all calls, plain steps and re-plans
//! apart), throughput (calls/s and steps/s), errors by status code, replans by reason, the mean
//! server batch size, and the probes' series.
//!
//! Modules: `probe` (what is watched on the server), `run` (what every task shares: clock,
//! budget, seeds, pacing), `tasks` (the three load loops), `tally` (what a task counts),
//! `report` (the JSON report and its text form, [`format`]).

mod probe;
mod report;
mod run;
mod tally;
mod tasks;

use std::sync::Arc;
use std::sync::atomic::AtomicU64;
use std::time::{Duration, Instant};

use serde_json::{Value, json};

pub use probe::{MetricsUrl, Probes, Series, rss_kib, scrape};
pub use report::format;

use probe::watched;
use run::Run;
use tally::Tally;
use crate::{ClientConfig, ClientError, DiarClient, pb};

/// Longest run accepted.
pub const MAX_DURATION: Duration = Duration::from_secs(3600);

/// How steps are sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchMode {
    /// One Act call per step.
    Unary,
    /// One StreamEpisode per episode.
    Stream,
    /// One ActBatch call per step for a group of episodes.
    Batch,
}

impl BenchMode {
    fn name(self) -> &'static str {
        match self {
            Self::Unary => "unary",
            Self::Stream => "stream",
            Self::Batch => "batch",
        }
    }
}

/// What to run.
#[derive(Debug, Clone)]
pub struct BenchConfig {
    /// Model (`""`: default).
    pub model: String,
    /// Episode options.
    pub options: pb::EpisodeOptions,
    /// Episodes at once.
    pub episodes: usize,
    /// Time bound.
    pub duration: Duration,
    /// Steps before an episode is replaced.
    pub steps_per_episode: u64,
    /// Step-call bound (all tasks together).
    pub max_calls: u64,
    /// Transport.
    pub mode: BenchMode,
    /// Seed of the observation generators and episodes.
    pub seed: u64,
}

/// How the load is shaped over time (the default is a closed loop from the first instant).
#[derive(Debug, Clone)]
pub struct LoadShape {
    /// Steps per second per episode (per group in batch mode); `None`: closed loop, each step
    /// sent as soon as the previous one is answered. A late step is sent at once; missed slots
    /// are not made up.
    pub rate: Option<f64>,
    /// Episodes (groups) start evenly spread over this period.
    pub ramp: Duration,
    /// Calls answered before this time since the start are left out of latency and throughput
    /// (errors are always counted).
    pub warmup: Duration,
    /// HTTP/2 connections the episodes are spread over (round robin).
    pub connections: usize,
    /// Episodes per ActBatch call in batch mode (0: all in one call).
    pub group: usize,
    /// Every k-th episode of each task is abandoned at its end, neither ended nor stepped again
    /// (0: none). Unary and batch episodes then wait for the server's idle TTL; an abandoned
    /// stream is dropped, which frees it at once (the server counts it `stream_dropped`, or
    /// `stream_closed` when the end of its request stream arrives before the reset).
    pub abandon_every: u64,
    /// Resumable episodes (unary mode): each answer carries a resume token, and an episode whose
    /// server is lost resumes on one of `fallbacks` and retries its step there.
    pub resumable: bool,
    /// Servers (same bundles and resume key) resumable episodes fail over to.
    pub fallbacks: Vec<String>,
}

impl Default for LoadShape {
    fn default() -> Self {
        Self {
            rate: None,
            ramp: Duration::ZERO,
            warmup: Duration::ZERO,
            connections: 1,
            group: 0,
            abandon_every: 0,
            resumable: false,
            fallbacks: Vec::new(),
        }
    }
}

/// Runs the benchmark as a closed loop from the first instant; returns the report as JSON.
pub async fn bench(client: &DiarClient, cfg: BenchConfig) -> Result<Value, ClientError> {
    bench_with(client, cfg, LoadShape::default(), Probes::default()).await
}

/// Runs the benchmark with a load shape and probes; returns the report as JSON.
pub async fn bench_with(
    client: &DiarClient,
    cfg: BenchConfig,
    shape: LoadShape,
    probes: Probes,
) -> Result<Value, ClientError> {
    let info = client.get_model(&cfg.model).await?;
    let episodes = cfg.episodes.max(1);
    let duration = cfg.duration.min(MAX_DURATION);
    let cfg = BenchConfig { episodes, duration, steps_per_episode: cfg.steps_per_episode.max(1), ..cfg };
    let shape = LoadShape { connections: shape.connections.clamp(1, episodes), ..shape };
    if shape.resumable && cfg.mode != BenchMode::Unary {
        return Err(ClientError::Protocol { method: "bench", message: "resumable episodes run in unary mode".into() });
    }
    let fallbacks = shape
        .fallbacks
        .iter()
        .map(|t| DiarClient::connect_lazy(t, client.config().clone()))
        .collect::<Result<Vec<_>, _>>()?;
    let mut clients = vec![client.clone()];
    for _ in 1..shape.connections {
        let c: ClientConfig = client.config().clone();
        clients.push(DiarClient::connect_lazy(client.target(), c)?);
    }
    let t0 = Instant::now();
    let (target, dim, until) = (client.target().to_string(), info.obs_dim as usize, t0 + duration);
    let run = Arc::new(Run { target, cfg, shape, dim, t0, until, calls: AtomicU64::new(0), fallbacks });
    let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
    let watcher = probes.any().then(|| tokio::spawn(probes.clone().watch(t0, stop_rx)));

    let mut handles = Vec::new();
    let client_of = |i: usize| clients[i % clients.len()].clone();
    match run.cfg.mode {
        BenchMode::Batch => {
            let size = if run.shape.group == 0 { episodes } else { run.shape.group.min(episodes) };
            let groups = episodes.div_ceil(size) as u64;
            for g in 0..groups {
                let this = size.min(episodes - g as usize * size);
                handles.push(tokio::spawn(tasks::batch(client_of(g as usize), run.clone(), g, groups, this)));
            }
        }
        mode => {
            for task in 0..episodes as u64 {
                let (c, r) = (client_of(task as usize), run.clone());
                handles.push(match mode {
                    BenchMode::Stream => tokio::spawn(tasks::stream(c, r, task, episodes as u64)),
                    _ => tokio::spawn(tasks::unary(c, r, task, episodes as u64)),
                });
            }
        }
    }
    let mut total = Tally::default();
    for h in handles {
        if let Ok(t) = h.await {
            total.merge(t);
        }
    }
    let load_s = t0.elapsed().as_secs_f64();
    stop_tx.send_replace(true);
    let mut series = match watcher {
        Some(w) => w.await.unwrap_or_default(),
        None => Series::default(),
    };
    let settle_s = if probes.metrics.is_some() { probes.settle(t0, &mut series).await } else { None };
    let end_metrics = match &probes.metrics {
        Some(url) => scrape(url).await.map(|t| json!(watched(&t))).unwrap_or(Value::Null),
        None => Value::Null,
    };
    Ok(report::report(&run, &info, &total, load_s, &series, settle_s, end_metrics))
}
