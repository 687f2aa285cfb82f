//! Faults under load: vanished clients, abandoned episodes, corrupt reloads, a full queue and a
//! deadline shorter than a re-plan. Each test is bounded (fixed episode counts, bench durations
//! of a second or two, every wait capped) and asserts what the server counted, not only what the
//! client saw. SIGTERM against the real binary is `server/tests/sigterm.rs` (it needs
//! `CARGO_BIN_EXE_diar-server`, which only the server's own tests get).

use std::time::{Duration, Instant};

use diar_client::bench::{BenchConfig, BenchMode, LoadShape, MetricsUrl, Probes};
use diar_client::{ClientConfig, DiarClient};
use diar_server::pb;
use diar_server::pb::model_reload::Outcome;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use serde_json::Value;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

use super::harness::{
    OBS, TestServer, act, assert_deadline_hit, cuttable_proxy, edit_manifest, heavy_options, metric_value, occupy_worker,
    plain_options, spawn_acts, start_episode, write_tiny,
};

const ACTIVE: &str = "diar_episodes_active";

/// A policy client whose connection goes through a proxy the returned sender cuts.
async fn cuttable_client(server: &TestServer) -> (PolicyServiceClient<Channel>, tokio::sync::oneshot::Sender<()>) {
    let (proxy, cut) = cuttable_proxy(server.addr).await;
    let channel = Channel::from_shared(format!("http://{proxy}")).unwrap().connect().await.unwrap();
    (PolicyServiceClient::new(channel), cut)
}

/// A bench run against `server` (loopback, bounded by `duration`), with the server's metrics
/// probed and up to 5 s to settle.
async fn bench(server: &TestServer, mode: BenchMode, episodes: usize, duration: Duration, shape: LoadShape) -> Value {
    let client = DiarClient::connect_lazy(&server.url(), ClientConfig::default()).unwrap();
    let cfg = BenchConfig {
        model: String::new(),
        options: pb_client_options(),
        episodes,
        duration,
        steps_per_episode: 6,
        max_calls: 1_000_000,
        mode,
        seed: 3,
    };
    let probes = Probes {
        server_pid: None,
        metrics: Some(MetricsUrl::parse(&server.metrics_addr.to_string()).unwrap()),
        every: Duration::from_millis(100),
        settle: Duration::from_secs(5),
    };
    diar_client::bench::bench_with(&client, cfg, shape, probes).await.expect("bench runs")
}

/// Light episodes (8 latents) so that a 2-core machine keeps up.
fn pb_client_options() -> diar_client::pb::EpisodeOptions {
    diar_client::pb::EpisodeOptions { num_samples: Some(8), ..Default::default() }
}

fn count(r: &Value, key: &str) -> u64 {
    r[key].as_u64().unwrap_or_else(|| panic!("{key} missing from {r}"))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn vanished_clients_free_their_episodes() {
    // The TTL outlasts the setup (the slow re-plan holds the worker ~0.3 s), so that only the
    // cut connections free the streamed episodes.
    let server = TestServer::start(|c| c.episode_ttl = Duration::from_millis(2500)).await;
    let mut cuts = Vec::new();
    let mut open = Vec::new();
    // Four streams, stepped twice; the last one has a slow re-plan in flight when it is cut.
    for i in 0..4u64 {
        let (mut c, cut) = cuttable_client(&server).await;
        let options = if i == 3 { Some(heavy_options()) } else { None };
        let start = pb::StartEpisodeRequest { seed: Some(i), options, ..Default::default() };
        let (tx, rx) = mpsc::channel(4);
        let obs = |o: &[f32]| pb::EpisodeRequest { observation: o.to_vec(), ..Default::default() };
        if i == 3 {
            tx.send(pb::EpisodeRequest { start: Some(start), ..Default::default() }).await.unwrap();
        } else {
            tx.send(pb::EpisodeRequest { start: Some(start), ..obs(&OBS) }).await.unwrap();
        }
        let mut resp = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
        if i < 3 {
            resp.message().await.unwrap().unwrap();
            tx.send(obs(&OBS)).await.unwrap();
            resp.message().await.unwrap().unwrap();
        } else {
            tx.send(obs(&OBS)).await.unwrap(); // the slow first step: cut while it runs
        }
        cuts.push(cut);
        open.push((tx, resp));
    }
    // Three unary episodes, stepped once and never ended.
    for i in 0..3u64 {
        let (mut c, cut) = cuttable_client(&server).await;
        let id = start_episode(&mut c, 10 + i, Default::default()).await;
        act(&mut c, &id, &OBS).await.unwrap();
        cuts.push(cut);
    }
    assert_eq!(server.metric(ACTIVE).await, 7.0);
    tokio::time::sleep(Duration::from_millis(30)).await;
    for cut in cuts {
        let _ = cut.send(());
    }
    // Streams are freed when their connection goes; unary episodes when the TTL passes.
    let dropped = "diar_episodes_ended_total{reason=\"stream_dropped\"}";
    let took = server.wait_metric(dropped, 4.0, Duration::from_secs(5)).await;
    assert!(took < Duration::from_secs(1), "streams freed {took:?} after the cut");
    assert_eq!(server.metric("diar_episodes_ended_total{reason=\"expired\"}").await, 0.0, "before the TTL");
    let took = server.wait_metric(ACTIVE, 0.0, Duration::from_secs(8)).await;
    assert_eq!(server.metric("diar_episodes_ended_total{reason=\"expired\"}").await, 3.0);
    assert_eq!(server.metric("diar_episodes_started_total").await, 7.0);
    assert!(took < Duration::from_secs(6), "the reaper took {took:?} for a 2.5 s TTL");
    drop(open);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abandoned_episodes_under_load_are_reaped() {
    let server = TestServer::start(|c| c.episode_ttl = Duration::from_millis(300)).await;
    let shape = || LoadShape { abandon_every: 2, ..Default::default() };
    let unary = bench(&server, BenchMode::Unary, 8, Duration::from_millis(1500), shape()).await;
    let stream = bench(&server, BenchMode::Stream, 8, Duration::from_millis(1500), shape()).await;
    for r in [&unary, &stream] {
        assert_eq!(count(r, "errors"), 0, "{}", r["errors_by_code"]);
        assert!(count(r, "episodes_abandoned") >= 8, "{r}");
        assert!(r["settle_s"].is_number(), "episodes_active never returned to 0: {}", r["server"]["episodes_active"]);
        assert_eq!(r["metrics_end"]["episodes_active"], 0.0);
    }
    // Every abandoned unary episode was reaped by the TTL and every completed one ended. An
    // abandoned stream is freed at once: as dropped (the client's reset arrives first) or as
    // closed (dropping its sender half-closes, and that can arrive first). Nothing else ends an
    // episode here.
    let text = server.http_get("/metrics").await.1;
    let n =
        |k: &str| metric_value(&text, &format!("diar_episodes_ended_total{{reason=\"{k}\"}}")).unwrap_or(0.0) as u64;
    let ended: Vec<&str> = text.lines().filter(|l| l.starts_with("diar_episodes_")).collect();
    let why = format!("server: {ended:?}\nunary: {unary}\nstream: {stream}");
    assert_eq!(n("expired"), count(&unary, "episodes_abandoned"), "{why}");
    assert_eq!(n("ended"), count(&unary, "episodes_completed"), "{why}");
    let (abandoned, completed) = (count(&stream, "episodes_abandoned"), count(&stream, "episodes_completed"));
    assert_eq!(n("stream_dropped") + n("stream_closed"), abandoned + completed, "{why}");
    assert!(n("stream_dropped") >= 1 && n("stream_dropped") <= abandoned, "{why}");
    assert_eq!(n("expired"), count(&unary, "episodes_abandoned"), "no stream waited for the TTL: {why}");
    assert_eq!(server.metric(ACTIVE).await, 0.0);
}

/// One way to break a bundle; each also bumps the version, as a deploy would.
type Corruption = fn(&std::path::Path);

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn corrupt_reloads_under_load_fail_no_request() {
    let server = TestServer::start(|_| {}).await;
    let mut admin = server.admin().await;
    let bundle = server.models.join("tiny");
    let pristine: Vec<(std::path::PathBuf, Vec<u8>)> = std::fs::read_dir(&bundle)
        .unwrap()
        .map(|e| {
            let p = e.unwrap().path();
            let b = std::fs::read(&p).unwrap();
            (p, b)
        })
        .collect();
    let restore = || {
        for (p, b) in &pristine {
            std::fs::write(p, b).unwrap();
        }
    };
    let corruptions: [(&str, Corruption); 5] = [
        ("truncated weights", |d| {
            let q = d.join("q.safetensors");
            let b = std::fs::read(&q).unwrap();
            std::fs::write(&q, &b[..b.len() / 3]).unwrap();
        }),
        ("manifest not JSON", |d| std::fs::write(d.join("manifest.json"), b"{\"format_version\": 1, \"na").unwrap()),
        ("inconsistent manifest", |d| edit_manifest(d, |m| m["obs_dim"] = 5.into())),
        ("missing weight file", |d| std::fs::remove_file(d.join("denoiser.safetensors")).unwrap()),
        ("garbage weights", |d| std::fs::write(d.join("value.safetensors"), vec![0xA5u8; 4096]).unwrap()),
    ];

    // Unary, batched and streamed traffic for the whole test.
    let load = |mode, shape| {
        let url = server.url();
        let metrics = server.metrics_addr;
        async move {
            let client = DiarClient::connect_lazy(&url, ClientConfig::default()).unwrap();
            let cfg = BenchConfig {
                model: String::new(),
                options: pb_client_options(),
                episodes: 4,
                duration: Duration::from_millis(2500),
                steps_per_episode: 8,
                max_calls: 1_000_000,
                mode,
                seed: 5,
            };
            let probes = Probes {
                metrics: Some(MetricsUrl::parse(&metrics.to_string()).unwrap()),
                every: Duration::from_millis(200),
                ..Default::default()
            };
            diar_client::bench::bench_with(&client, cfg, shape, probes).await.expect("bench runs")
        }
    };
    let paced = LoadShape { rate: Some(100.0), ..Default::default() };
    let traffic = [
        tokio::spawn(load(BenchMode::Unary, paced.clone())),
        tokio::spawn(load(BenchMode::Batch, LoadShape { group: 2, ..paced.clone() })),
        tokio::spawn(load(BenchMode::Stream, paced)),
    ];
    tokio::time::sleep(Duration::from_millis(200)).await;

    for (k, (what, corrupt)) in corruptions.iter().enumerate() {
        corrupt(&bundle);
        if bundle.join("manifest.json").exists() && *what != "manifest not JSON" {
            edit_manifest(&bundle, |m| m["version"] = format!("9.0.{k}-bad").into());
        }
        let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
        let tiny = r.results.iter().find(|m| m.name == "tiny").cloned().unwrap_or_else(|| panic!("{what}: {r:?}"));
        assert_eq!(tiny.outcome(), Outcome::Failed, "{what}: {r:?}");
        assert!(!tiny.error.is_empty(), "{what}: the refusal says why");
        let info = server.policy().await.get_model(pb::GetModelRequest::default()).await.unwrap().into_inner();
        assert_eq!(info.version, "0.0.0-random", "{what}: the old version keeps serving");
        restore();
    }
    // A good new version still loads afterwards.
    let staged = server.models.join(".tiny.new");
    write_tiny(&staged, "tiny", 8);
    edit_manifest(&staged, |m| m["version"] = "2.0.0".into());
    std::fs::remove_dir_all(&bundle).unwrap();
    std::fs::rename(&staged, &bundle).unwrap();
    let r = admin.reload_models(pb::ReloadModelsRequest {}).await.unwrap().into_inner();
    assert_eq!(r.results[0].outcome(), Outcome::Loaded, "{r:?}");

    for t in traffic {
        let r = t.await.unwrap();
        assert!(count(&r, "steps") > 50, "the {} load ran: {r}", r["mode"]);
        assert_eq!(count(&r, "errors"), 0, "{} load: {}", r["mode"], r["errors_by_code"]);
    }
    assert_eq!(server.metric("diar_model_reloads_total{outcome=\"failed\"}").await, 5.0);
    let text = server.http_get("/metrics").await.1;
    assert!(!text.contains("code=\"INTERNAL\""), "no request failed internally:\n{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_sheds_and_recovers() {
    let server = TestServer::start(|c| c.max_queue = 3).await;
    let mut c = server.policy().await;
    let mut ids = Vec::new();
    for seed in 0..24 {
        ids.push(start_episode(&mut c, seed, Default::default()).await);
    }
    // The worker is busy with a slow re-plan; 24 steps arrive at once.
    let busy = occupy_worker(&server).await;
    let calls = spawn_acts(&c, &ids);
    let mut shed = 0u32;
    for h in calls {
        match h.await.unwrap() {
            Ok(_) => {}
            Err(s) if s.code() == Code::ResourceExhausted => shed += 1,
            Err(s) => panic!("only shedding may fail a step: {s:?}"),
        }
    }
    assert!(busy.await.unwrap().is_ok());
    assert!(shed >= 1, "a 3-deep queue took 24 steps at once");
    let exhausted = "diar_requests_total{method=\"Act\",code=\"RESOURCE_EXHAUSTED\"}";
    assert_eq!(server.metric(exhausted).await, f64::from(shed));
    // Load drops: every episode steps again, sequentially, without a refusal.
    let t = Instant::now();
    for id in &ids {
        act(&mut c, id, &OBS).await.expect("recovered");
    }
    assert!(t.elapsed() < Duration::from_secs(10));
    server.wait_metric("diar_queue_depth", 0.0, Duration::from_secs(2)).await;
    assert_eq!(server.metric(exhausted).await, f64::from(shed), "no refusal after the load dropped");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_deadline_shorter_than_a_horizon_replan() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let id = start_episode(&mut c, 4, heavy_options()).await;
    let req = |step: u64| pb::ActRequest { episode_id: id.clone(), observation: OBS.to_vec(), step: Some(step) };
    // Steps 0..29 execute the first plan; step 30 (the horizon) re-plans: 4096 latents × 50 steps.
    for step in 0..30 {
        c.act(req(step)).await.unwrap();
    }
    let mut r = tonic::Request::new(req(30));
    r.set_timeout(Duration::from_millis(20));
    let t = Instant::now();
    assert_deadline_hit(c.act(r).await);
    assert!(t.elapsed() < Duration::from_millis(250), "answered at the deadline: {:?}", t.elapsed());
    // The episode is where it was: 30 steps decided, or 31 with step 30 kept for a replay.
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert!(s.steps == 30 || s.steps == 31, "steps {}", s.steps);
    let retry = c.act(req(30)).await.unwrap().into_inner();
    assert_eq!((retry.step, retry.replan_reason()), (30, pb::ReplanReason::Horizon));
    if s.steps == 31 {
        assert!(retry.replayed, "step 30 was decided late; the retry replays it");
    }
    let next = c.act(req(31)).await.unwrap().into_inner();
    assert_eq!((next.step, next.plan_step, next.replanned), (31, 1, false));
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!((s.steps, s.replans_by_reason.unwrap().horizon), (32, 1), "one re-plan, not two");
}

/// Regression (found by an evaluation that hung until another call arrived): with two workers,
/// the idle one waits on the queue; the one holding a call that needs several passes must not
/// wait behind it. Three fresh episodes in one ActBatch are three START re-plans, and a budget
/// of one plan row per pass makes them three passes.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_multi_pass_call_finishes_while_another_worker_idles() {
    let server = TestServer::start(|c| {
        c.workers = 2;
        c.max_plan_rows = 1;
    })
    .await;
    let mut c = server.policy().await;
    for round in 0..3u64 {
        let mut requests = Vec::new();
        for seed in 0..3 {
            let id = start_episode(&mut c, 10 * round + seed, plain_options()).await;
            requests.push(pb::ActRequest { episode_id: id, observation: OBS.to_vec(), step: Some(0) });
        }
        let r = tokio::time::timeout(Duration::from_secs(20), c.act_batch(pb::ActBatchRequest { requests }))
            .await
            .expect("the call is answered without another call arriving")
            .unwrap()
            .into_inner();
        assert_eq!(r.responses.len(), 3);
        assert!(r.responses.iter().all(|a| a.replanned));
    }
}

/// With two workers and one re-plan lane (the default for two workers), a step that only
/// executes its plan is decided while each worker holds a slow re-plan: one worker re-plans, the
/// other waits for the lane and meanwhile decides the cheap step. With two lanes both workers
/// would be inside a re-plan and the cheap step would wait for one of them.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_plain_step_does_not_wait_behind_the_replans_of_both_workers() {
    let server = TestServer::start(|c| {
        c.workers = 2;
        c.replan_workers = None;
    })
    .await;
    let mut c = server.policy().await;
    // A light episode past its first (re-planning) step: its next step executes the plan.
    let light = start_episode(&mut c, 1, plain_options()).await;
    assert!(act(&mut c, &light, &OBS).await.unwrap().replanned);
    let mut slow = Vec::new();
    for seed in [2, 3] {
        let id = start_episode(&mut c, seed, heavy_options()).await;
        slow.extend(spawn_acts(&c, &[id]));
        // The second re-plan reaches the queue after a worker took the first: one each.
        tokio::time::sleep(Duration::from_millis(30)).await;
    }
    let started = Instant::now();
    let plain = act(&mut c, &light, &OBS).await.unwrap();
    let took = started.elapsed();
    let unfinished = slow.iter().filter(|h| !h.is_finished()).count();
    assert!(!plain.replanned);
    let mut heavy_us = Vec::new();
    for h in slow {
        let r = h.await.unwrap().unwrap();
        assert!(r.replanned);
        heavy_us.push(r.server_time_us);
    }
    assert!(
        unfinished == 2,
        "the plain step ({took:?}, server {} µs) waited for a re-plan (server µs {heavy_us:?})",
        plain.server_time_us
    );
}
