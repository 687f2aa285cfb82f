//! Bundles of other benchmarks' shapes served and stepped end to end: the committed AntMaze-shaped
//! fixture (`tests/fixtures/bundles/tiny-antmaze`: 29-dim observations, 8-dim actions, H = 20)
//! through every transport, with its bounds and its dimension errors; the kitchen-shaped one
//! (`tests/fixtures/bundles/tiny-kitchen`: 60-dim observations, 9-dim actions, H = 20) likewise.

use std::path::Path;

use diar_server::pb;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;

use super::harness::TestServer;

/// A server over a copy of the committed fixture `name`.
async fn serve_fixture(name: &str) -> TestServer {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/bundles").join(name);
    let dir = tempfile::tempdir().unwrap();
    let dst = dir.path().join(name);
    std::fs::create_dir_all(&dst).unwrap();
    for f in std::fs::read_dir(&src).unwrap() {
        let f = f.unwrap();
        std::fs::copy(f.path(), dst.join(f.file_name())).unwrap();
    }
    let s = TestServer::spawn(dir, |_| {}).await;
    s.wait_status("", tonic_health::pb::health_check_response::ServingStatus::Serving).await;
    s
}

/// An ant-like observation at step `t`: torso near the start, upright, joints moving.
fn ant_obs(t: usize) -> Vec<f32> {
    (0..29).map(|i| 0.1 * ((t * 7 + i) as f32 * 0.3).sin() + if i == 2 { 0.55 } else { 0.0 }).collect()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_antmaze_shaped_bundle_serves_29_in_8_out_on_every_transport() {
    let server = serve_fixture("tiny-antmaze").await;
    let mut c = server.policy().await;
    let info = c.get_model(pb::GetModelRequest { name: "tiny-antmaze".into() }).await.unwrap().into_inner();
    assert_eq!((info.obs_dim, info.act_dim, info.horizon), (29, 8, 20));

    let start = pb::StartEpisodeRequest { model: "tiny-antmaze".into(), seed: Some(3), ..Default::default() };
    let id = c.start_episode(start.clone()).await.unwrap().into_inner().episode_id;
    let mut unary = Vec::new();
    for t in 0..45 {
        let r = c.act(pb::ActRequest { episode_id: id.clone(), observation: ant_obs(t), step: Some(t as u64) });
        let r = r.await.unwrap().into_inner();
        assert_eq!(r.action.len(), 8);
        for (a, (lo, hi)) in r.action.iter().zip(info.action_low.iter().zip(&info.action_high)) {
            assert!(a.is_finite() && lo <= a && a <= hi, "action {a} outside [{lo}, {hi}]");
        }
        unary.push(r);
    }
    // The 20-step skills: a horizon re-plan at steps 20 and 40 at the latest.
    let horizon = unary.iter().filter(|r| r.replan_reason() == pb::ReplanReason::Horizon).count();
    assert!(unary.iter().all(|r| r.plan_step < 20) && horizon + unary.iter().filter(|r| r.replanned).count() >= 2);

    // The same episode over a stream and over ActBatch decides the same actions.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(pb::EpisodeRequest { start: Some(start.clone()), observation: ant_obs(0), ..Default::default() })
        .await
        .unwrap();
    let mut answers = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    let ids: Vec<String> = {
        let mut v = Vec::new();
        for _ in 0..2 {
            v.push(c.start_episode(start.clone()).await.unwrap().into_inner().episode_id);
        }
        v
    };
    for (t, want) in unary.iter().enumerate().take(25) {
        if t > 0 {
            tx.send(pb::EpisodeRequest { observation: ant_obs(t), ..Default::default() }).await.unwrap();
        }
        let r = answers.next().await.unwrap().unwrap();
        assert_eq!(r.action, want.action, "stream step {t}");
        let requests = ids
            .iter()
            .map(|id| pb::ActRequest { episode_id: id.clone(), observation: ant_obs(t), step: Some(t as u64) })
            .collect();
        let b = c.act_batch(pb::ActBatchRequest { requests }).await.unwrap().into_inner();
        assert!(b.responses.iter().all(|r| r.action == want.action), "batch step {t}");
    }

    // A maze2d-sized observation is refused by name.
    let e = c.act(pb::ActRequest { episode_id: id, observation: vec![0.0; 4], step: None }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().starts_with("observation: has 4 values, the model expects 29"), "{}", e.message());
}

/// A kitchen-like observation at step `t`: robot joints near the reset posture and moving, objects
/// near rest, and kitchen-complete's goal vector at [30, 60).
fn kitchen_obs(t: usize) -> Vec<f32> {
    let mut o: Vec<f32> = (0..30).map(|i| 0.05 * ((t * 5 + i) as f32 * 0.2).sin()).collect();
    let mut goal = vec![0.0f32; 30];
    for (i, g) in [(17, -0.69), (18, -0.05), (19, 0.37), (22, -0.75), (23, -0.23), (24, 0.75), (25, 1.62), (26, 0.99), (29, -0.06)] {
        goal[i] = g;
    }
    o.extend(goal);
    o
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_kitchen_shaped_bundle_serves_60_in_9_out_on_unary_stream_and_batch() {
    let server = serve_fixture("tiny-kitchen").await;
    let mut c = server.policy().await;
    let info = c.get_model(pb::GetModelRequest { name: "tiny-kitchen".into() }).await.unwrap().into_inner();
    assert_eq!((info.obs_dim, info.act_dim, info.horizon), (60, 9, 20));

    let start = pb::StartEpisodeRequest { model: "tiny-kitchen".into(), seed: Some(5), ..Default::default() };
    let id = c.start_episode(start.clone()).await.unwrap().into_inner().episode_id;
    let mut unary = Vec::new();
    for t in 0..45 {
        let r = c.act(pb::ActRequest { episode_id: id.clone(), observation: kitchen_obs(t), step: Some(t as u64) });
        let r = r.await.unwrap().into_inner();
        assert_eq!(r.action.len(), 9);
        for (a, (lo, hi)) in r.action.iter().zip(info.action_low.iter().zip(&info.action_high)) {
            assert!(a.is_finite() && lo <= a && a <= hi, "action {a} outside [{lo}, {hi}]");
        }
        unary.push(r);
    }
    assert!(unary.iter().all(|r| r.plan_step < 20));
    assert!(unary.iter().filter(|r| r.replanned).count() >= 3, "45 steps of 20-step skills re-plan at least 3 times");

    // A stream and ActBatch over the same seed decide the same actions as the unary episode.
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(pb::EpisodeRequest { start: Some(start.clone()), observation: kitchen_obs(0), ..Default::default() })
        .await
        .unwrap();
    let mut answers = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    let batch_id = c.start_episode(start.clone()).await.unwrap().into_inner().episode_id;
    for (t, want) in unary.iter().enumerate().take(25) {
        if t > 0 {
            tx.send(pb::EpisodeRequest { observation: kitchen_obs(t), ..Default::default() }).await.unwrap();
        }
        let r = answers.next().await.unwrap().unwrap();
        assert_eq!(r.action, want.action, "stream step {t}");
        let requests =
            vec![pb::ActRequest { episode_id: batch_id.clone(), observation: kitchen_obs(t), step: Some(t as u64) }];
        let b = c.act_batch(pb::ActBatchRequest { requests }).await.unwrap().into_inner();
        assert_eq!(b.responses[0].action, want.action, "batch step {t}");
    }

    // Gymnasium-Robotics' 59-dim FrankaKitchen observation is refused by name, and the episode goes on.
    let e = c.act(pb::ActRequest { episode_id: id.clone(), observation: vec![0.0; 59], step: None }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().starts_with("observation: has 59 values, the model expects 60"), "{}", e.message());
    let r = c.act(pb::ActRequest { episode_id: id, observation: kitchen_obs(45), step: Some(45) }).await.unwrap();
    assert_eq!(r.into_inner().action.len(), 9);
}
