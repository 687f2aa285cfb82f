//! SIGTERM under load against the real `diar-server` binary (`CARGO_BIN_EXE_diar-server`, so
//! cargo builds it fresh for this test): health turns NOT_SERVING, new calls are UNAVAILABLE,
//! the calls in flight finish, and the process exits 0 well within the drain timeout.
//!
//! Loopback only (port 0, the address read from the server's JSON log); every wait is bounded
//! and the child is killed if the test fails.

#![cfg(unix)]

mod common;

use std::time::{Duration, Instant};

use common::{Server, spawn};

use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar_server::pb;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tonic::Code;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

const OBS: [f32; 4] = [0.1, -0.2, 0.3, 0.05];
const DRAIN_TIMEOUT_S: u64 = 8;

fn start(models: &std::path::Path) -> Server {
    let drain = format!("{DRAIN_TIMEOUT_S}s");
    spawn(models, &["--no-metrics", "--shutdown-grace", "300ms", "--drain-timeout", &drain])
}

/// Options that make every re-plan slow (4096 latents × 50 DDIM steps: about 0.3 s in release).
fn heavy() -> pb::EpisodeOptions {
    pb::EpisodeOptions {
        num_samples: Some(4096),
        sampler: Some("ddim".into()),
        sampler_steps: Some(50),
        mode: Some("no_revaluation".into()),
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigterm_under_load_drains_and_exits_zero() {
    let dir = tempfile::tempdir().unwrap();
    write_random_bundle(&dir.path().join("tiny"), &RandomBundleSpec::tiny("tiny"), 7).unwrap();
    let mut server = start(dir.path());
    let listening =
        server.wait_line("gRPC listening (NOT_SERVING until the models are loaded)", Duration::from_secs(20));
    let addr = listening["addr"].as_str().expect("addr in the log").to_string();
    server.wait_line("SERVING", Duration::from_secs(60));
    let channel = Channel::from_shared(format!("http://{addr}")).unwrap().connect().await.unwrap();
    let mut c = PolicyServiceClient::new(channel.clone());
    let mut health = HealthClient::new(channel.clone());

    // Load: four slow re-plans and a stream of quick steps, in flight when the signal lands.
    let mut slow = Vec::new();
    for seed in 0..4u64 {
        let id = c
            .start_episode(pb::StartEpisodeRequest { seed: Some(seed), options: Some(heavy()), ..Default::default() })
            .await
            .unwrap()
            .into_inner()
            .episode_id;
        let mut c = c.clone();
        slow.push(tokio::spawn(async move {
            c.act(pb::ActRequest { episode_id: id, observation: OBS.to_vec(), step: Some(0) }).await
        }));
    }
    let quick_id = c.start_episode(pb::StartEpisodeRequest::default()).await.unwrap().into_inner().episode_id;
    let quick = {
        let mut c = c.clone();
        tokio::spawn(async move {
            let (mut ok, mut refused) = (0u32, 0u32);
            for _ in 0..2000 {
                let r = c.act(pb::ActRequest { episode_id: quick_id.clone(), observation: OBS.to_vec(), step: None });
                match r.await {
                    Ok(_) => ok += 1,
                    Err(s) => {
                        refused += 1;
                        if refused > 3 {
                            break;
                        }
                        assert!(
                            matches!(s.code(), Code::Unavailable | Code::Cancelled),
                            "a step after SIGTERM is refused or cut, not {s:?}"
                        );
                    }
                }
            }
            (ok, refused)
        })
    };
    tokio::time::sleep(Duration::from_millis(60)).await;

    let signalled = Instant::now();
    server.signal("-TERM");
    // NOT_SERVING during the grace period; no new episodes.
    let until = Instant::now() + Duration::from_secs(3);
    loop {
        let s = health.check(HealthCheckRequest { service: String::new() }).await.unwrap().into_inner().status();
        if s == ServingStatus::NotServing {
            break;
        }
        assert!(Instant::now() < until, "health still {s:?} after SIGTERM");
        tokio::time::sleep(Duration::from_millis(5)).await;
    }
    let refused = c.start_episode(pb::StartEpisodeRequest::default()).await.unwrap_err();
    assert_eq!(refused.code(), Code::Unavailable, "{refused:?}");
    assert!(refused.message().starts_with("server is shutting down"), "{}", refused.message());
    let plan = c.plan(pb::PlanRequest { observation: OBS.to_vec(), ..Default::default() }).await.unwrap_err();
    assert_eq!(plan.code(), Code::Unavailable);

    // Every call in flight at the signal finishes with an answer.
    for h in slow {
        let r = h.await.unwrap();
        assert!(r.is_ok(), "an in-flight re-plan was cut: {r:?}");
    }
    let code = server.wait_exit(Duration::from_secs(DRAIN_TIMEOUT_S + 5));
    let took = signalled.elapsed();
    assert_eq!(code, Some(0), "exit code");
    assert!(took < Duration::from_secs(DRAIN_TIMEOUT_S), "drained in {took:?}, the timeout is {DRAIN_TIMEOUT_S} s");
    server.wait_line("stopped", Duration::from_secs(1));
    let (ok, _) = quick.await.unwrap();
    assert!(ok > 0, "the quick steps ran before the signal");
    // The listener is closed.
    let again = Channel::from_shared(format!("http://{addr}")).unwrap().connect_timeout(Duration::from_secs(1));
    assert!(again.connect().await.is_err(), "still accepting connections after exit");
}
