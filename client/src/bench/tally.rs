//! [`Tally`]: what one task counted (latencies, calls, steps, errors by code, replans by
//! reason, episodes), merged into the run's total at the end.

use std::collections::BTreeMap;
use std::time::Duration;

use super::run::Run;
use crate::stats::Latencies;
use crate::{ClientError, pb, reason_name};

/// What one task counted.
#[derive(Default)]
pub(super) struct Tally {
    pub(super) lat: Latencies,
    pub(super) lat_replan: Latencies,
    pub(super) lat_plain: Latencies,
    /// Steps that moved their episode to another server (resumable episodes).
    pub(super) lat_failover: Latencies,
    pub(super) failovers: u64,
    /// Episodes that ended with a failed step (not counting the one a failover retried).
    pub(super) episodes_lost: u64,
    pub(super) calls: u64,
    pub(super) warmup_calls: u64,
    pub(super) steps: u64,
    pub(super) errors: BTreeMap<String, u64>,
    pub(super) replans: BTreeMap<&'static str, u64>,
    pub(super) batch_sum: u64,
    pub(super) episodes_started: u64,
    pub(super) episodes_done: u64,
    pub(super) episodes_abandoned: u64,
}

impl Tally {
    /// One failed call (counted as a call once the warm-up is over).
    pub(super) fn error(&mut self, run: &Run, e: &ClientError) {
        *self.errors.entry(e.code_name().to_string()).or_default() += 1;
        if run.measuring() {
            self.calls += 1;
        }
    }

    /// One answered step call (`rs`: its responses) that took `took`.
    pub(super) fn answered(&mut self, run: &Run, took: Duration, rs: &[pb::ActResponse]) {
        if !run.measuring() {
            self.warmup_calls += 1;
            return;
        }
        self.calls += 1;
        self.lat.push(took);
        if let [r] = rs {
            if r.replanned { self.lat_replan.push(took) } else { self.lat_plain.push(took) }
        }
        for r in rs {
            self.steps += 1;
            self.batch_sum += r.batch_size as u64;
            if r.replanned {
                *self.replans.entry(reason_name(r.replan_reason)).or_default() += 1;
            }
        }
    }

    /// One step that failed over to another server and was answered there after `took`.
    pub(super) fn failed_over(&mut self, took: Duration) {
        self.failovers += 1;
        self.lat_failover.push(took);
    }

    /// Adds another task's counts.
    pub(super) fn merge(&mut self, o: Tally) {
        self.lat.merge(o.lat);
        self.lat_replan.merge(o.lat_replan);
        self.lat_plain.merge(o.lat_plain);
        self.lat_failover.merge(o.lat_failover);
        self.failovers += o.failovers;
        self.episodes_lost += o.episodes_lost;
        self.calls += o.calls;
        self.warmup_calls += o.warmup_calls;
        self.steps += o.steps;
        for (k, v) in o.errors {
            *self.errors.entry(k).or_default() += v;
        }
        for (k, v) in o.replans {
            *self.replans.entry(k).or_default() += v;
        }
        self.batch_sum += o.batch_sum;
        self.episodes_started += o.episodes_started;
        self.episodes_done += o.episodes_done;
        self.episodes_abandoned += o.episodes_abandoned;
    }
}

