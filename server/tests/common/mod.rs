//! What the tests against the real `diar-server` binary share: spawning it on a random loopback
//! port, reading its JSON log, and killing it when a test ends (or fails).

#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex, mpsc};
use std::time::{Duration, Instant};

/// Kills the child on drop (a failed assertion must not leave a server behind).
pub struct Server {
    pub child: Child,
    /// Log lines not yet read by [`Server::wait_line`].
    pub lines: mpsc::Receiver<String>,
    /// Every log line so far.
    pub log: Arc<Mutex<Vec<String>>>,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

impl Server {
    /// The first log line (within `limit`) whose message is `msg`.
    pub fn wait_line(&self, msg: &str, limit: Duration) -> serde_json::Value {
        let until = Instant::now() + limit;
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).unwrap_or_else(|_| panic!("no {msg:?} log line in {limit:?}"));
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&line)
                && v["message"] == msg
            {
                return v;
            }
        }
    }

    pub fn signal(&self, sig: &str) {
        let ok = Command::new("kill").args([sig, &self.child.id().to_string()]).status().unwrap().success();
        assert!(ok, "kill {sig}");
    }

    /// Waits (at most `limit`) for the process to exit; its exit code.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<i32> {
        let until = Instant::now() + limit;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status.code();
            }
            assert!(Instant::now() < until, "the server did not exit within {limit:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Spawns the binary on a random loopback port over the bundles in `models`, with JSON logs on
/// stderr and `extra` flags.
pub fn spawn(models: &std::path::Path, extra: &[&str]) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_diar-server"))
        .args(["--addr", "127.0.0.1:0", "--log-format", "json", "--log", "info"])
        .args(extra)
        .arg("--models")
        .arg(models)
        .env("RAYON_NUM_THREADS", "1")
        .env_remove("DIAR_AUTH_TOKEN")
        .env_remove("DIAR_ADMIN_TOKEN")
        .env_remove("DIAR_RESUME_KEY_FILE")
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .expect("spawn diar-server");
    let stderr = child.stderr.take().unwrap();
    let (tx, lines) = mpsc::channel();
    let log = Arc::new(Mutex::new(Vec::new()));
    let all = Arc::clone(&log);
    std::thread::spawn(move || {
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            all.lock().unwrap().push(line.clone());
            let _ = tx.send(line);
        }
    });
    Server { child, lines, log }
}

/// Where a ready server listens.
pub struct Addrs {
    /// gRPC, `host:port`.
    pub grpc: String,
    /// `/metrics`, unless the server runs with `--no-metrics`.
    pub metrics: Option<String>,
}

impl Server {
    /// Waits (at most a minute) for the server to listen and load its models.
    pub fn ready(&self) -> Addrs {
        let until = Instant::now() + Duration::from_secs(60);
        let (mut grpc, mut metrics) = (None, None);
        loop {
            let left = until.saturating_duration_since(Instant::now());
            let line = self.lines.recv_timeout(left).expect("the server did not become ready within a minute");
            let Ok(v) = serde_json::from_str::<serde_json::Value>(&line) else { continue };
            let addr = v["addr"].as_str().map(str::to_string);
            match v["message"].as_str() {
                Some("metrics listening") => metrics = addr,
                Some("gRPC listening (NOT_SERVING until the models are loaded)") => grpc = addr,
                Some("SERVING") => return Addrs { grpc: grpc.expect("the gRPC address is logged first"), metrics },
                _ => {}
            }
        }
    }

    /// Every log line so far, joined.
    pub fn log_text(&self) -> String {
        self.log.lock().unwrap().join("\n")
    }
}
