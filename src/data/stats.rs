//! Per-dimension normalisation statistics of observations and actions.

use super::dataset::Dataset;
use crate::bundle::Normalization;

/// Smallest standard deviation reported: a constant dimension (e.g. a padded or fixed joint) gets
/// std 1e-6 instead of 0, so `(x − mean) / std` stays finite. Such a dimension normalises to 0.
pub const STD_FLOOR: f64 = 1e-6;

/// Per-dimension mean and standard deviation over all N steps of a dataset.
///
/// The std is the population std (numpy's default, ddof = 0), floored at [`STD_FLOOR`]. Sums are
/// accumulated in f64 (two passes: mean, then squared deviations) and rounded to f32 at the end.
#[derive(Debug, Clone, PartialEq)]
pub struct Statistics {
    /// Observation mean, (obs_dim,).
    pub obs_mean: Vec<f32>,
    /// Observation std (≥ STD_FLOOR), (obs_dim,).
    pub obs_std: Vec<f32>,
    /// Action mean, (act_dim,).
    pub act_mean: Vec<f32>,
    /// Action std (≥ STD_FLOOR), (act_dim,).
    pub act_std: Vec<f32>,
}

/// Mean and floored population std of each column of a (rows, width) buffer, rows ≥ 1.
fn column_stats(values: &[f32], width: usize) -> (Vec<f32>, Vec<f32>) {
    let rows = values.len() / width.max(1);
    let n = rows.max(1) as f64;
    let mut sum = vec![0.0f64; width];
    for row in values.chunks_exact(width) {
        for (s, &v) in sum.iter_mut().zip(row) {
            *s += v as f64;
        }
    }
    let mean: Vec<f64> = sum.iter().map(|s| s / n).collect();
    let mut sq = vec![0.0f64; width];
    for row in values.chunks_exact(width) {
        for ((q, &v), m) in sq.iter_mut().zip(row).zip(&mean) {
            let d = v as f64 - m;
            *q += d * d;
        }
    }
    let std = sq.iter().map(|q| (q / n).sqrt().max(STD_FLOOR) as f32).collect();
    (mean.iter().map(|&m| m as f32).collect(), std)
}

impl Statistics {
    /// Computes the statistics of `data`'s observations and actions.
    pub fn compute(data: &Dataset) -> Self {
        let (obs_mean, obs_std) = column_stats(data.observations(), data.obs_dim());
        let (act_mean, act_std) = column_stats(data.actions(), data.act_dim());
        Self { obs_mean, obs_std, act_mean, act_std }
    }

    /// Mean 0, std 1 (the references' maze2d setting: no normalisation).
    pub fn identity(obs_dim: usize, act_dim: usize) -> Self {
        Self {
            obs_mean: vec![0.0; obs_dim],
            obs_std: vec![1.0; obs_dim],
            act_mean: vec![0.0; act_dim],
            act_std: vec![1.0; act_dim],
        }
    }

    /// Normalises a (rows, obs_dim) buffer in place: x ← (x − obs_mean) / obs_std.
    pub fn normalize_observations(&self, values: &mut [f32]) {
        normalize(values, &self.obs_mean, &self.obs_std);
    }

    /// Normalises a (rows, act_dim) buffer in place: a ← (a − act_mean) / act_std.
    pub fn normalize_actions(&self, values: &mut [f32]) {
        normalize(values, &self.act_mean, &self.act_std);
    }

    /// The same statistics as a bundle manifest's [`Normalization`].
    pub fn to_normalization(&self) -> Normalization {
        Normalization {
            obs_mean: self.obs_mean.clone(),
            obs_std: self.obs_std.clone(),
            act_mean: self.act_mean.clone(),
            act_std: self.act_std.clone(),
        }
    }
}

fn normalize(values: &mut [f32], mean: &[f32], std: &[f32]) {
    if mean.is_empty() {
        return;
    }
    for row in values.chunks_exact_mut(mean.len()) {
        for ((v, m), s) in row.iter_mut().zip(mean).zip(std) {
            *v = (*v - m) / s;
        }
    }
}
