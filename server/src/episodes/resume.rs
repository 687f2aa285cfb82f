//! Resumed episodes joining the table: [`EpisodeStore::resume`] and the rule for an id that is
//! live already.

use std::sync::Arc;

use diar::planner::{Episode, EpisodeOptions};

use super::{EpisodeEntry, EpisodeStore, StepOutcome, lock};
use crate::registry::LoadedModel;
use crate::resume::Resumer;
use crate::status::ServeError;

/// An episode as a token (or a start) brings it, before it joins the table.
#[derive(Debug)]
pub struct Restored {
    /// Its id.
    pub id: String,
    /// Its sampling seed.
    pub seed: u64,
    /// The resolved options.
    pub options: EpisodeOptions,
    /// The planner's state.
    pub episode: Episode,
    /// The last decided step and its observation (for replays).
    pub last: Option<(Vec<f32>, StepOutcome)>,
    /// When the episode started (Unix time, milliseconds).
    pub started_unix_ms: i64,
    /// Times it has been resumed (on any server), this resume included.
    pub resumes: u64,
}

impl EpisodeStore {
    /// Puts a resumed episode back under its id. When that id is live here already, the live
    /// episode is returned (with `true`) if its state is the token's (a retried ResumeEpisode), and
    /// refused otherwise: resuming must never fork a live episode. An id this server saw ended by
    /// EndEpisode is refused too.
    pub fn resume(
        &self,
        model: Arc<LoadedModel>,
        parts: Restored,
        resume: Arc<Resumer>,
    ) -> Result<(Arc<EpisodeEntry>, bool), ServeError> {
        let live = lock(&self.map).get(&parts.id).cloned();
        if let Some(live) = live {
            let core = lock(&live.core);
            let same = live.model.version == model.version && core.episode.snapshot() == parts.episode.snapshot();
            let (here, there) = (core.next_step(), parts.episode.counters().steps);
            drop(core);
            if same {
                self.touch(&live);
                return Ok((live, true));
            }
            return Err(ServeError::ResumeConflict(format!(
                "episode {} is live on this server at step {here} and the token is for step {there}; continue the live \
                 episode with its latest token or Act, or end it first",
                parts.id
            )));
        }
        if lock(&self.tombstones).1.get(&parts.id) == Some(&"ended") {
            return Err(ServeError::ResumeConflict(format!("episode {} was ended on this server", parts.id)));
        }
        let mut map = lock(&self.map);
        if map.contains_key(&parts.id) {
            return Err(ServeError::ResumeConflict(format!("episode {} is being resumed by another call", parts.id)));
        }
        if map.len() >= self.max {
            return Err(ServeError::TooManyEpisodes(self.max));
        }
        let entry = self.insert(&mut map, model, parts, Some(resume));
        Ok((entry, false))
    }
}
