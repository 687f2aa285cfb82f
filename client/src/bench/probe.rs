//! What `bench` watches on the server while it runs: the server process's resident memory
//! (`/proc/<pid>/status`) and gauges scraped from its Prometheus `/metrics` endpoint.
//!
//! Both are optional and read-only; a probe that fails to read (the process is gone, the port is
//! closed) records nothing for that sample rather than failing the benchmark.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tokio::io::{AsyncReadExt, AsyncWriteExt};

/// Longest `/metrics` body read (bytes).
const MAX_METRICS_BYTES: usize = 4 << 20;

/// Resident and peak resident memory of process `pid`, in KiB (`VmRSS`, `VmHWM`); `None` when
/// the process or the fields cannot be read (not Linux, gone, not ours to read).
pub fn rss_kib(pid: u32) -> Option<(u64, u64)> {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    let field = |name: &str| -> Option<u64> {
        let line = text.lines().find(|l| l.starts_with(name))?;
        line[name.len()..].trim().trim_end_matches("kB").trim().parse().ok()
    };
    Some((field("VmRSS:")?, field("VmHWM:").unwrap_or(0)))
}

/// Where `/metrics` is: `host:port`, `http://host:port` or `http://host:port/path`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MetricsUrl {
    /// `host:port`.
    pub authority: String,
    /// Request path (`/metrics` when the URL has none).
    pub path: String,
}

impl MetricsUrl {
    /// Parses a plain-HTTP URL or `host:port`.
    pub fn parse(s: &str) -> Result<Self, String> {
        let rest = match s.split_once("://") {
            Some(("http", r)) => r,
            Some((scheme, _)) => return Err(format!("{s:?}: only http:// is supported, not {scheme}://")),
            None => s,
        };
        let (authority, path) = match rest.find('/') {
            Some(i) => (&rest[..i], &rest[i..]),
            None => (rest, "/metrics"),
        };
        if authority.is_empty() || !authority.contains(':') {
            return Err(format!("{s:?}: expected host:port"));
        }
        Ok(Self { authority: authority.to_string(), path: path.to_string() })
    }
}

/// One `GET` of the metrics endpoint: the exposition text, or `None` (at most 2 s).
pub async fn scrape(url: &MetricsUrl) -> Option<String> {
    let fetch = async {
        let mut s = tokio::net::TcpStream::connect(&url.authority).await.ok()?;
        let req = format!("GET {} HTTP/1.1\r\nHost: {}\r\nConnection: close\r\n\r\n", url.path, url.authority);
        s.write_all(req.as_bytes()).await.ok()?;
        let mut body = Vec::new();
        s.take(MAX_METRICS_BYTES as u64).read_to_end(&mut body).await.ok()?;
        let text = String::from_utf8_lossy(&body).into_owned();
        let (head, body) = text.split_once("\r\n\r\n")?;
        head.starts_with("HTTP/1.1 200").then(|| body.to_string())
    };
    tokio::time::timeout(Duration::from_secs(2), fetch).await.ok().flatten()
}

/// The value of the sample `name` (exact name plus labels, e.g. `diar_episodes_ended_total{reason="expired"}`)
/// in an exposition text.
pub fn sample(text: &str, name: &str) -> Option<f64> {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix(' ')))
        .and_then(|v| v.trim().parse().ok())
}

/// The gauges and counters a benchmark reports, from one scrape.
pub fn watched(text: &str) -> BTreeMap<&'static str, f64> {
    const NAMES: [(&str, &str); 6] = [
        ("episodes_active", "diar_episodes_active"),
        ("queue_depth", "diar_queue_depth"),
        ("ended_expired", "diar_episodes_ended_total{reason=\"expired\"}"),
        ("ended_ended", "diar_episodes_ended_total{reason=\"ended\"}"),
        ("ended_stream_closed", "diar_episodes_ended_total{reason=\"stream_closed\"}"),
        ("ended_stream_dropped", "diar_episodes_ended_total{reason=\"stream_dropped\"}"),
    ];
    NAMES.iter().map(|(k, n)| (*k, sample(text, n).unwrap_or(0.0))).collect()
}

/// Samples taken over a run, against seconds since its start.
#[derive(Debug, Default, Clone)]
pub struct Series {
    /// `(t_s, VmRSS KiB)`.
    pub rss: Vec<(f64, u64)>,
    /// Peak resident memory seen (`VmHWM`, KiB).
    pub hwm_kib: u64,
    /// `(t_s, diar_episodes_active)`.
    pub active: Vec<(f64, f64)>,
    /// `(t_s, diar_queue_depth)`.
    pub queue: Vec<(f64, f64)>,
}

/// What to watch.
#[derive(Debug, Clone, Default)]
pub struct Probes {
    /// Server process id (Linux `/proc`), for resident memory.
    pub server_pid: Option<u32>,
    /// The server's `/metrics`.
    pub metrics: Option<MetricsUrl>,
    /// Time between samples.
    pub every: Duration,
    /// After the load stops, wait up to this long for `diar_episodes_active` to reach 0 (needs
    /// `metrics`).
    pub settle: Duration,
}

impl Probes {
    /// Whether anything is watched.
    pub fn any(&self) -> bool {
        self.server_pid.is_some() || self.metrics.is_some()
    }

    /// Takes one sample of everything watched into `series`.
    pub async fn sample(&self, t0: Instant, series: &mut Series) {
        let t = t0.elapsed().as_secs_f64();
        if let Some((rss, hwm)) = self.server_pid.and_then(rss_kib) {
            series.rss.push((t, rss));
            series.hwm_kib = series.hwm_kib.max(hwm);
        }
        if let Some(url) = &self.metrics
            && let Some(text) = scrape(url).await
        {
            let w = watched(&text);
            series.active.push((t, w["episodes_active"]));
            series.queue.push((t, w["queue_depth"]));
        }
    }

    /// Samples every `every` until `stop` turns true; returns the series.
    pub async fn watch(self, t0: Instant, mut stop: tokio::sync::watch::Receiver<bool>) -> Series {
        let mut series = Series::default();
        let every = self.every.max(Duration::from_millis(50));
        loop {
            self.sample(t0, &mut series).await;
            tokio::select! {
                _ = tokio::time::sleep(every) => {}
                _ = stop.wait_for(|v| *v) => return series,
            }
        }
    }

    /// After the run: waits (at most `settle`) until the server holds no episode, sampling on the
    /// way. Returns the seconds it took, or `None` when it did not happen (or cannot be seen).
    pub async fn settle(&self, t0: Instant, series: &mut Series) -> Option<f64> {
        let url = self.metrics.as_ref()?;
        let start = Instant::now();
        loop {
            let active = scrape(url).await.map(|t| watched(&t)["episodes_active"]);
            self.sample(t0, series).await;
            if active == Some(0.0) {
                return Some(start.elapsed().as_secs_f64());
            }
            if start.elapsed() >= self.settle {
                return None;
            }
            tokio::time::sleep(Duration::from_millis(250)).await;
        }
    }
}

fn stats_u64(v: &[(f64, u64)]) -> Value {
    if v.is_empty() {
        return Value::Null;
    }
    let vals: Vec<u64> = v.iter().map(|p| p.1).collect();
    // Growth after the first quarter of the run: the server's warm-up and first allocations are
    // in the first quarter; a leak shows as growth after it.
    let q = v.len() / 4;
    let early_max = vals[..=q].iter().copied().max().unwrap_or(0);
    json!({
        "first": vals[0],
        "min": vals.iter().min(),
        "max": vals.iter().max(),
        "last": vals[vals.len() - 1],
        "max_first_quarter": early_max,
        "growth_after_first_quarter": vals[q..].iter().copied().max().unwrap_or(0).saturating_sub(early_max),
        "samples": vals.len(),
    })
}

fn stats_f64(v: &[(f64, f64)]) -> Value {
    if v.is_empty() {
        return Value::Null;
    }
    let max = v.iter().map(|p| p.1).fold(f64::MIN, f64::max);
    json!({"max": max, "last": v[v.len() - 1].1, "samples": v.len()})
}

/// The series as report JSON: summaries plus the raw `[t_s, value]` pairs.
pub fn series_json(s: &Series) -> Value {
    json!({
        "rss_kib": stats_u64(&s.rss),
        "hwm_kib": if s.hwm_kib > 0 { Value::from(s.hwm_kib) } else { Value::Null },
        "episodes_active": stats_f64(&s.active),
        "queue_depth": stats_f64(&s.queue),
        "series": {
            "rss_kib": s.rss.iter().map(|(t, v)| json!([round3(*t), v])).collect::<Vec<_>>(),
            "episodes_active": s.active.iter().map(|(t, v)| json!([round3(*t), v])).collect::<Vec<_>>(),
            "queue_depth": s.queue.iter().map(|(t, v)| json!([round3(*t), v])).collect::<Vec<_>>(),
        },
    })
}

fn round3(x: f64) -> f64 {
    (x * 1000.0).round() / 1000.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_urls_and_samples() {
        let u = MetricsUrl::parse("127.0.0.1:9464").unwrap();
        assert_eq!((u.authority.as_str(), u.path.as_str()), ("127.0.0.1:9464", "/metrics"));
        let u = MetricsUrl::parse("http://localhost:1/m").unwrap();
        assert_eq!((u.authority.as_str(), u.path.as_str()), ("localhost:1", "/m"));
        assert!(MetricsUrl::parse("https://x:1").is_err());
        assert!(MetricsUrl::parse("nohost").is_err());
        let text = "# HELP diar_episodes_active x\ndiar_episodes_active 3\n\
                    diar_episodes_ended_total{reason=\"expired\"} 7\ndiar_queue_depth_x 9\n";
        assert_eq!(sample(text, "diar_episodes_active"), Some(3.0));
        assert_eq!(sample(text, "diar_episodes_ended_total{reason=\"expired\"}"), Some(7.0));
        assert_eq!(sample(text, "diar_queue_depth"), None);
        assert_eq!(watched(text)["ended_expired"], 7.0);
    }

    /// On Linux the probe reads this process's memory and sees it grow by a touched 64 MiB.
    #[cfg(target_os = "linux")]
    #[test]
    fn reads_own_rss_and_sees_it_grow() {
        const MIB: u64 = 1024;
        let (rss, hwm) = rss_kib(std::process::id()).expect("/proc/self/status has VmRSS");
        assert!(rss > 0 && hwm >= rss, "VmRSS {rss} KiB, VmHWM {hwm} KiB");
        // Write every page so it becomes resident (an untouched allocation may not be).
        let mut buf = vec![0u8; 64 << 20];
        for page in buf.chunks_mut(4096) {
            page[0] = 1;
        }
        std::hint::black_box(&mut buf);
        let (after, hwm_after) = rss_kib(std::process::id()).unwrap();
        // Other tests of this binary run alongside and may free memory meanwhile: ask for 48 of 64 MiB.
        assert!(after >= rss + 48 * MIB, "VmRSS {rss} KiB -> {after} KiB after touching 64 MiB");
        assert!(hwm_after >= after);
        drop(buf);
    }

    /// Off Linux there is no `/proc`: the documented `None`.
    #[cfg(not(target_os = "linux"))]
    #[test]
    fn rss_is_none_off_linux() {
        assert_eq!(rss_kib(std::process::id()), None);
    }
}
