//! Resumable episodes against the real `diar-server` binary: an episode whose server is killed
//! (SIGKILL) mid-episode continues on another server from its last token and decides exactly what
//! an uninterrupted twin decides on a third server, mid-plan and at a revaluation re-plan, over
//! unary calls and streams; and every resume error has its status code, with the key and the
//! tokens never in a log line.
//!
//! Loopback only (port 0); every server is killed when its test ends.

#![cfg(unix)]

mod common;

use std::path::{Path, PathBuf};
use std::time::Duration;

use common::{Server, spawn};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar_server::pb;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tokio_stream::StreamExt;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

type Client = PolicyServiceClient<Channel>;

const SEED: u64 = 5;
const STEPS: usize = 40;

/// Observation of step `t`: a slow deterministic walk (the tiny bundle's obs_dim is 4).
fn obs(t: usize) -> Vec<f32> {
    let x = t as f32 * 0.07;
    vec![x.sin(), (0.5 * x).cos(), 0.3 * (1.3 * x).sin(), 0.1 * x.cos()]
}

fn options() -> pb::EpisodeOptions {
    pb::EpisodeOptions { mode: Some("diar".into()), num_samples: Some(16), ..Default::default() }
}

fn start(resumable: bool) -> pb::StartEpisodeRequest {
    pb::StartEpisodeRequest { model: "tiny".into(), seed: Some(SEED), options: Some(options()), resumable }
}

/// A model directory with the tiny random bundle made from `seed`.
fn models(root: &Path, name: &str, seed: u64) -> PathBuf {
    let dir = root.join(name);
    write_random_bundle(&dir.join("tiny"), &RandomBundleSpec::tiny("tiny"), seed).unwrap();
    dir
}

/// A key file of 64 hex characters (its text is the key); the text.
fn key(root: &Path, name: &str, byte: u8) -> (String, String) {
    let text: String = (0..32u8).map(|i| format!("{:02x}", i.wrapping_mul(37) ^ byte)).collect();
    let path = root.join(name);
    std::fs::write(&path, format!("{text}\n")).unwrap();
    (path.to_str().unwrap().to_string(), text)
}

async fn connect(server: &Server) -> (Client, common::Addrs) {
    let addrs = server.ready();
    let ch = Channel::from_shared(format!("http://{}", addrs.grpc)).unwrap().connect().await.unwrap();
    (PolicyServiceClient::new(ch), addrs)
}

async fn act(c: &mut Client, id: &str, t: usize) -> Result<pb::ActResponse, tonic::Status> {
    let r = c.act(pb::ActRequest { episode_id: id.into(), observation: obs(t), step: Some(t as u64) }).await;
    r.map(tonic::Response::into_inner)
}

/// What a step decided (everything but times, batch sizes and tokens).
fn decided(r: &pb::ActResponse) -> (Vec<f32>, i32, Option<f32>, Option<f32>, f32, f32, u32, u32, u64) {
    (r.action.clone(), r.replan_reason, r.v_current, r.v_future, r.q_best, r.q_spread, r.plan_step, r.resamples, r.step)
}

/// The uninterrupted twin: a plain (not resumable) episode with the same seed and observations.
async fn twin(c: &mut Client) -> Vec<pb::ActResponse> {
    let id = c.start_episode(start(false)).await.unwrap().into_inner().episode_id;
    let mut out = Vec::new();
    for t in 0..STEPS {
        let r = act(c, &id, t).await.unwrap();
        assert!(r.resume_token.is_empty(), "a plain episode carries no token");
        out.push(r);
    }
    out
}

/// Runs steps 0..k of a resumable episode on a fresh server, SIGKILLs it, and returns the
/// episode id with its last token.
async fn run_then_kill(models: &Path, key_file: &str, k: usize) -> (String, Vec<u8>) {
    let mut a = spawn(models, &["--no-metrics", "--resume-key-file", key_file]);
    let (mut c, _) = connect(&a).await;
    let started = c.start_episode(start(true)).await.unwrap().into_inner();
    assert!(!started.resume_token.is_empty() && started.resume_token_ttl_ms == 3_600_000);
    let mut token = started.resume_token;
    for t in 0..k {
        let r = act(&mut c, &started.episode_id, t).await.unwrap();
        assert!(!r.resume_token.is_empty() && r.resume_token != token, "step {t} carries a fresh token");
        token = r.resume_token;
    }
    a.child.kill().unwrap();
    a.wait_exit(Duration::from_secs(5));
    let gone = act(&mut c, &started.episode_id, k).await.unwrap_err();
    // tonic reports the dead connection as UNAVAILABLE, CANCELLED ("connection closed") or
    // UNKNOWN (a reset mid-call), depending on when the kill lands.
    let lost = matches!(gone.code(), Code::Unavailable | Code::Cancelled | Code::Unknown);
    assert!(lost, "the killed server is gone: {gone:?}");
    (started.episode_id, token)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_killed_servers_episode_continues_elsewhere_exactly_as_its_twin() {
    let tmp = tempfile::tempdir().unwrap();
    let models = models(tmp.path(), "models", 7);
    let (key_file, _) = key(tmp.path(), "key", 0);
    let b = spawn(&models, &["--no-metrics", "--resume-key-file", &key_file]);
    let third = spawn(&models, &["--no-metrics"]);
    let (mut cb, _) = connect(&b).await;
    let (mut cc, _) = connect(&third).await;
    let twin = twin(&mut cc).await;
    let reason = |t: usize| twin[t].replan_reason();
    let mid =
        (1..STEPS).find(|&t| reason(t) == pb::ReplanReason::None && twin[t].plan_step > 0).expect("a mid-plan step");
    let reval = (1..STEPS).find(|&t| reason(t) == pb::ReplanReason::Revaluation).expect("a revaluation step");

    for (k, case) in [(mid, "mid-plan"), (reval, "revaluation")] {
        let (id, token) = run_then_kill(&models, &key_file, k).await;
        let resumed = cb.resume_episode(pb::ResumeEpisodeRequest { resume_token: token.clone() }).await.unwrap();
        let resumed = resumed.into_inner();
        assert_eq!(resumed.episode_id, id, "{case}: the episode keeps its id");
        assert_eq!(resumed.seed, SEED);
        // A retried ResumeEpisode (its answer lost) finds the episode live in the token's state.
        let again = cb.resume_episode(pb::ResumeEpisodeRequest { resume_token: token.clone() }).await.unwrap();
        assert_eq!(again.into_inner().episode_id, id);
        // The step the client had an answer for is replayed, the one it lost is decided.
        let replay = act(&mut cb, &id, k - 1).await.unwrap();
        assert!(replay.replayed && replay.resume_token == token, "{case}: the last step replays with its token");
        assert_eq!(decided(&replay), decided(&twin[k - 1]));
        for t in k..STEPS {
            let r = act(&mut cb, &id, t).await.unwrap();
            assert_eq!(decided(&r), decided(&twin[t]), "{case}: resumed before step {k}, step {t} differs");
        }
        assert_eq!(reason(k) == pb::ReplanReason::Revaluation, case == "revaluation");
        // The old token no longer matches the live episode: no silent fork.
        let fork = cb.resume_episode(pb::ResumeEpisodeRequest { resume_token: token }).await.unwrap_err();
        assert_eq!(fork.code(), Code::FailedPrecondition, "{fork:?}");
        assert!(fork.message().contains(&format!("is live on this server at step {STEPS}")), "{}", fork.message());
        let s = cb.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
        assert_eq!((s.steps, s.resumes), (STEPS as u64, 1));
        cb.end_episode(pb::EndEpisodeRequest { episode_id: id }).await.unwrap();
    }

    // Over a stream: the first message resumes and carries the lost step's observation.
    let (id, token) = run_then_kill(&models, &key_file, mid).await;
    let (tx, rx) = tokio::sync::mpsc::channel(4);
    tx.send(pb::EpisodeRequest { resume_token: token, observation: obs(mid), ..Default::default() }).await.unwrap();
    let mut answers = cb.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    for t in mid..STEPS {
        if t > mid {
            tx.send(pb::EpisodeRequest { observation: obs(t), ..Default::default() }).await.unwrap();
        }
        let r = answers.next().await.expect("an answer").unwrap();
        assert_eq!(r.episode_id, id);
        assert!(!r.resume_token.is_empty());
        assert_eq!(decided(&r), decided(&twin[t]), "stream: step {t} differs");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn resume_errors_have_their_codes_and_nothing_secret_is_logged() {
    let tmp = tempfile::tempdir().unwrap();
    let models_a = models(tmp.path(), "a", 7);
    let models_b = models(tmp.path(), "b", 8);
    let (key_file, key_text) = key(tmp.path(), "key", 0);
    let (other_key, other_text) = key(tmp.path(), "other", 0x5a);
    let main = spawn(&models_a, &["--metrics-addr", "127.0.0.1:0", "--resume-key-file", &key_file]);
    let foreign = spawn(&models_a, &["--no-metrics", "--resume-key-file", &other_key]);
    let keyless = spawn(&models_a, &["--no-metrics"]);
    let short = spawn(&models_a, &["--no-metrics", "--resume-key-file", &key_file, "--resume-token-ttl", "1s"]);
    let other_bundle = spawn(&models_b, &["--no-metrics", "--resume-key-file", &key_file]);
    let (mut c, addrs) = connect(&main).await;
    let (mut cf, _) = connect(&foreign).await;
    let (mut ck, _) = connect(&keyless).await;
    let (mut cs, _) = connect(&short).await;
    let (mut co, _) = connect(&other_bundle).await;
    let resume = |t: &[u8]| pb::ResumeEpisodeRequest { resume_token: t.to_vec() };

    let started = c.start_episode(start(true)).await.unwrap().into_inner();
    let id = started.episode_id.clone();
    let r = act(&mut c, &id, 0).await.unwrap();
    let token = r.resume_token.clone();
    // ActBatch answers carry tokens too.
    let batch = c
        .act_batch(pb::ActBatchRequest {
            requests: vec![pb::ActRequest { episode_id: id.clone(), observation: obs(1), step: Some(1) }],
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!batch.responses[0].resume_token.is_empty());

    let code = |r: Result<tonic::Response<pb::StartEpisodeResponse>, tonic::Status>| r.unwrap_err();
    let mut flipped = token.clone();
    flipped[token.len() / 2] ^= 0x20;
    let e = code(cf.resume_episode(resume(&flipped)).await);
    assert_eq!(e.code(), Code::PermissionDenied, "tampered: {e:?}");
    let e = code(c.resume_episode(resume(&flipped)).await);
    assert_eq!(e.code(), Code::PermissionDenied, "tampered: {e:?}");
    let e = code(cf.resume_episode(resume(&token)).await);
    assert_eq!(e.code(), Code::PermissionDenied, "another key: {e:?}");
    for bad in [&b""[..], &b"DRT1"[..], &token[..20]] {
        let e = code(c.resume_episode(resume(bad)).await);
        assert_eq!(e.code(), Code::InvalidArgument, "not a token: {e:?}");
        assert!(e.message().starts_with("resume_token"), "{}", e.message());
    }
    let e = code(ck.start_episode(start(true)).await);
    assert_eq!(e.code(), Code::FailedPrecondition, "no key: {e:?}");
    assert!(e.message().contains("--resume-key-file"), "{}", e.message());
    let e = code(ck.resume_episode(resume(&token)).await);
    assert_eq!(e.code(), Code::FailedPrecondition, "no key: {e:?}");
    let e = code(co.resume_episode(resume(&token)).await);
    assert_eq!(e.code(), Code::FailedPrecondition, "another bundle: {e:?}");
    assert!(
        e.message().contains("version \"0.0.0-random\"") && e.message().contains("another manifest"),
        "{}",
        e.message()
    );

    let old = cs.start_episode(start(true)).await.unwrap().into_inner().resume_token;
    tokio::time::sleep(Duration::from_millis(1300)).await;
    let e = code(cs.resume_episode(resume(&old)).await);
    assert_eq!(e.code(), Code::FailedPrecondition, "expired: {e:?}");
    assert!(e.message().contains("expired"), "{}", e.message());

    // A stream's first message names one episode source.
    let (tx, rx) = tokio::sync::mpsc::channel(1);
    tx.send(pb::EpisodeRequest { start: Some(start(true)), resume_token: token.clone(), ..Default::default() })
        .await
        .unwrap();
    let mut s = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    let e = s.next().await.expect("an answer").unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument, "{e:?}");

    // An episode ended by EndEpisode stays ended here.
    c.end_episode(pb::EndEpisodeRequest { episode_id: id.clone() }).await.unwrap();
    let e = code(c.resume_episode(resume(&token)).await);
    assert_eq!(e.code(), Code::FailedPrecondition);
    assert!(e.message().contains("was ended on this server"), "{}", e.message());

    // Metrics count resumes by outcome and token sizes; nothing secret in any log.
    let text = metrics_text(addrs.metrics.as_deref().expect("metrics address"));
    for outcome in ["forged", "malformed", "live_conflict"] {
        assert!(text.contains(&format!("diar_episode_resumes_total{{outcome=\"{outcome}\"}}")), "{outcome}\n{text}");
    }
    assert!(text.contains("diar_resume_token_bytes_count"), "{text}");
    let token_hex: String = token[4..20].iter().map(|b| format!("{b:02x}")).collect();
    for (name, s) in [("main", &main), ("foreign", &foreign), ("short", &short), ("other", &other_bundle)] {
        let log = s.log_text();
        for secret in [&key_text, &other_text, &token_hex] {
            assert!(!log.contains(secret.as_str()), "{name}'s log holds a key or a token");
        }
    }
}

/// GET /metrics.
fn metrics_text(addr: &str) -> String {
    use std::io::{Read, Write};
    let mut s = std::net::TcpStream::connect(addr).unwrap();
    write!(s, "GET /metrics HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\n\r\n").unwrap();
    let mut out = String::new();
    s.read_to_string(&mut out).unwrap();
    out
}
