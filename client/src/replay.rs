//! `diar-client replay`: streams dataset observations through server episodes and measures how
//! well the served actions agree with the dataset's.
//!
//! Each trajectory segment of the dataset (rows up to a timeout or terminal, capped at
//! `max_steps`) becomes one episode; every row's observation is sent in order, whatever action
//! the policy chose (the dataset, not the policy, decides the next state). Agreement is
//! reported as mean absolute error per dimension, RMSE, cosine similarity, per-dimension sign
//! agreement and the fraction of steps whose largest per-dimension difference is at most `tol`.
//! (D4RL maze2d actions carry N(0, 0.5²) exploration noise, so perfect agreement is not expected
//! even from a good policy.)

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use anyhow::{Context, ensure};
use serde_json::{Value, json};

use crate::dataset::Dataset;
use crate::stats::{Latencies, summary_json};
use crate::{DiarClient, pb, reason_name};

/// What to replay.
#[derive(Debug, Clone)]
pub struct ReplayConfig {
    /// Model name (`""`: default).
    pub model: String,
    /// Episode options.
    pub options: pb::EpisodeOptions,
    /// Seed of the first episode (episode k gets seed + k); `None`: the server draws.
    pub seed: Option<u64>,
    /// Segments to replay.
    pub episodes: usize,
    /// Most rows per segment.
    pub max_steps: usize,
    /// First dataset row.
    pub offset: usize,
    /// Agreement tolerance (largest per-dimension absolute difference).
    pub tol: f32,
    /// StreamEpisode (true) or unary Act calls.
    pub stream: bool,
    /// Per-step deadline.
    pub step_timeout: Option<Duration>,
}

#[derive(Default)]
struct Agreement {
    steps: u64,
    abs: Vec<f64>,
    sq: f64,
    cos_sum: f64,
    cos_n: u64,
    within: u64,
    sign: Vec<u64>,
}

impl Agreement {
    fn new(act_dim: usize) -> Self {
        Self { abs: vec![0.0; act_dim], sign: vec![0; act_dim], ..Default::default() }
    }

    fn add(&mut self, pred: &[f32], data: &[f32], tol: f32) {
        self.steps += 1;
        let (mut dot, mut np, mut nd, mut worst) = (0f64, 0f64, 0f64, 0f32);
        for k in 0..data.len() {
            let (p, d) = (pred[k], data[k]);
            let diff = (p - d).abs();
            worst = worst.max(diff);
            self.abs[k] += diff as f64;
            self.sq += (diff as f64).powi(2);
            if (p >= 0.0) == (d >= 0.0) {
                self.sign[k] += 1;
            }
            dot += p as f64 * d as f64;
            np += (p as f64).powi(2);
            nd += (d as f64).powi(2);
        }
        if worst <= tol {
            self.within += 1;
        }
        if np > 0.0 && nd > 0.0 {
            self.cos_sum += dot / (np.sqrt() * nd.sqrt());
            self.cos_n += 1;
        }
    }

    fn merge(&mut self, o: &Agreement) {
        self.steps += o.steps;
        for k in 0..self.abs.len() {
            self.abs[k] += o.abs[k];
            self.sign[k] += o.sign[k];
        }
        self.sq += o.sq;
        self.cos_sum += o.cos_sum;
        self.cos_n += o.cos_n;
        self.within += o.within;
    }

    fn to_json(&self) -> Value {
        let n = self.steps.max(1) as f64;
        let dims = self.abs.len().max(1) as f64;
        json!({
            "steps": self.steps,
            "mae_per_dim": self.abs.iter().map(|a| a / n).collect::<Vec<_>>(),
            "mae": self.abs.iter().sum::<f64>() / n / dims,
            "rmse": (self.sq / n / dims).sqrt(),
            "cosine_mean": if self.cos_n > 0 { Value::from(self.cos_sum / self.cos_n as f64) } else { Value::Null },
            "sign_agreement_per_dim": self.sign.iter().map(|&s| s as f64 / n).collect::<Vec<_>>(),
            "within_tol": self.within as f64 / n,
        })
    }
}

enum Driver {
    Unary(crate::Episode),
    Stream(crate::StreamSession),
}

/// Replays `ds` through the server; returns the report as JSON.
pub async fn replay(client: &DiarClient, ds: &Dataset, cfg: &ReplayConfig) -> anyhow::Result<Value> {
    let info = client.get_model(&cfg.model).await?;
    ensure!(
        info.obs_dim as usize == ds.obs_dim && info.act_dim as usize == ds.act_dim,
        "model {} takes obs_dim {} / act_dim {}, the dataset has {} / {}",
        info.name,
        info.obs_dim,
        info.act_dim,
        ds.obs_dim,
        ds.act_dim
    );
    let segs = ds.segments(cfg.offset, cfg.episodes, cfg.max_steps.max(1));
    ensure!(!segs.is_empty(), "no rows at offset {} (the dataset has {})", cfg.offset, ds.len());
    let mut total = Agreement::new(ds.act_dim);
    let mut lat = Latencies::new();
    let mut replans: BTreeMap<&'static str, u64> = BTreeMap::new();
    let mut per_episode = Vec::new();
    let t0 = Instant::now();
    for (k, &(first, len)) in segs.iter().enumerate() {
        let start = pb::StartEpisodeRequest {
            resumable: false,
            model: cfg.model.clone(),
            seed: cfg.seed.map(|s| s + k as u64),
            options: Some(cfg.options.clone()),
        };
        let mut driver = if cfg.stream {
            Driver::Stream(client.stream(start, cfg.step_timeout).await?)
        } else {
            Driver::Unary(client.episode(start).await?)
        };
        let mut agree = Agreement::new(ds.act_dim);
        let mut episode_id = String::new();
        for row in first..first + len {
            let t = Instant::now();
            let r = match &mut driver {
                Driver::Unary(e) => e.act(ds.observation(row)).await,
                Driver::Stream(s) => s.act(ds.observation(row)).await,
            }
            .with_context(|| format!("dataset row {row}"))?;
            lat.push(t.elapsed());
            if r.replanned {
                *replans.entry(reason_name(r.replan_reason)).or_default() += 1;
            }
            episode_id.clone_from(&r.episode_id);
            agree.add(&r.action, ds.action(row), cfg.tol);
        }
        let summary = match driver {
            Driver::Unary(e) => Some(e.end().await?),
            Driver::Stream(s) => s.finish().await?,
        };
        total.merge(&agree);
        per_episode.push(json!({
            "first_row": first, "rows": len, "episode_id": episode_id, "agreement": agree.to_json(),
            "server_replans": summary.map(|s| s.replans),
        }));
    }
    let wall = t0.elapsed().as_secs_f64();
    Ok(json!({
        "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights},
        "dataset_rows": ds.len(),
        "transport": if cfg.stream { "stream" } else { "unary" },
        "tol": cfg.tol,
        "episodes": per_episode.len(),
        "agreement": total.to_json(),
        "replans": replans,
        "latency": summary_json(&lat),
        "wall_s": wall,
        "per_episode": per_episode,
    }))
}

/// The human-readable lines for a [`replay`] report.
pub fn format(report: &Value) -> String {
    let a = &report["agreement"];
    let m = &report["model"];
    let mut s = format!(
        "replayed {} rows in {} episodes through {} v{}{} ({})\n",
        a["steps"],
        report["episodes"],
        m["name"].as_str().unwrap_or("?"),
        m["version"].as_str().unwrap_or("?"),
        if m["random_weights"].as_bool() == Some(true) { " [RANDOM WEIGHTS]" } else { "" },
        report["transport"].as_str().unwrap_or("?"),
    );
    s += &format!(
        "agreement with the dataset actions: MAE {:.4} (per dim {}), RMSE {:.4}, cosine {}, sign agreement {}, \
         within ±{} on every dim: {:.1}%\n",
        a["mae"].as_f64().unwrap_or(f64::NAN),
        fmt_vec(&a["mae_per_dim"]),
        a["rmse"].as_f64().unwrap_or(f64::NAN),
        a["cosine_mean"].as_f64().map(|c| format!("{c:.3}")).unwrap_or("-".into()),
        fmt_vec(&a["sign_agreement_per_dim"]),
        report["tol"],
        100.0 * a["within_tol"].as_f64().unwrap_or(0.0),
    );
    s += &format!("replans: {}\n", report["replans"]);
    if let Some(l) = report["latency"].as_object() {
        s += &format!(
            "latency per step (client): p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms\n",
            l["p50_ms"].as_f64().unwrap_or(0.0),
            l["p90_ms"].as_f64().unwrap_or(0.0),
            l["p99_ms"].as_f64().unwrap_or(0.0),
            l["max_ms"].as_f64().unwrap_or(0.0)
        );
    }
    s
}

fn fmt_vec(v: &Value) -> String {
    let items: Vec<String> =
        v.as_array().map(|a| a.iter().map(|x| format!("{:.3}", x.as_f64().unwrap_or(f64::NAN))).collect()).unwrap_or_default();
    format!("[{}]", items.join(", "))
}
