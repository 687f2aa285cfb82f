//! [`Episode`]: one episode driven over unary `Act` calls, each step carrying its index (so a
//! retried step is answered from the server's replay slot), ended on [`Episode::end`] or, when
//! dropped, in the background.
//!
//! A resumable episode ([`DiarClient::resumable_episode`]) keeps the resume token of its latest
//! answer. When its server is lost ([`ClientError::server_lost`]), it resumes on the next of its
//! targets (the fallbacks in order, the first server again last) and sends the failed step again,
//! with the same index and observation: the caller gets the answer the lost server would have
//! given. When the server reached does not hold the episode ([`ClientError::episode_not_here`]:
//! another process behind the same address), it resumes there first.

use crate::{ClientError, DiarClient, Result, pb};

impl DiarClient {
    /// Starts an episode and returns its handle (steps carry their index).
    pub async fn episode(&self, start: pb::StartEpisodeRequest) -> Result<Episode> {
        let started = self.start_episode(start).await?;
        Ok(Episode::new(vec![self.clone()], started))
    }

    /// Starts a resumable episode on this server (or, when it is lost, on the first of
    /// `fallbacks` that answers) that fails over to the others (servers with the same bundles and
    /// resume key) when its server is lost.
    pub async fn resumable_episode(&self, start: pb::StartEpisodeRequest, fallbacks: Vec<DiarClient>) -> Result<Episode> {
        let targets = [vec![self.clone()], fallbacks].concat();
        let start = pb::StartEpisodeRequest { resumable: true, ..start };
        let mut lost = None;
        for (i, t) in targets.iter().enumerate() {
            match t.start_episode(start.clone()).await {
                Ok(started) => {
                    let mut ep = Episode::new(targets, started);
                    ep.current = i;
                    return Ok(ep);
                }
                Err(e) if e.server_lost() => lost = lost.or(Some(e)),
                Err(e) => return Err(e),
            }
        }
        Err(lost.expect("at least one target was tried. This is a bug."))
    }
}

/// One episode driven over unary `Act` calls. Dropped without [`Episode::end`], it ends the
/// episode in the background (when a tokio runtime is current); the server's idle TTL frees it
/// otherwise.
#[derive(Debug)]
pub struct Episode {
    /// The servers it may run on; `targets[current]` is the one it runs on.
    targets: Vec<DiarClient>,
    current: usize,
    /// The episode id.
    pub id: String,
    /// The StartEpisode answer (model, seed, resolved options; after a failover, the
    /// ResumeEpisode answer).
    pub started: pb::StartEpisodeResponse,
    /// The latest resume token (empty when not resumable).
    token: Vec<u8>,
    failovers: u32,
    next_step: u64,
    ended: bool,
}

impl Episode {
    fn new(targets: Vec<DiarClient>, started: pb::StartEpisodeResponse) -> Self {
        let (id, token) = (started.episode_id.clone(), started.resume_token.clone());
        Self { targets, current: 0, id, started, token, failovers: 0, next_step: 0, ended: false }
    }

    /// Index of the next step.
    pub fn step(&self) -> u64 {
        self.next_step
    }

    /// The server the episode runs on now.
    pub fn client(&self) -> &DiarClient {
        &self.targets[self.current]
    }

    /// Times the episode moved to another server.
    pub fn failovers(&self) -> u32 {
        self.failovers
    }

    /// The latest resume token (empty when the episode is not resumable).
    pub fn resume_token(&self) -> &[u8] {
        &self.token
    }

    /// Decides the next step (on another server, resumed, if this one is lost).
    pub async fn act(&mut self, observation: &[f32]) -> Result<pb::ActResponse> {
        let req = pb::ActRequest { episode_id: self.id.clone(), observation: observation.to_vec(), step: Some(self.next_step) };
        let mut moves = 0;
        let r = loop {
            match self.client().act(req.clone(), None).await {
                Ok(r) => break r,
                // Each move tries every other target; a step gets as many moves as there are.
                Err(e) if (e.server_lost() || e.episode_not_here()) && !self.token.is_empty() && moves < self.targets.len() => {
                    moves += 1;
                    self.fail_over(e).await?;
                }
                Err(e) => return Err(e),
            }
        };
        if !r.resume_token.is_empty() {
            self.token.clone_from(&r.resume_token);
        }
        self.next_step += 1;
        Ok(r)
    }

    /// Resumes the episode on the next target that takes its token: after a lost server, the
    /// others in order, then the current one again (a server restarted at the same address);
    /// after a NOT_FOUND ([`ClientError::episode_not_here`]: another process behind the same
    /// address), the current one first. `lost` when none does.
    async fn fail_over(&mut self, lost: ClientError) -> Result<()> {
        let n = self.targets.len();
        let first = if lost.episode_not_here() { 0 } else { 1 };
        for k in first..first + n {
            let i = (self.current + k) % n;
            if let Ok(r) = self.targets[i].resume_episode(self.token.clone()).await
                && r.episode_id == self.id
            {
                self.current = i;
                self.failovers += 1;
                self.token.clone_from(&r.resume_token);
                self.started = r;
                return Ok(());
            }
        }
        Err(lost)
    }

    /// Counters so far.
    pub async fn summary(&self) -> Result<pb::EpisodeSummary> {
        self.client().get_episode(&self.id).await
    }

    /// Leaves the episode on its server, neither ended nor stepped again (its idle TTL frees it).
    pub fn abandon(mut self) {
        self.ended = true;
    }

    /// Ends the episode.
    pub async fn end(mut self) -> Result<pb::EpisodeSummary> {
        self.ended = true;
        self.client().end_episode(&self.id).await
    }
}

impl Drop for Episode {
    fn drop(&mut self) {
        if self.ended {
            return;
        }
        if let Ok(handle) = tokio::runtime::Handle::try_current() {
            let (client, id) = (self.client().clone(), std::mem::take(&mut self.id));
            handle.spawn(async move {
                let _ = client.end_episode(&id).await;
            });
        }
    }
}
