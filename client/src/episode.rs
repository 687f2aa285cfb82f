//! [`Episode`]: one episode driven over unary `Act` calls, each step carrying its index (so a
//! retried step is answered from the server's replay slot), ended on [`Episode::end`] or, when
//! dropped, in the background.

use crate::{DiarClient, Result, pb};

impl DiarClient {
    /// Starts an episode and returns its handle (steps carry their index).
    pub async fn episode(&self, start: pb::StartEpisodeRequest) -> Result<Episode> {
        let started = self.start_episode(start).await?;
        Ok(Episode { client: self.clone(), id: started.episode_id.clone(), started, next_step: 0, ended: false })
    }
}

/// One episode driven over unary `Act` calls. Dropped without [`Episode::end`], it ends the
/// episode in the background (when a tokio runtime is current); the server's idle TTL frees it
/// otherwise.
#[derive(Debug)]
pub struct Episode {
    client: DiarClient,
    /// The episode id.
    pub id: String,
    /// The StartEpisode answer (model, seed, resolved options).
    pub started: pb::StartEpisodeResponse,
    next_step: u64,
    ended: bool,
}

impl Episode {
    /// Index of the next step.
    pub fn step(&self) -> u64 {
        self.next_step
    }

    /// Decides the next step.
    pub async fn act(&mut self, observation: &[f32]) -> Result<pb::ActResponse> {
        let req = pb::ActRequest { episode_id: self.id.clone(), observation: observation.to_vec(), step: Some(self.next_step) };
        let r = self.client.act(req, None).await?;
        self.next_step += 1;
        Ok(r)
    }

    /// Counters so far.
    pub async fn summary(&self) -> Result<pb::EpisodeSummary> {
        self.client.get_episode(&self.id).await
    }

    /// Ends the episode.
    pub async fn end(mut self) -> Result<pb::EpisodeSummary> {
        self.ended = true;
        self.client.end_episode(&self.id).await
    }
}

impl Drop for Episode {
    fn drop(&mut self) {
        if self.ended {
            return;
        }
        if let Ok(handle) = tokio::runtime::Handle::try_current() {
            let (client, id) = (self.client.clone(), std::mem::take(&mut self.id));
            handle.spawn(async move {
                let _ = client.end_episode(&id).await;
            });
        }
    }
}
