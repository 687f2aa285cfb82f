//! `StreamEpisode`: one episode over one bidirectional stream.
//!
//! The first message starts an episode or names an existing one; each observation is answered
//! in order. The stream owns the episode: a half-close ends it (`stream_closed`), a vanished
//! client or a failed message frees it (`stream_dropped`), and shutdown ends it after the step in
//! progress (`shutdown`, the stream closes with UNAVAILABLE).

use std::sync::Arc;
use std::time::Instant;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Code, Request, Response, Status, Streaming};
use tracing::Instrument;

use super::{Arrival, CallRecord, Needs, Shared, step};
use crate::convert;
use crate::episodes::EpisodeEntry;
use crate::pb;
use crate::status::ServeError;

/// The response stream type.
pub type ActStream = ReceiverStream<Result<pb::ActResponse, Status>>;

/// Ends the stream's episode when the stream task finishes, however it finishes.
struct Owned {
    state: Arc<Shared>,
    entry: Arc<EpisodeEntry>,
    reason: &'static str,
}

impl Drop for Owned {
    fn drop(&mut self) {
        self.state.episodes.remove(&self.entry.id, self.reason);
    }
}

pub(crate) fn stream_episode(
    state: Arc<Shared>,
    req: Request<Streaming<pb::EpisodeRequest>>,
) -> Result<Response<ActStream>, Status> {
    let arrival = Arrival::of(&req);
    if let Err(e) = state.check(Needs::NewWork) {
        state.metrics.request("StreamEpisode", e.code(), arrival.at.elapsed());
        return Err(e.into());
    }
    let inbound = req.into_inner();
    let (tx, rx) = mpsc::channel(4);
    let span = tracing::debug_span!("stream_episode");
    tokio::spawn(run(state, inbound, tx, arrival).instrument(span));
    Ok(Response::new(ReceiverStream::new(rx)))
}

type Tx = mpsc::Sender<Result<pb::ActResponse, Status>>;

async fn run(state: Arc<Shared>, mut inbound: Streaming<pb::EpisodeRequest>, tx: Tx, arrival: Arrival) {
    let mut record =
        CallRecord { metrics: state.metrics.clone(), method: "StreamEpisode", start: arrival.at, code: None };
    let mut owned: Option<Owned> = None;
    let mut drain = state.drain_signal.clone();
    let deadline = arrival.deadline;
    let code = loop {
        let msg = tokio::select! {
            biased;
            _ = tx.closed() => break Code::Cancelled,
            _ = crate::shutdown::raised(&mut drain) => {
                set_reason(&mut owned, "shutdown");
                let _ = tx.send(Err(ServeError::ShuttingDown.into())).await;
                break Code::Unavailable;
            }
            _ = sleep_until(deadline) => {
                let _ = tx.send(Err(ServeError::DeadlineExceeded(arrival.at.elapsed()).into())).await;
                break Code::DeadlineExceeded;
            }
            m = inbound.message() => m,
        };
        let m = match msg {
            Ok(Some(m)) => m,
            Ok(None) => {
                set_reason(&mut owned, "stream_closed");
                break Code::Ok;
            }
            Err(status) => {
                // A message the codec refused (too large, undecodable) ends the stream with that
                // error. Never waits: a vanished client may leave the channel full.
                let status = crate::limits::remap(status);
                let code = status.code();
                let _ = tx.try_send(Err(status));
                break code;
            }
        };
        let step_arrival = Arrival { at: Instant::now(), deadline };
        let result = tokio::select! {
            r = handle(&state, &mut owned, m, step_arrival) => r,
            _ = tx.closed() => break Code::Cancelled,
        };
        match result {
            Ok(Some(resp)) => {
                if tx.send(Ok(resp)).await.is_err() {
                    break Code::Cancelled;
                }
            }
            Ok(None) => {}
            Err(e) => {
                let code = e.code();
                let _ = tx.send(Err(e.into())).await;
                break code;
            }
        }
    };
    record.code = Some(code);
    drop(owned);
}

fn set_reason(owned: &mut Option<Owned>, reason: &'static str) {
    if let Some(o) = owned {
        o.reason = reason;
    }
}

async fn sleep_until(deadline: Option<Instant>) {
    match deadline {
        Some(d) => tokio::time::sleep_until(d.into()).await,
        None => std::future::pending().await,
    }
}

async fn handle(
    state: &Arc<Shared>,
    owned: &mut Option<Owned>,
    m: pb::EpisodeRequest,
    arrival: Arrival,
) -> Result<Option<pb::ActResponse>, ServeError> {
    let entry = match owned {
        None => {
            let sources = [m.start.is_some(), !m.episode_id.is_empty(), !m.resume_token.is_empty()];
            if sources.iter().filter(|&&b| b).count() > 1 {
                return Err(ServeError::invalid(
                    "episode_id",
                    "the first message sets one of start, episode_id or resume_token",
                ));
            }
            let entry = if let Some(start) = m.start {
                state.check(Needs::NewWork)?;
                step::start(state, start, "start.options")?
            } else if !m.resume_token.is_empty() {
                state.check(Needs::NewWork)?;
                step::resume(state, &m.resume_token)?.0
            } else if !m.episode_id.is_empty() {
                state.episodes.get(&m.episode_id)?
            } else {
                return Err(ServeError::invalid(
                    "start",
                    "the first message must start an episode (start), name one (episode_id) or resume one \
                     (resume_token)",
                ));
            };
            *owned = Some(Owned { state: Arc::clone(state), entry: Arc::clone(&entry), reason: "stream_dropped" });
            if m.observation.is_empty() {
                return Ok(None);
            }
            entry
        }
        Some(o) => {
            if m.start.is_some() {
                return Err(ServeError::invalid("start", "only the first message may start an episode"));
            }
            if !m.resume_token.is_empty() {
                return Err(ServeError::invalid("resume_token", "only the first message may resume an episode"));
            }
            if !m.episode_id.is_empty() && m.episode_id != o.entry.id {
                return Err(ServeError::invalid("episode_id", "names a different episode than this stream's"));
            }
            Arc::clone(&o.entry)
        }
    };
    let step = convert::step_request(entry, m.observation, m.step, "observation")?;
    let (entry, out) = step::act_one(state, step, arrival).await?;
    Ok(Some(convert::act_response(&entry, &out)))
}
