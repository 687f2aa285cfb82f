//! StreamEpisode: start or attach, one answer per observation, half-close ends the episode, a
//! dropped stream frees it.

use std::time::{Duration, Instant};

use diar_server::pb;
use diar_server::pb::policy_service_client::PolicyServiceClient;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::Code;
use tonic::transport::Channel;

use super::harness::{OBS, TestServer, assert_status, cuttable_proxy, start_episode};

fn obs_msg(i: usize) -> pb::EpisodeRequest {
    pb::EpisodeRequest { observation: vec![0.01 * i as f32, 0.0, 0.1, -0.1], ..Default::default() }
}

/// Opens a stream; returns the sender and the response stream.
async fn open(
    c: &mut PolicyServiceClient<Channel>,
    first: pb::EpisodeRequest,
) -> (mpsc::Sender<pb::EpisodeRequest>, tonic::Streaming<pb::ActResponse>) {
    let (tx, rx) = mpsc::channel(8);
    tx.send(first).await.unwrap();
    let resp = c.stream_episode(ReceiverStream::new(rx)).await.expect("stream opens").into_inner();
    (tx, resp)
}

async fn next(resp: &mut tonic::Streaming<pb::ActResponse>) -> pb::ActResponse {
    tokio::time::timeout(Duration::from_secs(10), resp.message())
        .await
        .expect("answer in time")
        .unwrap()
        .expect("a message")
}

/// Waits (at most 5 s) until the episode is gone.
async fn wait_gone(c: &mut PolicyServiceClient<Channel>, id: &str) -> tonic::Status {
    let until = Instant::now() + Duration::from_secs(5);
    loop {
        match c.get_episode(pb::GetEpisodeRequest { episode_id: id.into() }).await {
            Err(s) if s.code() == Code::NotFound => return s,
            _ => assert!(Instant::now() < until, "episode {id} was not freed"),
        }
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_streamed_episode_ends_with_the_stream() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let first = pb::EpisodeRequest {
        start: Some(pb::StartEpisodeRequest { model: "tiny".into(), seed: Some(4), options: None, ..Default::default() }),
        observation: OBS.to_vec(),
        ..Default::default()
    };
    let (tx, mut resp) = open(&mut c, first).await;
    let r0 = next(&mut resp).await;
    assert_eq!((r0.step, r0.replan_reason()), (0, pb::ReplanReason::Start));
    let id = r0.episode_id.clone();
    for i in 1..6 {
        tx.send(obs_msg(i)).await.unwrap();
        let r = next(&mut resp).await;
        assert_eq!((r.step, r.episode_id.as_str()), (i as u64, id.as_str()));
    }
    // While the stream is open the episode is visible to unary calls too.
    let s = c.get_episode(pb::GetEpisodeRequest { episode_id: id.clone() }).await.unwrap().into_inner();
    assert_eq!(s.steps, 6);
    drop(tx); // half-close
    let end = tokio::time::timeout(Duration::from_secs(5), resp.message()).await.unwrap();
    assert!(matches!(end, Ok(None)), "the stream ends cleanly: {end:?}");
    let gone = wait_gone(&mut c, &id).await;
    assert!(gone.message().contains("ended with its stream"), "{}", gone.message());
    let (_, text) = server.http_get("/metrics").await;
    assert!(text.contains("diar_episodes_ended_total{reason=\"stream_closed\"} 1"), "{text}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dropped_stream_frees_its_episode() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    // The stream goes through a proxy whose connection the test cuts.
    let (proxy, cut) = cuttable_proxy(server.addr).await;
    let channel = Channel::from_shared(format!("http://{proxy}")).unwrap().connect().await.unwrap();
    let mut via_proxy = PolicyServiceClient::new(channel);
    let first = pb::EpisodeRequest { start: Some(Default::default()), observation: OBS.to_vec(), ..Default::default() };
    let (tx, mut resp) = open(&mut via_proxy, first).await;
    let id = next(&mut resp).await.episode_id;
    tx.send(obs_msg(1)).await.unwrap();
    assert_eq!(next(&mut resp).await.step, 1);
    // The client vanishes without half-closing.
    cut.send(()).unwrap();
    wait_gone(&mut c, &id).await;
    let (_, text) = server.http_get("/metrics").await;
    assert!(text.contains("diar_episodes_ended_total{reason=\"stream_dropped\"} 1"), "{text}");
    drop(tx);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stream_attaches_to_an_existing_episode() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    let id = start_episode(&mut c, 2, Default::default()).await;
    c.act(pb::ActRequest { episode_id: id.clone(), observation: OBS.to_vec(), step: None }).await.unwrap();
    // The first message names the episode and carries no observation: no answer for it.
    let (tx, mut resp) = open(&mut c, pb::EpisodeRequest { episode_id: id.clone(), ..Default::default() }).await;
    for i in 1..4 {
        tx.send(pb::EpisodeRequest { step: Some(i as u64), ..obs_msg(i) }).await.unwrap();
        let r = next(&mut resp).await;
        assert_eq!((r.step, r.episode_id.as_str()), (i as u64, id.as_str()));
    }
    drop(tx);
    assert!(matches!(resp.message().await, Ok(None)));
    wait_gone(&mut c, &id).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn stream_errors_end_the_stream() {
    let server = TestServer::start(|_| {}).await;
    let mut c = server.policy().await;
    // Neither start nor episode_id.
    let (_tx, mut resp) = open(&mut c, obs_msg(0)).await;
    assert_status(resp.message().await, Code::InvalidArgument, "start: the first message must start an episode");
    // Unknown episode.
    let (_tx, mut resp) = open(&mut c, pb::EpisodeRequest { episode_id: "feed".into(), ..obs_msg(0) }).await;
    assert_status(resp.message().await, Code::NotFound, "episode \"feed\" not found");
    // A bad observation mid-stream fails the stream and frees the episode.
    let first = pb::EpisodeRequest { start: Some(Default::default()), observation: OBS.to_vec(), ..Default::default() };
    let (tx, mut resp) = open(&mut c, first).await;
    let id = next(&mut resp).await.episode_id;
    tx.send(pb::EpisodeRequest { observation: vec![f32::NAN; 4], ..Default::default() }).await.unwrap();
    assert_status(resp.message().await, Code::InvalidArgument, "observation[0]: is not finite");
    wait_gone(&mut c, &id).await;
    // Only the first message may start an episode.
    let first = pb::EpisodeRequest { start: Some(Default::default()), ..Default::default() };
    let (tx, mut resp) = open(&mut c, first).await;
    tx.send(pb::EpisodeRequest { start: Some(Default::default()), ..obs_msg(1) }).await.unwrap();
    assert_status(resp.message().await, Code::InvalidArgument, "start: only the first message");
}
