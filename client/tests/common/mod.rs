//! An in-process `diar-server` on 127.0.0.1:0 over a tiny random bundle, for the client tests.

#![allow(dead_code, clippy::field_reassign_with_default)]

use std::net::SocketAddr;
use std::time::Duration;

use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar_client::{ClientConfig, DiarClient, pb};
use diar_server::Config;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;

/// An observation the tiny bundle accepts.
pub const OBS: [f32; 4] = [0.1, -0.2, 0.3, 0.05];

pub struct TestServer {
    pub addr: SocketAddr,
    _dir: tempfile::TempDir,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<anyhow::Result<()>>>,
}

impl TestServer {
    /// A SERVING server over the tiny bundle `tiny`, configured by `configure`.
    pub async fn start(configure: impl FnOnce(&mut Config)) -> Self {
        let dir = tempfile::tempdir().unwrap();
        write_random_bundle(&dir.path().join("tiny"), &RandomBundleSpec::tiny("tiny"), 7).expect("write the tiny bundle");
        let mut cfg = Config::default();
        cfg.models = Some(dir.path().to_path_buf());
        cfg.no_metrics = true;
        configure(&mut cfg);
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (stop, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(diar_server::serve_with_listeners(cfg, listener, None, async move {
            let _ = rx.await;
        }));
        let s = Self { addr, _dir: dir, stop: Some(stop), task: Some(task) };
        s.client(ClientConfig::default()).wait_for_serving(Duration::from_secs(20)).await.expect("server SERVING");
        s
    }

    pub fn target(&self) -> String {
        self.addr.to_string()
    }

    pub fn client(&self, cfg: ClientConfig) -> DiarClient {
        DiarClient::connect_lazy(&self.target(), cfg).unwrap()
    }

    pub async fn stop(mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
        if let Some(t) = self.task.take() {
            let _ = tokio::time::timeout(Duration::from_secs(30), t).await;
        }
    }
}

impl Drop for TestServer {
    fn drop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }
}

pub fn start(seed: u64, mode: &str) -> pb::StartEpisodeRequest {
    pb::StartEpisodeRequest {
        model: String::new(),
        seed: Some(seed),
        options: Some(pb::EpisodeOptions { mode: Some(mode.into()), ..Default::default() }),
        ..Default::default()
    }
}

/// Observations for step `t` of a test episode.
pub fn obs_at(t: usize) -> Vec<f32> {
    let x = t as f32 * 0.01;
    vec![0.1 + x, -0.2 + x, 0.3 - x, 0.05]
}

/// A loopback port nothing listens on.
pub fn closed_port() -> u16 {
    let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    l.local_addr().unwrap().port()
}
