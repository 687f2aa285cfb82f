//! `/metrics` after traffic: every documented name, no episode id in any label.

use diar_server::pb;

use super::harness::{OBS, TestServer, act, start_episode};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_after_traffic() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let id = start_episode(&mut c, 0, Default::default()).await;
    for _ in 0..3 {
        act(&mut c, &id, &OBS).await.unwrap();
    }
    let _ = act(&mut c, &id, &[0.0; 2]).await.unwrap_err();
    let plan = pb::PlanRequest { observation: OBS.to_vec(), ..Default::default() };
    c.plan(plan).await.unwrap();
    c.end_episode(pb::EndEpisodeRequest { episode_id: id.clone() }).await.unwrap();

    let (code, text) = server.http_get("/metrics").await;
    assert_eq!(code, 200);
    for want in [
        "diar_act_duration_seconds_bucket{replanned=\"true\"",
        "diar_act_duration_seconds_count{replanned=\"false\"} 2",
        "diar_plan_duration_seconds_count 1",
        "diar_replans_total{reason=\"start\"} 1",
        "diar_episodes_active 0",
        "diar_episodes_started_total 1",
        "diar_episodes_ended_total{reason=\"ended\"} 1",
        "diar_batch_size_bucket",
        "diar_queue_depth 0",
        "diar_requests_total{method=\"Act\",code=\"OK\"} 3",
        "diar_requests_total{method=\"Act\",code=\"INVALID_ARGUMENT\"} 1",
        "diar_requests_total{method=\"Plan\",code=\"OK\"} 1",
        "diar_requests_total{method=\"StartEpisode\",code=\"OK\"} 1",
        "diar_model_info{name=\"tiny\",version=\"0.0.0-random\"} 1",
        "diar_request_duration_seconds_bucket{method=\"Act\"",
        "diar_queue_duration_seconds_count",
        "diar_model_load_seconds_count 1",
        "# TYPE diar_act_duration_seconds histogram",
    ] {
        assert!(text.contains(want), "{want:?} missing from:\n{text}");
    }
    assert!(!text.contains(&id), "an episode id leaked into the metrics");
    assert_eq!(server.http_get("/nope").await.0, 404);
}
