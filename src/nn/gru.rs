//! One direction of a GRU layer's recurrence over a whole sequence as a single candle op, with a
//! hand-written backward-through-time.
//!
//! Built from basic candle ops, the recurrence costs ~15 small ops per timestep forward and more
//! backward, and every per-timestep slice of the input projections back-propagates as a
//! zero-padded copy of the whole (B, T, 3H) tensor. [`gru_recurrence`] instead runs the T steps
//! in one CPU kernel (the recurrent matmul `h·W_hhᵀ` through `gemm`, the gates fused per
//! element) and saves the gate values it needs for the backward pass.
//!
//! Per step, gate order r, z, n (PyTorch's), with `gi` = W_ih·x + b_ih precomputed:
//!
//! ```text
//! gh = W_hh·h + b_hh
//! r = σ(gi_r + gh_r),  z = σ(gi_z + gh_z),  n = tanh(gi_n + r ⊙ gh_n)
//! h' = n + z ⊙ (h − n),        h₀ = 0
//! ```
//!
//! Backward, per step from the last processed to the first, with `dh` = dL/dh' (output
//! gradient plus the gradient carried back from the next step):
//!
//! ```text
//! dz = dh ⊙ (h − n),  dn = dh ⊙ (1 − z)
//! da_n = dn ⊙ (1 − n²),  da_r = da_n ⊙ gh_n ⊙ r(1 − r),  da_z = dz ⊙ z(1 − z)
//! dgi = [da_r, da_z, da_n],  dgh = [da_r, da_z, da_n ⊙ r]
//! dh_prev = dh ⊙ z + dgh·W_hh,   dW_hh = Σ_t dghᵀ·h_prev,   db_hh = Σ_t dgh
//! ```

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};

use super::kernel::{Mat, contiguous_f32, matmul_into};

/// Values saved per (batch row, timestep) by the forward kernel: h', r, z, n, gh_n.
const SAVED: usize = 5;

/// Runs the recurrence of one GRU direction over a whole sequence. Differentiable with respect
/// to all three inputs. CPU f32 only (see [`supported`]).
///
/// # Shapes
/// `gi`: (B, T, 3H) input projections including `b_ih`, `w_hh`: (3H, H), `b_hh`: (3H,) →
/// hidden states (B, T, H) in time order (for `reverse`, step 0 processes t = T − 1).
pub fn gru_recurrence(gi: &Tensor, w_hh: &Tensor, b_hh: &Tensor, reverse: bool) -> Result<Tensor> {
    let (_, _, g3) = gi.dims3()?;
    let (rows, hidden) = w_hh.dims2()?;
    if rows != g3 || rows != 3 * hidden || b_hh.dims() != [rows] {
        candle_core::bail!("gru recurrence: gi {:?}, w_hh {:?}, b_hh {:?} disagree", gi.dims(), w_hh.dims(), b_hh.dims())
    }
    let wide = gi.contiguous()?.apply_op3(&w_hh.contiguous()?, &b_hh.contiguous()?, GruRecurrence { reverse })?;
    wide.narrow(2, 0, hidden)
}

/// Whether [`gru_recurrence`] runs on tensors of this kind.
pub fn supported(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + (-x).exp())
}

/// Time index of processing step `step`.
#[inline(always)]
fn time_of(step: usize, t: usize, reverse: bool) -> usize {
    if reverse { t - 1 - step } else { step }
}

/// Forward op: (gi, w_hh, b_hh) → (B, T, 5H) = [h', r, z, n, gh_n] per timestep. Only the first
/// H channels are differentiable outputs (the rest are saved for the backward pass).
struct GruRecurrence {
    reverse: bool,
}

impl CustomOp3 for GruRecurrence {
    fn name(&self) -> &'static str {
        "gru-recurrence"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let gi = contiguous_f32(s1, l1, self.name())?;
        let w = contiguous_f32(s2, l2, self.name())?;
        let bias = contiguous_f32(s3, l3, self.name())?;
        let (b, t, g3) = l1.shape().dims3()?;
        let h = g3 / 3;
        let sw = SAVED * h;
        let mut out = vec![0f32; b * t * sw];
        let mut gh = vec![0f32; b * g3];
        for step in 0..t {
            let ti = time_of(step, t, self.reverse);
            for row in gh.chunks_exact_mut(g3) {
                row.copy_from_slice(bias);
            }
            let prev = (step > 0).then(|| time_of(step - 1, t, self.reverse));
            if let Some(tp) = prev {
                // gh += h_prev · W_hhᵀ, h_prev read in place from the saved outputs.
                let hp = Mat::rows(tp * sw, b, h, t * sw);
                matmul_into(&mut gh, Mat::rows(0, b, g3, g3), &out, hp, w, Mat::rows(0, g3, h, h).t(), true)?;
            }
            for bi in 0..b {
                let gi_row = &gi[(bi * t + ti) * g3..][..g3];
                let gh_row = &gh[bi * g3..][..g3];
                let hp_base = prev.map(|tp| (bi * t + tp) * sw);
                let base = (bi * t + ti) * sw;
                for j in 0..h {
                    let r = sigmoid(gi_row[j] + gh_row[j]);
                    let z = sigmoid(gi_row[h + j] + gh_row[h + j]);
                    let ghn = gh_row[2 * h + j];
                    let n = (gi_row[2 * h + j] + r * ghn).tanh();
                    let hp = hp_base.map_or(0.0, |p| out[p + j]);
                    let o = &mut out[base..base + sw];
                    o[j] = n + z * (hp - n);
                    o[h + j] = r;
                    o[2 * h + j] = z;
                    o[3 * h + j] = n;
                    o[4 * h + j] = ghn;
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((b, t, sw))))
    }

    fn bwd(&self, _gi: &Tensor, w_hh: &Tensor, _b_hh: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (b, t, sw) = res.dims3()?;
        let h = sw / SAVED;
        let g3 = 3 * h;
        let flat = res.contiguous()?.apply_op3_no_bwd(&w_hh.contiguous()?, &grad_res.contiguous()?, &GruRecurrenceGrad { reverse: self.reverse })?;
        let dgi = flat.narrow(0, 0, b * t * g3)?.reshape((b, t, g3))?;
        let dw = flat.narrow(0, b * t * g3, g3 * h)?.reshape((g3, h))?;
        let db = flat.narrow(0, b * t * g3 + g3 * h, g3)?;
        Ok((Some(dgi), Some(dw), Some(db)))
    }
}

/// Backward op: (saved (B, T, 5H), w_hh (3H, H), dL/d(saved) (B, T, 5H), of which only the first
/// H channels are read) → flat [dgi (B·T·3H) | dW_hh (3H·H) | db_hh (3H)].
struct GruRecurrenceGrad {
    reverse: bool,
}

impl CustomOp3 for GruRecurrenceGrad {
    fn name(&self) -> &'static str {
        "gru-recurrence-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let saved = contiguous_f32(s1, l1, self.name())?;
        let w = contiguous_f32(s2, l2, self.name())?;
        let grad = contiguous_f32(s3, l3, self.name())?;
        let (b, t, sw) = l1.shape().dims3()?;
        let h = sw / SAVED;
        let g3 = 3 * h;
        let n_gi = b * t * g3;
        let mut out = vec![0f32; n_gi + g3 * h + g3];
        // dgh per (row, t), kept for dW_hh and db_hh; h_prev per (row, t) for dW_hh.
        let mut dgh = vec![0f32; n_gi];
        let mut h_prev = vec![0f32; b * t * h];
        let mut carry = vec![0f32; b * h];
        for step in (0..t).rev() {
            let ti = time_of(step, t, self.reverse);
            let prev = (step > 0).then(|| time_of(step - 1, t, self.reverse));
            for bi in 0..b {
                let base = (bi * t + ti) * sw;
                let s = &saved[base..base + sw];
                let g = &grad[base..base + h];
                let hp_base = prev.map(|tp| (bi * t + tp) * sw);
                let gbase = (bi * t + ti) * g3;
                let c = &mut carry[bi * h..(bi + 1) * h];
                for j in 0..h {
                    let (r, z, n, ghn) = (s[h + j], s[2 * h + j], s[3 * h + j], s[4 * h + j]);
                    let hp = hp_base.map_or(0.0, |p| saved[p + j]);
                    h_prev[(bi * t + ti) * h + j] = hp;
                    let dh = g[j] + c[j];
                    let dz = dh * (hp - n);
                    let dn = dh * (1.0 - z);
                    c[j] = dh * z;
                    let da_n = dn * (1.0 - n * n);
                    let da_r = da_n * ghn * r * (1.0 - r);
                    let da_z = dz * z * (1.0 - z);
                    out[gbase + j] = da_r;
                    out[gbase + h + j] = da_z;
                    out[gbase + 2 * h + j] = da_n;
                    dgh[gbase + j] = da_r;
                    dgh[gbase + h + j] = da_z;
                    dgh[gbase + 2 * h + j] = da_n * r;
                }
            }
            if prev.is_some() {
                // carry += dgh_t · W_hh
                let d = Mat::rows(ti * g3, b, g3, t * g3);
                matmul_into(&mut carry, Mat::rows(0, b, h, h), &dgh, d, w, Mat::rows(0, g3, h, h), true)?;
            }
        }
        let (_, rest) = out.split_at_mut(n_gi);
        let (dw, db) = rest.split_at_mut(g3 * h);
        // dW_hh = dGHᵀ · H_prev over all (row, t).
        let rows = b * t;
        matmul_into(dw, Mat::rows(0, g3, h, h), &dgh, Mat::rows(0, rows, g3, g3).t(), &h_prev, Mat::rows(0, rows, h, h), false)?;
        for row in dgh.chunks_exact(g3) {
            for (acc, v) in db.iter_mut().zip(row) {
                *acc += v;
            }
        }
        Ok((CpuStorage::F32(out), Shape::from(n_gi + g3 * h + g3)))
    }
}
