//! `diar-client`: command-line client of the DIAR policy server.
//!
//! ```text
//! diar-client [--server ADDR] [--token T] [--deadline S] [--retries N] <command>
//!   health [--service NAME] [--wait S]        grpc.health.v1 status (exit 1 unless SERVING)
//!   models [--name NAME]                      loaded models as JSON
//!   act --obs '[x, y, vx, vy]' [options]      one episode step, JSON out
//!   replay --dataset FILE [options]           dataset observations through episodes; action agreement
//!   bench --episodes N --duration S [--batch | --stream] [shape] [options]   bounded load generator
//! ```
//! Bench shape and probes: `--rate` (steps/s per episode), `--ramp`, `--warmup`, `--connections`,
//! `--group`, `--abandon-every`, `--server-pid` (samples VmRSS), `--metrics` (samples
//! `/metrics`), `--sample-every`, `--settle`.
//! Episode options (act, replay, bench): `--model`, `--seed`, `--mode`, `--num-samples`,
//! `--sampler`, `--sampler-steps`, `--guidance-weight`, `--eta`, `--extra-steps`,
//! `--revaluation-margin`, `--max-resamples`, `--check-after-plan`, `--min-steps-between`.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use diar_client::bench::{BenchConfig, BenchMode, LoadShape, MetricsUrl, Probes};
use diar_client::replay::ReplayConfig;
use diar_client::{ClientConfig, DiarClient, json, pb};
use serde_json::{Value, json};
use tonic_health::pb::health_check_response::ServingStatus;

#[derive(Parser, Debug)]
#[command(name = "diar-client", version, about = "Command-line client of the DIAR policy server")]
struct Cli {
    /// Server address (host:port or http://host:port).
    #[arg(long, env = "DIAR_SERVER", default_value = "127.0.0.1:50051", global = true)]
    server: String,
    /// Bearer token for servers started with --auth-token.
    #[arg(long, env = "DIAR_AUTH_TOKEN", hide_env_values = true, global = true)]
    token: Option<String>,
    /// Per-call deadline, seconds.
    #[arg(long, default_value_t = 10.0, global = true)]
    deadline: f64,
    /// Retries of UNAVAILABLE calls (bench default: 0, so overload shows as errors).
    #[arg(long, global = true)]
    retries: Option<u32>,
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand, Debug)]
enum Cmd {
    /// grpc.health.v1 status; exit status 1 unless SERVING.
    Health {
        /// Service name ("" = the whole server).
        #[arg(long, default_value = "")]
        service: String,
        /// Wait up to this many seconds for SERVING.
        #[arg(long)]
        wait: Option<f64>,
    },
    /// The loaded models (JSON).
    Models {
        /// Only this model ("" = the default).
        #[arg(long)]
        name: Option<String>,
    },
    /// Starts an episode, decides one step for --obs, ends the episode; prints JSON.
    Act {
        /// The observation, a JSON array of numbers.
        #[arg(long)]
        obs: String,
        /// Continue this existing episode instead (it is not ended).
        #[arg(long)]
        episode: Option<String>,
        /// Step index to send with --episode (a retry of the last step is a replay).
        #[arg(long, requires = "episode")]
        step: Option<u64>,
        #[command(flatten)]
        ep: EpisodeArgs,
    },
    /// Streams dataset observations through episodes and reports agreement with the dataset's
    /// actions (D4RL HDF5 needs the `hdf5` feature; JSON always works).
    Replay {
        /// D4RL-format .hdf5/.h5, or JSON {"observations": [[..]], "actions": [[..]], "timeouts": [..]}.
        #[arg(long)]
        dataset: PathBuf,
        /// Trajectory segments to replay.
        #[arg(long, default_value_t = 5)]
        episodes: usize,
        /// Most rows per segment.
        #[arg(long, default_value_t = 300)]
        max_steps: usize,
        /// First dataset row.
        #[arg(long, default_value_t = 0)]
        offset: usize,
        /// Agreement tolerance on each action dimension.
        #[arg(long, default_value_t = 0.25)]
        tol: f32,
        /// Unary Act calls instead of one StreamEpisode per segment.
        #[arg(long)]
        unary: bool,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        ep: EpisodeArgs,
    },
    /// Bounded load generator: latency percentiles, throughput, errors by status code.
    Bench {
        /// Episodes at once.
        #[arg(long)]
        episodes: usize,
        /// Seconds to run (at most 3600).
        #[arg(long)]
        duration: f64,
        /// One ActBatch call per step for all episodes.
        #[arg(long, conflicts_with = "stream")]
        batch: bool,
        /// One StreamEpisode per episode.
        #[arg(long)]
        stream: bool,
        /// Steps before an episode is replaced by a new one.
        #[arg(long, default_value_t = 300)]
        steps_per_episode: u64,
        /// Most step calls in total.
        #[arg(long, default_value_t = 10_000_000)]
        max_calls: u64,
        /// Print the report as JSON.
        #[arg(long)]
        json: bool,
        #[command(flatten)]
        shape: ShapeArgs,
        #[command(flatten)]
        ep: EpisodeArgs,
    },
}

/// Load shape and server probes of `bench`.
#[derive(Args, Debug, Clone)]
struct ShapeArgs {
    /// Steps per second per episode (per ActBatch group with --batch); unset: closed loop.
    #[arg(long)]
    rate: Option<f64>,
    /// Seconds over which the episodes start, evenly spread.
    #[arg(long, default_value_t = 0.0)]
    ramp: f64,
    /// Seconds at the start kept out of latency and throughput (errors always count).
    #[arg(long, default_value_t = 0.0)]
    warmup: f64,
    /// HTTP/2 connections the episodes are spread over.
    #[arg(long, default_value_t = 1)]
    connections: usize,
    /// Episodes per ActBatch call with --batch (0: all in one call).
    #[arg(long, default_value_t = 0)]
    group: usize,
    /// Abandon every k-th episode at its end (not ended: the server's idle TTL reaps it; a
    /// stream is dropped, and the server frees it at once). 0: none.
    #[arg(long, default_value_t = 0)]
    abandon_every: u64,
    /// Resumable episodes (unary mode): every answer carries a resume token, and an episode
    /// whose server is lost resumes on a --fallback and retries its step there.
    #[arg(long)]
    resumable: bool,
    /// A server (same bundles and --resume-key-file) resumable episodes fail over to; repeat
    /// for several, tried in order.
    #[arg(long = "fallback", value_name = "HOST:PORT", requires = "resumable")]
    fallbacks: Vec<String>,
    /// Sample this process's resident memory (/proc/PID/status VmRSS): the server's pid.
    #[arg(long)]
    server_pid: Option<u32>,
    /// Sample the server's Prometheus endpoint (host:port or http://host:port/metrics).
    #[arg(long)]
    metrics: Option<String>,
    /// Seconds between samples.
    #[arg(long, default_value_t = 1.0)]
    sample_every: f64,
    /// After the load, wait up to this many seconds for diar_episodes_active to reach 0.
    #[arg(long, default_value_t = 0.0)]
    settle: f64,
}

impl ShapeArgs {
    fn split(&self) -> anyhow::Result<(LoadShape, Probes)> {
        let secs = |name: &str, v: f64| -> anyhow::Result<Duration> {
            anyhow::ensure!(v.is_finite() && (0.0..=3600.0).contains(&v), "--{name} must be in [0, 3600] seconds");
            Ok(Duration::from_secs_f64(v))
        };
        if let Some(r) = self.rate {
            anyhow::ensure!(r.is_finite() && r > 0.0 && r <= 10_000.0, "--rate must be in (0, 10000] steps/s");
        }
        anyhow::ensure!(self.connections >= 1 && self.connections <= 1024, "--connections must be in 1..=1024");
        let metrics = match &self.metrics {
            Some(m) => Some(MetricsUrl::parse(m).map_err(|e| anyhow::anyhow!("--metrics {e}"))?),
            None => None,
        };
        let shape = LoadShape {
            rate: self.rate,
            ramp: secs("ramp", self.ramp)?,
            warmup: secs("warmup", self.warmup)?,
            connections: self.connections,
            group: self.group,
            abandon_every: self.abandon_every,
            resumable: self.resumable,
            fallbacks: self.fallbacks.clone(),
        };
        let every = secs("sample-every", self.sample_every)?.max(Duration::from_millis(50));
        let probes = Probes { server_pid: self.server_pid, metrics, every, settle: secs("settle", self.settle)? };
        Ok((shape, probes))
    }
}

/// Model, seed and episode options.
#[derive(Args, Debug, Clone)]
struct EpisodeArgs {
    /// Model name ("" = the server's default).
    #[arg(long, default_value = "")]
    model: String,
    /// Episode seed (unset: the server draws one).
    #[arg(long)]
    seed: Option<u64>,
    /// diar | no_revaluation | ldcq.
    #[arg(long)]
    mode: Option<String>,
    /// Latents sampled per plan.
    #[arg(long)]
    num_samples: Option<u32>,
    /// ddpm | ddim.
    #[arg(long)]
    sampler: Option<String>,
    /// DDIM steps.
    #[arg(long)]
    sampler_steps: Option<u32>,
    /// Classifier-free guidance weight.
    #[arg(long)]
    guidance_weight: Option<f64>,
    /// DDIM eta.
    #[arg(long)]
    eta: Option<f64>,
    /// Noise-free passes after the last sampler step.
    #[arg(long)]
    extra_steps: Option<u32>,
    /// Re-plan only when V(s_now) > V(s_future) + margin.
    #[arg(long)]
    revaluation_margin: Option<f64>,
    /// Most re-samples right after a plan.
    #[arg(long)]
    max_resamples: Option<u32>,
    /// Apply the revaluation test right after a plan too.
    #[arg(long)]
    check_after_plan: Option<bool>,
    /// No revaluation re-plan before this many steps of a plan.
    #[arg(long)]
    min_steps_between: Option<u32>,
    /// A revaluation within this many steps of the last sampled plan re-ranks its latents
    /// instead of sampling (0: never, the paper's rule).
    #[arg(long)]
    reuse_steps: Option<u32>,
    /// Q-guided refinement: gradient-ascent steps on min(Q1, Q2) per sampled latent (0: off).
    #[arg(long)]
    q_ascent_steps: Option<u32>,
    /// Length of each Q-ascent step, in latent units.
    #[arg(long)]
    q_ascent_step: Option<f64>,
    /// How a plan picks its latent: q (the paper) or future_value (V of the predicted end state).
    #[arg(long)]
    ranker: Option<String>,
    /// Which plans Q-ascent refines: always, or stuck (only when no proposal beats the present state).
    #[arg(long)]
    q_ascent_when: Option<String>,
}

impl EpisodeArgs {
    fn options(&self) -> pb::EpisodeOptions {
        pb::EpisodeOptions {
            num_samples: self.num_samples,
            sampler: self.sampler.clone(),
            sampler_steps: self.sampler_steps,
            mode: self.mode.clone(),
            guidance_weight: self.guidance_weight,
            eta: self.eta,
            extra_steps: self.extra_steps,
            revaluation_margin: self.revaluation_margin,
            max_resamples: self.max_resamples,
            check_after_plan: self.check_after_plan,
            min_steps_between: self.min_steps_between,
            reuse_steps: self.reuse_steps,
            q_ascent_steps: self.q_ascent_steps,
            q_ascent_step: self.q_ascent_step,
            ranker: self.ranker.clone(),
            q_ascent_when: self.q_ascent_when.clone(),
        }
    }

    fn start(&self) -> pb::StartEpisodeRequest {
        pb::StartEpisodeRequest { model: self.model.clone(), seed: self.seed, options: Some(self.options()), resumable: false }
    }
}

fn print_json(v: &Value) {
    println!("{}", serde_json::to_string_pretty(v).expect("JSON values serialize"));
}

fn is_loopback(target: &str) -> bool {
    let rest = target.split_once("://").map(|(_, r)| r).unwrap_or(target);
    let host = if let Some(h) = rest.strip_prefix('[') { h.split(']').next().unwrap_or("") } else { rest.split(':').next().unwrap_or("") };
    host == "localhost" || host.parse::<std::net::IpAddr>().is_ok_and(|ip| ip.is_loopback())
}

async fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    let is_bench = matches!(cli.cmd, Cmd::Bench { .. });
    let cfg = ClientConfig {
        deadline: (cli.deadline > 0.0).then(|| Duration::from_secs_f64(cli.deadline)),
        retries: cli.retries.unwrap_or(if is_bench { 0 } else { 3 }),
        token: cli.token.clone(),
        ..Default::default()
    };
    let client = DiarClient::connect_lazy(&cli.server, cfg)?;
    match cli.cmd {
        Cmd::Health { service, wait } => {
            if let Some(w) = wait {
                client.wait_for_serving(Duration::from_secs_f64(w)).await.ok();
            }
            let status = client.health(&service).await?;
            print_json(&json!({"service": service, "status": status.as_str_name()}));
            return Ok(if status == ServingStatus::Serving { ExitCode::SUCCESS } else { ExitCode::from(1) });
        }
        Cmd::Models { name } => match name {
            Some(n) => print_json(&json::model(&client.get_model(&n).await?)),
            None => {
                let r = client.list_models().await?;
                print_json(&json!({"default_model": r.default_model, "models": r.models.iter().map(json::model).collect::<Vec<_>>()}));
            }
        },
        Cmd::Act { obs, episode, step, ep } => {
            let observation: Vec<f32> =
                serde_json::from_str(&obs).context("--obs must be a JSON array of numbers, e.g. '[0.1, 0.2, 0, 0]'")?;
            match episode {
                Some(id) => {
                    let r = client.act(pb::ActRequest { episode_id: id, observation, step }, None).await?;
                    print_json(&json::act(&r));
                }
                None => {
                    let mut e = client.episode(ep.start()).await?;
                    let started = e.started.clone();
                    let r = match e.act(&observation).await {
                        Ok(r) => r,
                        Err(err) => {
                            let _ = e.end().await;
                            return Err(err.into());
                        }
                    };
                    let summary = e.end().await?;
                    print_json(&json!({
                        "model": started.model.as_ref().map(json::model),
                        "seed": started.seed,
                        "options": started.options.as_ref().map(json::options),
                        "response": json::act(&r),
                        "summary": json::summary(&summary),
                    }));
                }
            }
        }
        Cmd::Replay { dataset, episodes, max_steps, offset, tol, unary, json: as_json, ep } => {
            let ds = diar_client::dataset::load(&dataset)?;
            eprintln!("{}: {} rows, obs {} act {}", dataset.display(), ds.len(), ds.obs_dim, ds.act_dim);
            let cfg = ReplayConfig {
                model: ep.model.clone(),
                options: ep.options(),
                seed: ep.seed,
                episodes,
                max_steps,
                offset,
                tol,
                stream: !unary,
                step_timeout: None,
            };
            let report = diar_client::replay::replay(&client, &ds, &cfg).await?;
            if as_json { print_json(&report) } else { print!("{}", diar_client::replay::format(&report)) }
        }
        Cmd::Bench { episodes, duration, batch, stream, steps_per_episode, max_calls, json: as_json, shape, ep } => {
            anyhow::ensure!(episodes >= 1, "--episodes must be at least 1");
            anyhow::ensure!(duration > 0.0 && duration <= 3600.0, "--duration must be in (0, 3600] seconds");
            if !is_loopback(&cli.server) {
                eprintln!("note: benchmarking a non-loopback target ({}); make sure it is yours", cli.server);
            }
            let mode = if batch { BenchMode::Batch } else if stream { BenchMode::Stream } else { BenchMode::Unary };
            let cfg = BenchConfig {
                model: ep.model.clone(),
                options: ep.options(),
                episodes,
                duration: Duration::from_secs_f64(duration),
                steps_per_episode,
                max_calls,
                mode,
                seed: ep.seed.unwrap_or(0),
            };
            let (shape, probes) = shape.split()?;
            anyhow::ensure!(shape.warmup < cfg.duration, "--warmup must be shorter than --duration");
            let report = diar_client::bench::bench_with(&client, cfg, shape, probes).await?;
            if as_json { print_json(&report) } else { print!("{}", diar_client::bench::format(&report)) }
        }
    }
    Ok(ExitCode::SUCCESS)
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let rt = match tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build() {
        Ok(rt) => rt,
        Err(e) => {
            eprintln!("diar-client: starting the runtime: {e}");
            return ExitCode::from(2);
        }
    };
    match rt.block_on(run(cli)) {
        Ok(code) => code,
        Err(e) => {
            match e.downcast_ref::<diar_client::ClientError>() {
                Some(ce) => eprintln!("diar-client: {ce} [{}]", ce.code_name()),
                None => eprintln!("diar-client: {e:#}"),
            }
            ExitCode::from(2)
        }
    }
}
