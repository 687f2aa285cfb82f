use std::path::Path;

use super::*;
use crate::registry::load_model;

fn store() -> (EpisodeStore, Arc<EpisodeEntry>) {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/bundles/tiny");
    let model = Arc::new(load_model(&dir, false, &candle_core::Device::Cpu).unwrap());
    let store = EpisodeStore::new(4, Duration::from_secs(60), Metrics::new().unwrap());
    let options = model.planner.defaults().clone();
    let entry = store.start(model, options, 7, None).unwrap();
    (store, entry)
}

/// Decides one step the way the inference backend does.
fn decide(entry: &EpisodeEntry, obs: &[f32]) -> StepOutcome {
    let mut core = lock(&entry.core);
    let decision = core.episode.act(obs).unwrap();
    let out = StepOutcome {
        step: core.next_step() - 1,
        decision,
        server_time: Duration::ZERO,
        queue_time: Duration::ZERO,
        batch_size: 1,
        replayed: false,
        resume_token: None,
    };
    entry.record(&mut core, obs, out)
}

/// The `diar_episodes_active` sample in the exposition text.
fn active_gauge(metrics: &Metrics) -> f64 {
    let text = metrics.render();
    let line = text.lines().find(|l| l.starts_with("diar_episodes_active ")).expect("the gauge is exposed");
    line["diar_episodes_active ".len()..].trim().parse().unwrap()
}

#[test]
fn the_active_gauge_ends_at_the_table_size_under_concurrent_starts_ends_and_reaps() {
    // Regression: the gauge was *set* to the table size read under the lock, after the lock
    // was released; a start racing an end or a reap could so leave it at a stale value (1
    // with an empty table) until the next change, and the fault test that waits for 0 after
    // its load (grpc::faults::abandoned_episodes_under_load_are_reaped) timed out.
    let (_, entry) = store();
    let model = Arc::clone(&entry.model);
    let options = model.planner.defaults().clone();
    for round in 0..20 {
        let metrics = Metrics::new().unwrap();
        let store = EpisodeStore::new(10_000, Duration::from_millis(1), metrics.clone());
        std::thread::scope(|s| {
            for t in 0..4u64 {
                let (store, model, options) = (&store, &model, &options);
                s.spawn(move || {
                    for i in 0..200u64 {
                        let e = store.start(Arc::clone(model), options.clone(), t << 32 | i, None).unwrap();
                        match i % 3 {
                            0 => drop(store.remove(&e.id, "ended")),
                            1 => drop(store.reap()),
                            _ => {}
                        }
                    }
                });
            }
            s.spawn(|| {
                for _ in 0..400 {
                    store.reap();
                    std::thread::yield_now();
                }
            });
        });
        // Quiescent now: the gauge must say what the table holds.
        assert_eq!(active_gauge(&metrics), store.len() as f64, "round {round}: the gauge follows the table");
    }
}

#[test]
fn admission_computes_the_next_step_replays_the_last_and_refuses_the_rest() {
    let (store, entry) = store();
    let obs = entry.model.card().normalization.obs_mean.clone();
    let other: Vec<f32> = obs.iter().map(|x| x + 0.5).collect();
    let admit = |step, o: &[f32]| entry.admit(&lock(&entry.core), step, o);
    let refused = |a: Admission| match a {
        Admission::Reject(e) => e.to_string(),
        other => panic!("admitted: {other:?}"),
    };
    assert!(matches!(admit(None, &obs), Admission::Compute));
    assert!(matches!(admit(Some(0), &obs), Admission::Compute));
    assert!(refused(admit(Some(1), &obs)).contains("got 1, the episode's next step is 0"));

    let first = decide(&entry, &obs);
    assert_eq!(first.step, 0);
    assert_eq!(lock(&entry.stats).all.summary().count, 1);
    assert!(matches!(admit(Some(1), &obs), Admission::Compute));
    match admit(Some(0), &obs) {
        Admission::Replay(out) => {
            assert!(out.replayed && out.step == 0 && out.decision.action == first.decision.action)
        }
        other => panic!("not replayed: {other:?}"),
    }
    assert!(refused(admit(Some(0), &other)).contains("already decided for a different observation"));
    assert!(refused(admit(Some(5), &obs)).contains("expected 1 (the next step) or 0 (a retry of the last)"));

    store.remove(&entry.id, "ended");
    assert!(refused(admit(Some(1), &obs)).contains("not found (ended)"));
}
