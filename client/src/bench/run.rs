//! [`Run`]: what every task of one benchmark shares (the configuration, the clock, the call
//! budget, seeds), and [`Pacer`], one task's step rate.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::{BenchConfig, LoadShape};
use crate::pb;

/// What every task shares.
pub(super) struct Run {
    pub(super) target: String,
    pub(super) cfg: BenchConfig,
    pub(super) shape: LoadShape,
    pub(super) dim: usize,
    pub(super) t0: Instant,
    pub(super) until: Instant,
    pub(super) calls: AtomicU64,
    /// Where resumable episodes fail over to.
    pub(super) fallbacks: Vec<crate::DiarClient>,
}

impl Run {
    /// Takes one call from the budget; false once time or calls ran out.
    pub(super) fn take(&self) -> bool {
        Instant::now() < self.until && self.calls.fetch_add(1, Ordering::Relaxed) < self.cfg.max_calls
    }

    pub(super) fn running(&self) -> bool {
        Instant::now() < self.until
    }

    pub(super) fn measuring(&self) -> bool {
        self.t0.elapsed() >= self.shape.warmup
    }

    /// When task `i` of `n` starts (spread over the ramp).
    pub(super) fn start_of(&self, i: u64, n: u64) -> Instant {
        self.t0 + self.shape.ramp.mul_f64(i as f64 / n.max(1) as f64)
    }

    pub(super) fn rng(&self, task: u64) -> StdRng {
        StdRng::seed_from_u64(self.cfg.seed ^ task.wrapping_mul(0x9E37_79B9_7F4A_7C15))
    }

    pub(super) fn start_request(&self, seed: u64) -> pb::StartEpisodeRequest {
        pb::StartEpisodeRequest {
            model: self.cfg.model.clone(),
            seed: Some(seed),
            options: Some(self.cfg.options.clone()),
            resumable: self.shape.resumable,
        }
    }

    /// Whether the `k`-th episode (0-based) of a task is abandoned.
    pub(super) fn abandons(&self, k: u64) -> bool {
        self.shape.abandon_every > 0 && k % self.shape.abandon_every == self.shape.abandon_every - 1
    }
}

/// Paces one task's steps at the configured rate (no-op in a closed loop).
pub(super) struct Pacer {
    period: Option<Duration>,
    next: Instant,
    /// The run's end: no slot waits past it.
    until: Instant,
}

impl Pacer {
    /// A pacer whose first slot falls at a random phase within one period (so tasks started
    /// together do not step in lockstep).
    pub(super) fn new(run: &Run, rng: &mut StdRng) -> Self {
        let period = run.shape.rate.filter(|r| *r > 0.0).map(|r| Duration::from_secs_f64(1.0 / r));
        let phase = period.map_or(Duration::ZERO, |p| p.mul_f64(rng.random_range(0.0..1.0)));
        Self { period, next: Instant::now() + phase, until: run.until }
    }

    /// Waits for the next slot, or for the run's end if that comes first, so a paced task does
    /// not sleep a whole period past the end of the run.
    pub(super) async fn tick(&mut self) {
        let Some(p) = self.period else { return };
        tokio::time::sleep_until(self.next.min(self.until).into()).await;
        self.next += p;
        let now = Instant::now();
        if self.next < now {
            self.next = now;
        }
    }
}
