//! Latency samples per episode: exact count, mean, min and max, percentiles over the most recent
//! samples.

use std::collections::VecDeque;
use std::time::Duration;

/// Latency samples: exact count/mean/min/max, percentiles over the most recent samples.
#[derive(Debug, Clone, Default)]
pub struct LatencyTracker {
    count: u64,
    sum_us: u128,
    min_us: u64,
    max_us: u64,
    recent: VecDeque<u64>,
}

/// How many recent samples the percentiles cover.
const RECENT: usize = 1024;

/// A summary of a [`LatencyTracker`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Mean, µs.
    pub mean_us: f64,
    /// Minimum, µs.
    pub min_us: u64,
    /// Median of the recent samples, µs.
    pub p50_us: u64,
    /// 90th percentile of the recent samples, µs.
    pub p90_us: u64,
    /// 99th percentile of the recent samples, µs.
    pub p99_us: u64,
    /// Maximum, µs.
    pub max_us: u64,
}

impl LatencyTracker {
    /// Adds one sample.
    pub fn record(&mut self, d: Duration) {
        let us = u64::try_from(d.as_micros()).unwrap_or(u64::MAX);
        self.min_us = if self.count == 0 { us } else { self.min_us.min(us) };
        self.max_us = self.max_us.max(us);
        self.count += 1;
        self.sum_us += u128::from(us);
        if self.recent.len() == RECENT {
            self.recent.pop_front();
        }
        self.recent.push_back(us);
    }

    /// The summary.
    pub fn summary(&self) -> LatencySummary {
        if self.count == 0 {
            return LatencySummary::default();
        }
        let mut v: Vec<u64> = self.recent.iter().copied().collect();
        v.sort_unstable();
        let pct = |p: f64| v[((p * (v.len() - 1) as f64).round() as usize).min(v.len() - 1)];
        LatencySummary {
            count: self.count,
            mean_us: self.sum_us as f64 / self.count as f64,
            min_us: self.min_us,
            p50_us: pct(0.50),
            p90_us: pct(0.90),
            p99_us: pct(0.99),
            max_us: self.max_us,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn summary() {
        assert_eq!(LatencyTracker::default().summary(), LatencySummary::default());
        let mut t = LatencyTracker::default();
        for us in [300, 100, 200] {
            t.record(Duration::from_micros(us));
        }
        let s = t.summary();
        assert_eq!((s.count, s.min_us, s.p50_us, s.max_us), (3, 100, 200, 300));
        assert!((s.mean_us - 200.0).abs() < 1e-9);
    }
}
