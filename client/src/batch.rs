//! [`BatchEpisodes`]: `n` episodes stepped together, one ActBatch call per step (all or nothing),
//! with per-slot restarts.

use crate::{ClientError, DiarClient, Result, pb};

/// `n` episodes stepped together, one ActBatch call per step.
#[derive(Debug)]
pub struct BatchEpisodes {
    client: DiarClient,
    /// Episode ids, one per slot.
    pub ids: Vec<String>,
    /// Next step index, per slot.
    pub steps: Vec<u64>,
    /// The StartEpisode answers, per slot.
    pub started: Vec<pb::StartEpisodeResponse>,
    template: pb::StartEpisodeRequest,
}

impl BatchEpisodes {
    /// Starts one episode per seed (`None`: the server draws one) from `template`.
    pub async fn start(client: &DiarClient, template: pb::StartEpisodeRequest, seeds: &[Option<u64>]) -> Result<Self> {
        let mut b = Self { client: client.clone(), ids: vec![], steps: vec![], started: vec![], template };
        for &seed in seeds {
            match client.start_episode(pb::StartEpisodeRequest { seed, ..b.template.clone() }).await {
                Ok(r) => {
                    b.ids.push(r.episode_id.clone());
                    b.steps.push(0);
                    b.started.push(r);
                }
                Err(e) => {
                    b.end_quietly().await;
                    return Err(e);
                }
            }
        }
        Ok(b)
    }

    /// Number of slots.
    pub fn len(&self) -> usize {
        self.ids.len()
    }

    /// No slots.
    pub fn is_empty(&self) -> bool {
        self.ids.is_empty()
    }

    /// One step for every slot; `observations[i]` goes to slot `i`.
    pub async fn act(&mut self, observations: &[Vec<f32>]) -> Result<Vec<pb::ActResponse>> {
        if observations.len() != self.ids.len() {
            return Err(ClientError::Protocol {
                method: "ActBatch",
                message: format!("{} observations for {} episodes", observations.len(), self.ids.len()),
            });
        }
        let reqs = self
            .ids
            .iter()
            .zip(observations)
            .zip(&self.steps)
            .map(|((id, o), &s)| pb::ActRequest { episode_id: id.clone(), observation: o.clone(), step: Some(s) })
            .collect();
        let rs = self.client.act_batch(reqs, None).await?;
        for s in &mut self.steps {
            *s += 1;
        }
        Ok(rs)
    }

    /// Ends slot `i`'s episode and starts a new one there.
    pub async fn restart(&mut self, i: usize, seed: Option<u64>) -> Result<()> {
        let _ = self.client.end_episode(&self.ids[i]).await;
        let r = self.client.start_episode(pb::StartEpisodeRequest { seed, ..self.template.clone() }).await?;
        self.ids[i] = r.episode_id.clone();
        self.steps[i] = 0;
        self.started[i] = r;
        Ok(())
    }

    /// Ends every episode; returns their summaries.
    pub async fn end(self) -> Result<Vec<pb::EpisodeSummary>> {
        let mut out = Vec::with_capacity(self.ids.len());
        for id in &self.ids {
            out.push(self.client.end_episode(id).await?);
        }
        Ok(out)
    }

    /// Ends every episode, ignoring errors.
    pub async fn end_quietly(&self) {
        for id in &self.ids {
            let _ = self.client.end_episode(id).await;
        }
    }
}
