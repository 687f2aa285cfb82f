//! Batches for training: segment gathering with normalisation, and seeded random draws.

use candle_core::{Device, Tensor};
use rand::Rng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::data::{SegmentIndex, SegmentTensors, Statistics};
use crate::error::Result;

/// Segment ids split into training and validation sets.
#[derive(Debug, Clone)]
pub struct DataSplit {
    /// Training segment ids.
    pub train: Vec<usize>,
    /// Validation segment ids.
    pub val: Vec<usize>,
}

impl DataSplit {
    /// A seeded random split of `0..n` holding out `fraction` (at least one id each when n ≥ 2).
    pub fn new(n: usize, fraction: f64, rng: &mut ChaCha8Rng) -> Self {
        let mut ids: Vec<usize> = (0..n).collect();
        ids.shuffle(rng);
        let n_val = ((n as f64 * fraction).round() as usize).clamp(usize::from(n >= 2), n.saturating_sub(1));
        let val = ids.split_off(n - n_val);
        Self { train: ids, val }
    }
}

/// Gathers segments `ids` with observations normalised by `stats` (actions are left as they are:
/// bundles keep the identity action normalisation so that the action bounds apply directly).
pub fn gather(seg: &SegmentIndex<'_>, ids: &[usize], stats: &Statistics, device: &Device) -> Result<SegmentTensors> {
    let mut b = seg.gather(ids)?;
    stats.normalize_observations(&mut b.states);
    stats.normalize_observations(&mut b.s0);
    stats.normalize_observations(&mut b.next_state);
    Ok(b.to_tensors(device)?)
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

/// Rows `ids` of a row-major (N, width) buffer as a (len(ids), width) tensor.
pub fn take_rows(data: &[f32], width: usize, ids: &[usize], device: &Device) -> Result<Tensor> {
    let mut v = Vec::with_capacity(ids.len() * width);
    for &i in ids {
        v.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    Ok(Tensor::from_vec(v, (ids.len(), width), device)?)
}
