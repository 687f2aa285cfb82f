//! Observation normalisation and action de-normalisation / clipping.

use crate::bundle::{Manifest, Normalization};
use crate::error::{Error, Result};

/// Maps raw observations to the networks' inputs and the networks' actions back to the
/// environment's units, clipped to the bundle's bounds.
#[derive(Debug, Clone)]
pub struct Normalizer {
    obs_mean: Vec<f32>,
    obs_std: Vec<f32>,
    act_mean: Vec<f32>,
    act_std: Vec<f32>,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl Normalizer {
    /// From a (validated) manifest.
    pub fn from_manifest(m: &Manifest) -> Self {
        Self::new(&m.normalization, &m.action_low, &m.action_high)
    }

    /// From (validated) statistics and action bounds.
    pub fn new(n: &Normalization, low: &[f32], high: &[f32]) -> Self {
        Self {
            obs_mean: n.obs_mean.clone(),
            obs_std: n.obs_std.clone(),
            act_mean: n.act_mean.clone(),
            act_std: n.act_std.clone(),
            low: low.to_vec(),
            high: high.to_vec(),
        }
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_mean.len()
    }

    /// Checks an observation (length, finiteness) and normalises it.
    pub fn observation(&self, obs: &[f32]) -> Result<Vec<f32>> {
        if obs.len() != self.obs_dim() {
            return Err(Error::invalid("observation", format!("has {} values, the model expects {}", obs.len(), self.obs_dim())));
        }
        if let Some(i) = obs.iter().position(|v| !v.is_finite()) {
            return Err(Error::invalid("observation", format!("value {i} is not finite ({})", obs[i])));
        }
        Ok(obs.iter().zip(&self.obs_mean).zip(&self.obs_std).map(|((x, m), s)| (x - m) / s).collect())
    }

    /// De-normalises a network observation (e.g. the predicted ŝ_{t+H}).
    pub fn denormalize_observation(&self, obs: &[f32]) -> Vec<f32> {
        obs.iter().zip(&self.obs_mean).zip(&self.obs_std).map(|((x, m), s)| x * s + m).collect()
    }

    /// De-normalises a network action and clips it to the bounds; a non-finite network output
    /// becomes the midpoint of the bounds.
    pub fn action(&self, a: &[f32]) -> Vec<f32> {
        a.iter()
            .enumerate()
            .map(|(i, x)| {
                let v = x * self.act_std[i] + self.act_mean[i];
                if v.is_finite() { v.clamp(self.low[i], self.high[i]) } else { 0.5 * (self.low[i] + self.high[i]) }
            })
            .collect()
    }
}
