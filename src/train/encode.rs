//! Encoding segments to latents with a trained skill model: the data of stage 2 and the replay
//! buffer of stage 3.

use candle_core::Device;

use super::batch::gather;
use super::progress::Progress;
use crate::data::{SegmentIndex, Statistics};
use crate::error::Result;
use crate::models::SkillModel;

/// Encoded (state, latent) pairs.
#[derive(Clone)]
pub struct Encoded {
    /// Segment ids encoded.
    pub ids: Vec<usize>,
    /// Normalised s_t, (N, obs).
    pub states: Vec<f32>,
    /// Posterior means, (N, latent).
    pub latents: Vec<f32>,
}

/// A trained encoder over a dataset's segments.
pub struct SegmentEncoder<'a> {
    /// The stage-1 skill model (its encoder).
    pub skill: &'a SkillModel,
    /// The segments.
    pub seg: &'a SegmentIndex<'a>,
    /// Observation statistics (the encoder sees normalised observations).
    pub stats: &'a Statistics,
    /// Where the encoder runs.
    pub device: &'a Device,
}

impl SegmentEncoder<'_> {
    /// Encodes segments `ids` (posterior means, as LDCQ) in batches of 512.
    pub fn encode(&self, ids: &[usize], progress: &mut dyn Progress) -> Result<Encoded> {
        let mut states = Vec::with_capacity(ids.len() * self.seg.dataset().obs_dim());
        let mut latents = Vec::new();
        progress.message(&format!("encoding {} segments", ids.len()));
        for chunk in ids.chunks(512) {
            let b = gather(self.seg, chunk, self.stats, self.device)?;
            let post = self.skill.encode(&b.states, &b.actions)?;
            states.extend(b.s0.flatten_all()?.to_vec1::<f32>()?);
            latents.extend(post.mean.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(Encoded { ids: ids.to_vec(), states, latents })
    }
}
