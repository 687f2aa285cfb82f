//! Process configuration: clap flags, `DIAR_*` environment variables and an optional TOML file.
//!
//! Precedence, highest first: command-line flag, environment variable, `--config` file, built-in
//! default. The file uses the flags' long names with `_` or `-` (`max_batch = 32`,
//! `episode-ttl = "5m"`); an unknown key is an error. Durations are written `500ms`, `30s`, `10m`,
//! `2h`, or a bare number of seconds.

use std::fmt;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{Context, bail};
use clap::{CommandFactory, FromArgMatches, Parser, ValueEnum};
use diar::DeviceChoice;

/// A secret string (a bearer token) that never shows in `Debug` output or logs.
#[derive(Clone, PartialEq, Eq)]
pub struct Secret(String);

impl Secret {
    /// Wraps a value.
    pub fn new(value: impl Into<String>) -> Self {
        Self(value.into())
    }

    /// The value.
    pub fn expose(&self) -> &str {
        &self.0
    }
}

impl fmt::Debug for Secret {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str("Secret(***)")
    }
}

impl std::str::FromStr for Secret {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(Self(s.to_string()))
    }
}

/// Log output format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum, Default)]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Text,
    /// One JSON object per line.
    Json,
}

/// The server's configuration.
#[derive(Debug, Clone, Parser)]
#[command(name = "diar-server", version, about = "gRPC policy server for DIAR model bundles")]
pub struct Config {
    /// TOML file with any of these settings (long flag names as keys).
    #[arg(long, env = "DIAR_CONFIG", value_name = "FILE")]
    pub config: Option<PathBuf>,

    /// gRPC listen address. Loopback by default: expose it deliberately.
    #[arg(long, env = "DIAR_ADDR", default_value = "127.0.0.1:50051")]
    pub addr: SocketAddr,

    /// Prometheus `/metrics` (and `/healthz`, `/readyz`) listen address.
    #[arg(long, env = "DIAR_METRICS_ADDR", default_value = "127.0.0.1:9464")]
    pub metrics_addr: SocketAddr,

    /// Do not serve `/metrics`.
    #[arg(long, env = "DIAR_NO_METRICS")]
    pub no_metrics: bool,

    /// Model directory: one subdirectory per bundle (each holding a manifest.json). Default:
    /// `./models` when it exists, else the repository's `models/`.
    #[arg(long, env = "DIAR_MODELS", value_name = "DIR")]
    pub models: Option<PathBuf>,

    /// Model that an empty `model` field selects. Default: the first model by name (so name it
    /// when the directory holds several bundles).
    #[arg(long, env = "DIAR_DEFAULT_MODEL", value_name = "NAME")]
    pub default_model: Option<String>,

    /// Most episodes held at once; StartEpisode beyond it is RESOURCE_EXHAUSTED.
    #[arg(long, env = "DIAR_MAX_EPISODES", default_value_t = 1024)]
    pub max_episodes: usize,

    /// An episode with no call for this long is freed.
    #[arg(long, env = "DIAR_EPISODE_TTL", default_value = "10m", value_parser = parse_duration)]
    pub episode_ttl: Duration,

    /// Most episode steps decided in one batched forward pass.
    #[arg(long, env = "DIAR_MAX_BATCH", default_value_t = 64)]
    pub max_batch: usize,

    /// How long a worker waits for more steps to join a batch after the first arrives (0: only
    /// what is already queued joins).
    #[arg(long, env = "DIAR_MAX_QUEUE_DELAY", default_value = "0ms", value_parser = parse_duration)]
    pub max_queue_delay: Duration,

    /// Latent rows (the sum of `num_samples`) per forward pass of re-planning steps. Steps that
    /// only execute the current plan are decided first, in their own pass, so a smaller budget
    /// bounds how long they can wait behind re-plans; a larger one batches re-plans more.
    #[arg(long, env = "DIAR_MAX_PLAN_ROWS", default_value_t = 1024)]
    pub max_plan_rows: usize,

    /// Most steps (and plans) waiting for a worker; beyond it calls are RESOURCE_EXHAUSTED.
    #[arg(long, env = "DIAR_MAX_QUEUE", default_value_t = 1024)]
    pub max_queue: usize,

    /// Inference worker threads. Each takes queued steps and runs its own passes, so while one
    /// worker re-plans (tens of ms) another decides the steps that only execute their plan
    /// (well under a millisecond) instead of queueing them behind it. Default: the machine's
    /// cores (`std::thread::available_parallelism`).
    #[arg(long, env = "DIAR_WORKERS", default_value_t = machine_cores())]
    pub workers: usize,

    /// Most workers re-planning (or running a stateless Plan) at once. Default: `--workers` − 1
    /// (at least 1), so that one worker is always free for the steps that only execute their
    /// plan; with `--compute-threads` at the core count a single re-plan already uses every core.
    #[arg(long, env = "DIAR_REPLAN_WORKERS", value_name = "N")]
    pub replan_workers: Option<usize>,

    /// Compute device for every bundle: `cpu`, `cuda` (GPU 0) or `cuda:N`. Opened once at
    /// startup; CUDA needs a build with `--features cuda`.
    #[arg(long, env = "DIAR_DEVICE", default_value = "cpu", value_parser = parse_device)]
    pub device: DeviceChoice,

    /// Threads one forward pass splits its work over (the rayon pool all workers share, so a
    /// lone re-plan uses every core). The binary sets RAYON_NUM_THREADS to it before any thread
    /// starts. Default: RAYON_NUM_THREADS when that is set, else the machine's cores
    /// (`std::thread::available_parallelism`).
    #[arg(long, env = "DIAR_COMPUTE_THREADS", value_name = "N")]
    pub compute_threads: Option<usize>,

    /// Most requests in one ActBatch call.
    #[arg(long, env = "DIAR_MAX_ACT_BATCH", default_value_t = 256)]
    pub max_act_batch: usize,

    /// Largest gRPC message accepted, in bytes.
    #[arg(long, env = "DIAR_MAX_MESSAGE_BYTES", default_value_t = 4 << 20)]
    pub max_message_bytes: usize,

    /// Skip the warm-up forward passes before a bundle serves.
    #[arg(long, env = "DIAR_NO_WARMUP")]
    pub no_warmup: bool,

    /// Bearer token required on every PolicyService and AdminService call (health and
    /// reflection stay open).
    #[arg(long, env = "DIAR_AUTH_TOKEN", value_name = "TOKEN", hide_env_values = true)]
    pub auth_token: Option<Secret>,

    /// Bearer token required on AdminService calls (default: the auth token).
    #[arg(long, env = "DIAR_ADMIN_TOKEN", value_name = "TOKEN", hide_env_values = true)]
    pub admin_token: Option<Secret>,

    /// PEM certificate chain: serve gRPC over TLS (needs the `tls` build feature, on by default).
    #[arg(long, env = "DIAR_TLS_CERT", value_name = "FILE", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,

    /// PEM private key for `--tls-cert`.
    #[arg(long, env = "DIAR_TLS_KEY", value_name = "FILE", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,

    /// File holding the key (at least 32 bytes; a trailing newline is dropped) that seals and
    /// checks resume tokens (HMAC-SHA256), e.g. a mounted Kubernetes Secret. Every replica that
    /// may resume another's episodes needs the same key. Without it, resumable episodes are
    /// refused (FAILED_PRECONDITION).
    #[arg(long, env = "DIAR_RESUME_KEY_FILE", value_name = "FILE")]
    pub resume_key_file: Option<PathBuf>,

    /// How long a resume token stays valid after it was issued.
    #[arg(long, env = "DIAR_RESUME_TOKEN_TTL", default_value = "1h", value_parser = parse_duration)]
    pub resume_token_ttl: Duration,

    /// After a shutdown signal, report NOT_SERVING for this long before refusing connections.
    #[arg(long, env = "DIAR_SHUTDOWN_GRACE", default_value = "0s", value_parser = parse_duration)]
    pub shutdown_grace: Duration,

    /// Longest wait for in-flight calls and open streams to finish at shutdown.
    #[arg(long, env = "DIAR_DRAIN_TIMEOUT", default_value = "10s", value_parser = parse_duration)]
    pub drain_timeout: Duration,

    /// Log format.
    #[arg(long, env = "DIAR_LOG_FORMAT", value_enum, default_value_t = LogFormat::Text)]
    pub log_format: LogFormat,

    /// Log filter (tracing `EnvFilter` syntax, e.g. `info,diar_server=debug`).
    #[arg(long, env = "DIAR_LOG", default_value = "info")]
    pub log: String,
}

impl Default for Config {
    /// The built-in defaults (no flags, no environment, no file).
    fn default() -> Self {
        Self::try_parse_from_file_and_args::<[&str; 1], &str>(None, ["diar-server"], false)
            .expect("built-in defaults parse. This is a bug.")
    }
}

impl Config {
    /// Parses the process's arguments and environment, then the `--config` file if any.
    pub fn load() -> anyhow::Result<Self> {
        let args: Vec<String> = std::env::args().collect();
        let pre = Self::command().ignore_errors(true).get_matches_from(&args);
        let file = pre.get_one::<PathBuf>("config").cloned();
        match Self::try_parse_from_file_and_args(file.as_deref(), args, true) {
            Ok(c) => Ok(c),
            Err(e) => match e.downcast::<clap::Error>() {
                Ok(clap_err) => clap_err.exit(),
                Err(e) => Err(e),
            },
        }
    }

    /// Parses `args`, taking defaults from the TOML `file` when given. With `env` false the
    /// `DIAR_*` variables are ignored (for [`Config::default`] and tests).
    pub fn try_parse_from_file_and_args<I, T>(file: Option<&Path>, args: I, env: bool) -> anyhow::Result<Self>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        let mut cmd = Self::command();
        if !env {
            let ids: Vec<String> = cmd.get_arguments().map(|a| a.get_id().to_string()).collect();
            for id in ids {
                cmd = cmd.mut_arg(id, |a| a.env(None::<&str>));
            }
        }
        if let Some(path) = file {
            for (id, value) in read_file_defaults(path)? {
                let known = cmd.get_arguments().any(|a| a.get_id() == id.as_str());
                if !known || id == "config" {
                    bail!("{}: unknown setting `{id}`", path.display());
                }
                cmd = cmd.mut_arg(id, |a| a.default_value(clap::builder::OsStr::from(value)));
            }
        }
        let matches = cmd.try_get_matches_from(args)?;
        let cfg = Self::from_arg_matches(&matches)?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks values clap cannot.
    pub fn validate(&self) -> anyhow::Result<()> {
        for (name, v) in [
            ("max_episodes", self.max_episodes),
            ("max_batch", self.max_batch),
            ("max_plan_rows", self.max_plan_rows),
            ("max_queue", self.max_queue),
            ("workers", self.workers),
            ("compute_threads", self.compute_threads.unwrap_or(1)),
            ("replan_workers", self.replan_workers.unwrap_or(1)),
            ("max_act_batch", self.max_act_batch),
        ] {
            if v == 0 {
                bail!("{name} must be at least 1");
            }
        }
        if self.replan_workers.is_some_and(|r| r > self.workers) {
            bail!("replan_workers ({}) must not exceed workers ({})", self.replan_workers.unwrap_or(0), self.workers);
        }
        if self.episode_ttl.is_zero() {
            bail!("episode_ttl must be positive");
        }
        if self.resume_token_ttl.is_zero() {
            bail!("resume_token_ttl must be positive");
        }
        if self.max_message_bytes < 1024 {
            bail!("max_message_bytes must be at least 1024");
        }
        for (name, t) in [("auth_token", &self.auth_token), ("admin_token", &self.admin_token)] {
            if t.as_ref().is_some_and(|t| t.expose().trim().is_empty()) {
                bail!("{name} must not be empty");
            }
        }
        if self.tls_cert.is_some() && !cfg!(feature = "tls") {
            bail!("--tls-cert needs a diar-server built with the `tls` feature (on unless --no-default-features)");
        }
        Ok(())
    }

    /// The model directory: `--models`, else `./models` when it exists, else the repository's
    /// `models/` (next to this crate).
    pub fn models_dir(&self) -> PathBuf {
        if let Some(dir) = &self.models {
            return dir.clone();
        }
        let local = PathBuf::from("models");
        if local.is_dir() {
            return local;
        }
        Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join("models")
    }

    /// The compute threads to run with: `--compute-threads` when given, else `rayon_num_threads`
    /// (the RAYON_NUM_THREADS variable) when it holds a positive number, else the machine's cores.
    pub fn effective_compute_threads(&self, rayon_num_threads: Option<&str>) -> usize {
        self.compute_threads
            .or_else(|| rayon_num_threads.and_then(|v| v.trim().parse().ok()).filter(|&n: &usize| n > 0))
            .unwrap_or_else(machine_cores)
    }

    /// The workers that may re-plan at once: `--replan-workers`, else all but one worker (at
    /// least one).
    pub fn effective_replan_workers(&self) -> usize {
        self.replan_workers.unwrap_or(self.workers.saturating_sub(1)).max(1)
    }

    /// The token AdminService requires, if any.
    pub fn effective_admin_token(&self) -> Option<&Secret> {
        self.admin_token.as_ref().or(self.auth_token.as_ref())
    }
}

/// The cores this process may use (`std::thread::available_parallelism`: CPU affinity and cgroup
/// quotas count), 1 when that cannot be told. The default of `--workers` and `--compute-threads`.
pub fn machine_cores() -> usize {
    std::thread::available_parallelism().map_or(1, |n| n.get())
}

/// Reads a TOML file into `(arg id, value as text)` pairs.
fn read_file_defaults(path: &Path) -> anyhow::Result<Vec<(String, String)>> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let table: toml::Table = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut out = Vec::new();
    for (key, value) in table {
        let text = match value {
            toml::Value::String(s) => s,
            toml::Value::Integer(i) => i.to_string(),
            toml::Value::Float(f) => f.to_string(),
            toml::Value::Boolean(b) => b.to_string(),
            other => bail!("{}: setting `{key}` has unsupported type {}", path.display(), other.type_str()),
        };
        out.push((key.replace('-', "_"), text));
    }
    Ok(out)
}

/// Parses `cpu`, `cuda` or `cuda:N` (opening the device is left to startup).
fn parse_device(s: &str) -> Result<DeviceChoice, String> {
    s.parse().map_err(|e: diar::Error| e.to_string())
}

/// Parses `250ms`, `1.5s`, `10m`, `2h`, `0`, or a bare number of seconds.
pub fn parse_duration(s: &str) -> Result<Duration, String> {
    let s = s.trim();
    let split = s.find(|c: char| !(c.is_ascii_digit() || c == '.')).unwrap_or(s.len());
    let (num, unit) = s.split_at(split);
    let value: f64 = num.parse().map_err(|_| format!("invalid duration {s:?} (examples: 500ms, 30s, 10m)"))?;
    let scale = match unit.trim() {
        "" | "s" => 1.0,
        "ms" => 1e-3,
        "us" | "µs" => 1e-6,
        "m" | "min" => 60.0,
        "h" => 3600.0,
        other => return Err(format!("unknown duration unit {other:?} in {s:?} (ms, s, m, h)")),
    };
    let secs = value * scale;
    if !secs.is_finite() || !(0.0..=1e9).contains(&secs) {
        return Err(format!("duration {s:?} is out of range"));
    }
    Ok(Duration::from_secs_f64(secs))
}

#[cfg(test)]
mod tests;
