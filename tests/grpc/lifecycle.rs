//! Health transitions, the idle TTL, graceful shutdown, and startup without a loadable bundle.

use std::time::{Duration, Instant};

use diar_server::pb;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;

use super::harness::{OBS, TestServer, act, assert_status, edit_manifest, heavy_options, start_episode, write_tiny};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_follows_loading_and_shutdown() {
    // A bundle whose warm-up is slow (its default plan is 4096 latents × 50 DDIM steps), so the loading
    // phase is observable.
    let dir = tempfile::tempdir().unwrap();
    let bundle = dir.path().join("slow");
    write_tiny(&bundle, "slow", 1);
    edit_manifest(&bundle, |m| {
        m["planner"]["num_samples"] = 4096.into();
        m["planner"]["sampler"] = serde_json::json!({"kind": "ddim", "steps": 50});
    });
    let mut server = TestServer::spawn(dir, |c| c.shutdown_grace = Duration::from_millis(400)).await;
    let until = Instant::now() + Duration::from_secs(5);
    let first = loop {
        match server.health("").await {
            Ok(s) => break s,
            Err(_) => assert!(Instant::now() < until, "health never answered"),
        }
    };
    assert_eq!(first, ServingStatus::NotServing, "NOT_SERVING while loading");
    assert_eq!(server.health("diar.v1.PolicyService").await.unwrap(), ServingStatus::NotServing);
    assert_eq!(server.http_get("/readyz").await.0, 503);
    let mut c = server.policy().await;
    assert_status(c.start_episode(pb::StartEpisodeRequest::default()).await, Code::Unavailable, "models are loading");

    server.wait_status("", ServingStatus::Serving).await;
    assert_eq!(server.health("diar.v1.PolicyService").await.unwrap(), ServingStatus::Serving);
    assert_eq!(server.health("diar.v1.AdminService").await.unwrap(), ServingStatus::Serving);
    assert_eq!(server.http_get("/readyz").await.0, 200);
    assert_eq!(server.http_get("/healthz").await.0, 200);
    let unknown = server.health("no.such.Service").await.unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);

    // Shutdown: NOT_SERVING (and no new episodes) during the grace period, then gone.
    let health = tonic_health::pb::health_client::HealthClient::new(server.channel().await);
    server.begin_stop();
    let mut h = health.clone();
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        let s = h.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.unwrap().into_inner();
        if s.status() == ServingStatus::NotServing {
            break;
        }
        assert!(Instant::now() < until, "never NOT_SERVING after the shutdown signal");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    assert_status(
        c.start_episode(pb::StartEpisodeRequest::default()).await,
        Code::Unavailable,
        "server is shutting down",
    );
    server.join().await.unwrap();
    assert!(tonic::transport::Channel::from_shared(server.url()).unwrap().connect().await.is_err(), "listener closed");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_episodes_expire() {
    let server = TestServer::start(|c| c.episode_ttl = Duration::from_millis(300)).await;
    let mut c = server.policy().await;
    let idle = start_episode(&mut c, 0, Default::default()).await;
    let busy = start_episode(&mut c, 1, Default::default()).await;
    act(&mut c, &idle, &OBS).await.unwrap();
    // `busy` acts every 100 ms for 900 ms (3 TTLs) and survives; `idle` does not.
    for _ in 0..9 {
        act(&mut c, &busy, &OBS).await.unwrap();
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
    assert_status(act(&mut c, &idle, &OBS).await, Code::NotFound, &format!("episode \"{idle}\" not found (expired"));
    act(&mut c, &busy, &OBS).await.unwrap();
    let (_, text) = server.http_get("/metrics").await;
    assert!(text.contains("diar_episodes_ended_total{reason=\"expired\"} 1"), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_in_flight_calls() {
    let mut server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let heavy = start_episode(&mut c, 0, heavy_options()).await;
    let streamed = start_episode(&mut c, 1, Default::default()).await;
    // An open stream, and a slow step in flight.
    let (tx, rx) = mpsc::channel(4);
    tx.send(pb::EpisodeRequest { episode_id: streamed, observation: OBS.to_vec(), ..Default::default() })
        .await
        .unwrap();
    let mut stream = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    assert_eq!(stream.message().await.unwrap().unwrap().step, 0);
    let mut c2 = c.clone();
    let slow = tokio::spawn(async move { act(&mut c2, &heavy, &OBS).await });
    tokio::time::sleep(Duration::from_millis(40)).await;
    let stop = Instant::now();
    let result = server.stop().await;
    assert!(result.is_ok(), "{result:?}");
    let answer = slow.await.unwrap();
    assert!(answer.is_ok(), "the in-flight step finished: {answer:?}");
    let ended = stream.message().await;
    assert_status(ended, Code::Unavailable, "server is shutting down");
    assert!(stop.elapsed() < Duration::from_secs(8), "drained well before the drain timeout");
    drop(tx);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn startup_fails_without_a_loadable_bundle() {
    let dir = tempfile::tempdir().unwrap();
    let mut server = TestServer::spawn(dir, |_| {}).await;
    let err = server.join().await.unwrap_err().to_string();
    assert!(err.contains("no model could be loaded"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("broken")).unwrap();
    std::fs::write(dir.path().join("broken/manifest.json"), "{ not json").unwrap();
    let mut server = TestServer::spawn(dir, |_| {}).await;
    let err = server.join().await.unwrap_err().to_string();
    assert!(err.contains("invalid manifest"), "{err}");

    let dir = tempfile::tempdir().unwrap();
    write_tiny(&dir.path().join("tiny"), "tiny", 1);
    let mut server = TestServer::spawn(dir, |c| c.default_model = Some("nope".into())).await;
    let err = server.join().await.unwrap_err().to_string();
    assert!(err.contains("the default model \"nope\" could not be loaded"), "{err}");
}
