//! Latents drawn once from the frozen latent denoiser for stage 3: the V target's pool and the
//! `max_q` table of latents at every buffer row's s_{t+H}, both saved so a resumed run reads
//! them back instead of sampling again.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::seq::index::sample;

use super::buffer::Buffer;
use crate::diffusion::{Schedule, SeededNoise, sample_latents};
use crate::error::Result;
use crate::models::Denoiser;
use crate::train::checkpoint::{load_tensors, save_tensors, tensor};
use crate::train::config::{QvStage, ValueStates};
use crate::train::progress::Progress;
use crate::train::random::stage_rng;

/// States per saved part of the `max_q` next-state latent table.
pub const TABLE_PART: usize = 16_384;

/// The frozen latent denoiser and its sampler settings.
pub(super) struct LatentSampler<'a> {
    pub(super) den: &'a Denoiser,
    pub(super) schedule: &'a Schedule,
    pub(super) c: &'a QvStage,
    pub(super) device: &'a Device,
}

/// The V target's latent pool: `num_latents` latents for each of `len` states.
pub(super) struct Pool {
    /// States, (len·obs).
    pub(super) states: Vec<f32>,
    /// Latents, (len·num_latents·latent).
    pub(super) latents: Vec<f32>,
    pub(super) len: usize,
    /// Sampling time (0 when read back).
    pub(super) seconds: f64,
}

impl LatentSampler<'_> {
    /// `num_latents` latents for each state of `states` (n·obs, normalised), 64 states per
    /// call, state `i` with its own noise stream seeded `base ^ ((first + i) << 1)`; returns
    /// (n·num_latents·latent_dim) values.
    fn sample_states(&self, states: &[f32], obs: usize, base: u64, first: usize) -> Result<Vec<f32>> {
        let c = self.c;
        let mut latents = Vec::new();
        for (k, chunk) in states.chunks(64 * obs).enumerate() {
            let n_states = chunk.len() / obs;
            let st = Tensor::from_vec(chunk.to_vec(), (n_states, obs), self.device)?;
            let mut noise: Vec<SeededNoise> = (0..n_states).map(|i| SeededNoise::new(base ^ ((first + k * 64 + i) as u64) << 1)).collect();
            let z = sample_latents(self.den, self.schedule, &c.sampler, &st, c.num_latents, 0.0, &mut noise)?;
            latents.extend(z.flatten_all()?.to_vec1::<f32>()?);
        }
        Ok(latents)
    }

    /// The pool of `pool_states` buffer states (seeded choice; s_t or s_{t+H} as `value_states`
    /// says), read from `path` when `resume` finds it there, else sampled and saved there.
    pub(super) fn pool(&self, buf: &Buffer, seed: u64, path: &Path, resume: bool, progress: &mut dyn Progress) -> Result<Pool> {
        let (c, obs, latent) = (self.c, buf.obs, buf.latent);
        let t0 = std::time::Instant::now();
        let (states, latents, seconds) = if resume && path.exists() {
            let t = load_tensors(path, self.device)?;
            let states = tensor(&t, "states", path)?.to_vec2::<f32>()?.concat();
            (states, tensor(&t, "latents", path)?.flatten_all()?.to_vec1::<f32>()?, 0.0)
        } else {
            let p = if c.pool_states == 0 { buf.len } else { c.pool_states.min(buf.len) };
            let mut prng = stage_rng(seed, "qv-pool");
            let chosen = sample(&mut prng, buf.len, p).into_vec();
            let source = match c.value_states {
                ValueStates::Current => &buf.s0,
                ValueStates::Next => &buf.next,
            };
            let states: Vec<f32> = chosen.iter().flat_map(|&i| source[i * obs..(i + 1) * obs].iter().copied()).collect();
            progress.message(&format!("sampling {} latents for each of {p} pool states ({:?})", c.num_latents, c.sampler));
            let latents = self.sample_states(&states, obs, seed, 0)?;
            let mut t = HashMap::new();
            t.insert("states".to_string(), Tensor::from_vec(states.clone(), (p, obs), self.device)?);
            t.insert("latents".to_string(), Tensor::from_vec(latents.clone(), (p, c.num_latents, latent), self.device)?);
            save_tensors(path, &t)?;
            (states, latents, t0.elapsed().as_secs_f64())
        };
        let len = states.len() / obs;
        progress.message(&format!("latent pool ready: {len} states in {seconds:.1} s"));
        Ok(Pool { states, latents, len, seconds })
    }

    /// The `max_q` table for `buf`'s s_{t+H}: `num_latents` latents per state, sampled in
    /// parts of [`TABLE_PART`] states saved as `ckpt/NAME-PART.safetensors`; a part already on
    /// disk with the right shape is read back instead of sampled again, so a stopped run loses
    /// at most one part.
    pub(super) fn next_latent_table(&self, buf: &Buffer, base: u64, ckpt: &Path, name: &str, progress: &mut dyn Progress) -> Result<Vec<f32>> {
        let (c, obs, latent, next) = (self.c, buf.obs, buf.latent, &buf.next);
        let n = next.len() / obs;
        let mut table = Vec::with_capacity(n * c.num_latents * latent);
        let t0 = std::time::Instant::now();
        for part in 0..n.div_ceil(TABLE_PART) {
            let (lo, hi) = (part * TABLE_PART, ((part + 1) * TABLE_PART).min(n));
            let path = ckpt.join(format!("{name}-{part:04}.safetensors"));
            let shape = [hi - lo, c.num_latents, latent];
            let saved = path
                .exists()
                .then(|| load_tensors(&path, self.device))
                .transpose()?
                .and_then(|t| t.get("latents").cloned())
                .filter(|t| t.dims() == shape);
            let z = match saved {
                Some(t) => t.flatten_all()?.to_vec1::<f32>()?,
                None => {
                    // Row i of the whole table keeps the noise stream it would have unsplit.
                    let z = self.sample_states(&next[lo * obs..hi * obs], obs, base, lo)?;
                    let t = HashMap::from([("latents".to_string(), Tensor::from_vec(z.clone(), (hi - lo, c.num_latents, latent), self.device)?)]);
                    save_tensors(&path, &t)?;
                    z
                }
            };
            table.extend(z);
            progress.message(&format!("{name}: {hi}/{n} states x {} latents ({:.0} s)", c.num_latents, t0.elapsed().as_secs_f64()));
        }
        Ok(table)
    }
}
