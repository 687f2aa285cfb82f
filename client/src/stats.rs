//! Latency percentiles.

use serde_json::{Value, json};

/// Latency samples in microseconds.
#[derive(Debug, Clone, Default)]
pub struct Latencies {
    samples: Vec<u64>,
}

/// Percentile summary, in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// Samples.
    pub count: usize,
    /// Mean.
    pub mean_ms: f64,
    /// Median.
    pub p50_ms: f64,
    /// 90th percentile.
    pub p90_ms: f64,
    /// 99th percentile.
    pub p99_ms: f64,
    /// Largest.
    pub max_ms: f64,
}

impl Latencies {
    /// Empty.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one sample.
    pub fn push(&mut self, d: std::time::Duration) {
        self.samples.push(d.as_micros() as u64);
    }

    /// Adds one sample in microseconds.
    pub fn push_us(&mut self, us: u64) {
        self.samples.push(us);
    }

    /// Moves `other`'s samples in.
    pub fn merge(&mut self, other: Latencies) {
        self.samples.extend(other.samples);
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// No samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Nearest-rank percentiles (`None` when empty).
    pub fn summary(&self) -> Option<Summary> {
        if self.samples.is_empty() {
            return None;
        }
        let mut s = self.samples.clone();
        s.sort_unstable();
        let rank = |p: f64| s[((p / 100.0 * s.len() as f64).ceil() as usize).clamp(1, s.len()) - 1] as f64 / 1e3;
        Some(Summary {
            count: s.len(),
            mean_ms: s.iter().sum::<u64>() as f64 / s.len() as f64 / 1e3,
            p50_ms: rank(50.0),
            p90_ms: rank(90.0),
            p99_ms: rank(99.0),
            max_ms: *s.last().unwrap() as f64 / 1e3,
        })
    }
}

impl Summary {
    /// As JSON.
    pub fn to_json(&self) -> Value {
        json!({"count": self.count, "mean_ms": self.mean_ms, "p50_ms": self.p50_ms, "p90_ms": self.p90_ms,
               "p99_ms": self.p99_ms, "max_ms": self.max_ms})
    }

    /// `p50 0.123 ms  p90 ...`.
    pub fn line(&self) -> String {
        format!(
            "p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms  (n={})",
            self.p50_ms, self.p90_ms, self.p99_ms, self.max_ms, self.count
        )
    }
}

/// `summary` as JSON (`null` when empty).
pub fn summary_json(l: &Latencies) -> Value {
    l.summary().map(|s| s.to_json()).unwrap_or(Value::Null)
}
