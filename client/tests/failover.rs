//! A resumable [`diar_client::Episode`] whose server goes away resumes on its fallback and decides
//! exactly what an uninterrupted episode decides; a plain episode does not fail over.

mod common;

use common::{TestServer, obs_at};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar_client::{ClientConfig, ClientError, pb};

fn quick() -> ClientConfig {
    ClientConfig { retries: 0, ..ClientConfig::default() }
}

/// What a step decided (everything but times, batch sizes and tokens).
fn decided(r: &pb::ActResponse) -> (Vec<f32>, i32, Option<f32>, Option<f32>, f32, u32, u64) {
    (r.action.clone(), r.replan_reason, r.v_current, r.v_future, r.q_best, r.plan_step, r.step)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_resumable_episode_fails_over_and_continues_exactly() {
    let shared = tempfile::tempdir().unwrap();
    write_random_bundle(&shared.path().join("tiny"), &RandomBundleSpec::tiny("tiny"), 7).unwrap();
    let key = shared.path().join("key");
    std::fs::write(&key, [7u8; 32]).unwrap();
    let configure = |cfg: &mut diar_server::Config| {
        cfg.models = Some(shared.path().to_path_buf());
        cfg.resume_key_file = Some(key.clone());
    };
    let a = TestServer::start(configure).await;
    let b = TestServer::start(configure).await;
    let (ca, cb) = (a.client(quick()), b.client(quick()));
    let start = common::start(3, "diar");

    let mut twin = cb.episode(start.clone()).await.unwrap();
    let mut want = Vec::new();
    for t in 0..24 {
        want.push(twin.act(&obs_at(t)).await.unwrap());
    }
    twin.end().await.unwrap();

    let mut ep = ca.resumable_episode(start.clone(), vec![cb.clone()]).await.unwrap();
    let mut plain = ca.episode(start).await.unwrap();
    assert!(!ep.resume_token().is_empty());
    for t in 0..10 {
        let r = ep.act(&obs_at(t)).await.unwrap();
        assert_eq!(decided(&r), decided(&want[t]));
        plain.act(&obs_at(t)).await.unwrap();
    }
    a.stop().await;
    let lost = plain.act(&obs_at(10)).await.unwrap_err();
    assert!(lost.server_lost(), "a plain episode does not move: {lost}");
    for t in 10..24 {
        let r = ep.act(&obs_at(t)).await.unwrap();
        assert_eq!(decided(&r), decided(&want[t]), "step {t} after the failover");
    }
    assert_eq!((ep.failovers(), ep.client().target()), (1, cb.target()));
    let summary = ep.end().await.unwrap();
    assert_eq!((summary.steps, summary.resumes), (24, 1));

    // With nowhere to go, the step fails with the lost server's error.
    let c = TestServer::start(configure).await;
    let mut alone = c.client(quick()).resumable_episode(common::start(4, "diar"), vec![]).await.unwrap();
    alone.act(&obs_at(0)).await.unwrap();
    c.stop().await;
    let e: ClientError = alone.act(&obs_at(1)).await.unwrap_err();
    assert!(e.server_lost(), "{e}");
    drop(b);
}
