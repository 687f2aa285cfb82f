//! Batch tensors: segments gathered with normalised observations, and rows of flat buffers.

use candle_core::{Device, Tensor};

use crate::data::{SegmentIndex, SegmentTensors, Statistics};
use crate::error::Result;

/// Gathers segments `ids` with observations normalised by `stats` (actions are left as they are:
/// bundles keep the identity action normalisation so that the action bounds apply directly).
pub fn gather(seg: &SegmentIndex<'_>, ids: &[usize], stats: &Statistics, device: &Device) -> Result<SegmentTensors> {
    let mut b = seg.gather(ids)?;
    stats.normalize_observations(&mut b.states);
    stats.normalize_observations(&mut b.s0);
    stats.normalize_observations(&mut b.next_state);
    Ok(b.to_tensors(device)?)
}

/// Rows `ids` of a row-major (N, width) buffer as a (len(ids), width) tensor.
pub fn take_rows(data: &[f32], width: usize, ids: &[usize], device: &Device) -> Result<Tensor> {
    let mut v = Vec::with_capacity(ids.len() * width);
    for &i in ids {
        v.extend_from_slice(&data[i * width..(i + 1) * width]);
    }
    Ok(Tensor::from_vec(v, (ids.len(), width), device)?)
}
