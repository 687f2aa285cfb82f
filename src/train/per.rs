//! Prioritised experience replay (Schaul et al. 2016) over a fixed offline buffer.
//!
//! Items are drawn with probability `p_i^α / Σ_k p_k^α` (stratified over the batch) from a sum
//! tree; importance-sampling weights `(N·P(i))^{−β} / max_j (N·P(j))^{−β}` correct the bias.
//! Priorities are `|δ| + ε` from the latest TD errors; new items start at the running maximum.

use rand::Rng;

/// The replay priorities and the sum tree over them.
#[derive(Debug, Clone)]
pub struct PrioritizedReplay {
    len: usize,
    leaves: usize,
    tree: Vec<f64>,
    alpha: f64,
    eps: f64,
    max_priority: f64,
}

impl PrioritizedReplay {
    /// A buffer of `len` items, all at priority `initial` (before the exponent α).
    pub fn new(len: usize, alpha: f64, initial: f64) -> Self {
        let leaves = len.next_power_of_two().max(1);
        let mut s = Self { len, leaves, tree: vec![0.0; 2 * leaves], alpha, eps: 1e-6, max_priority: initial };
        for i in 0..len {
            s.set(i, initial.powf(alpha));
        }
        s
    }

    /// Number of items.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer is empty.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    fn set(&mut self, i: usize, value: f64) {
        let mut node = self.leaves + i;
        self.tree[node] = value;
        while node > 1 {
            node /= 2;
            self.tree[node] = self.tree[2 * node] + self.tree[2 * node + 1];
        }
    }

    fn find(&self, mut mass: f64) -> usize {
        let mut node = 1;
        while node < self.leaves {
            let left = self.tree[2 * node];
            if mass < left || self.tree[2 * node + 1] <= 0.0 {
                node *= 2;
            } else {
                mass -= left;
                node = 2 * node + 1;
            }
        }
        (node - self.leaves).min(self.len.saturating_sub(1))
    }

    /// Draws `batch` indices (stratified) and their normalised importance weights for exponent β.
    pub fn sample(&self, batch: usize, beta: f64, rng: &mut impl Rng) -> (Vec<usize>, Vec<f32>) {
        let total = self.tree[1];
        let seg = total / batch as f64;
        let idx: Vec<usize> = (0..batch).map(|b| self.find(seg * (b as f64 + rng.random::<f64>()))).collect();
        let n = self.len as f64;
        let w: Vec<f64> = idx.iter().map(|&i| (n * self.tree[self.leaves + i] / total).powf(-beta)).collect();
        let max = w.iter().cloned().fold(f64::MIN, f64::max);
        (idx, w.iter().map(|x| (x / max) as f32).collect())
    }

    /// Sets the priorities of `indices` from their TD errors.
    pub fn update(&mut self, indices: &[usize], td_errors: &[f32]) {
        for (&i, &td) in indices.iter().zip(td_errors) {
            let p = (td.abs() as f64) + self.eps;
            let p = if p.is_finite() { p } else { self.max_priority };
            self.max_priority = self.max_priority.max(p);
            self.set(i, p.powf(self.alpha));
        }
    }

    /// The stored (exponentiated) priorities, for checkpoints.
    pub fn priorities(&self) -> Vec<f64> {
        self.tree[self.leaves..self.leaves + self.len].to_vec()
    }

    /// Restores priorities saved by [`PrioritizedReplay::priorities`].
    pub fn restore(&mut self, priorities: &[f64], max_priority: f64) {
        for (i, &p) in priorities.iter().enumerate().take(self.len) {
            self.set(i, p);
        }
        self.max_priority = max_priority;
    }

    /// The running maximum priority.
    pub fn max_priority(&self) -> f64 {
        self.max_priority
    }
}
