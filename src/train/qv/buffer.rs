//! Stage 3's offline replay buffer and the Bellman targets computed from it.

use candle_core::{Device, Module, Tensor};

use super::grouped::{CHUNK_ROWS, min_q_grouped_chunked};
use crate::data::{SegmentIndex, Statistics};
use crate::error::{Error, Result};
use crate::models::{TwinQ, ValueNet};
use crate::train::batch::take_rows as take;
use crate::train::encode::{Encoded, SegmentEncoder};
use crate::train::progress::Progress;

/// The offline replay buffer (s_t, z_t, R, s_{t+H}, done), in network (normalised) units.
pub(crate) struct Buffer {
    pub(crate) s0: Vec<f32>,
    pub(crate) z: Vec<f32>,
    pub(crate) returns: Vec<f32>,
    pub(crate) next: Vec<f32>,
    pub(crate) done: Vec<f32>,
    pub(crate) len: usize,
    /// Observation width.
    pub(crate) obs: usize,
    /// Latent width.
    pub(crate) latent: usize,
    /// `q_target = max_q` only: `k` latents sampled at each row's s_{t+H}, (len·k·latent).
    pub(crate) next_latents: Option<(usize, Vec<f32>)>,
}

impl Buffer {
    /// Encodes segments `ids` (posterior means) and gathers their returns, s_{t+H} and done flags.
    pub(crate) fn build(encoder: &SegmentEncoder<'_>, ids: &[usize], progress: &mut dyn Progress) -> Result<Self> {
        let enc = encoder.encode(ids, progress)?;
        Self::from_encoded(enc, encoder.skill.config().latent_dim, encoder.seg, encoder.stats)
    }

    /// The buffer of already encoded pairs `enc` (latents `latent` wide, from segments `enc.ids`
    /// of `seg`): their returns, s_{t+H} (normalised with `stats`) and done flags gathered.
    pub(crate) fn from_encoded(enc: Encoded, latent: usize, seg: &SegmentIndex<'_>, stats: &Statistics) -> Result<Self> {
        let mut buf = Buffer {
            s0: enc.states,
            z: enc.latents,
            returns: Vec::new(),
            next: Vec::new(),
            done: Vec::new(),
            len: enc.ids.len(),
            obs: seg.dataset().obs_dim(),
            latent,
            next_latents: None,
        };
        for chunk in enc.ids.chunks(4096) {
            let mut b = seg.gather(chunk)?;
            stats.normalize_observations(&mut b.next_state);
            buf.returns.extend(b.returns);
            buf.next.extend(b.next_state);
            buf.done.extend(b.done);
        }
        Ok(buf)
    }

    /// One-step transitions (s_t, a_t, r_t, s_{t+1}, done) of a horizon-1 segment index, the
    /// action in the latent's place (environment units) and the states normalised: the action-level
    /// baselines' buffer, with the same Bellman target as DIAR's.
    pub(crate) fn transitions(seg: &SegmentIndex<'_>, stats: &Statistics, ids: &[usize]) -> Result<Self> {
        if seg.horizon() != 1 {
            return Err(Error::Config(format!("transitions need a horizon-1 segment index, got H = {}", seg.horizon())));
        }
        let data = seg.dataset();
        let (obs, act) = (data.obs_dim(), data.act_dim());
        let mut buf = Buffer {
            s0: Vec::with_capacity(ids.len() * obs),
            z: Vec::with_capacity(ids.len() * act),
            returns: Vec::with_capacity(ids.len()),
            next: Vec::with_capacity(ids.len() * obs),
            done: Vec::with_capacity(ids.len()),
            len: ids.len(),
            obs,
            latent: act,
            next_latents: None,
        };
        for chunk in ids.chunks(4096) {
            let mut b = seg.gather(chunk)?;
            stats.normalize_observations(&mut b.s0);
            stats.normalize_observations(&mut b.next_state);
            buf.s0.extend(b.s0);
            buf.z.extend(b.actions);
            buf.returns.extend(b.returns);
            buf.next.extend(b.next_state);
            buf.done.extend(b.done);
        }
        Ok(buf)
    }

    /// Rows `ids` as tensors (s_t, z_t): (n, obs), (n, latent).
    pub(crate) fn rows(&self, ids: &[usize], dev: &Device) -> Result<(Tensor, Tensor)> {
        Ok((take(&self.s0, self.obs, ids, dev)?, take(&self.z, self.latent, ids, dev)?))
    }

    /// The bootstrap value at s_{t+H} of rows `ids`, shape (n,): `V(s_{t+H})`, or with a
    /// next-latent table the max over its latents of `min(Q̄1, Q̄2)(s_{t+H}, z')`.
    pub(crate) fn bootstrap(&self, v: &ValueNet, target_q: &TwinQ, ids: &[usize], dev: &Device) -> Result<Tensor> {
        let next = take(&self.next, self.obs, ids, dev)?;
        Ok(match &self.next_latents {
            None => v.forward(&next)?,
            Some((k, table)) => {
                let z = take(table, k * self.latent, ids, dev)?.reshape((ids.len(), *k, self.latent))?;
                min_q_grouped_chunked(target_q, &next, &z, CHUNK_ROWS)?.max(1)?
            }
        })
    }

    /// The Bellman target `R + discount·(1 − done)·bootstrap` of rows `ids`, shape (n,).
    pub(crate) fn target(&self, v: &ValueNet, target_q: &TwinQ, ids: &[usize], discount: f64, dev: &Device) -> Result<Tensor> {
        let r = take(&self.returns, 1, ids, dev)?.squeeze(1)?;
        let d = take(&self.done, 1, ids, dev)?.squeeze(1)?;
        let v_next = self.bootstrap(v, target_q, ids, dev)?.detach();
        Ok((r + ((d.affine(-1.0, 1.0)? * v_next)? * discount)?)?)
    }

    /// Mean over the buffer of the twin heads' mean |Q_i(s, z) − target|, in chunks of 1024
    /// rows (no gradients are taken).
    pub(crate) fn mean_td(&self, q: &TwinQ, v: &ValueNet, target_q: &TwinQ, discount: f64, dev: &Device) -> Result<f64> {
        let mut sum = 0.0f64;
        let ids: Vec<usize> = (0..self.len).collect();
        for chunk in ids.chunks(1024) {
            let (s, z) = self.rows(chunk, dev)?;
            let y = self.target(v, target_q, chunk, discount, dev)?;
            let (q1, q2) = q.forward(&s, &z)?;
            let td = (((&q1 - &y)?.abs()? + (&q2 - &y)?.abs()?)? * 0.5)?;
            sum += td.sum_all()?.to_scalar::<f32>()? as f64;
        }
        Ok(sum / self.len.max(1) as f64)
    }
}

/// Every `stride`-th of the sorted segment `ids` (the first included), plus every other id that
/// `keep` accepts, in their order.
pub(crate) fn strided_ids(ids: &[usize], stride: usize, keep: impl Fn(usize) -> bool) -> Vec<usize> {
    let stride = stride.max(1);
    ids.iter().enumerate().filter(|&(k, &id)| k % stride == 0 || keep(id)).map(|(_, &id)| id).collect()
}

#[cfg(test)]
mod tests {
    use candle_core::DType;
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::models::{QConfig, ValueConfig};
    use crate::nn::init::reseed_varmap;

    fn nets() -> (TwinQ, ValueNet) {
        let (qm, vm) = (VarMap::new(), VarMap::new());
        let qc = QConfig { state_embed: 16, latent_embed: 8, hidden: vec![16], ..Default::default() };
        let vc = ValueConfig { state_embed: 16, hidden: vec![16], ..Default::default() };
        let q = TwinQ::new(&qc, VarBuilder::from_varmap(&qm, DType::F32, &Device::Cpu)).unwrap();
        let v = ValueNet::new(&vc, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
        reseed_varmap(&qm, |vb| TwinQ::new(&qc, vb), 7).unwrap();
        (q, v)
    }

    fn buffer(n: usize, k: Option<usize>) -> Buffer {
        let wave = |len: usize, f: f32| (0..len).map(|i| (i as f32 * f).sin()).collect::<Vec<f32>>();
        Buffer {
            s0: wave(n * 4, 0.3),
            z: wave(n * 16, 0.7),
            returns: vec![0.0; n],
            next: wave(n * 4, 1.1),
            done: vec![0.0; n],
            len: n,
            obs: 4,
            latent: 16,
            next_latents: k.map(|k| (k, wave(n * k * 16, 0.9))),
        }
    }

    #[test]
    fn the_ldcq_bootstrap_is_the_best_latents_clipped_twin_value() {
        let (q, v) = nets();
        let (n, k) = (5, 3);
        let buf = buffer(n, Some(k));
        let ids = [4, 0, 2];
        let got = buf.bootstrap(&v, &q, &ids, &Device::Cpu).unwrap().to_vec1::<f32>().unwrap();
        let (_, table) = buf.next_latents.as_ref().unwrap();
        for (row, &i) in ids.iter().enumerate() {
            // One latent at a time: min over the twins, then max over the k latents.
            let s = Tensor::from_vec(buf.next[i * 4..(i + 1) * 4].to_vec(), (1, 4), &Device::Cpu).unwrap();
            let best = (0..k)
                .map(|j| {
                    let o = (i * k + j) * 16;
                    let z = Tensor::from_vec(table[o..o + 16].to_vec(), (1, 16), &Device::Cpu).unwrap();
                    let (a, b) = q.forward(&s, &z).unwrap();
                    a.to_vec1::<f32>().unwrap()[0].min(b.to_vec1::<f32>().unwrap()[0])
                })
                .fold(f32::NEG_INFINITY, f32::max);
            assert!((got[row] - best).abs() < 1e-5, "row {row}: {} vs {best}", got[row]);
        }
    }

    #[test]
    fn the_bellman_target_bootstraps_only_where_a_segment_is_not_done() {
        // R + discount·(1 − done)·V(s_{t+H}): done rows are their return alone.
        let (q, v) = nets();
        let mut buf = buffer(2, None);
        (buf.returns, buf.done) = (vec![0.5, 0.5], vec![0.0, 1.0]);
        let got = buf.target(&v, &q, &[0, 1], 0.9, &Device::Cpu).unwrap().to_vec1::<f32>().unwrap();
        let v_next = v.forward(&take(&buf.next, 4, &[0], &Device::Cpu).unwrap()).unwrap().to_vec1::<f32>().unwrap()[0];
        assert!((got[0] - (0.5 + 0.9 * v_next)).abs() < 1e-6, "{got:?}");
        assert_eq!(got[1], 0.5);
    }

    #[test]
    fn without_a_table_the_bootstrap_is_v_of_the_next_state() {
        let (q, v) = nets();
        let buf = buffer(4, None);
        let got = buf.bootstrap(&v, &q, &[1, 3], &Device::Cpu).unwrap().to_vec1::<f32>().unwrap();
        let next = take(&buf.next, 4, &[1, 3], &Device::Cpu).unwrap();
        assert_eq!(got, v.forward(&next).unwrap().to_vec1::<f32>().unwrap());
    }

    #[test]
    fn a_stride_keeps_every_kth_segment_and_the_kept_ones_besides() {
        let ids: Vec<usize> = (10..30).collect();
        assert_eq!(strided_ids(&ids, 8, |_| false), vec![10, 18, 26]);
        assert_eq!(strided_ids(&ids, 8, |id| id == 13 || id == 18 || id == 29), vec![10, 13, 18, 26, 29]);
        assert_eq!(strided_ids(&ids, 0, |_| false), ids);
    }
}
