//! Advantage weights for stage 2 (an option, off by default: `diffusion.advantage_temperature`).
//!
//! With β > 0 each encoded pair (s_t, z_t) of stage 2 weighs min(exp(β·A), max) in the
//! denoiser's loss, the weights scaled to mean 1 over the pairs, so the prior μψ(z | s) learns the
//! data's skills in proportion to how much better than V(s_t) they did: advantage-weighted
//! regression's policy extraction, done in latent space by the diffusion model. The advantage is
//! the segment's own outcome (`td`, the default) or stage 3's Q (`q`); both need stage 3's
//! networks, which a run seeded from a bundle has (`diar train diffusion --from-bundle`).

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;

use super::TrainConfig;
use super::config::AdvantageEstimate;
use super::encode::Encoded;
use super::qv::buffer::Buffer;
use crate::data::{SegmentIndex, Statistics};
use crate::error::Result;
use crate::models::{TwinQ, ValueNet};

/// Per-pair weights and what they look like.
pub struct AdvantageWeights {
    /// One weight per encoded pair, mean 1.
    pub weights: Vec<f32>,
    /// Statistics of the advantages and weights, for the stage's summary.
    pub summary: serde_json::Value,
}

/// AWR's weights: w_i = min(exp(β·A_i), `max_weight`), then scaled so that their mean is 1 (the
/// loss keeps the unweighted loss's scale). Computed in log space, so a large β·A cannot
/// overflow. An empty `adv` gives no weights.
pub fn awr_weights(adv: &[f32], beta: f64, max_weight: f64) -> Vec<f32> {
    let cap = max_weight.ln();
    let raw: Vec<f64> = adv.iter().map(|&a| (beta * a as f64).min(cap).exp()).collect();
    let mean = raw.iter().sum::<f64>() / raw.len().max(1) as f64;
    raw.iter().map(|w| (w / mean) as f32).collect()
}

/// Weights for the pairs `enc` (from segments `enc.ids` of `seg`), with stage 3's `q` and
/// `value` weights.
pub fn weights(
    cfg: &TrainConfig,
    seg: &SegmentIndex<'_>,
    stats: &Statistics,
    enc: &Encoded,
    critic: (&HashMap<String, Tensor>, &HashMap<String, Tensor>),
    device: &Device,
) -> Result<AdvantageWeights> {
    let c = &cfg.diffusion;
    let m = &cfg.models;
    let q = TwinQ::new(&m.q, VarBuilder::from_tensors(critic.0.clone(), DType::F32, device))?;
    let v = ValueNet::new(&m.value, VarBuilder::from_tensors(critic.1.clone(), DType::F32, device))?;
    let discount = cfg.segment_discount();
    // Stage 3's replay rows of these pairs: `td` is its Bellman target (bootstrapping from V) minus V.
    let buf = Buffer::from_encoded(enc.clone(), m.denoiser.latent_dim, seg, stats)?;
    let mut adv = Vec::with_capacity(buf.len);
    let rows: Vec<usize> = (0..buf.len).collect();
    for chunk in rows.chunks(4096) {
        let (s, z) = buf.rows(chunk, device)?;
        let value = match c.advantage {
            AdvantageEstimate::Q => q.min_q(&s, &z)?,
            AdvantageEstimate::Td => buf.target(&v, &q, chunk, discount, device)?,
        };
        adv.extend((value - v.forward(&s)?)?.to_vec1::<f32>()?);
    }
    let weights = awr_weights(&adv, c.advantage_temperature, c.advantage_max_weight);
    let n = adv.len().max(1) as f64;
    let mean_a = adv.iter().map(|&a| a as f64).sum::<f64>() / n;
    let std_a = (adv.iter().map(|&a| (a as f64 - mean_a).powi(2)).sum::<f64>() / n).sqrt();
    let sum_w2: f64 = weights.iter().map(|&w| (w as f64).powi(2)).sum();
    let log_cap = c.advantage_max_weight.ln();
    let capped = adv.iter().filter(|&&a| c.advantage_temperature * a as f64 >= log_cap).count();
    let summary = serde_json::json!({
        "estimate": c.advantage,
        "temperature": c.advantage_temperature,
        "max_weight": c.advantage_max_weight,
        "segment_discount": discount,
        "advantage_mean": mean_a,
        "advantage_std": std_a,
        "weight_max": weights.iter().copied().fold(0.0f32, f32::max),
        "capped_fraction": capped as f64 / n,
        // Kish's effective sample size over the pairs, as a fraction of their number.
        "effective_sample_fraction": n / sum_w2.max(f64::MIN_POSITIVE),
    });
    Ok(AdvantageWeights { weights, summary })
}
