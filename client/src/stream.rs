//! [`StreamSession`]: one episode over one StreamEpisode call, in lockstep, with a per-step
//! answer timeout; the stream is never retried (a failed stream is gone, with its episode).

use std::time::Duration;

use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::{Request, Streaming};

use crate::{ClientError, DiarClient, Result, pb};

impl DiarClient {
    /// Opens a StreamEpisode call for a new episode; the start message goes with the first
    /// observation. `step_timeout` bounds the wait for each answer (default: the deadline).
    pub async fn stream(&self, start: pb::StartEpisodeRequest, step_timeout: Option<Duration>) -> Result<StreamSession> {
        let (tx, rx) = mpsc::channel::<pb::EpisodeRequest>(4);
        let mut req = Request::new(ReceiverStream::new(rx));
        if let Some(a) = &self.auth {
            req.metadata_mut().insert("authorization", a.clone());
        }
        let mut c = self.policy.clone();
        let inbound = c.stream_episode(req).await.map_err(|s| ClientError::from_status("StreamEpisode", &s))?.into_inner();
        Ok(StreamSession {
            tx: Some(tx),
            rx: inbound,
            start: Some(start),
            step: 0,
            episode_id: None,
            step_timeout: step_timeout.or(self.cfg.deadline),
            client: self.clone(),
        })
    }
}

/// One episode over one StreamEpisode call, in lockstep (each observation waits for its
/// answer). [`StreamSession::finish`] half-closes the stream, which ends the episode; dropping
/// the session drops the stream, which frees it.
#[derive(Debug)]
pub struct StreamSession {
    tx: Option<mpsc::Sender<pb::EpisodeRequest>>,
    rx: Streaming<pb::ActResponse>,
    start: Option<pb::StartEpisodeRequest>,
    step: u64,
    /// The episode id (known after the first answer).
    pub episode_id: Option<String>,
    step_timeout: Option<Duration>,
    client: DiarClient,
}

impl StreamSession {
    /// Index of the next step.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// Sends one observation and waits for its action.
    pub async fn act(&mut self, observation: &[f32]) -> Result<pb::ActResponse> {
        const M: &str = "StreamEpisode";
        let tx = self.tx.as_ref().ok_or(ClientError::Protocol { method: M, message: "the stream is closed".into() })?;
        let msg = pb::EpisodeRequest { start: self.start.take(), observation: observation.to_vec(), step: Some(self.step), ..Default::default() };
        if tx.send(msg).await.is_err() {
            self.tx = None;
            return Err(self.closed_error().await);
        }
        let next = self.rx.message();
        let got = match self.step_timeout {
            Some(d) => match tokio::time::timeout(d, next).await {
                Ok(r) => r,
                Err(_) => {
                    self.tx = None;
                    return Err(ClientError::DeadlineExceeded {
                        method: M,
                        message: format!("no answer within {:.3} s (stream dropped)", d.as_secs_f64()),
                    });
                }
            },
            None => next.await,
        };
        match got {
            Ok(Some(r)) => {
                self.step += 1;
                if self.episode_id.is_none() {
                    self.episode_id = Some(r.episode_id.clone());
                }
                Ok(r)
            }
            Ok(None) => {
                self.tx = None;
                Err(ClientError::Protocol { method: M, message: "the server closed the stream".into() })
            }
            Err(s) => {
                self.tx = None;
                Err(ClientError::from_status(M, &s))
            }
        }
    }

    async fn closed_error(&mut self) -> ClientError {
        match self.rx.message().await {
            Err(s) => ClientError::from_status("StreamEpisode", &s),
            _ => ClientError::Protocol { method: "StreamEpisode", message: "the stream is closed".into() },
        }
    }

    /// Counters so far (GetEpisode).
    pub async fn summary(&self) -> Result<pb::EpisodeSummary> {
        match &self.episode_id {
            Some(id) => self.client.get_episode(id).await,
            None => Err(ClientError::Protocol { method: "GetEpisode", message: "no step was decided yet".into() }),
        }
    }

    /// Reads the summary (when a step was decided), then half-closes the stream, which ends the
    /// episode, and waits (at most 5 s) for the server to close its side.
    pub async fn finish(mut self) -> Result<Option<pb::EpisodeSummary>> {
        let summary = if self.episode_id.is_some() { Some(self.summary().await?) } else { None };
        self.tx = None;
        let drain = async {
            loop {
                match self.rx.message().await {
                    Ok(Some(_)) => continue,
                    Ok(None) => return Ok(()),
                    Err(s) if s.code() == tonic::Code::Cancelled => return Ok(()),
                    Err(s) => return Err(ClientError::from_status("StreamEpisode", &s)),
                }
            }
        };
        // On a timeout the stream is dropped here, and the server frees the episode.
        if let Ok(r) = tokio::time::timeout(Duration::from_secs(5), drain).await {
            r?;
        }
        Ok(summary)
    }
}
