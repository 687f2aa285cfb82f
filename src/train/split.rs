//! The seeded split of segment ids into training and validation sets.

use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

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
