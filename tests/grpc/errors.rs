//! Each error code, deadlines and cancellation (the episode stays consistent and usable).

use std::time::{Duration, Instant};

use diar_server::pb;
use tonic::Code;

use super::harness::{
    OBS, TestServer, act, assert_deadline_hit, assert_status, heavy_options, occupy_worker, spawn_acts, start_episode,
};

fn act_req(id: &str, obs: &[f32]) -> pb::ActRequest {
    pb::ActRequest { episode_id: id.into(), observation: obs.to_vec(), step: None }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn invalid_arguments_name_the_field() {
    let server = TestServer::start(|c| c.max_act_batch = 4).await;
    let mut c = server.policy().await;
    let id = start_episode(&mut c, 0, Default::default()).await;
    let bad = Code::InvalidArgument;

    assert_status(act(&mut c, &id, &[0.0; 3]).await, bad, "observation: has 3 values, the model expects 4");
    assert_status(act(&mut c, &id, &[0.0, f32::NAN, 0.0, 0.0]).await, bad, "observation[1]: is not finite");
    assert_status(act(&mut c, &id, &[0.0, 0.0, f32::INFINITY, 0.0]).await, bad, "observation[2]: is not finite");
    assert_status(act(&mut c, &id, &[]).await, bad, "observation: is empty");
    assert_status(act(&mut c, "", &OBS).await, bad, "episode_id: must not be empty");

    let start = |o: pb::EpisodeOptions| pb::StartEpisodeRequest { model: String::new(), seed: None, options: Some(o), ..Default::default() };
    let cases: Vec<(pb::EpisodeOptions, &str)> = vec![
        (pb::EpisodeOptions { sampler: Some("euler".into()), ..Default::default() }, "options.sampler"),
        (pb::EpisodeOptions { num_samples: Some(0), ..Default::default() }, "options.num_samples"),
        (pb::EpisodeOptions { num_samples: Some(100_000), ..Default::default() }, "options.num_samples"),
        (pb::EpisodeOptions { sampler_steps: Some(0), ..Default::default() }, "options.sampler_steps"),
        (pb::EpisodeOptions { sampler_steps: Some(51), ..Default::default() }, "options.sampler_steps"),
        (
            pb::EpisodeOptions { sampler: Some("ddpm".into()), sampler_steps: Some(10), ..Default::default() },
            "options.sampler_steps",
        ),
        (pb::EpisodeOptions { sampler: Some("ddpm".into()), eta: Some(0.5), ..Default::default() }, "options.eta"),
        (pb::EpisodeOptions { eta: Some(2.0), ..Default::default() }, "options.eta"),
        (pb::EpisodeOptions { mode: Some("greedy".into()), ..Default::default() }, "options.mode"),
        (pb::EpisodeOptions { guidance_weight: Some(-1.0), ..Default::default() }, "options.guidance_weight"),
        (pb::EpisodeOptions { guidance_weight: Some(f64::NAN), ..Default::default() }, "options.guidance_weight"),
        (pb::EpisodeOptions { max_resamples: Some(1000), ..Default::default() }, "options.revaluation.max_resamples"),
        (
            pb::EpisodeOptions { revaluation_margin: Some(f64::INFINITY), ..Default::default() },
            "options.revaluation.margin",
        ),
        (pb::EpisodeOptions { extra_steps: Some(100_000), ..Default::default() }, "options.extra_steps"),
        (pb::EpisodeOptions { ranker: Some("vee".into()), ..Default::default() }, "options.ranker"),
        (
            pb::EpisodeOptions { ranker: Some("future_value".into()), mode: Some("ldcq".into()), ..Default::default() },
            "options.ranker",
        ),
        (pb::EpisodeOptions { q_ascent_when: Some("sometimes".into()), ..Default::default() }, "options.q_ascent_when"),
    ];
    for (o, field) in cases {
        assert_status(c.start_episode(start(o)).await, bad, &format!("{field}: "));
    }

    let batch = |reqs: Vec<pb::ActRequest>| pb::ActBatchRequest { requests: reqs };
    assert_status(c.act_batch(batch(vec![])).await, bad, "requests: must not be empty");
    assert_status(
        c.act_batch(batch(vec![act_req(&id, &OBS); 5])).await,
        bad,
        "requests: has 5 entries, the limit is 4",
    );
    assert_status(
        c.act_batch(batch(vec![act_req(&id, &OBS); 2])).await,
        bad,
        "requests[1].episode_id: duplicates requests[0]",
    );
    let other = start_episode(&mut c, 1, Default::default()).await;
    let r = c.act_batch(batch(vec![act_req(&id, &OBS), act_req(&other, &[1.0; 5])])).await;
    assert_status(r, bad, "requests[1].observation: has 5 values");
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!(s.steps, 0, "a rejected batch decides nothing");

    let plan =
        |obs: Vec<f32>, n: Option<u32>| pb::PlanRequest { observation: obs, num_samples: n, ..Default::default() };
    assert_status(c.plan(plan(vec![0.0; 2], None)).await, bad, "observation: has 2 values");
    assert_status(c.plan(plan(OBS.to_vec(), Some(0))).await, bad, "num_samples: ");
    let both = pb::PlanRequest {
        options: Some(pb::EpisodeOptions { num_samples: Some(3), ..Default::default() }),
        ..plan(OBS.to_vec(), Some(4))
    };
    assert_status(c.plan(both).await, bad, "num_samples: is 4 but options.num_samples is 3");
    assert_status(c.end_episode(pb::EndEpisodeRequest { episode_id: String::new() }).await, bad, "episode_id");

    // Nothing above broke the episode.
    act(&mut c, &id, &OBS).await.unwrap();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn unknown_things_are_not_found() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let nf = Code::NotFound;
    assert_status(c.get_model(pb::GetModelRequest { name: "nope".into() }).await, nf, "model \"nope\" not found");
    let start = pb::StartEpisodeRequest { model: "nope".into(), ..Default::default() };
    assert_status(c.start_episode(start).await, nf, "model \"nope\"");
    let plan = pb::PlanRequest { model: "nope".into(), observation: OBS.to_vec(), ..Default::default() };
    assert_status(c.plan(plan).await, nf, "model \"nope\"");
    assert_status(act(&mut c, "0123", &OBS).await, nf, "episode \"0123\" not found (unknown)");
    assert_status(c.get_episode(pb::GetEpisodeRequest { episode_id: "x".into() }).await, nf, "episode");
    assert_status(c.end_episode(pb::EndEpisodeRequest { episode_id: "x".into() }).await, nf, "episode");
    let id = start_episode(&mut c, 0, Default::default()).await;
    c.end_episode(pb::EndEpisodeRequest { episode_id: id.clone() }).await.unwrap();
    assert_status(c.end_episode(pb::EndEpisodeRequest { episode_id: id.clone() }).await, nf, "episode");
    let r = act(&mut c, &id, &OBS).await;
    assert_status(r, nf, &format!("episode \"{id}\" not found (ended)"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn too_many_episodes_is_resource_exhausted() {
    let server = TestServer::start(|c| c.max_episodes = 2).await;
    let mut c = server.policy().await;
    let a = start_episode(&mut c, 0, Default::default()).await;
    start_episode(&mut c, 1, Default::default()).await;
    let third = c.start_episode(pb::StartEpisodeRequest::default()).await;
    assert_status(third, Code::ResourceExhausted, "too many episodes (limit 2)");
    c.end_episode(pb::EndEpisodeRequest { episode_id: a }).await.unwrap();
    start_episode(&mut c, 2, Default::default()).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn full_queue_is_resource_exhausted() {
    let server = TestServer::start(|c| c.max_queue = 2).await;
    let mut c = server.policy().await;
    let mut ids = Vec::new();
    for seed in 0..6 {
        ids.push(start_episode(&mut c, seed, Default::default()).await);
    }
    let heavy = occupy_worker(&server).await;
    let calls = spawn_acts(&c, &ids);
    let (mut ok, mut exhausted) = (0, 0);
    for h in calls {
        match h.await.unwrap() {
            Ok(_) => ok += 1,
            Err(s) if s.code() == Code::ResourceExhausted => {
                assert!(s.message().starts_with("inference queue is full"), "{}", s.message());
                exhausted += 1;
            }
            Err(s) => panic!("unexpected {s:?}"),
        }
    }
    assert!(heavy.await.unwrap().is_ok());
    assert!(exhausted >= 1 && ok >= 1, "ok {ok}, exhausted {exhausted}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn deadline_exceeded_leaves_the_episode_usable() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;

    // A deadline shorter than the step itself.
    let heavy = start_episode(&mut c, 0, heavy_options()).await;
    let mut req =
        tonic::Request::new(pb::ActRequest { episode_id: heavy.clone(), observation: OBS.to_vec(), step: Some(0) });
    req.set_timeout(Duration::from_millis(15));
    let t = Instant::now();
    assert_deadline_hit(c.act(req).await);
    assert!(t.elapsed() < Duration::from_millis(500), "answered at the deadline, not after the work");
    // Retrying step 0 either replays the step that finished late or decides it now.
    let retry = c.act(pb::ActRequest { episode_id: heavy.clone(), observation: OBS.to_vec(), step: Some(0) }).await;
    let retry = retry.unwrap().into_inner();
    assert_eq!(retry.step, 0);
    let next = c.act(pb::ActRequest { episode_id: heavy.clone(), observation: OBS.to_vec(), step: Some(1) }).await;
    assert_eq!(next.unwrap().into_inner().step, 1);

    // A step whose deadline passes while it waits in the queue is never decided.
    let busy = occupy_worker(&server).await;
    let waiting = start_episode(&mut c, 1, Default::default()).await;
    let mut req = tonic::Request::new(act_req(&waiting, &OBS));
    req.set_timeout(Duration::from_millis(20));
    assert_deadline_hit(c.act(req).await);
    assert!(busy.await.unwrap().is_ok());
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: waiting.clone() }).await.unwrap().into_inner();
    assert_eq!(s.steps, 0, "the expired step was dropped before it ran");
    assert_eq!(act(&mut c, &waiting, &OBS).await.unwrap().step, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cancelled_call_decides_nothing() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let busy = occupy_worker(&server).await;
    let id = start_episode(&mut c, 1, Default::default()).await;
    let (mut c2, id2) = (c.clone(), id.clone());
    let call = tokio::spawn(async move { act(&mut c2, &id2, &OBS).await });
    tokio::time::sleep(Duration::from_millis(20)).await;
    call.abort(); // the client gives up while the step is queued
    let _ = call.await;
    assert!(busy.await.unwrap().is_ok());
    tokio::time::sleep(Duration::from_millis(20)).await;
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!(s.steps, 0);
    assert_eq!(act(&mut c, &id, &OBS).await.unwrap().step, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bearer_tokens_are_required() {
    use diar_server::config::Secret;
    use tonic::metadata::MetadataValue;

    let server = TestServer::start(|c| {
        c.auth_token = Some(Secret::new("user-token"));
        c.admin_token = Some(Secret::new("admin-token"));
    })
    .await;
    let mut c = server.policy().await;
    let denied = c.list_models(pb::ListModelsRequest {}).await;
    assert_status(denied, Code::Unauthenticated, "missing or invalid bearer token");
    let with = |token: &str| {
        let mut r = tonic::Request::new(pb::ListModelsRequest {});
        r.metadata_mut().insert("authorization", MetadataValue::try_from(format!("Bearer {token}")).unwrap());
        r
    };
    assert_status(c.list_models(with("wrong")).await, Code::Unauthenticated, "missing");
    assert_eq!(c.list_models(with("user-token")).await.unwrap().into_inner().models.len(), 1);

    let mut admin = server.admin().await;
    let reload = |token: &str| {
        let mut r = tonic::Request::new(pb::ReloadModelsRequest {});
        r.metadata_mut().insert("authorization", MetadataValue::try_from(format!("Bearer {token}")).unwrap());
        r
    };
    assert_status(admin.reload_models(pb::ReloadModelsRequest {}).await, Code::Unauthenticated, "missing");
    assert_status(admin.reload_models(reload("user-token")).await, Code::Unauthenticated, "missing");
    assert!(admin.reload_models(reload("admin-token")).await.is_ok());
    // Health stays open for probes.
    assert!(server.health("").await.is_ok());
}
