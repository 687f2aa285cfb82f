//! `diar-server`: parses the configuration, sets up logging, binds and serves.

use anyhow::Context;
use diar_server::config::{Config, LogFormat};
use tracing_subscriber::EnvFilter;

fn main() -> anyhow::Result<()> {
    let cfg = Config::load()?;
    let compute_threads = cfg.effective_compute_threads(std::env::var("RAYON_NUM_THREADS").ok().as_deref());
    // SAFETY: no other thread exists yet (the runtime starts below). candle reads the variable.
    unsafe { std::env::set_var("RAYON_NUM_THREADS", compute_threads.to_string()) };
    // The one compute pool, built before any pass needs it, so its threads carry a name of their
    // own (they would inherit that of whichever thread first used rayon).
    rayon::ThreadPoolBuilder::new()
        .num_threads(compute_threads)
        .thread_name(|i| format!("diar-compute-{i}"))
        .build_global()
        .context("starting the compute pool")?;
    init_tracing(&cfg)?;
    tracing::info!(workers = cfg.workers, replan_workers = cfg.effective_replan_workers(), compute_threads, cores = diar_server::config::machine_cores(), "inference threads");
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .thread_name("diar-rt")
        .enable_all()
        .build()
        .context("starting the async runtime")?;
    runtime.block_on(async move {
        let listener =
            tokio::net::TcpListener::bind(cfg.addr).await.with_context(|| format!("binding {}", cfg.addr))?;
        if !cfg.addr.ip().is_loopback() {
            tracing::warn!(addr = %cfg.addr, "listening beyond loopback");
        }
        diar_server::serve(cfg, listener, diar_server::shutdown::signal()).await
    })
}

fn init_tracing(cfg: &Config) -> anyhow::Result<()> {
    let filter = EnvFilter::try_new(&cfg.log).with_context(|| format!("invalid log filter {:?}", cfg.log))?;
    let builder = tracing_subscriber::fmt().with_env_filter(filter).with_writer(std::io::stderr);
    match cfg.log_format {
        LogFormat::Text => builder.init(),
        LogFormat::Json => builder.json().flatten_event(true).init(),
    }
    Ok(())
}
