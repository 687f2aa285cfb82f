//! Seeded random draws of the training stages: one ChaCha8 stream per stage, resumable by word
//! position, and the batch ids, noise and diffusion steps drawn from it.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::Result;

/// A stage's RNG: ChaCha8 keyed by the run seed and the stage, resumable by word position.
pub fn stage_rng(seed: u64, stage: &str) -> ChaCha8Rng {
    let mut key = seed;
    for b in stage.bytes() {
        key = key.wrapping_mul(0x100_0000_01b3).wrapping_add(u64::from(b));
    }
    ChaCha8Rng::seed_from_u64(key)
}

/// `n` ids drawn uniformly (with replacement) from `pool`.
pub fn sample_ids(pool: &[usize], n: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    (0..n).map(|_| pool[rng.random_range(0..pool.len())]).collect()
}

/// A (shape) tensor of N(0, 1) draws.
pub fn randn(shape: &[usize], rng: &mut ChaCha8Rng, device: &Device) -> Result<Tensor> {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| StandardNormal.sample(rng)).collect();
    Ok(Tensor::from_vec(v, shape, device)?)
}

/// `n` diffusion steps drawn uniformly from 1..=t.
pub fn sample_steps(n: usize, t: usize, rng: &mut ChaCha8Rng) -> Vec<usize> {
    (0..n).map(|_| rng.random_range(1..=t)).collect()
}
