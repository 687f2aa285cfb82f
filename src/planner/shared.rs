//! The [`Planner`]: the immutable networks of one bundle and everything needed to turn them into
//! decisions (normaliser, default options, diffusion schedule, device).

use candle_core::{Device, Tensor};

use super::{EpisodeOptions, Normalizer, PolicyNetworks};
use crate::bundle::Bundle;
use crate::diffusion::Schedule;
use crate::error::{Error, Result};

/// The immutable networks of a bundle plus everything needed to turn them into decisions;
/// shared (through an `Arc`) by all episodes of that bundle.
#[derive(Debug)]
pub struct Planner<M: PolicyNetworks = super::Policy> {
    pub(super) nets: M,
    pub(super) normalizer: Normalizer,
    pub(super) defaults: EpisodeOptions,
    pub(super) schedule: Schedule,
    pub(super) device: Device,
}

impl Planner<Bundle> {
    /// A planner over a loaded bundle, with the manifest's planner defaults
    /// ([`EpisodeOptions::from_manifest`]).
    pub fn from_bundle(bundle: Bundle) -> Result<Self> {
        let m = &bundle.manifest;
        let defaults = EpisodeOptions::from_manifest(&m.planner);
        let normalizer = Normalizer::from_manifest(m);
        let schedule = bundle.schedule.clone();
        let device = bundle.device.clone();
        Self::new(bundle, normalizer, defaults, schedule, device)
    }
}

impl<M: PolicyNetworks> Planner<M> {
    /// A planner over any [`PolicyNetworks`].
    pub fn new(nets: M, normalizer: Normalizer, defaults: EpisodeOptions, schedule: Schedule, device: Device) -> Result<Self> {
        if normalizer.obs_dim() != nets.obs_dim() {
            return Err(Error::Config("normaliser and networks disagree on obs_dim".into()));
        }
        defaults.validate(&schedule)?;
        Ok(Self { nets, normalizer, defaults, schedule, device })
    }

    /// The networks.
    pub fn networks(&self) -> &M {
        &self.nets
    }

    /// The default episode options.
    pub fn defaults(&self) -> &EpisodeOptions {
        &self.defaults
    }

    /// The normaliser.
    pub fn normalizer(&self) -> &Normalizer {
        &self.normalizer
    }

    /// The diffusion schedule (for validating sampler options).
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// The device the networks compute on.
    pub fn device(&self) -> &Device {
        &self.device
    }

    pub(crate) fn tensor(&self, rows: &[&[f32]], width: usize) -> Result<Tensor> {
        let flat: Vec<f32> = rows.iter().flat_map(|r| r.iter().copied()).collect();
        Ok(Tensor::from_vec(flat, (rows.len(), width), &self.device)?)
    }
}
