//! The twin Q on the fused CPU path ([`crate::models::TwinQ`], same weights).
//!
//! The head's first layer reads `[state features | latent features]`; its state half is computed
//! once per group (k rows), so each latent row pays only for its own half.

use candle_core::Result;

use super::dense::Dense;
use super::mlp::FusedMlp;
use super::rows::RowAdd;
use crate::models::{QNet, TwinQ};

#[derive(Debug, Clone)]
pub(super) struct Head {
    state_enc: FusedMlp,
    pub(super) latent_enc: FusedMlp,
    /// The head's first layer over the state features (with its bias), and over the latent's.
    first_s: Dense,
    pub(super) first_z: Dense,
    pub(super) head: FusedMlp,
}

impl Head {
    fn new(q: &QNet) -> Result<Self> {
        let state_enc = FusedMlp::new(&q.state_enc)?;
        let head = FusedMlp::new(&q.head)?;
        let first = head.layers.first().ok_or_else(|| candle_core::Error::Msg("Q head has no layers".into()))?;
        let (first_s, first_z) = first.dense.split_inputs(state_enc.output());
        Ok(Self { state_enc, latent_enc: FusedMlp::new(&q.latent_enc)?, first_s, first_z, head })
    }

    /// The per-group term of the first layer: (k, h0).
    fn state_term(&self, states: &[f32], k: usize) -> Vec<f32> {
        self.first_s.forward(&self.state_enc.forward(states, k), k)
    }

    /// Q of `rows` latents; row `r` uses row `group(r)` of `term`.
    fn q(&self, z: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, term: &[f32]) -> Vec<f32> {
        let zf = self.latent_enc.forward(z, rows);
        let first = &self.head.layers[0];
        let d = first.dense.output;
        let mut h = vec![0.0; rows * d];
        self.first_z.matmul(&zf, rows, &mut h);
        first.epilogue(self.head.act).apply_rows(&mut h, d, RowAdd::Grouped { terms: term, group }, None);
        self.head.forward_from(1, &h, rows)
    }
}

/// The per-plan state terms of both heads.
#[derive(Debug, Clone)]
pub(crate) struct QCondition {
    pub(super) terms: [Vec<f32>; 2],
}

/// The fused twin of a [`TwinQ`].
#[derive(Debug, Clone)]
pub(crate) struct FusedTwinQ {
    pub(super) heads: [Head; 2],
}

impl FusedTwinQ {
    /// Copies the weights of `q`.
    pub fn new(q: &TwinQ) -> Result<Self> {
        Ok(Self { heads: [Head::new(&q.q1)?, Head::new(&q.q2)?] })
    }

    /// The state terms of `k` states, (k, obs) row-major.
    pub fn condition(&self, states: &[f32], k: usize) -> QCondition {
        QCondition { terms: [self.heads[0].state_term(states, k), self.heads[1].state_term(states, k)] }
    }

    /// (in, out) of each GEMM of one latent row through both heads.
    pub fn per_latent_gemms(&self) -> Vec<(usize, usize)> {
        let mut v = Vec::new();
        for h in &self.heads {
            v.extend(h.latent_enc.layers.iter().map(|l| (l.dense.input, l.dense.output)));
            v.push((h.first_z.input, h.first_z.output));
            v.extend(h.head.layers[1..].iter().map(|l| (l.dense.input, l.dense.output)));
        }
        v
    }

    /// min(Q1, Q2) of `rows` latents (rows, latent), NaN where either head is; row `r` belongs to
    /// group `group(r)`.
    pub fn min_q(&self, z: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, cond: &QCondition) -> Vec<f32> {
        let a = self.heads[0].q(z, rows, group, &cond.terms[0]);
        let b = self.heads[1].q(z, rows, group, &cond.terms[1]);
        a.iter().zip(&b).map(|(&x, &y)| if x.is_nan() || y.is_nan() { f32::NAN } else { x.min(y) }).collect()
    }
}
