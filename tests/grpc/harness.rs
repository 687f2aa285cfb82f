//! The in-process server harness.

use std::io::{Read, Write};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar_server::Config;
use diar_server::pb;
use diar_server::pb::admin_service_client::AdminServiceClient;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tokio::net::TcpListener;
use tokio::sync::oneshot;
use tokio::task::JoinHandle;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

/// An observation the tiny bundle accepts.
pub const OBS: [f32; 4] = [0.1, -0.2, 0.3, 0.05];

/// Writes the tiny random bundle `name` into `dir`.
pub fn write_tiny(dir: &Path, name: &str, seed: u64) {
    write_random_bundle(dir, &RandomBundleSpec::tiny(name), seed).expect("write tiny bundle");
}

/// Rewrites fields of a bundle's manifest.json (its hashes cover the weight files only).
pub fn edit_manifest(dir: &Path, edit: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    edit(&mut v);
    std::fs::write(&path, serde_json::to_string_pretty(&v).unwrap()).unwrap();
}

/// Options that make the first step slow (4096 latents, 50 DDIM steps: about 0.3 s), for
/// deadline and drain tests.
pub fn heavy_options() -> pb::EpisodeOptions {
    pb::EpisodeOptions {
        num_samples: Some(4096),
        sampler: Some("ddim".into()),
        sampler_steps: Some(50),
        mode: Some("no_revaluation".into()),
        ..Default::default()
    }
}

/// Options with deterministic re-planning (every H steps).
pub fn plain_options() -> pb::EpisodeOptions {
    pb::EpisodeOptions { mode: Some("no_revaluation".into()), ..Default::default() }
}

/// A server running in-process.
pub struct TestServer {
    pub addr: SocketAddr,
    pub metrics_addr: SocketAddr,
    pub models: PathBuf,
    _dir: tempfile::TempDir,
    stop: Option<oneshot::Sender<()>>,
    task: Option<JoinHandle<anyhow::Result<()>>>,
}

impl TestServer {
    /// A server over one tiny bundle (`tiny`), configured by `configure`, once SERVING.
    pub async fn start(configure: impl FnOnce(&mut Config)) -> Self {
        let dir = tempfile::tempdir().unwrap();
        write_tiny(&dir.path().join("tiny"), "tiny", 7);
        let s = Self::spawn(dir, configure).await;
        s.wait_status("", ServingStatus::Serving).await;
        s
    }

    /// A server over `dir` as its model directory; does not wait for SERVING.
    pub async fn spawn(dir: tempfile::TempDir, configure: impl FnOnce(&mut Config)) -> Self {
        let mut cfg = Config { models: Some(dir.path().to_path_buf()), ..Config::default() };
        configure(&mut cfg);
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let metrics = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (addr, metrics_addr) = (listener.local_addr().unwrap(), metrics.local_addr().unwrap());
        let (stop, rx) = oneshot::channel::<()>();
        let task = tokio::spawn(diar_server::serve_with_listeners(cfg, listener, Some(metrics), async move {
            let _ = rx.await;
        }));
        Self { addr, metrics_addr, models: dir.path().to_path_buf(), _dir: dir, stop: Some(stop), task: Some(task) }
    }

    pub fn url(&self) -> String {
        format!("http://{}", self.addr)
    }

    pub async fn channel(&self) -> Channel {
        Channel::from_shared(self.url()).unwrap().connect().await.expect("connect")
    }

    pub async fn policy(&self) -> PolicyServiceClient<Channel> {
        PolicyServiceClient::new(self.channel().await)
    }

    pub async fn admin(&self) -> AdminServiceClient<Channel> {
        AdminServiceClient::new(self.channel().await)
    }

    /// The health status of `service` ("" = the whole server).
    pub async fn health(&self, service: &str) -> Result<ServingStatus, tonic::Status> {
        let mut h = HealthClient::new(self.channel().await);
        let r = h.check(HealthCheckRequest { service: service.into() }).await?;
        Ok(r.into_inner().status())
    }

    /// Waits (at most 20 s) until `service` reports `want`.
    pub async fn wait_status(&self, service: &str, want: ServingStatus) {
        let until = Instant::now() + Duration::from_secs(20);
        loop {
            if let Ok(s) = self.health(service).await
                && s == want
            {
                return;
            }
            assert!(Instant::now() < until, "health of {service:?} never became {want:?}");
            tokio::time::sleep(Duration::from_millis(10)).await;
        }
    }

    /// Signals shutdown without waiting.
    pub fn begin_stop(&mut self) {
        if let Some(s) = self.stop.take() {
            let _ = s.send(());
        }
    }

    /// Signals shutdown and waits (at most 30 s) for `serve` to return.
    pub async fn stop(&mut self) -> anyhow::Result<()> {
        self.begin_stop();
        let task = self.task.take().expect("stopped once");
        tokio::time::timeout(Duration::from_secs(30), task).await.expect("server stops in time").expect("server task")
    }

    /// Waits for `serve` to return on its own (at most 30 s).
    pub async fn join(&mut self) -> anyhow::Result<()> {
        let task = self.task.take().expect("joined once");
        tokio::time::timeout(Duration::from_secs(30), task).await.expect("server ends in time").expect("server task")
    }

    /// `GET path` on the metrics port: (status code, body).
    pub async fn http_get(&self, path: &str) -> (u16, String) {
        let (addr, path) = (self.metrics_addr, path.to_string());
        tokio::task::spawn_blocking(move || {
            let mut s = std::net::TcpStream::connect_timeout(&addr, Duration::from_secs(5)).unwrap();
            s.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
            write!(s, "GET {path} HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n").unwrap();
            let mut text = String::new();
            s.read_to_string(&mut text).unwrap();
            let code = text.split_whitespace().nth(1).and_then(|c| c.parse().ok()).unwrap_or(0);
            let body = text.split_once("\r\n\r\n").map(|(_, b)| b.to_string()).unwrap_or_default();
            (code, body)
        })
        .await
        .unwrap()
    }
}

impl TestServer {
    /// The value of the sample `name` (with its labels, as exposed) on `/metrics`; 0 when absent.
    pub async fn metric(&self, name: &str) -> f64 {
        metric_value(&self.http_get("/metrics").await.1, name).unwrap_or(0.0)
    }

    /// Waits (at most `limit`) until the sample `name` equals `want`; returns how long it took.
    pub async fn wait_metric(&self, name: &str, want: f64, limit: Duration) -> Duration {
        let start = Instant::now();
        loop {
            let got = self.metric(name).await;
            if got == want {
                return start.elapsed();
            }
            assert!(start.elapsed() < limit, "{name} is {got}, not {want}, after {limit:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// The value of the sample `name` (exact name and labels) in a Prometheus exposition text.
pub fn metric_value(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
}

impl Drop for TestServer {
    fn drop(&mut self) {
        self.begin_stop();
    }
}

/// A one-connection TCP proxy to `target`; sending on the returned channel cuts the connection
/// on both sides, as a vanished client would.
pub async fn cuttable_proxy(target: SocketAddr) -> (SocketAddr, oneshot::Sender<()>) {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (cut, cut_rx) = oneshot::channel::<()>();
    tokio::spawn(async move {
        let Ok((mut client, _)) = listener.accept().await else { return };
        let Ok(mut server) = tokio::net::TcpStream::connect(target).await else { return };
        tokio::select! {
            _ = tokio::io::copy_bidirectional(&mut client, &mut server) => {}
            _ = cut_rx => {}
        }
    });
    (addr, cut)
}

/// Starts an episode on the default model.
pub async fn start_episode(c: &mut PolicyServiceClient<Channel>, seed: u64, options: pb::EpisodeOptions) -> String {
    c.start_episode(pb::StartEpisodeRequest { model: String::new(), seed: Some(seed), options: Some(options), ..Default::default() })
        .await
        .expect("start episode")
        .into_inner()
        .episode_id
}

/// One step.
pub async fn act(
    c: &mut PolicyServiceClient<Channel>,
    id: &str,
    obs: &[f32],
) -> Result<pb::ActResponse, tonic::Status> {
    c.act(pb::ActRequest { episode_id: id.into(), observation: obs.to_vec(), step: None }).await.map(|r| r.into_inner())
}

/// One concurrent `act` (observation [`OBS`]) per episode, each on a clone of `c`.
pub fn spawn_acts(
    c: &PolicyServiceClient<Channel>,
    ids: &[String],
) -> Vec<JoinHandle<Result<pb::ActResponse, tonic::Status>>> {
    ids.iter()
        .map(|id| {
            let (mut c, id) = (c.clone(), id.clone());
            tokio::spawn(async move { act(&mut c, &id, &OBS).await })
        })
        .collect()
}

/// Asserts an error's code and that its message starts with `prefix`.
#[track_caller]
pub fn assert_status<T: std::fmt::Debug>(r: Result<T, tonic::Status>, code: tonic::Code, prefix: &str) {
    match r {
        Ok(v) => panic!("expected {code:?} ({prefix}), got Ok({v:?})"),
        Err(s) => {
            assert_eq!(s.code(), code, "code of {:?}", s.message());
            assert!(s.message().starts_with(prefix), "message {:?} should start with {prefix:?}", s.message());
        }
    }
}

/// Asserts that a call failed because its deadline passed: the server's DEADLINE_EXCEEDED, or
/// tonic's own timer (CANCELLED "Timeout expired"), which enforces the same `grpc-timeout` in the
/// client's channel and on a loaded machine now and then fires before the server's answer
/// arrives. Either way the call decided nothing the client saw.
pub fn assert_deadline_hit<T: std::fmt::Debug>(r: Result<T, tonic::Status>) {
    match r {
        Ok(v) => panic!("expected a deadline failure, got Ok({v:?})"),
        Err(s) => assert!(
            s.code() == tonic::Code::DeadlineExceeded
                || (s.code() == tonic::Code::Cancelled && s.message() == "Timeout expired"),
            "expected DEADLINE_EXCEEDED, got {:?}: {:?}",
            s.code(),
            s.message()
        ),
    }
}

/// Starts a slow first step on a fresh heavy episode; returns its task once it is running.
pub async fn occupy_worker(server: &TestServer) -> tokio::task::JoinHandle<Result<pb::ActResponse, tonic::Status>> {
    let mut c = server.policy().await;
    let heavy = start_episode(&mut c, 0, heavy_options()).await;
    let task = tokio::spawn(async move { act(&mut c, &heavy, &OBS).await });
    tokio::time::sleep(Duration::from_millis(40)).await;
    task
}
