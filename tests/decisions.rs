//! The shipped bundles decide as they did when `fixtures/decisions.json` was recorded: the same
//! re-plans (and reasons), the same plan steps, and actions / values within float rounding.
//!
//! The fixture was recorded with the code before the design round (commit 31e9dfe) by
//! `DIAR_RECORD_DECISIONS=1 cargo test --release -p diar-e2e -- decisions`, which rewrites it.
//! Each bundle runs two episodes (modes `diar` and `no_revaluation`, fixed seeds) over a fixed
//! open-loop trajectory that circles the maze's mean position, so V rises and falls and
//! revaluations happen, plus one stateless plan per bundle.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::Device;
use diar::Bundle;
use diar::planner::{Decision, EpisodeOptions, Mode, Planner, QAscent};
use serde_json::{Value, json};

const BUNDLES: [&str; 3] = ["maze2d-umaze", "maze2d-medium", "maze2d-large"];
const STEPS: usize = 40;

fn fixture() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/decisions.json")
}

/// Observation `t` of the trajectory: position on a circle of 0.8 std around the mean, velocity
/// its derivative (environment units).
fn observation(mean: &[f32], std: &[f32], t: usize) -> Vec<f32> {
    let th = t as f32 * 0.15;
    vec![
        mean[0] + 0.8 * std[0] * th.cos(),
        mean[1] + 0.8 * std[1] * th.sin(),
        -0.8 * std[0] * th.sin(),
        0.8 * std[1] * th.cos(),
    ]
}

fn decision_json(d: &Decision) -> Value {
    json!({
        "action": d.action,
        "replanned": d.replanned.map(|r| format!("{r:?}")),
        "resamples": d.resamples,
        "v_now": d.v_now,
        "v_future": d.v_future,
        "q_best": d.q_best,
        "plan_step": d.plan_step,
    })
}

fn record_bundle(name: &str) -> Value {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models").join(name);
    let bundle = Bundle::load(&dir, &Device::Cpu).expect("shipped bundle loads");
    let norm = bundle.manifest.normalization.clone();
    let planner = Arc::new(Planner::from_bundle(bundle).expect("planner"));
    // The planner settings the fixture was recorded with (the manifests' defaults then): n = 500,
    // no Q-ascent; the manifests' sampler, guidance, ranker and margin are unchanged since.
    let recorded = EpisodeOptions { num_samples: 500, q_ascent: QAscent::default(), mode: Mode::Diar, ..planner.defaults().clone() };
    let mut episodes = Vec::new();
    for (mode, seed) in [(Mode::Diar, 7u64), (Mode::NoRevaluation, 8)] {
        let opts = EpisodeOptions { mode, ..recorded.clone() };
        let mut ep = planner.start_episode(opts, seed).expect("episode");
        let steps: Vec<Value> = (0..STEPS)
            .map(|t| decision_json(&ep.act(&observation(&norm.obs_mean, &norm.obs_std, t)).expect("act")))
            .collect();
        episodes.push(json!({ "mode": format!("{mode:?}"), "seed": seed, "steps": steps }));
    }
    let obs = observation(&norm.obs_mean, &norm.obs_std, 3);
    let plan = planner.plan(&[obs.as_slice()], &recorded, &[11]).expect("plan").pop().expect("one plan");
    json!({
        "bundle": name,
        "episodes": episodes,
        "plan": {
            "best": plan.best,
            "q_best": plan.q_best,
            "v_future": plan.v_future,
            "predicted_future": plan.predicted_future,
            "first_action": plan.first_action,
        },
    })
}

fn close(what: &str, got: &Value, want: &Value) {
    match (got, want) {
        (Value::Number(g), Value::Number(w)) => {
            let (g, w) = (g.as_f64().unwrap(), w.as_f64().unwrap());
            assert!((g - w).abs() <= 1e-4 + 1e-4 * w.abs(), "{what}: got {g}, recorded {w}");
        }
        (Value::Array(g), Value::Array(w)) => {
            assert_eq!(g.len(), w.len(), "{what}: length");
            for (i, (g, w)) in g.iter().zip(w).enumerate() {
                close(&format!("{what}[{i}]"), g, w);
            }
        }
        (Value::Object(g), Value::Object(w)) => {
            assert_eq!(g.len(), w.len(), "{what}: keys");
            for (k, w) in w {
                close(&format!("{what}.{k}"), g.get(k).unwrap_or(&Value::Null), w);
            }
        }
        (g, w) => assert_eq!(g, w, "{what}"),
    }
}

#[test]
fn shipped_bundles_decide_as_recorded() {
    let got = Value::Array(BUNDLES.iter().map(|b| record_bundle(b)).collect());
    if std::env::var_os("DIAR_RECORD_DECISIONS").is_some() {
        std::fs::write(fixture(), serde_json::to_string_pretty(&got).unwrap()).unwrap();
        return;
    }
    let want: Value = serde_json::from_str(&std::fs::read_to_string(fixture()).expect("fixture present")).unwrap();
    close("decisions", &got, &want);
    // The trajectory must exercise every branch the comparison is meant to cover.
    let reasons: Vec<&str> = want
        .as_array()
        .unwrap()
        .iter()
        .flat_map(|b| b["episodes"].as_array().unwrap().iter())
        .flat_map(|e| e["steps"].as_array().unwrap().iter())
        .filter_map(|s| s["replanned"].as_str())
        .collect();
    for r in ["Start", "Horizon", "Revaluation"] {
        assert!(reasons.contains(&r), "the recorded trajectories never re-plan for {r}");
    }
}
