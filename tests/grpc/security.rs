//! What the server protects: no call without the token when one is configured (admin calls
//! included), TLS with a generated certificate, a loopback default bind, message size limits.
//! The threat model is `docs/security.md`.

use std::time::{Duration, Instant};

use diar_server::Config;
use diar_server::config::Secret;
use diar_server::pb;
use diar_server::pb::admin_service_client::AdminServiceClient;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::metadata::MetadataValue;
use tonic::transport::{Certificate, Channel, ClientTlsConfig};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use super::harness::{OBS, TestServer, act, assert_status, start_episode, write_tiny};

/// `req` with `authorization: Bearer <token>`.
fn bearer<T>(req: T, token: &str) -> tonic::Request<T> {
    let mut r = tonic::Request::new(req);
    r.metadata_mut().insert("authorization", MetadataValue::try_from(format!("Bearer {token}")).unwrap());
    r
}

/// `req`, with `authorization: Bearer <token>` when a token is given.
fn maybe<T>(req: T, token: Option<&str>) -> tonic::Request<T> {
    match token {
        Some(t) => bearer(req, t),
        None => tonic::Request::new(req),
    }
}

/// Every PolicyService and AdminService RPC with `token` (none, or a wrong one); each must be
/// UNAUTHENTICATED. Returns how many calls were made.
async fn every_rpc(
    c: &mut PolicyServiceClient<Channel>,
    admin: &mut AdminServiceClient<Channel>,
    token: Option<&str>,
    id: &str,
) -> u32 {
    let (no, msg) = (Code::Unauthenticated, "missing or invalid bearer token");
    let act = pb::ActRequest { episode_id: id.into(), observation: OBS.to_vec(), step: None };
    assert_status(c.list_models(maybe(pb::ListModelsRequest {}, token)).await, no, msg);
    assert_status(c.get_model(maybe(pb::GetModelRequest::default(), token)).await, no, msg);
    assert_status(c.start_episode(maybe(pb::StartEpisodeRequest::default(), token)).await, no, msg);
    assert_status(c.act(maybe(act.clone(), token)).await, no, msg);
    assert_status(c.act_batch(maybe(pb::ActBatchRequest { requests: vec![act] }, token)).await, no, msg);
    assert_status(c.get_episode(maybe(pb::GetEpisodeRequest { episode_id: id.into() }, token)).await, no, msg);
    assert_status(c.end_episode(maybe(pb::EndEpisodeRequest { episode_id: id.into() }, token)).await, no, msg);
    let plan = pb::PlanRequest { observation: OBS.to_vec(), ..Default::default() };
    assert_status(c.plan(maybe(plan, token)).await, no, msg);
    let first = pb::EpisodeRequest { start: Some(Default::default()), observation: OBS.to_vec(), ..Default::default() };
    let stream = c.stream_episode(maybe(tokio_stream::iter([first]), token)).await;
    assert_status(stream.map(|_| ()), no, msg);
    assert_status(admin.reload_models(maybe(pb::ReloadModelsRequest {}, token)).await, no, msg);
    10
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn no_rpc_without_the_token() {
    // One token for everything (admin falls back to it).
    let server = TestServer::start(|c| c.auth_token = Some(Secret::new("s3cret-token"))).await;
    let mut c = server.policy().await;
    let mut admin = server.admin().await;
    let id = c.start_episode(bearer(pb::StartEpisodeRequest::default(), "s3cret-token")).await.unwrap();
    let id = id.into_inner().episode_id;
    let mut refused = 0;
    for token in [None, Some("wrong"), Some("s3cret-toke"), Some("s3cret-token-"), Some("")] {
        refused += every_rpc(&mut c, &mut admin, token, &id).await;
    }
    assert_eq!(server.metric("diar_auth_failures_total").await, f64::from(refused));
    // A refused call touched nothing: the episode is still there, unstepped.
    let s = c.get_episode(bearer(pb::GetEpisodeRequest { episode_id: id.clone() }, "s3cret-token")).await.unwrap();
    assert_eq!(s.into_inner().steps, 0);
    let r = admin.reload_models(bearer(pb::ReloadModelsRequest {}, "s3cret-token")).await;
    assert!(r.is_ok(), "{r:?}");
    assert!(server.health("").await.is_ok(), "health stays open for probes");

    // An admin token alone closes AdminService and leaves PolicyService open.
    let server = TestServer::start(|c| c.admin_token = Some(Secret::new("admin-only"))).await;
    let mut c = server.policy().await;
    let mut admin = server.admin().await;
    start_episode(&mut c, 0, Default::default()).await;
    assert_status(admin.reload_models(pb::ReloadModelsRequest {}).await, Code::Unauthenticated, "missing");
    assert_status(admin.reload_models(bearer(pb::ReloadModelsRequest {}, "x")).await, Code::Unauthenticated, "missing");
    assert!(admin.reload_models(bearer(pb::ReloadModelsRequest {}, "admin-only")).await.is_ok());
    assert_eq!(server.metric("diar_auth_failures_total").await, 2.0);
}

#[test]
fn the_default_bind_is_loopback() {
    let c = Config::default();
    assert!(c.addr.ip().is_loopback(), "{}", c.addr);
    assert!(c.metrics_addr.ip().is_loopback(), "{}", c.metrics_addr);
    assert!(c.auth_token.is_none() && c.tls_cert.is_none());
    // An empty token is refused rather than taken as "no token".
    let empty = Config::try_parse_from_file_and_args(None, ["diar-server", "--auth-token", " "], false);
    assert!(empty.unwrap_err().to_string().contains("auth_token must not be empty"));
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_round_trip_with_a_generated_certificate() {
    let key = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).expect("generate a certificate");
    let dir = tempfile::tempdir().unwrap();
    let (cert_path, key_path) = (dir.path().join("cert.pem"), dir.path().join("key.pem"));
    std::fs::write(&cert_path, key.cert.pem()).unwrap();
    std::fs::write(&key_path, key.signing_key.serialize_pem()).unwrap();
    let models = tempfile::tempdir().unwrap();
    write_tiny(&models.path().join("tiny"), "tiny", 7);
    let server = TestServer::spawn(models, |c| {
        c.tls_cert = Some(cert_path);
        c.tls_key = Some(key_path);
    })
    .await;

    let tls = ClientTlsConfig::new().ca_certificate(Certificate::from_pem(key.cert.pem())).domain_name("localhost");
    let url = format!("https://{}", server.addr);
    let channel = Channel::from_shared(url.clone()).unwrap().tls_config(tls).unwrap().connect().await.unwrap();
    let mut health = HealthClient::new(channel.clone());
    let until = Instant::now() + Duration::from_secs(20);
    loop {
        let s = health.check(HealthCheckRequest { service: String::new() }).await.unwrap().into_inner();
        if s.status() == ServingStatus::Serving {
            break;
        }
        assert!(Instant::now() < until, "never SERVING over TLS");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    let mut c = PolicyServiceClient::new(channel);
    let id = start_episode(&mut c, 1, Default::default()).await;
    let r = act(&mut c, &id, &OBS).await.unwrap();
    assert_eq!((r.step, r.action.len()), (0, 2));
    c.end_episode(pb::EndEpisodeRequest { episode_id: id }).await.unwrap();

    // Plaintext to the TLS port gets nowhere; neither does TLS with an untrusted root.
    let plain = Channel::from_shared(format!("http://{}", server.addr)).unwrap().timeout(Duration::from_secs(2));
    let plain = match plain.connect().await {
        Ok(ch) => PolicyServiceClient::new(ch).list_models(pb::ListModelsRequest {}).await.is_ok(),
        Err(_) => false,
    };
    assert!(!plain, "a plaintext call succeeded on the TLS port");
    let other = rcgen::generate_simple_self_signed(vec!["localhost".to_string()]).unwrap();
    let untrusted =
        ClientTlsConfig::new().ca_certificate(Certificate::from_pem(other.cert.pem())).domain_name("localhost");
    let bad = Channel::from_shared(url).unwrap().tls_config(untrusted).unwrap().connect().await;
    assert!(bad.is_err(), "a certificate from another root was accepted");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_messages_are_resource_exhausted() {
    const LIMIT: usize = 64 << 10;
    let server = TestServer::start(|c| c.max_message_bytes = LIMIT).await;
    let channel = server.channel().await;
    let mut c = PolicyServiceClient::new(channel).max_encoding_message_size(usize::MAX);
    let id = start_episode(&mut c, 0, Default::default()).await;
    let huge = vec![0.5f32; LIMIT / 4 + 16];
    let too_large = "Error, decoded message length too large";

    // Unary: refused before the handler runs.
    assert_status(act(&mut c, &id, &huge).await, Code::ResourceExhausted, too_large);
    let long_id = pb::GetEpisodeRequest { episode_id: "x".repeat(LIMIT + 1) };
    assert_status(c.get_episode(long_id).await, Code::ResourceExhausted, too_large);

    // A stream: the oversized message ends the stream with the same code and frees its episode.
    let (tx, rx) = mpsc::channel(2);
    tx.send(pb::EpisodeRequest { start: Some(Default::default()), observation: OBS.to_vec(), ..Default::default() })
        .await
        .unwrap();
    let mut resp = c.stream_episode(ReceiverStream::new(rx)).await.unwrap().into_inner();
    resp.message().await.unwrap().unwrap();
    tx.send(pb::EpisodeRequest { observation: huge.clone(), ..Default::default() }).await.unwrap();
    let end = tokio::time::timeout(Duration::from_secs(5), resp.message()).await.unwrap();
    assert_status(end, Code::ResourceExhausted, too_large);

    // A response over the limit (4096 candidates × 16 floats) is refused the same way.
    let plan = pb::PlanRequest { observation: OBS.to_vec(), num_samples: Some(4096), ..Default::default() };
    assert_status(c.plan(plan).await, Code::ResourceExhausted, "Error, encoded message length too large");

    // The server is still up and the first episode still usable.
    assert_eq!(act(&mut c, &id, &OBS).await.unwrap().step, 0);
    server.wait_metric("diar_episodes_active", 1.0, Duration::from_secs(5)).await;
    assert!(server.health("").await.is_ok());
}
