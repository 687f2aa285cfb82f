//! The benchmark's report: [`report`] assembles the JSON (configuration, throughput, latency
//! percentiles, errors, replans, the probes' series), [`format`] renders it as text lines.

use serde_json::{Value, json};

use super::probe::{Series, series_json};
use super::run::Run;
use super::tally::Tally;
use super::BenchMode;
use crate::pb;
use crate::stats::summary_json;

/// The JSON report of a finished run.
pub(super) fn report(
    run: &Run,
    info: &pb::ModelInfo,
    total: &Tally,
    load_s: f64,
    series: &Series,
    settle_s: Option<f64>,
    end_metrics: Value,
) -> Value {
    let (cfg, shape) = (&run.cfg, &run.shape);
    // The measured window ends with the run (calls still in flight then are counted; tasks that
    // take longer to wind down do not stretch it).
    let measured_s = (load_s.min(cfg.duration.as_secs_f64()) - shape.warmup.as_secs_f64()).max(1e-9);
    let errors: u64 = total.errors.values().sum();
    json!({
        "target": run.target,
        "model": {"name": info.name, "version": info.version, "random_weights": info.random_weights},
        "mode": cfg.mode.name(),
        "episodes_at_once": cfg.episodes,
        "steps_per_episode": cfg.steps_per_episode,
        "rate_per_episode": shape.rate,
        "ramp_s": shape.ramp.as_secs_f64(),
        "warmup_s": shape.warmup.as_secs_f64(),
        "connections": shape.connections,
        "group": if cfg.mode == BenchMode::Batch { Value::from(if shape.group == 0 { cfg.episodes } else { shape.group }) } else { Value::Null },
        "duration_s": cfg.duration.as_secs_f64(),
        "max_calls": cfg.max_calls,
        "wall_s": load_s,
        "measured_s": measured_s,
        "calls": total.calls,
        "warmup_calls": total.warmup_calls,
        "steps": total.steps,
        "episodes_started": total.episodes_started,
        "episodes_completed": total.episodes_done,
        "episodes_abandoned": total.episodes_abandoned,
        "calls_per_s": total.calls as f64 / measured_s,
        "steps_per_s": total.steps as f64 / measured_s,
        "latency": summary_json(&total.lat),
        "latency_replan": summary_json(&total.lat_replan),
        "latency_plain": summary_json(&total.lat_plain),
        "resumable": shape.resumable,
        "failovers": total.failovers,
        "latency_failover": summary_json(&total.lat_failover),
        "episodes_lost": total.episodes_lost,
        "errors": errors,
        "errors_by_code": total.errors,
        "replans": total.replans,
        "mean_server_batch": if total.steps > 0 { Value::from(total.batch_sum as f64 / total.steps as f64) } else { Value::Null },
        "server": series_json(series),
        "settle_s": settle_s,
        "metrics_end": end_metrics,
    })
}

/// The human-readable lines for a [`bench`] report.
pub fn format(r: &Value) -> String {
    let f = |v: &Value| v.as_f64().unwrap_or(0.0);
    let rate = r["rate_per_episode"].as_f64().map_or("closed loop".to_string(), |x| format!("{x} steps/s per episode"));
    let mut s = format!(
        "bench {} ({}): {} episodes at once, {} steps each, {}, {:.1} s ({:.1} s measured)\n",
        r["target"].as_str().unwrap_or("?"),
        r["mode"].as_str().unwrap_or("?"),
        r["episodes_at_once"],
        r["steps_per_episode"],
        rate,
        f(&r["wall_s"]),
        f(&r["measured_s"]),
    );
    s += &format!(
        "calls {}  steps {}  episodes started {} completed {} abandoned {}  throughput {:.1} calls/s, {:.1} steps/s  mean server batch {}\n",
        r["calls"],
        r["steps"],
        r["episodes_started"],
        r["episodes_completed"],
        r["episodes_abandoned"],
        f(&r["calls_per_s"]),
        f(&r["steps_per_s"]),
        r["mean_server_batch"].as_f64().map(|b| format!("{b:.2}")).unwrap_or("-".into()),
    );
    let keys = [("per call", "latency"), ("re-plans", "latency_replan"), ("plain", "latency_plain"), ("failover", "latency_failover")];
    for (label, key) in keys {
        if let Some(l) = r[key].as_object() {
            s += &format!(
                "latency {label}: p50 {:.3} ms  p90 {:.3} ms  p99 {:.3} ms  max {:.3} ms\n",
                f(&l["p50_ms"]),
                f(&l["p90_ms"]),
                f(&l["p99_ms"]),
                f(&l["max_ms"])
            );
        }
    }
    s += &format!("errors {}: {}\nreplans: {}\n", r["errors"], r["errors_by_code"], r["replans"]);
    if r["resumable"].as_bool() == Some(true) {
        s += &format!("resumable: failovers {}  episodes lost {}\n", r["failovers"], r["episodes_lost"]);
    }
    let srv = &r["server"];
    if let Some(m) = srv["rss_kib"].as_object() {
        s += &format!(
            "server RSS: first {} KiB  max {} KiB  last {} KiB  growth after the first quarter {} KiB\n",
            m["first"], m["max"], m["last"], m["growth_after_first_quarter"]
        );
    }
    if let Some(a) = srv["episodes_active"].as_object() {
        s += &format!(
            "server episodes_active: max {}  at the end {}  (settled to 0 in {} s)\n",
            a["max"],
            r["metrics_end"]["episodes_active"],
            r["settle_s"].as_f64().map_or("-".into(), |x| format!("{x:.2}"))
        );
    }
    s
}
