//! Client-observed latency and throughput of the gRPC server, in-process over loopback.
//!
//! ```text
//! cargo run --release -p diar-server --example bench -- [--models DIR] [--mode diar|no_revaluation|ldcq]
//!     [--steps N] [--max-plan-rows R]
//! ```
//!
//! Starts `diar_server` on 127.0.0.1:0 over `--models` (default: the repository's `models/`),
//! then measures, each for a bounded number of steps:
//! 1. Act latency of one episode, split into plain steps and re-plans (p50 / p99);
//! 2. throughput and latency with 8 and 64 concurrent episodes (one Act call per step; each
//!    episode's first step, its START plan, is taken before the clock starts);
//! 3. 64 episodes stepped by one ActBatch call per step, against (2);
//! 4. (2) with 64 episodes and coalescing off (`--max-batch 1`) against on.
//!
//! Client and server share the machine (and the tokio runtime), as a co-located simulator would.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::Context;
use diar_server::Config;
use diar_server::pb;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tokio::net::TcpListener;
use tonic::transport::Channel;

struct Args {
    models: PathBuf,
    mode: String,
    steps: usize,
    max_plan_rows: usize,
}

fn parse_args() -> anyhow::Result<Args> {
    let d = Config::default();
    let mut a = Args { models: d.models_dir(), mode: "diar".into(), steps: 150, max_plan_rows: d.max_plan_rows };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().with_context(|| format!("{flag} needs a value"));
        match flag.as_str() {
            "--models" => a.models = PathBuf::from(value()?),
            "--mode" => a.mode = value()?,
            "--steps" => a.steps = value()?.parse()?,
            "--max-plan-rows" => a.max_plan_rows = value()?.parse()?,
            other => anyhow::bail!("unknown flag {other}"),
        }
    }
    Ok(a)
}

fn main() -> anyhow::Result<()> {
    let args = parse_args()?;
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?.block_on(run(args))
}

struct Server {
    addr: std::net::SocketAddr,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    task: tokio::task::JoinHandle<anyhow::Result<()>>,
}

async fn start(models: &std::path::Path, max_batch: usize, max_plan_rows: usize) -> anyhow::Result<Server> {
    let cfg = Config {
        models: Some(models.to_path_buf()),
        max_batch,
        max_plan_rows,
        max_episodes: 4096,
        ..Config::default()
    };
    let listener = TcpListener::bind("127.0.0.1:0").await?;
    let addr = listener.local_addr()?;
    let (stop, rx) = tokio::sync::oneshot::channel::<()>();
    let task = tokio::spawn(diar_server::serve_with_listeners(cfg, listener, None, async move {
        let _ = rx.await;
    }));
    let until = Instant::now() + Duration::from_secs(60);
    loop {
        if let Ok(ch) = Channel::from_shared(format!("http://{addr}"))?.connect().await {
            let mut c = PolicyServiceClient::new(ch);
            if c.list_models(pb::ListModelsRequest {}).await.is_ok_and(|r| !r.into_inner().models.is_empty()) {
                break;
            }
        }
        anyhow::ensure!(Instant::now() < until, "server did not come up");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    Ok(Server { addr, stop: Some(stop), task })
}

impl Server {
    async fn client(&self) -> anyhow::Result<PolicyServiceClient<Channel>> {
        Ok(PolicyServiceClient::new(Channel::from_shared(format!("http://{}", self.addr))?.connect().await?))
    }

    async fn stop(mut self) -> anyhow::Result<()> {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        self.task.await?
    }
}

fn obs(i: usize, t: usize) -> Vec<f32> {
    let x = (i as f32 * 0.37 + t as f32 * 0.05).sin();
    vec![x, -x * 0.5, 0.1 * x, 0.0]
}

async fn episode(c: &mut PolicyServiceClient<Channel>, seed: u64, mode: &str) -> anyhow::Result<String> {
    let options = pb::EpisodeOptions { mode: Some(mode.into()), ..Default::default() };
    Ok(c.start_episode(pb::StartEpisodeRequest { model: String::new(), seed: Some(seed), options: Some(options), ..Default::default() })
        .await?
        .into_inner()
        .episode_id)
}

#[derive(Default)]
struct Samples {
    plain: Vec<f64>,
    replan: Vec<f64>,
}

impl Samples {
    fn all(&self) -> Vec<f64> {
        self.plain.iter().chain(&self.replan).copied().collect()
    }
}

fn pct(v: &[f64], p: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.total_cmp(b));
    s[((p * (s.len() - 1) as f64).round() as usize).min(s.len() - 1)]
}

fn row(label: &str, v: &[f64], steps: usize, wall: Duration, note: &str) {
    println!(
        "| {label:<38} | {:>6} | {:>8.2} | {:>8.2} | {:>9.0} | {note} |",
        v.len(),
        pct(v, 0.5) * 1e3,
        pct(v, 0.99) * 1e3,
        steps as f64 / wall.as_secs_f64()
    );
}

/// `k` episodes, each stepped `steps` times by its own task with Act. With `skip_start` every
/// episode's first step (its START plan) is taken before the clock starts.
async fn concurrent(
    server: &Server,
    k: usize,
    steps: usize,
    mode: &str,
    skip_start: bool,
) -> anyhow::Result<(Samples, Duration, f64)> {
    let mut c = server.client().await?;
    let mut ids = Vec::new();
    for i in 0..k {
        let id = episode(&mut c, i as u64, mode).await?;
        if skip_start {
            c.act(pb::ActRequest { episode_id: id.clone(), observation: obs(i, 0), step: None }).await?;
        }
        ids.push(id);
    }
    let t0 = Instant::now();
    let tasks: Vec<_> = ids
        .into_iter()
        .enumerate()
        .map(|(i, id)| {
            let mut c = c.clone();
            tokio::spawn(async move {
                let mut s = Samples::default();
                let mut batch = 0u64;
                for t in 0..steps {
                    let start = Instant::now();
                    let r =
                        c.act(pb::ActRequest { episode_id: id.clone(), observation: obs(i, t), step: None }).await?;
                    let r = r.into_inner();
                    batch += u64::from(r.batch_size);
                    let dt = start.elapsed().as_secs_f64();
                    if r.replanned { s.replan.push(dt) } else { s.plain.push(dt) }
                }
                c.end_episode(pb::EndEpisodeRequest { episode_id: id }).await?;
                anyhow::Ok((s, batch))
            })
        })
        .collect();
    let mut all = Samples::default();
    let mut batch_sum = 0;
    for t in tasks {
        let (s, b) = t.await??;
        all.plain.extend(s.plain);
        all.replan.extend(s.replan);
        batch_sum += b;
    }
    let wall = t0.elapsed();
    Ok((all, wall, batch_sum as f64 / (k * steps) as f64))
}

/// `k` episodes stepped together by one ActBatch call per step.
async fn batched(server: &Server, k: usize, steps: usize, mode: &str) -> anyhow::Result<(Vec<f64>, Duration)> {
    let mut c = server.client().await?;
    let mut ids = Vec::new();
    for i in 0..k {
        let id = episode(&mut c, 1000 + i as u64, mode).await?;
        c.act(pb::ActRequest { episode_id: id.clone(), observation: obs(i, 0), step: None }).await?;
        ids.push(id);
    }
    let t0 = Instant::now();
    let mut lat = Vec::new();
    for t in 0..steps {
        let requests = ids
            .iter()
            .enumerate()
            .map(|(i, id)| pb::ActRequest { episode_id: id.clone(), observation: obs(i, t), step: None })
            .collect();
        let start = Instant::now();
        c.act_batch(pb::ActBatchRequest { requests }).await?;
        lat.push(start.elapsed().as_secs_f64());
    }
    let wall = t0.elapsed();
    for id in ids {
        c.end_episode(pb::EndEpisodeRequest { episode_id: id }).await?;
    }
    Ok((lat, wall))
}

async fn run(args: Args) -> anyhow::Result<()> {
    let m = diar::Bundle::read_manifest(&first_bundle(&args.models)?)?;
    println!(
        "bundle {} {} (H {}, n {}, sampler {:?}), mode {}, RAYON_NUM_THREADS={}",
        m.name,
        m.version,
        m.horizon,
        m.planner.num_samples,
        m.planner.sampler,
        args.mode,
        std::env::var("RAYON_NUM_THREADS").unwrap_or_default()
    );
    println!("| {:<38} | {:>6} | {:>8} | {:>8} | {:>9} | note |", "case", "calls", "p50 ms", "p99 ms", "steps/s");
    println!("|{:-<40}|{:->8}|{:->10}|{:->10}|{:->11}|------|", "", "", "", "", "");

    let steps = args.steps;
    let per = |k: usize| (steps * 2 / k).max(30);
    let on = start(&args.models, 64, args.max_plan_rows).await?;
    concurrent(&on, 1, 10, &args.mode, false).await?; // warm the connection

    let (s, wall, _) = concurrent(&on, 1, steps * 2, &args.mode, false).await?;
    row("Act, 1 episode: plain steps", &s.plain, s.plain.len(), wall, "");
    row("Act, 1 episode: re-plans", &s.replan, s.replan.len(), wall, "");
    row("Act, 1 episode: all", &s.all(), steps * 2, wall, "");
    for k in [8usize, 64] {
        let (s, wall, mean_batch) = concurrent(&on, k, per(k), &args.mode, true).await?;
        let note = format!("mean batch {mean_batch:.1}; re-plans {}", s.replan.len());
        row(&format!("Act, {k} concurrent episodes"), &s.all(), k * per(k), wall, &note);
        row(&format!("  of which plain steps ({k})"), &s.plain, s.plain.len(), wall, "");
    }
    let (lat, wall) = batched(&on, 64, per(64), &args.mode).await?;
    row("ActBatch, 64 episodes per call", &lat, 64 * per(64), wall, "latency per call");
    on.stop().await?;

    let off = start(&args.models, 1, args.max_plan_rows).await?;
    concurrent(&off, 1, 10, &args.mode, false).await?;
    for k in [8usize, 64] {
        let (s, wall, mean_batch) = concurrent(&off, k, per(k), &args.mode, true).await?;
        let note = format!("mean batch {mean_batch:.1}; re-plans {}", s.replan.len());
        row(&format!("Act, {k} concurrent, batching off"), &s.all(), k * per(k), wall, &note);
    }
    off.stop().await?;
    Ok(())
}

fn first_bundle(dir: &std::path::Path) -> anyhow::Result<PathBuf> {
    let mut subdirs: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("reading {}", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.join("manifest.json").is_file())
        .collect();
    subdirs.sort();
    subdirs.into_iter().next().with_context(|| format!("no bundle in {}", dir.display()))
}
