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
//! idle TTL to reap). [`Probes`] samples the server's resident memory and `/metrics` gauges.
//!
//! A step refused with RESOURCE_EXHAUSTED (shedding) or DEADLINE_EXCEEDED is counted as an error
//! and retried with the same step index (the server answers a retry of a step it decided late
//! from its replay slot); other errors end the episode and start a new one.
//!
//! Reported: step-call latency percentiles (client-observed; all calls, plain steps and re-plans
//! apart), throughput (calls/s and steps/s), errors by status code, replans by reason, the mean
//! server batch size, and the probes' series.

mod probe;

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

pub use probe::{MetricsUrl, Probes, Series, rss_kib, scrape};

use crate::stats::{Latencies, summary_json};
use crate::{BatchEpisodes, ClientConfig, ClientError, DiarClient, pb, reason_name};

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
}

impl Default for LoadShape {
    fn default() -> Self {
        Self { rate: None, ramp: Duration::ZERO, warmup: Duration::ZERO, connections: 1, group: 0, abandon_every: 0 }
    }
}

#[derive(Default)]
struct Tally {
    lat: Latencies,
    lat_replan: Latencies,
    lat_plain: Latencies,
    calls: u64,
    warmup_calls: u64,
    steps: u64,
    errors: BTreeMap<String, u64>,
    replans: BTreeMap<&'static str, u64>,
    batch_sum: u64,
    episodes_started: u64,
    episodes_done: u64,
    episodes_abandoned: u64,
}

impl Tally {
    fn error(&mut self, run: &Run, e: &ClientError) {
        *self.errors.entry(e.code_name().to_string()).or_default() += 1;
        if run.measuring() {
            self.calls += 1;
        }
    }

    /// One answered step call (`rs`: its responses) that took `took`.
    fn answered(&mut self, run: &Run, took: Duration, rs: &[pb::ActResponse]) {
        if !run.measuring() {
            self.warmup_calls += 1;
            return;
        }
        self.calls += 1;
        self.lat.push(took);
        if let [r] = rs {
            if r.replanned { self.lat_replan.push(took) } else { self.lat_plain.push(took) }
        }
        for r in rs {
            self.steps += 1;
            self.batch_sum += r.batch_size as u64;
            if r.replanned {
                *self.replans.entry(reason_name(r.replan_reason)).or_default() += 1;
            }
        }
    }

    fn merge(&mut self, o: Tally) {
        self.lat.merge(o.lat);
        self.lat_replan.merge(o.lat_replan);
        self.lat_plain.merge(o.lat_plain);
        self.calls += o.calls;
        self.warmup_calls += o.warmup_calls;
        self.steps += o.steps;
        for (k, v) in o.errors {
            *self.errors.entry(k).or_default() += v;
        }
        for (k, v) in o.replans {
            *self.replans.entry(k).or_default() += v;
        }
        self.batch_sum += o.batch_sum;
        self.episodes_started += o.episodes_started;
        self.episodes_done += o.episodes_done;
        self.episodes_abandoned += o.episodes_abandoned;
    }
}

/// What every task shares.
struct Run {
    target: String,
    cfg: BenchConfig,
    shape: LoadShape,
    dim: usize,
    t0: Instant,
    until: Instant,
    calls: AtomicU64,
}

impl Run {
    /// Takes one call from the budget; false once time or calls ran out.
    fn take(&self) -> bool {
        Instant::now() < self.until && self.calls.fetch_add(1, Ordering::Relaxed) < self.cfg.max_calls
    }

    fn running(&self) -> bool {
        Instant::now() < self.until
    }

    fn measuring(&self) -> bool {
        self.t0.elapsed() >= self.shape.warmup
    }

    /// When task `i` of `n` starts (spread over the ramp).
    fn start_of(&self, i: u64, n: u64) -> Instant {
        self.t0 + self.shape.ramp.mul_f64(i as f64 / n.max(1) as f64)
    }

    fn rng(&self, task: u64) -> StdRng {
        StdRng::seed_from_u64(self.cfg.seed ^ task.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    fn start_request(&self, seed: u64) -> pb::StartEpisodeRequest {
        pb::StartEpisodeRequest { model: self.cfg.model.clone(), seed: Some(seed), options: Some(self.cfg.options.clone()) }
    }

    /// Whether the `k`-th episode (0-based) of a task is abandoned.
    fn abandons(&self, k: u64) -> bool {
        self.shape.abandon_every > 0 && k % self.shape.abandon_every == self.shape.abandon_every - 1
    }
}

/// Paces one task's steps at the configured rate (no-op in a closed loop).
struct Pacer {
    period: Option<Duration>,
    next: Instant,
    /// The run's end: no slot waits past it.
    until: Instant,
}

impl Pacer {
    /// A pacer whose first slot falls at a random phase within one period (so tasks started
    /// together do not step in lockstep).
    fn new(run: &Run, rng: &mut StdRng) -> Self {
        let period = run.shape.rate.filter(|r| *r > 0.0).map(|r| Duration::from_secs_f64(1.0 / r));
        let phase = period.map_or(Duration::ZERO, |p| p.mul_f64(rng.random_range(0.0..1.0)));
        Self { period, next: Instant::now() + phase, until: run.until }
    }

    /// Waits for the next slot, or for the run's end if that comes first, so a paced task does
    /// not sleep a whole period past the end of the run.
    async fn tick(&mut self) {
        let Some(p) = self.period else { return };
        tokio::time::sleep_until(self.next.min(self.until).into()).await;
        self.next += p;
        let now = Instant::now();
        if self.next < now {
            self.next = now;
        }
    }
}

fn observation(rng: &mut StdRng, dim: usize) -> Vec<f32> {
    (0..dim).map(|_| rng.random_range(-1.5f32..1.5)).collect()
}

async fn pause_after(e: &ClientError) {
    let ms = match e.code() {
        Some(tonic::Code::Unavailable | tonic::Code::ResourceExhausted) => 20,
        _ => 2,
    };
    tokio::time::sleep(Duration::from_millis(ms)).await;
}

/// Whether a failed step is retried as is (shedding, or a deadline the server may have met late).
fn retried(e: &ClientError) -> bool {
    matches!(e.code(), Some(tonic::Code::ResourceExhausted | tonic::Code::DeadlineExceeded))
}

async fn unary_task(client: DiarClient, run: Arc<Run>, task: u64, tasks: u64) -> Tally {
    let mut t = Tally::default();
    let mut rng = run.rng(task);
    tokio::time::sleep_until(run.start_of(task, tasks).into()).await;
    let mut pace = Pacer::new(&run, &mut rng);
    let mut k = 0u64;
    'episodes: while run.running() {
        let id = match client.start_episode(run.start_request(run.cfg.seed.wrapping_add(task << 32 | k))).await {
            Ok(s) => s.episode_id,
            Err(e) => {
                t.error(&run, &e);
                pause_after(&e).await;
                continue;
            }
        };
        let abandon = run.abandons(k);
        k += 1;
        t.episodes_started += 1;
        let mut step = 0u64;
        let mut obs = observation(&mut rng, run.dim);
        while step < run.cfg.steps_per_episode {
            pace.tick().await;
            if !run.take() {
                break;
            }
            let at = Instant::now();
            let req = pb::ActRequest { episode_id: id.clone(), observation: obs.clone(), step: Some(step) };
            match client.act(req, None).await {
                Ok(r) => {
                    t.answered(&run, at.elapsed(), std::slice::from_ref(&r));
                    step += 1;
                    obs = observation(&mut rng, run.dim);
                }
                Err(e) => {
                    t.error(&run, &e);
                    pause_after(&e).await;
                    if !retried(&e) {
                        let _ = client.end_episode(&id).await;
                        continue 'episodes;
                    }
                }
            }
        }
        if abandon {
            t.episodes_abandoned += 1;
        } else {
            match client.end_episode(&id).await {
                Ok(_) => t.episodes_done += 1,
                Err(e) => t.error(&run, &e),
            }
        }
    }
    t
}

async fn stream_task(client: DiarClient, run: Arc<Run>, task: u64, tasks: u64) -> Tally {
    let mut t = Tally::default();
    let mut rng = run.rng(task);
    tokio::time::sleep_until(run.start_of(task, tasks).into()).await;
    let mut pace = Pacer::new(&run, &mut rng);
    let mut k = 0u64;
    'episodes: while run.running() {
        let mut s = match client.stream(run.start_request(run.cfg.seed.wrapping_add(task << 32 | k)), None).await {
            Ok(s) => s,
            Err(e) => {
                t.error(&run, &e);
                pause_after(&e).await;
                continue;
            }
        };
        let abandon = run.abandons(k);
        k += 1;
        t.episodes_started += 1;
        while s.step() < run.cfg.steps_per_episode {
            pace.tick().await;
            if !run.take() {
                break;
            }
            let obs = observation(&mut rng, run.dim);
            let at = Instant::now();
            match s.act(&obs).await {
                Ok(r) => t.answered(&run, at.elapsed(), std::slice::from_ref(&r)),
                Err(e) => {
                    // A failed stream is gone (and its episode freed); start another.
                    t.error(&run, &e);
                    pause_after(&e).await;
                    continue 'episodes;
                }
            }
        }
        if abandon {
            t.episodes_abandoned += 1;
            drop(s);
        } else {
            match s.finish().await {
                Ok(_) => t.episodes_done += 1,
                Err(e) => t.error(&run, &e),
            }
        }
    }
    t
}

async fn batch_task(client: DiarClient, run: Arc<Run>, group: u64, groups: u64, size: usize) -> Tally {
    let mut t = Tally::default();
    let mut rng = run.rng(group);
    tokio::time::sleep_until(run.start_of(group, groups).into()).await;
    let mut pace = Pacer::new(&run, &mut rng);
    let template = pb::StartEpisodeRequest { seed: None, ..run.start_request(0) };
    let mut round = 0u64;
    'rounds: while run.running() {
        let seeds: Vec<Option<u64>> = (0..size as u64)
            .map(|i| Some(run.cfg.seed.wrapping_add(group << 48 | round << 24 | i)))
            .collect();
        let abandon = run.abandons(round);
        round += 1;
        let mut b = match BatchEpisodes::start(&client, template.clone(), &seeds).await {
            Ok(b) => b,
            Err(e) => {
                t.error(&run, &e);
                pause_after(&e).await;
                continue;
            }
        };
        t.episodes_started += b.len() as u64;
        let mut obs: Vec<Vec<f32>> = (0..b.len()).map(|_| observation(&mut rng, run.dim)).collect();
        let mut step = 0;
        while step < run.cfg.steps_per_episode {
            pace.tick().await;
            if !run.take() {
                break;
            }
            let at = Instant::now();
            match b.act(&obs).await {
                Ok(rs) => {
                    t.answered(&run, at.elapsed(), &rs);
                    step += 1;
                    obs = (0..b.len()).map(|_| observation(&mut rng, run.dim)).collect();
                }
                Err(e) => {
                    t.error(&run, &e);
                    pause_after(&e).await;
                    if !retried(&e) {
                        b.end_quietly().await;
                        continue 'rounds;
                    }
                }
            }
        }
        let n = b.len() as u64;
        if abandon {
            t.episodes_abandoned += n;
        } else {
            match b.end().await {
                Ok(_) => t.episodes_done += n,
                Err(e) => t.error(&run, &e),
            }
        }
    }
    t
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
    let mut clients = vec![client.clone()];
    for _ in 1..shape.connections {
        let c: ClientConfig = client.config().clone();
        clients.push(DiarClient::connect_lazy(client.target(), c)?);
    }
    let t0 = Instant::now();
    let run = Arc::new(Run { target: client.target().to_string(), cfg, shape, dim: info.obs_dim as usize, t0, until: t0 + duration, calls: AtomicU64::new(0) });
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
                handles.push(tokio::spawn(batch_task(client_of(g as usize), run.clone(), g, groups, this)));
            }
        }
        mode => {
            for task in 0..episodes as u64 {
                let (c, r) = (client_of(task as usize), run.clone());
                handles.push(match mode {
                    BenchMode::Stream => tokio::spawn(stream_task(c, r, task, episodes as u64)),
                    _ => tokio::spawn(unary_task(c, r, task, episodes as u64)),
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
        Some(url) => scrape(url).await.map(|t| json!(probe::watched(&t))).unwrap_or(Value::Null),
        None => Value::Null,
    };
    Ok(report(&run, &info, &total, load_s, &series, settle_s, end_metrics))
}

fn report(
    run: &Run,
    info: &pb::ModelInfo,
    total: &Tally,
    load_s: f64,
    series: &Series,
    settle_s: Option<f64>,
    end_metrics: Value,
) -> Value {
    let (cfg, shape) = (&run.cfg, &run.shape);
    // The measured window ends with the run (calls still in flight then are counted; tasks that
    // take longer to wind down do not stretch it).
    let measured_s = (load_s.min(cfg.duration.as_secs_f64()) - shape.warmup.as_secs_f64()).max(1e-9);
    let errors: u64 = total.errors.values().sum();
    json!({
        "target": run.target,
        "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights},
        "mode": cfg.mode.name(),
        "episodes_at_once": cfg.episodes,
        "steps_per_episode": cfg.steps_per_episode,
        "rate_per_episode": shape.rate,
        "ramp_s": shape.ramp.as_secs_f64(),
        "warmup_s": shape.warmup.as_secs_f64(),
        "connections": shape.connections,
        "group": if cfg.mode == BenchMode::Batch { Value::from(if shape.group == 0 { cfg.episodes } else { shape.group }) } else { Value::Null },
        "duration_s": cfg.duration.as_secs_f64(),
        "max_calls": cfg.max_calls,
        "wall_s": load_s,
        "measured_s": measured_s,
        "calls": total.calls,
        "warmup_calls": total.warmup_calls,
        "steps": total.steps,
        "episodes_started": total.episodes_started,
        "episodes_completed": total.episodes_done,
        "episodes_abandoned": total.episodes_abandoned,
        "calls_per_s": total.calls as f64 / measured_s,
        "steps_per_s": total.steps as f64 / measured_s,
        "latency": summary_json(&total.lat),
        "latency_replan": summary_json(&total.lat_replan),
        "latency_plain": summary_json(&total.lat_plain),
        "errors": errors,
        "errors_by_code": total.errors,
        "replans": total.replans,
        "mean_server_batch": if total.steps > 0 { Value::from(total.batch_sum as f64 / total.steps as f64) } else { Value::Null },
        "server": probe::series_json(series),
        "settle_s": settle_s,
        "metrics_end": end_metrics,
    })
}

/// The human-readable lines for a [`bench`] report.
pub fn format(r: &Value) -> String {
    let f = |v: &Value| v.as_f64().unwrap_or(0.0);
    let rate = r["rate_per_episode"].as_f64().map_or("closed loop".to_string(), |x| format!("{x} steps/s per episode"));
    let mut s = format!(
        "bench {} ({}): {} episodes at once, {} steps each, {}, {:.1} s ({:.1} s measured)\n",
        r["target"].as_str().unwrap_or("?"),
        r["mode"].as_str().unwrap_or("?"),
        r["episodes_at_once"],
        r["steps_per_episode"],
        rate,
        f(&r["wall_s"]),
        f(&r["measured_s"]),
    );
    s += &format!(
        "calls {}  steps {}  episodes started {} completed {} abandoned {}  throughput {:.1} calls/s, {:.1} steps/s  mean server batch {}\n",
        r["calls"],
        r["steps"],
        r["episodes_started"],
        r["episodes_completed"],
        r["episodes_abandoned"],
        f(&r["calls_per_s"]),
        f(&r["steps_per_s"]),
        r["mean_server_batch"].as_f64().map(|b| format!("{b:.2}")).unwrap_or("-".into()),
    );
    for (label, key) in [("per call", "latency"), ("re-plans", "latency_replan"), ("plain", "latency_plain")] {
        if let Some(l) = r[key].as_object() {
            s += &format!(
                "latency {label}: p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms\n",
                f(&l["p50_ms"]),
                f(&l["p90_ms"]),
                f(&l["p99_ms"]),
                f(&l["max_ms"])
            );
        }
    }
    s += &format!("errors {}: {}\nreplans: {}\n", r["errors"], r["errors_by_code"], r["replans"]);
    let srv = &r["server"];
    if let Some(m) = srv["rss_kib"].as_object() {
        s += &format!(
            "server RSS: first {} KiB  max {} KiB  last {} KiB  growth after the first quarter {} KiB\n",
            m["first"], m["max"], m["last"], m["growth_after_first_quarter"]
        );
    }
    if let Some(a) = srv["episodes_active"].as_object() {
        s += &format!(
            "server episodes_active: max {}  at the end {}  (settled to 0 in {} s)\n",
            a["max"],
            r["metrics_end"]["episodes_active"],
            r["settle_s"].as_f64().map_or("-".into(), |x| format!("{x:.2}"))
        );
    }
    s
}
