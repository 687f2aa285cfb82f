//! `min(Q̄1, Q̄2)` of many latents per state, evaluated a few states at a time.
//!
//! The V target scores `batch × num_latents` latents (the paper preset: 128 × 500 = 64 000
//! rows). In one piece every activation of the twin heads is a (64 000, 384)-sized tensor of
//! ~100 MB: each of the ~20 element-wise passes streams it through memory, and each allocation is
//! a fresh `mmap` whose pages fault in one by one (a third of the step's time went to the kernel).
//! In chunks of about [`CHUNK_ROWS`] rows every tensor stays in cache and the allocator reuses
//! its memory. The networks are row-wise, so the chunking changes at most float rounding.

use candle_core::{Result, Tensor};

use crate::models::TwinQ;

/// Latent rows per chunk: a (2048, 384) f32 activation is 3 MB.
pub(super) const CHUNK_ROWS: usize = 2048;

/// [`TwinQ::min_q_grouped`] over chunks of states of about `chunk_rows` latent rows each (at
/// least one state per chunk).
///
/// # Shapes
/// `states`: (k, obs), `z`: (k, n, latent) → (k, n).
pub(super) fn min_q_grouped_chunked(q: &TwinQ, states: &Tensor, z: &Tensor, chunk_rows: usize) -> Result<Tensor> {
    let (k, n, _) = z.dims3()?;
    let per_chunk = (chunk_rows / n.max(1)).max(1);
    if per_chunk >= k {
        return q.min_q_grouped(states, z);
    }
    let mut parts = Vec::with_capacity(k.div_ceil(per_chunk));
    for start in (0..k).step_by(per_chunk) {
        let len = per_chunk.min(k - start);
        parts.push(q.min_q_grouped(&states.narrow(0, start, len)?, &z.narrow(0, start, len)?)?);
    }
    Tensor::cat(&parts, 0)
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::models::QConfig;

    /// Chunked and whole evaluation agree (to float rounding) for chunk sizes that split the
    /// states evenly, unevenly, into one state each and not at all.
    #[test]
    fn chunked_min_q_equals_the_whole_batch() {
        let dev = Device::Cpu;
        let cfg = QConfig { hidden: vec![32, 32], state_embed: 16, latent_embed: 8, ..Default::default() };
        let q = TwinQ::new(&cfg, VarBuilder::from_varmap(&VarMap::new(), DType::F32, &dev)).unwrap();
        let (k, n) = (7, 5);
        let states = Tensor::randn(0f32, 1.0, (k, cfg.obs_dim), &dev).unwrap();
        let z = Tensor::randn(0f32, 1.0, (k, n, cfg.latent_dim), &dev).unwrap();
        let whole = q.min_q_grouped(&states, &z).unwrap();
        for rows in [1, 10, 12, 34, 35, 1000] {
            let chunked = min_q_grouped_chunked(&q, &states, &z, rows).unwrap();
            assert_eq!(chunked.dims(), [k, n]);
            let diff = (&chunked - &whole).unwrap().abs().unwrap().max_all().unwrap().to_scalar::<f32>().unwrap();
            assert!(diff < 1e-5, "chunk of {rows} rows: max |diff| {diff}");
        }
    }
}
