//! The typed client against an in-process diar-server: every RPC, the sessions, the error
//! mapping, retries, deadlines and tokens. Loopback only; every wait is bounded.

mod common;

use std::time::{Duration, Instant};

use common::{OBS, TestServer, closed_port, obs_at, start};
use diar_client::{BatchEpisodes, ClientConfig, ClientError, pb};
use diar_server::config::Secret;

fn quick() -> ClientConfig {
    ClientConfig { retries: 0, ..Default::default() }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn models_health_and_a_unary_episode() {
    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(ClientConfig::default());
    assert_eq!(c.health("").await.unwrap().as_str_name(), "SERVING");
    let lm = c.list_models().await.unwrap();
    assert_eq!(lm.default_model, "tiny");
    let m = c.get_model("").await.unwrap();
    assert_eq!((m.obs_dim, m.act_dim, m.horizon), (4, 2, 30));
    assert!(m.random_weights);

    let mut ep = c.episode(start(11, "no_revaluation")).await.unwrap();
    assert_eq!(ep.started.seed, 11);
    let mut reasons = vec![];
    for t in 0..35 {
        let r = ep.act(&obs_at(t)).await.unwrap();
        assert_eq!(r.step, t as u64);
        assert_eq!(r.action.len(), 2);
        reasons.push(diar_client::reason_name(r.replan_reason));
    }
    assert_eq!(reasons[0], "start");
    assert_eq!(reasons[30], "horizon");
    assert_eq!(reasons.iter().filter(|r| **r != "none").count(), 2);
    assert_eq!(ep.summary().await.unwrap().steps, 35);
    let id = ep.id.clone();
    let s = ep.end().await.unwrap();
    assert_eq!((s.steps, s.replans), (35, 2));
    assert!(matches!(c.get_episode(&id).await, Err(ClientError::NotFound { .. })));

    let plan = c
        .plan(pb::PlanRequest { observation: OBS.to_vec(), top_k: Some(3), seed: Some(1), ..Default::default() })
        .await
        .unwrap();
    assert_eq!(plan.candidates.len(), 3);
    assert_eq!(plan.first_action.len(), 2);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn status_codes_map_to_error_variants() {
    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(quick());
    let ep = c.start_episode(start(1, "diar")).await.unwrap();
    let id = ep.episode_id.clone();

    let e = c.act(pb::ActRequest { episode_id: id.clone(), observation: vec![0.1, 0.2, 0.3], step: None }, None).await.unwrap_err();
    assert!(matches!(e, ClientError::InvalidArgument { method: "Act", .. }), "{e}");
    assert_eq!(e.field(), Some("observation"));
    assert_eq!(e.code(), Some(tonic::Code::InvalidArgument));
    assert!(e.to_string().contains("has 3 values"), "{e}");

    let e = c.act(pb::ActRequest { episode_id: id.clone(), observation: vec![0.0, f32::NAN, 0.0, 0.0], step: None }, None).await.unwrap_err();
    assert_eq!(e.field(), Some("observation[1]"), "{e}");

    let e = c.act(pb::ActRequest { episode_id: "nope".into(), observation: OBS.to_vec(), step: None }, None).await.unwrap_err();
    assert!(matches!(e, ClientError::NotFound { .. }), "{e}");
    assert!(matches!(c.get_model("nope").await, Err(ClientError::NotFound { .. })));
    let bad = pb::StartEpisodeRequest { options: Some(pb::EpisodeOptions { num_samples: Some(0), ..Default::default() }), ..Default::default() };
    let e = c.start_episode(bad).await.unwrap_err();
    assert!(e.field().is_some_and(|f| f.contains("num_samples")), "{e}");

    // Step indices: a repeat is a replay, a gap is FAILED_PRECONDITION.
    let r0 = c.act(pb::ActRequest { episode_id: id.clone(), observation: OBS.to_vec(), step: Some(0) }, None).await.unwrap();
    let again = c.act(pb::ActRequest { episode_id: id.clone(), observation: OBS.to_vec(), step: Some(0) }, None).await.unwrap();
    assert!(again.replayed && again.action == r0.action);
    let e = c.act(pb::ActRequest { episode_id: id.clone(), observation: OBS.to_vec(), step: Some(7) }, None).await.unwrap_err();
    assert!(matches!(e, ClientError::FailedPrecondition { .. }), "{e}");
    c.end_episode(&id).await.unwrap();

    // A per-call deadline far below one heavy plan.
    let heavy = pb::StartEpisodeRequest {
        seed: Some(2),
        options: Some(pb::EpisodeOptions {
            num_samples: Some(4096),
            sampler: Some("ddpm".into()),
            extra_steps: Some(50),
            mode: Some("no_revaluation".into()),
            ..Default::default()
        }),
        ..Default::default()
    };
    let h = c.start_episode(heavy).await.unwrap();
    let e = c
        .act(pb::ActRequest { episode_id: h.episode_id.clone(), observation: OBS.to_vec(), step: Some(0) }, Some(Duration::from_millis(5)))
        .await
        .unwrap_err();
    assert!(matches!(e, ClientError::DeadlineExceeded { .. }), "{e}");
    let _ = c.end_episode(&h.episode_id).await;
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unavailable_is_retried_with_backoff() {
    let cfg = ClientConfig {
        retries: 3,
        backoff: Duration::from_millis(40),
        max_backoff: Duration::from_millis(200),
        deadline: Some(Duration::from_secs(2)),
        ..Default::default()
    };
    let c = diar_client::DiarClient::connect_lazy(&format!("127.0.0.1:{}", closed_port()), cfg).unwrap();
    let t0 = Instant::now();
    let e = c.list_models().await.unwrap_err();
    let took = t0.elapsed();
    assert!(matches!(e, ClientError::Unavailable { method: "ListModels", .. }), "{e}");
    // Sleeps of 20-40, 40-80 and 80-160 ms.
    assert!(took >= Duration::from_millis(140) && took < Duration::from_secs(10), "{took:?}");
    let e = c.wait_for_serving(Duration::from_millis(200)).await.unwrap_err();
    assert!(e.to_string().contains("not SERVING"), "{e}");
    assert!(matches!(diar_client::DiarClient::connect_lazy("not a uri\n", ClientConfig::default()), Err(ClientError::InvalidTarget { .. })));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_session_matches_unary_and_ends_on_finish() {
    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(ClientConfig::default());
    let mut ep = c.episode(start(5, "diar")).await.unwrap();
    let mut unary = vec![];
    for t in 0..40 {
        unary.push(ep.act(&obs_at(t)).await.unwrap().action);
    }
    ep.end().await.unwrap();

    let mut s = c.stream(start(5, "diar"), None).await.unwrap();
    assert!(s.episode_id.is_none());
    let mut streamed = vec![];
    for t in 0..40 {
        let r = s.act(&obs_at(t)).await.unwrap();
        assert_eq!(r.step, t as u64);
        streamed.push(r.action);
    }
    assert_eq!(streamed, unary);
    let id = s.episode_id.clone().unwrap();
    let summary = s.finish().await.unwrap().unwrap();
    assert_eq!((summary.steps, summary.episode_id.as_str()), (40, id.as_str()));
    assert!(matches!(c.get_episode(&id).await, Err(ClientError::NotFound { .. })));

    // Errors end the stream with the server's status.
    let mut s = c.stream(start(6, "diar"), None).await.unwrap();
    s.act(&OBS).await.unwrap();
    let e = s.act(&[0.0, 0.0]).await.unwrap_err();
    assert!(matches!(e, ClientError::InvalidArgument { method: "StreamEpisode", .. }), "{e}");
    assert!(s.act(&OBS).await.is_err());
    let mut s = c.stream(pb::StartEpisodeRequest { model: "nope".into(), ..Default::default() }, None).await.unwrap();
    assert!(matches!(s.act(&OBS).await, Err(ClientError::NotFound { .. })));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn batch_episodes() {
    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(ClientConfig::default());
    let mut b = BatchEpisodes::start(&c, start(0, "no_revaluation"), &[Some(1), Some(2), Some(3)]).await.unwrap();
    assert_eq!(b.len(), 3);
    for t in 0..31 {
        let obs: Vec<Vec<f32>> = (0..3).map(|i| obs_at(t + i)).collect();
        let rs = b.act(&obs).await.unwrap();
        assert_eq!(rs.iter().map(|r| r.episode_id.clone()).collect::<Vec<_>>(), b.ids);
        assert!(rs.iter().all(|r| r.step == t as u64));
        if t == 30 {
            assert!(rs.iter().all(|r| r.replan_reason == pb::ReplanReason::Horizon as i32));
        }
    }
    let old = b.ids[1].clone();
    b.restart(1, Some(9)).await.unwrap();
    assert_eq!(b.steps, vec![31, 0, 31]);
    let rs = b.act(&vec![OBS.to_vec(); 3]).await.unwrap();
    assert_eq!(rs[1].replan_reason, pb::ReplanReason::Start as i32);
    assert!(b.act(&vec![OBS.to_vec(); 2]).await.is_err());
    let sums = b.end().await.unwrap();
    assert_eq!(sums.iter().map(|s| s.steps).collect::<Vec<_>>(), vec![32, 1, 32]);
    assert!(matches!(c.get_episode(&old).await, Err(ClientError::NotFound { .. })));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_token() {
    let srv = TestServer::start(|cfg| cfg.auth_token = Some(Secret::new("s3cret"))).await;
    let anon = srv.client(quick());
    assert_eq!(anon.health("").await.unwrap().as_str_name(), "SERVING");
    assert!(matches!(anon.list_models().await, Err(ClientError::Unauthenticated { .. })));
    let bad = srv.client(ClientConfig { token: Some("wrong".into()), ..quick() });
    assert!(matches!(bad.start_episode(start(0, "diar")).await, Err(ClientError::Unauthenticated { .. })));
    let ok = srv.client(ClientConfig { token: Some("s3cret".into()), ..quick() });
    assert_eq!(ok.list_models().await.unwrap().default_model, "tiny");
    let mut s = ok.stream(start(0, "diar"), None).await.unwrap();
    s.act(&OBS).await.unwrap();
    s.finish().await.unwrap();
    let rel = ok.reload_models().await.unwrap();
    assert_eq!(rel.results.len(), 1);
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_paced_bench_ends_with_its_duration_and_reports_the_offered_rate() {
    use diar_client::bench::{BenchConfig, BenchMode, LoadShape, Probes, bench_with};

    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(quick());
    // 1 step/s per episode: each of 4 episodes steps at a random phase in the first second and
    // then every second, so 2.5 s hold 8-12 steps. A task asleep until its next slot must not
    // stretch the run (or the window the rate is computed over) by up to a period.
    let cfg = BenchConfig {
        model: String::new(),
        options: pb::EpisodeOptions::default(),
        episodes: 4,
        duration: Duration::from_millis(2500),
        steps_per_episode: 100,
        max_calls: 1000,
        mode: BenchMode::Unary,
        seed: 3,
    };
    let shape = LoadShape { rate: Some(1.0), ..Default::default() };
    let r = bench_with(&c, cfg, shape, Probes::default()).await.unwrap();
    assert_eq!(r["errors"], 0, "{r}");
    assert!(r["wall_s"].as_f64().unwrap() < 2.9, "{r}");
    let steps = r["steps"].as_u64().unwrap();
    assert!((8..=12).contains(&steps), "{r}");
    let rate = r["steps_per_s"].as_f64().unwrap();
    assert!((rate - steps as f64 / 2.5).abs() < 0.2, "{r}");
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bench_and_replay_library_calls() {
    use diar_client::bench::{BenchConfig, BenchMode, bench};
    use diar_client::dataset::Dataset;
    use diar_client::replay::{ReplayConfig, replay};

    let srv = TestServer::start(|_| {}).await;
    let c = srv.client(quick());
    for mode in [BenchMode::Unary, BenchMode::Stream, BenchMode::Batch] {
        let cfg = BenchConfig {
            model: String::new(),
            options: pb::EpisodeOptions::default(),
            episodes: 3,
            duration: Duration::from_secs(5),
            steps_per_episode: 20,
            max_calls: 90,
            mode,
            seed: 1,
        };
        let r = bench(&c, cfg).await.unwrap();
        assert_eq!(r["errors"], 0, "{r}");
        assert_eq!(r["calls"], 90, "{mode:?}: {r}");
        let per_call = if mode == BenchMode::Batch { 3 } else { 1 };
        assert_eq!(r["steps"], 90 * per_call, "{r}");
        assert!(r["latency"]["p99_ms"].as_f64().unwrap() >= r["latency"]["p50_ms"].as_f64().unwrap());
        assert!(r["episodes_completed"].as_u64().unwrap() >= 3, "{r}");
    }

    let n = 50;
    let ds = Dataset {
        obs_dim: 4,
        act_dim: 2,
        observations: (0..n).flat_map(obs_at).collect(),
        actions: (0..n).flat_map(|t| [0.5, if t % 2 == 0 { -0.5 } else { 0.5 }]).collect(),
        ends: (0..n).map(|t| t == 19).collect(),
    };
    for stream in [true, false] {
        let cfg = ReplayConfig {
            model: String::new(),
            options: pb::EpisodeOptions::default(),
            seed: Some(0),
            episodes: 5,
            max_steps: 25,
            offset: 0,
            tol: 0.25,
            stream,
            step_timeout: None,
        };
        let r = replay(&c, &ds, &cfg).await.unwrap();
        assert_eq!(r["episodes"], 2, "{r}");
        assert_eq!(r["agreement"]["steps"], 20 + 25);
        let w = r["agreement"]["within_tol"].as_f64().unwrap();
        assert!((0.0..=1.0).contains(&w));
        assert_eq!(r["per_episode"][0]["rows"], 20);
    }
    srv.stop().await;
}
