//! Every PolicyService RPC on the happy path, reflection, request coalescing, step replays.

use std::time::Duration;

use diar_server::pb;
use diar_server::pb::ReplanReason;
use tokio_stream::StreamExt;

use super::harness::{OBS, TestServer, act, plain_options, spawn_acts, start_episode};

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn list_and_get_model() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let list = c.list_models(pb::ListModelsRequest {}).await.unwrap().into_inner();
    assert_eq!(list.default_model, "tiny");
    assert_eq!(list.models.len(), 1);
    let m = &list.models[0];
    assert_eq!((m.name.as_str(), m.version.as_str()), ("tiny", "0.0.0-random"));
    assert_eq!((m.obs_dim, m.act_dim, m.horizon, m.latent_dim, m.diffusion_steps), (4, 2, 30, 16, 50));
    assert_eq!((m.action_low.clone(), m.action_high.clone()), (vec![-1.0; 2], vec![1.0; 2]));
    assert!(m.is_default && m.random_weights);
    assert_eq!(m.manifest_sha256.len(), 64);
    let d = m.defaults.clone().unwrap();
    assert_eq!(d.num_samples, Some(16));
    assert_eq!(d.sampler.as_deref(), Some("ddim"));
    assert_eq!(d.sampler_steps, Some(10));
    assert_eq!(d.mode.as_deref(), Some("diar"));
    assert_eq!(d.guidance_weight, Some(0.0));
    assert!(d.max_resamples.is_some() && d.check_after_plan.is_some() && d.revaluation_margin.is_some());

    let by_default = c.get_model(pb::GetModelRequest { name: String::new() }).await.unwrap().into_inner();
    let by_name = c.get_model(pb::GetModelRequest { name: "tiny".into() }).await.unwrap().into_inner();
    assert_eq!(by_default, by_name);
    assert_eq!(&by_name, m);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn episode_round_trip() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let started = c
        .start_episode(pb::StartEpisodeRequest { model: "tiny".into(), seed: Some(3), options: Some(plain_options()), ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(started.episode_id.len(), 32);
    assert_eq!(started.seed, 3);
    assert_eq!(started.model.as_ref().unwrap().version, "0.0.0-random");
    let o = started.options.unwrap();
    assert_eq!(
        (o.mode.as_deref(), o.num_samples, o.sampler.as_deref()),
        (Some("no_revaluation"), Some(16), Some("ddim"))
    );
    assert_eq!(started.idle_ttl_ms, 600_000);

    let id = started.episode_id;
    for step in 0..35u64 {
        let r = act(&mut c, &id, &OBS).await.unwrap();
        assert_eq!(r.step, step);
        assert_eq!(r.episode_id, id);
        assert_eq!(r.model_version, "0.0.0-random");
        assert_eq!(r.action.len(), 2);
        assert!(r.action.iter().all(|a| (-1.0..=1.0).contains(a)), "{:?}", r.action);
        assert!(r.v_current.is_some() && r.v_future.is_some(), "no_revaluation still reports V");
        assert!(r.q_best.is_finite() && r.q_spread >= 0.0);
        assert!(r.server_time_us >= r.queue_time_us);
        assert!(r.batch_size >= 1 && !r.replayed);
        let (want_reason, want_plan_step) = match step {
            0 => (ReplanReason::Start, 0),
            30 => (ReplanReason::Horizon, 0),
            s if s < 30 => (ReplanReason::None, s),
            s => (ReplanReason::None, s - 30),
        };
        assert_eq!(r.replan_reason(), want_reason, "step {step}");
        assert_eq!(r.replanned, want_reason != ReplanReason::None);
        assert_eq!(u64::from(r.plan_step), want_plan_step, "step {step}");
    }
    let got = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!(got.steps, 35);
    let s = c.end_episode(pb::EndEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!((s.episode_id.as_str(), s.model.as_str(), s.seed), (id.as_str(), "tiny", 3));
    assert_eq!((s.steps, s.replans, s.plans), (35, 2, 2));
    assert_eq!(s.replans_by_reason, Some(pb::ReplanCounts { start: 1, horizon: 1, revaluation: 0 }));
    let (all, replan, plain) = (s.latency.unwrap(), s.replan_latency.unwrap(), s.plain_latency.unwrap());
    assert_eq!((all.count, replan.count, plain.count), (35, 2, 33));
    assert!(all.min_us <= all.p50_us && all.p50_us <= all.p99_us && all.p99_us <= all.max_us);
    let gone = act(&mut c, &id, &OBS).await.unwrap_err();
    assert_eq!(gone.code(), tonic::Code::NotFound);
    assert!(gone.message().contains("ended"), "{}", gone.message());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn modes_and_seeds() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    // ldcq never evaluates V.
    let ldcq = pb::EpisodeOptions { mode: Some("ldcq".into()), ..Default::default() };
    let id = start_episode(&mut c, 1, ldcq).await;
    let r = act(&mut c, &id, &OBS).await.unwrap();
    assert!(r.v_current.is_none() && r.v_future.is_none());
    // The same seed and observations give the same actions; DIAR mode reports V.
    let (a, b) =
        (start_episode(&mut c, 11, Default::default()).await, start_episode(&mut c, 11, Default::default()).await);
    for i in 0..5 {
        let obs = [0.1 * i as f32, 0.2, -0.1, 0.0];
        let (ra, rb) = (act(&mut c, &a, &obs).await.unwrap(), act(&mut c, &b, &obs).await.unwrap());
        assert_eq!(ra.action, rb.action);
        assert_eq!(ra.replan_reason, rb.replan_reason);
        assert!(ra.v_current.is_some());
    }
    // DDPM, guidance and revaluation options are accepted.
    let opts = pb::EpisodeOptions {
        sampler: Some("ddpm".into()),
        extra_steps: Some(2),
        guidance_weight: Some(0.0),
        revaluation_margin: Some(0.5),
        max_resamples: Some(1),
        min_steps_between: Some(2),
        check_after_plan: Some(false),
        reuse_steps: Some(4),
        q_ascent_steps: Some(3),
        q_ascent_step: Some(0.1),
        q_ascent_when: Some("stuck".into()),
        ..Default::default()
    };
    let started =
        c.start_episode(pb::StartEpisodeRequest { model: String::new(), seed: None, options: Some(opts), ..Default::default() }).await;
    let o = started.unwrap().into_inner().options.unwrap();
    assert_eq!((o.sampler.as_deref(), o.sampler_steps, o.extra_steps, o.eta), (Some("ddpm"), Some(50), Some(2), None));
    assert_eq!((o.max_resamples, o.min_steps_between, o.check_after_plan), (Some(1), Some(2), Some(false)));
    assert_eq!(o.reuse_steps, Some(4));
    assert_eq!((o.q_ascent_steps, o.q_ascent_step, o.q_ascent_when.as_deref()), (Some(3), Some(0.1), Some("stuck")));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_batch_decides_each_episode() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let mut ids = Vec::new();
    for seed in 0..3 {
        ids.push(start_episode(&mut c, seed, Default::default()).await);
    }
    for round in 0..3u64 {
        let requests = ids
            .iter()
            .enumerate()
            .map(|(i, id)| pb::ActRequest {
                episode_id: id.clone(),
                observation: vec![0.1 * i as f32, 0.0, 0.2, -0.3],
                step: Some(round),
            })
            .collect();
        let r = c.act_batch(pb::ActBatchRequest { requests }).await.unwrap().into_inner();
        assert_eq!(r.responses.len(), 3);
        for (resp, id) in r.responses.iter().zip(&ids) {
            assert_eq!(&resp.episode_id, id);
            assert_eq!(resp.step, round);
            assert_eq!(resp.batch_size, 3, "one forward pass for the three episodes");
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn concurrent_acts_are_coalesced() {
    let server = TestServer::start(|c| c.max_queue_delay = Duration::from_millis(25)).await;
    let mut c = server.policy().await;
    let mut ids = Vec::new();
    for seed in 0..8 {
        ids.push(start_episode(&mut c, seed, Default::default()).await);
    }
    let calls = spawn_acts(&c, &ids);
    let mut largest = 0;
    for h in calls {
        largest = largest.max(h.await.unwrap().unwrap().batch_size);
    }
    assert!(largest > 1, "8 concurrent Act calls were never coalesced (largest batch {largest})");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_is_stateless() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let req = pb::PlanRequest {
        model: String::new(),
        observation: OBS.to_vec(),
        num_samples: Some(32),
        top_k: Some(5),
        seed: Some(9),
        options: None,
    };
    let p = c.plan(req.clone()).await.unwrap().into_inner();
    assert_eq!((p.num_samples, p.seed, p.model.as_str()), (32, 9, "tiny"));
    assert_eq!(p.candidates.len(), 5);
    assert!(p.candidates.windows(2).all(|w| w[0].q >= w[1].q), "best first");
    let best = p.best.clone().unwrap();
    assert_eq!(best.latent.len(), 16);
    assert_eq!(best.q, p.candidates[0].q);
    assert_eq!((p.predicted_future_state.len(), p.first_action.len()), (4, 2));
    assert!(p.v_future.is_some());
    let again = c.plan(req.clone()).await.unwrap().into_inner();
    assert_eq!((again.best, again.first_action), (p.best, p.first_action), "seeded");
    let all = c.plan(pb::PlanRequest { top_k: None, ..req.clone() }).await.unwrap().into_inner();
    assert_eq!(all.candidates.len(), 32);
    let none = c.plan(pb::PlanRequest { top_k: Some(0), ..req }).await.unwrap().into_inner();
    assert!(none.candidates.is_empty() && none.best.is_some());
    let ldcq = pb::EpisodeOptions { mode: Some("ldcq".into()), ..Default::default() };
    let p = c
        .plan(pb::PlanRequest {
            model: "tiny".into(),
            observation: OBS.to_vec(),
            options: Some(ldcq),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(p.v_future.is_none());
    assert_eq!(p.num_samples, 16, "the model's default");
    let (code, text) = server.http_get("/metrics").await;
    assert_eq!(code, 200);
    assert!(text.contains("diar_episodes_active 0"), "Plan starts no episode");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn step_index_replays_the_last_step() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let id = start_episode(&mut c, 5, Default::default()).await;
    let req =
        |step, obs: [f32; 4]| pb::ActRequest { episode_id: id.clone(), observation: obs.to_vec(), step: Some(step) };
    let first = c.act(req(0, OBS)).await.unwrap().into_inner();
    assert!(!first.replayed);
    let replay = c.act(req(0, OBS)).await.unwrap().into_inner();
    assert!(replay.replayed);
    assert_eq!((replay.step, &replay.action, replay.q_best), (0, &first.action, first.q_best));
    let other = c.act(req(0, [0.0; 4])).await;
    assert_eq!(other.unwrap_err().code(), tonic::Code::FailedPrecondition);
    let ahead = c.act(req(5, OBS)).await.unwrap_err();
    assert_eq!(ahead.code(), tonic::Code::FailedPrecondition);
    assert!(ahead.message().starts_with("step: got 5, expected 1"), "{}", ahead.message());
    let second = c.act(req(1, OBS)).await.unwrap().into_inner();
    assert_eq!((second.step, second.replayed), (1, false));
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id }).await.unwrap().into_inner();
    assert_eq!(s.steps, 2, "replays decide nothing");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;

    let server = TestServer::start(|_| {}).await;
    let mut r = ServerReflectionClient::new(server.channel().await);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = r.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let resp = stream.next().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = resp.message_response else { panic!("{resp:?}") };
    let names: Vec<&str> = list.service.iter().map(|s| s.name.as_str()).collect();
    for want in ["diar.v1.PolicyService", "diar.v1.AdminService", "grpc.health.v1.Health"] {
        assert!(names.contains(&want), "{want} missing from {names:?}");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plain_steps_overtake_queued_replans() {
    use super::harness::heavy_options;
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let (first, second) =
        (start_episode(&mut c, 0, heavy_options()).await, start_episode(&mut c, 1, heavy_options()).await);
    let plain = start_episode(&mut c, 2, Default::default()).await;
    act(&mut c, &plain, &OBS).await.unwrap(); // its START plan
    let spawn = |id: String| {
        let mut c = c.clone();
        tokio::spawn(async move {
            let r = act(&mut c, &id, &OBS).await.unwrap();
            (r, std::time::Instant::now())
        })
    };
    let busy = spawn(first);
    tokio::time::sleep(Duration::from_millis(40)).await; // the worker is on `first`'s plan
    let queued_replan = spawn(second);
    tokio::time::sleep(Duration::from_millis(10)).await;
    let quick = spawn(plain); // arrives after `second`, runs before it
    let (r, quick_done) = quick.await.unwrap();
    assert_eq!(r.replan_reason(), ReplanReason::None);
    let (r, replan_done) = queued_replan.await.unwrap();
    assert_eq!(r.replan_reason(), ReplanReason::Start);
    assert!(quick_done < replan_done, "the plain step waited behind a queued re-plan");
    busy.await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bundles_revaluation_margin_is_the_default_a_request_can_override() {
    use super::harness::{edit_manifest, write_tiny};
    use tonic_health::pb::health_check_response::ServingStatus;

    let dir = tempfile::tempdir().unwrap();
    write_tiny(&dir.path().join("tiny"), "tiny", 7);
    edit_manifest(&dir.path().join("tiny"), |m| m["planner"]["revaluation_margin"] = 0.05.into());
    let server = TestServer::spawn(dir, |_| {}).await;
    server.wait_status("", ServingStatus::Serving).await;
    let mut c = server.policy().await;
    let start = |options: Option<pb::EpisodeOptions>| pb::StartEpisodeRequest { model: "tiny".into(), seed: Some(1), options, ..Default::default() };
    let default = c.start_episode(start(None)).await.unwrap().into_inner().options.unwrap();
    assert_eq!((default.revaluation_margin, default.mode.as_deref()), (Some(0.05), Some("diar")));
    let asked = pb::EpisodeOptions { revaluation_margin: Some(0.0), ..Default::default() };
    let overridden = c.start_episode(start(Some(asked))).await.unwrap().into_inner().options.unwrap();
    assert_eq!(overridden.revaluation_margin, Some(0.0));
}
