//! # diar-server — gRPC policy server for DIAR bundles
//!
//! Serves `diar.v1.PolicyService` (episodes, batched steps, streams, stateless plans),
//! `diar.v1.AdminService` (model reload), `grpc.health.v1` and server reflection, plus Prometheus
//! `/metrics` on its own port.
//!
//! Layout (each module's docs say what it owns):
//! - [`config`]: flags, `DIAR_*` variables, the TOML file;
//! - [`pb`]: the generated wire types; [`convert`]: wire ↔ core (request validation in
//!   `convert::request`, responses); [`status`]: the server's errors and their one mapping to
//!   gRPC codes;
//! - [`registry`]: the loaded bundles (on the `--device`), reload;
//! - [`episodes`]: the episode table, idle TTL, and the step protocol (admission, replays);
//!   [`resume`]: resume tokens (the key, sealing and opening);
//!   [`latency`]: per-episode latency statistics;
//! - [`inference`]: worker threads over a bounded queue (`inference::queue`), batch formation
//!   (`inference::scheduler`) and the batched forward passes (`inference::backend`);
//! - [`service`]: the gRPC handlers (readiness, deadlines, call metrics);
//! - [`limits`]: oversized messages; [`health`]; [`metrics`]; [`shutdown`]: signals.
//!
//! [`serve`] takes one [`Config`], a bound listener and a shutdown future, so tests start the
//! server in-process on `127.0.0.1:0`.

#![warn(missing_docs)]

pub mod config;
pub mod convert;
pub mod episodes;
pub mod health;
pub mod inference;
pub mod latency;
pub mod limits;
pub mod metrics;
pub mod pb;
pub mod registry;
pub mod resume;
pub mod service;
pub mod shutdown;
pub mod status;

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use anyhow::{Context, anyhow};
use tokio::net::TcpListener;
use tokio::sync::{oneshot, watch};
use tonic::service::interceptor::InterceptedService;
use tonic::transport::server::TcpIncoming;

pub use config::Config;

use crate::episodes::EpisodeStore;
use crate::health::Health;
use crate::metrics::Metrics;
use crate::registry::{Outcome, Registry};
use crate::pb::admin_service_server::AdminServiceServer;
use crate::pb::policy_service_server::PolicyServiceServer;
use crate::service::{AdminSvc, Gate, PolicySvc, Shared};
use crate::inference::{WorkerConfig, WorkerPool};

/// Serves until `shutdown` resolves, then drains: health turns NOT_SERVING, new episodes are
/// refused, in-flight calls finish (up to `drain_timeout`), open streams end with UNAVAILABLE.
/// `/metrics` is bound from `cfg.metrics_addr` unless `cfg.no_metrics`.
pub async fn serve(cfg: Config, listener: TcpListener, shutdown: impl Future<Output = ()>) -> anyhow::Result<()> {
    let metrics_listener = if cfg.no_metrics {
        None
    } else {
        Some(
            TcpListener::bind(cfg.metrics_addr)
                .await
                .with_context(|| format!("binding the metrics address {}", cfg.metrics_addr))?,
        )
    };
    serve_with_listeners(cfg, listener, metrics_listener, shutdown).await
}

/// [`serve`] with a pre-bound metrics listener (or none).
pub async fn serve_with_listeners(
    cfg: Config,
    listener: TcpListener,
    metrics_listener: Option<TcpListener>,
    shutdown: impl Future<Output = ()>,
) -> anyhow::Result<()> {
    cfg.validate()?;
    // Opened once: every bundle, now and on reload, loads onto it.
    let device = cfg.device.open().with_context(|| format!("opening the compute device (--device {})", cfg.device))?;
    let metrics = Metrics::new()?;
    let (health, health_svc) = Health::new().await;
    let models_dir = cfg.models_dir();
    let registry =
        Registry::new(models_dir.clone(), cfg.default_model.clone(), !cfg.no_warmup, device, metrics.clone());
    let worker = WorkerPool::start(
        WorkerConfig {
            workers: cfg.workers,
            max_batch: cfg.max_batch,
            max_queue_delay: cfg.max_queue_delay,
            max_queue: cfg.max_queue,
            max_plan_rows: cfg.max_plan_rows,
            replan_workers: cfg.effective_replan_workers(),
        },
        metrics.clone(),
    )
    .context("starting the inference workers")?;
    let resumer = match &cfg.resume_key_file {
        Some(path) => Some(Arc::new(resume::Resumer::load(path, cfg.resume_token_ttl, metrics.clone())?)),
        None => None,
    };
    let (drain_tx, drain_rx) = watch::channel(false);
    let state = Arc::new(Shared {
        resumer,
        episodes: EpisodeStore::new(cfg.max_episodes, cfg.episode_ttl, metrics.clone()),
        registry,
        worker,
        metrics: metrics.clone(),
        ready: AtomicBool::new(false),
        draining: AtomicBool::new(false),
        drain_signal: drain_rx,
        cfg: cfg.clone(),
    });
    let grpc_addr = listener.local_addr()?;

    let (stop_tx, stop_rx) = watch::channel(false);
    let mut background = Vec::new();
    if let Some(l) = metrics_listener {
        tracing::info!(addr = %l.local_addr()?, "metrics listening");
        background.push(tokio::spawn(metrics::serve_http(l, metrics.clone(), health.subscribe(), stop_rx.clone())));
    }
    background.push(tokio::spawn(upkeep_loop(metrics.clone(), stop_rx.clone())));

    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(pb::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let policy = InterceptedService::new(
        PolicyServiceServer::new(PolicySvc::new(Arc::clone(&state)))
            .max_decoding_message_size(cfg.max_message_bytes)
            .max_encoding_message_size(cfg.max_message_bytes),
        Gate::new(cfg.auth_token.clone(), metrics.clone()),
    );
    let admin = InterceptedService::new(
        AdminServiceServer::new(AdminSvc::new(Arc::clone(&state)))
            .max_decoding_message_size(cfg.max_message_bytes)
            .max_encoding_message_size(cfg.max_message_bytes),
        Gate::new(cfg.effective_admin_token().cloned(), metrics.clone()),
    );
    #[allow(unused_mut)]
    let mut builder = tonic::transport::Server::builder()
        // One span per call; the worker links its passes to it, handlers record the episode id.
        .trace_fn(|req| tracing::info_span!("rpc", path = %req.uri().path(), episode = tracing::field::Empty))
        .http2_keepalive_interval(Some(Duration::from_secs(30)))
        .http2_keepalive_timeout(Some(Duration::from_secs(10)))
        // An oversized message is RESOURCE_EXHAUSTED (tonic says OUT_OF_RANGE).
        .layer(limits::LimitLayer);
    #[cfg(feature = "tls")]
    if let (Some(cert), Some(key)) = (&cfg.tls_cert, &cfg.tls_key) {
        let read = |p: &std::path::Path| std::fs::read(p).with_context(|| format!("reading {}", p.display()));
        let identity = tonic::transport::Identity::from_pem(read(cert)?, read(key)?);
        builder = builder.tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))?;
        tracing::info!("gRPC over TLS");
    }
    let router = builder
        .add_service(health_svc)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(policy)
        .add_service(admin);
    let (grpc_stop_tx, grpc_stop_rx) = oneshot::channel::<()>();
    let incoming = TcpIncoming::from(listener).with_nodelay(Some(true));
    let mut server = tokio::spawn(router.serve_with_incoming_shutdown(incoming, async {
        let _ = grpc_stop_rx.await;
    }));
    tracing::info!(addr = %grpc_addr, models = %models_dir.display(), device = %cfg.device, "gRPC listening (NOT_SERVING until the models are loaded)");

    // Load and warm up, then serve.
    let report = state.registry.reload().await;
    if state.registry.snapshot().models.is_empty() {
        let errors: Vec<String> = report
            .entries
            .iter()
            .filter_map(|e| match &e.outcome {
                Outcome::Failed(err) => Some(err.clone()),
                _ => None,
            })
            .collect();
        abandon(grpc_stop_tx, server, stop_tx, &state).await;
        return Err(anyhow!(
            "no model could be loaded from {}{}",
            models_dir.display(),
            if errors.is_empty() { " (no bundle directories)".to_string() } else { format!(": {}", errors.join("; ")) }
        ));
    }
    if let Some(d) = &cfg.default_model
        && !state.registry.snapshot().models.contains_key(d)
    {
        abandon(grpc_stop_tx, server, stop_tx, &state).await;
        return Err(anyhow!("the default model {d:?} could not be loaded from {}", models_dir.display()));
    }
    state.ready.store(true, Ordering::Release);
    health.set(true).await;
    let set = state.registry.snapshot();
    tracing::info!(
        models = ?set.models.keys().collect::<Vec<_>>(),
        default = set.default.as_deref().unwrap_or(""),
        "SERVING"
    );
    drop(set);
    background.push(tokio::spawn(reaper_loop(Arc::clone(&state), stop_rx.clone())));
    background.push(tokio::spawn(hangup_loop(Arc::clone(&state), stop_rx.clone())));

    let mut server_error = None;
    tokio::select! {
        _ = shutdown => {}
        r = &mut server => {
            server_error = Some(match r {
                Ok(Ok(())) => anyhow!("the gRPC server stopped unexpectedly"),
                Ok(Err(e)) => anyhow!("the gRPC server failed: {e}"),
                Err(e) => anyhow!("the gRPC server task failed: {e}"),
            });
        }
    }

    tracing::info!(grace = ?cfg.shutdown_grace, drain_timeout = ?cfg.drain_timeout, "shutting down: NOT_SERVING, draining");
    state.draining.store(true, Ordering::Release);
    health.set(false).await;
    if server_error.is_none() {
        tokio::time::sleep(cfg.shutdown_grace).await;
        drain_tx.send_replace(true);
        let _ = grpc_stop_tx.send(());
        match tokio::time::timeout(cfg.drain_timeout, &mut server).await {
            Ok(Ok(Ok(()))) => tracing::info!("drained"),
            Ok(Ok(Err(e))) => tracing::warn!(error = %e, "the gRPC server ended with an error while draining"),
            Ok(Err(e)) => tracing::warn!(error = %e, "the gRPC server task failed while draining"),
            Err(_) => {
                tracing::warn!("drain timeout: closing the remaining calls");
                server.abort();
            }
        }
    }
    stop_tx.send_replace(true);
    for task in background {
        let _ = task.await;
    }
    state.episodes.clear("shutdown");
    let st = Arc::clone(&state);
    tokio::task::spawn_blocking(move || st.worker.shutdown()).await.context("joining the inference workers")?;
    tracing::info!("stopped");
    match server_error {
        Some(e) => Err(e),
        None => Ok(()),
    }
}

/// Stops everything started so far (startup failed).
async fn abandon(
    grpc_stop: oneshot::Sender<()>,
    mut server: tokio::task::JoinHandle<Result<(), tonic::transport::Error>>,
    stop: watch::Sender<bool>,
    state: &Arc<Shared>,
) {
    let _ = grpc_stop.send(());
    if tokio::time::timeout(Duration::from_secs(5), &mut server).await.is_err() {
        server.abort();
    }
    stop.send_replace(true);
    let st = Arc::clone(state);
    let _ = tokio::task::spawn_blocking(move || st.worker.shutdown()).await;
}

async fn upkeep_loop(metrics: Metrics, mut stop: watch::Receiver<bool>) {
    loop {
        tokio::select! {
            _ = tokio::time::sleep(Duration::from_secs(5)) => metrics.upkeep(),
            _ = crate::shutdown::raised(&mut stop) => return,
        }
    }
}

async fn reaper_loop(state: Arc<Shared>, mut stop: watch::Receiver<bool>) {
    let every = (state.episodes.ttl() / 4).clamp(Duration::from_millis(10), Duration::from_secs(30));
    loop {
        tokio::select! {
            _ = tokio::time::sleep(every) => {
                let n = state.episodes.reap();
                if n > 0 {
                    tracing::info!(expired = n, ttl = ?state.episodes.ttl(), "freed idle episodes");
                }
            }
            _ = crate::shutdown::raised(&mut stop) => return,
        }
    }
}

async fn hangup_loop(state: Arc<Shared>, mut stop: watch::Receiver<bool>) {
    let mut hangups = shutdown::Hangups::new();
    loop {
        tokio::select! {
            _ = hangups.recv() => {
                tracing::info!("SIGHUP: reloading models");
                state.registry.reload().await;
            }
            _ = crate::shutdown::raised(&mut stop) => return,
        }
    }
}

#[cfg(all(test, not(feature = "cuda")))]
mod tests {
    use super::*;

    #[tokio::test]
    async fn an_unavailable_device_fails_startup_by_name() {
        let args = ["diar-server", "--device", "cuda:0", "--no-metrics", "--models", "/nonexistent"];
        let cfg = Config::try_parse_from_file_and_args(None, args, false).unwrap();
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let err = serve_with_listeners(cfg, listener, None, std::future::pending()).await.unwrap_err();
        let msg = format!("{err:#}");
        assert!(msg.contains("--device cuda:0") && msg.contains("--features cuda"), "{msg}");
    }
}
