//! `diar-client bench`: a bounded load generator.
//!
//! `episodes` episodes run at once, each `steps_per_episode` steps long and then replaced by a
//! fresh one, until `duration` has passed or `max_calls` step calls were made (whichever comes
//! first). Observations are uniform in [-1.5, 1.5]^obs_dim from a seeded generator.
//!
//! * unary (default): one task per episode, one `Act` call per step;
//! * `stream`: one task per episode, one StreamEpisode call per episode;
//! * `batch`: one task, one `ActBatch` call per step for all episodes.
//!
//! Reported: step-call latency percentiles (client-observed), throughput (calls/s and
//! steps/s), errors by status code, replans by reason and the mean server batch size (how many
//! steps the server coalesced per forward pass).

use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use serde_json::{Value, json};

use crate::stats::{Latencies, summary_json};
use crate::{BatchEpisodes, ClientError, DiarClient, pb, reason_name};

/// Longest run accepted.
pub const MAX_DURATION: Duration = Duration::from_secs(3600);

/// How steps are sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BenchMode {
    /// One Act call per step.
    Unary,
    /// One StreamEpisode per episode.
    Stream,
    /// One ActBatch call per step for all episodes.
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

#[derive(Default)]
struct Tally {
    lat: Latencies,
    calls: u64,
    steps: u64,
    errors: BTreeMap<String, u64>,
    replans: BTreeMap<&'static str, u64>,
    batch_sum: u64,
    episodes_done: u64,
}

impl Tally {
    fn error(&mut self, e: &ClientError) {
        *self.errors.entry(e.code_name().to_string()).or_default() += 1;
    }

    fn response(&mut self, r: &pb::ActResponse) {
        self.steps += 1;
        self.batch_sum += r.batch_size as u64;
        if r.replanned {
            *self.replans.entry(reason_name(r.replan_reason)).or_default() += 1;
        }
    }

    fn merge(&mut self, o: Tally) {
        self.lat.merge(o.lat);
        self.calls += o.calls;
        self.steps += o.steps;
        for (k, v) in o.errors {
            *self.errors.entry(k).or_default() += v;
        }
        for (k, v) in o.replans {
            *self.replans.entry(k).or_default() += v;
        }
        self.batch_sum += o.batch_sum;
        self.episodes_done += o.episodes_done;
    }
}

struct Budget {
    until: Instant,
    calls: AtomicU64,
    max_calls: u64,
}

impl Budget {
    /// Takes one call from the budget; false once time or calls ran out.
    fn take(&self) -> bool {
        Instant::now() < self.until && self.calls.fetch_add(1, Ordering::Relaxed) < self.max_calls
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

fn start_request(cfg: &BenchConfig, seed: u64) -> pb::StartEpisodeRequest {
    pb::StartEpisodeRequest { model: cfg.model.clone(), seed: Some(seed), options: Some(cfg.options.clone()) }
}

async fn unary_task(client: DiarClient, cfg: Arc<BenchConfig>, budget: Arc<Budget>, task: u64, dim: usize) -> Tally {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ (task.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    let mut k = 0u64;
    'episodes: while Instant::now() < budget.until {
        let mut ep = match client.episode(start_request(&cfg, cfg.seed.wrapping_add(task << 32 | k))).await {
            Ok(e) => e,
            Err(e) => {
                t.error(&e);
                pause_after(&e).await;
                continue;
            }
        };
        k += 1;
        while ep.step() < cfg.steps_per_episode {
            if !budget.take() {
                let _ = ep.end().await;
                break 'episodes;
            }
            let obs = observation(&mut rng, dim);
            let s = Instant::now();
            t.calls += 1;
            match ep.act(&obs).await {
                Ok(r) => {
                    t.lat.push(s.elapsed());
                    t.response(&r);
                }
                Err(e) => {
                    t.error(&e);
                    pause_after(&e).await;
                    continue 'episodes; // the episode is dropped (and ended in the background)
                }
            }
        }
        match ep.end().await {
            Ok(_) => t.episodes_done += 1,
            Err(e) => t.error(&e),
        }
    }
    t
}

async fn stream_task(client: DiarClient, cfg: Arc<BenchConfig>, budget: Arc<Budget>, task: u64, dim: usize) -> Tally {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(cfg.seed ^ (task.wrapping_mul(0x9E37_79B9_7F4A_7C15)));
    let mut k = 0u64;
    'episodes: while Instant::now() < budget.until {
        let mut s = match client.stream(start_request(&cfg, cfg.seed.wrapping_add(task << 32 | k)), None).await {
            Ok(s) => s,
            Err(e) => {
                t.error(&e);
                pause_after(&e).await;
                continue;
            }
        };
        k += 1;
        while s.step() < cfg.steps_per_episode {
            if !budget.take() {
                let _ = s.finish().await;
                break 'episodes;
            }
            let obs = observation(&mut rng, dim);
            let at = Instant::now();
            t.calls += 1;
            match s.act(&obs).await {
                Ok(r) => {
                    t.lat.push(at.elapsed());
                    t.response(&r);
                }
                Err(e) => {
                    t.error(&e);
                    pause_after(&e).await;
                    continue 'episodes;
                }
            }
        }
        match s.finish().await {
            Ok(_) => t.episodes_done += 1,
            Err(e) => t.error(&e),
        }
    }
    t
}

async fn batch_task(client: DiarClient, cfg: Arc<BenchConfig>, budget: Arc<Budget>, dim: usize) -> Tally {
    let mut t = Tally::default();
    let mut rng = StdRng::seed_from_u64(cfg.seed);
    let template = pb::StartEpisodeRequest { model: cfg.model.clone(), seed: None, options: Some(cfg.options.clone()) };
    let mut round = 0u64;
    'rounds: while Instant::now() < budget.until {
        let seeds: Vec<Option<u64>> =
            (0..cfg.episodes as u64).map(|i| Some(cfg.seed.wrapping_add(round << 32 | i))).collect();
        round += 1;
        let mut b = match BatchEpisodes::start(&client, template.clone(), &seeds).await {
            Ok(b) => b,
            Err(e) => {
                t.error(&e);
                pause_after(&e).await;
                continue;
            }
        };
        for _ in 0..cfg.steps_per_episode {
            if !budget.take() {
                b.end_quietly().await;
                break 'rounds;
            }
            let obs: Vec<Vec<f32>> = (0..b.len()).map(|_| observation(&mut rng, dim)).collect();
            let at = Instant::now();
            t.calls += 1;
            match b.act(&obs).await {
                Ok(rs) => {
                    t.lat.push(at.elapsed());
                    rs.iter().for_each(|r| t.response(r));
                }
                Err(e) => {
                    t.error(&e);
                    b.end_quietly().await;
                    pause_after(&e).await;
                    continue 'rounds;
                }
            }
        }
        let n = b.len() as u64;
        match b.end().await {
            Ok(_) => t.episodes_done += n,
            Err(e) => t.error(&e),
        }
    }
    t
}

/// Runs the benchmark; returns the report as JSON.
pub async fn bench(client: &DiarClient, cfg: BenchConfig) -> Result<Value, ClientError> {
    let info = client.get_model(&cfg.model).await?;
    let dim = info.obs_dim as usize;
    let episodes = cfg.episodes.max(1);
    let duration = cfg.duration.min(MAX_DURATION);
    let cfg = Arc::new(BenchConfig { episodes, duration, steps_per_episode: cfg.steps_per_episode.max(1), ..cfg });
    let t0 = Instant::now();
    let budget = Arc::new(Budget { until: t0 + duration, calls: AtomicU64::new(0), max_calls: cfg.max_calls });
    let mut handles = Vec::new();
    match cfg.mode {
        BenchMode::Batch => handles.push(tokio::spawn(batch_task(client.clone(), cfg.clone(), budget.clone(), dim))),
        mode => {
            for task in 0..episodes as u64 {
                let (c, g, b) = (client.clone(), cfg.clone(), budget.clone());
                handles.push(match mode {
                    BenchMode::Stream => tokio::spawn(stream_task(c, g, b, task, dim)),
                    _ => tokio::spawn(unary_task(c, g, b, task, dim)),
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
    let wall = t0.elapsed().as_secs_f64();
    let errors: u64 = total.errors.values().sum();
    Ok(json!({
        "target": client.target(),
        "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights},
        "mode": cfg.mode.name(),
        "episodes_at_once": episodes,
        "steps_per_episode": cfg.steps_per_episode,
        "duration_s": duration.as_secs_f64(),
        "max_calls": cfg.max_calls,
        "wall_s": wall,
        "calls": total.calls,
        "steps": total.steps,
        "episodes_completed": total.episodes_done,
        "calls_per_s": total.calls as f64 / wall,
        "steps_per_s": total.steps as f64 / wall,
        "latency": summary_json(&total.lat),
        "errors": errors,
        "errors_by_code": total.errors,
        "replans": total.replans,
        "mean_server_batch": if total.steps > 0 { Value::from(total.batch_sum as f64 / total.steps as f64) } else { Value::Null },
    }))
}

/// The human-readable lines for a [`bench`] report.
pub fn format(r: &Value) -> String {
    let mut s = format!(
        "bench {} ({}): {} episodes at once, {} steps each, {:.1} s\n",
        r["target"].as_str().unwrap_or("?"),
        r["mode"].as_str().unwrap_or("?"),
        r["episodes_at_once"],
        r["steps_per_episode"],
        r["wall_s"].as_f64().unwrap_or(0.0)
    );
    s += &format!(
        "calls {}  steps {}  episodes completed {}  throughput {:.1} calls/s, {:.1} steps/s  mean server batch {}\n",
        r["calls"],
        r["steps"],
        r["episodes_completed"],
        r["calls_per_s"].as_f64().unwrap_or(0.0),
        r["steps_per_s"].as_f64().unwrap_or(0.0),
        r["mean_server_batch"].as_f64().map(|b| format!("{b:.2}")).unwrap_or("-".into()),
    );
    if let Some(l) = r["latency"].as_object() {
        s += &format!(
            "latency per call: p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms\n",
            l["p50_ms"].as_f64().unwrap_or(0.0),
            l["p90_ms"].as_f64().unwrap_or(0.0),
            l["p99_ms"].as_f64().unwrap_or(0.0),
            l["max_ms"].as_f64().unwrap_or(0.0)
        );
    }
    s += &format!("errors {}: {}\nreplans: {}\n", r["errors"], r["errors_by_code"], r["replans"]);
    s
}
