//! One direction of a GRU layer's recurrence over a whole sequence as a single candle op, with a
//! hand-written backward-through-time.
//!
//! Built from basic candle ops, the recurrence costs ~15 small ops per timestep forward and more
//! backward, and every per-timestep slice of the input projections back-propagates as a
//! zero-padded copy of the whole (B, T, 3H) tensor. [`gru_recurrence`] instead runs the T steps
//! in one CPU kernel (the recurrent matmul `h·W_hhᵀ` through `gemm`, the gates fused per
//! element, [`super::fastmath`]'s vectorisable σ and tanh) and keeps the gate values the
//! backward pass needs inside the op (the graph holds the op, so they live as long as it).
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

use std::sync::OnceLock;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};

use super::fastmath::{sigmoid, tanh};
use super::kernel::{Mat, contiguous_f32, matmul_into, simd_dispatch};

/// Gate values saved per (batch row, timestep): r, z, n, gh_n, each H wide.
const GATES: usize = 4;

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
    let op = GruRecurrence { reverse, gates: OnceLock::new() };
    gi.contiguous()?.apply_op3(&w_hh.contiguous()?, &b_hh.contiguous()?, op)
}

/// Whether [`gru_recurrence`] runs on tensors of this kind.
pub fn supported(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

/// Time index of processing step `step`.
#[inline(always)]
fn time_of(step: usize, t: usize, reverse: bool) -> usize {
    if reverse { t - 1 - step } else { step }
}

/// The three H-wide gate blocks of a 3H row.
#[inline(always)]
fn thirds(row: &[f32], h: usize) -> (&[f32], &[f32], &[f32]) {
    let (a, rest) = row.split_at(h);
    let (b, c) = rest.split_at(h);
    (a, b, &c[..h])
}

/// Forward op: (gi, w_hh, b_hh) → h (B, T, H); the gates (B, T, 4H) stay in `gates`.
struct GruRecurrence {
    reverse: bool,
    gates: OnceLock<Vec<f32>>,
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
        let gw = GATES * h;
        let mut out = vec![0f32; b * t * h];
        let mut gates = vec![0f32; b * t * gw];
        let mut state = vec![0f32; b * h];
        let mut gh = vec![0f32; b * g3];
        for step in 0..t {
            let ti = time_of(step, t, self.reverse);
            for row in gh.chunks_exact_mut(g3) {
                row.copy_from_slice(bias);
            }
            if step > 0 {
                // gh += h_prev · W_hhᵀ
                matmul_into(&mut gh, Mat::rows(0, b, g3, g3), &state, Mat::rows(0, b, h, h), w, Mat::rows(0, g3, h, h).t(), true)?;
            }
            forward_gates(gi, &gh, &mut gates, &mut state, &mut out, t, ti, h);
        }
        if self.gates.set(gates).is_err() {
            candle_core::bail!("{} ran twice. This is a bug.", self.name())
        }
        Ok((CpuStorage::F32(out), Shape::from((b, t, h))))
    }

    fn bwd(&self, _gi: &Tensor, w_hh: &Tensor, _b_hh: &Tensor, res: &Tensor, grad_res: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(gates) = self.gates.get() else {
            candle_core::bail!("{}: backward before forward. This is a bug.", self.name())
        };
        let (b, t, h) = res.dims3()?;
        let g3 = 3 * h;
        let grad_op = GruRecurrenceGrad { reverse: self.reverse, gates };
        let flat = res.contiguous()?.apply_op3_no_bwd(&w_hh.contiguous()?, &grad_res.contiguous()?, &grad_op)?;
        let dgi = flat.narrow(0, 0, b * t * g3)?.reshape((b, t, g3))?;
        let dw = flat.narrow(0, b * t * g3, g3 * h)?.reshape((g3, h))?;
        let db = flat.narrow(0, b * t * g3 + g3 * h, g3)?;
        Ok((Some(dgi), Some(dw), Some(db)))
    }
}

/// Backward op: (h (B, T, H), w_hh (3H, H), dL/dh (B, T, H)) with the forward's gates →
/// flat [dgi (B·T·3H) | dW_hh (3H·H) | db_hh (3H)].
struct GruRecurrenceGrad<'a> {
    reverse: bool,
    gates: &'a [f32],
}

impl CustomOp3 for GruRecurrenceGrad<'_> {
    fn name(&self) -> &'static str {
        "gru-recurrence-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let hs = contiguous_f32(s1, l1, self.name())?;
        let w = contiguous_f32(s2, l2, self.name())?;
        let grad = contiguous_f32(s3, l3, self.name())?;
        let (b, t, h) = l1.shape().dims3()?;
        let (g3, gw) = (3 * h, GATES * h);
        if self.gates.len() != b * t * gw || grad.len() != b * t * h {
            candle_core::bail!("{}: saved gates or gradient of the wrong size. This is a bug.", self.name())
        }
        let n_gi = b * t * g3;
        let mut out = vec![0f32; n_gi + g3 * h + g3];
        // dgh per (row, t), kept for dW_hh and db_hh; h_prev per (row, t) for dW_hh.
        let mut dgh = vec![0f32; n_gi];
        let mut h_prev = vec![0f32; b * t * h];
        let mut carry = vec![0f32; b * h];
        for step in (0..t).rev() {
            let ti = time_of(step, t, self.reverse);
            let prev = (step > 0).then(|| time_of(step - 1, t, self.reverse));
            let hp = prev.map(|tp| (hs, tp));
            backward_gates(self.gates, hp, grad, &mut carry, &mut out[..n_gi], &mut dgh, &mut h_prev, t, ti, h);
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

simd_dispatch! {
    /// One forward step's gate arithmetic for every batch row at time `ti`: reads `gi` (B, T, 3H)
    /// and `gh` (B, 3H), writes the gates (B, T, 4H) and h' into `state` (B, H) and `out`
    /// (B, T, H).
    fn forward_gates => forward_gates_generic(gi: &[f32], gh: &[f32], gates: &mut [f32], state: &mut [f32], out: &mut [f32], t: usize, ti: usize, h: usize)
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn forward_gates_generic(gi: &[f32], gh: &[f32], gates: &mut [f32], state: &mut [f32], out: &mut [f32], t: usize, ti: usize, h: usize) {
    let (g3, gw) = (3 * h, GATES * h);
    for (bi, hs) in state.chunks_exact_mut(h).enumerate() {
        let at = bi * t + ti;
        let (gi_r, gi_z, gi_n) = thirds(&gi[at * g3..(at + 1) * g3], h);
        let (gh_r, gh_z, gh_n) = thirds(&gh[bi * g3..(bi + 1) * g3], h);
        let (r, rest) = gates[at * gw..(at + 1) * gw].split_at_mut(h);
        let (z, rest) = rest.split_at_mut(h);
        let (n, ghn) = rest.split_at_mut(h);
        let o = &mut out[at * h..(at + 1) * h];
        for j in 0..h {
            let rj = sigmoid(gi_r[j] + gh_r[j]);
            let zj = sigmoid(gi_z[j] + gh_z[j]);
            let nj = tanh(gi_n[j] + rj * gh_n[j]);
            let hj = nj + zj * (hs[j] - nj);
            r[j] = rj;
            z[j] = zj;
            n[j] = nj;
            ghn[j] = gh_n[j];
            hs[j] = hj;
            o[j] = hj;
        }
    }
}

simd_dispatch! {
    /// One backward step's gate arithmetic for every batch row at time `ti`: reads the gates,
    /// h_prev (`prev` = (h (B, T, H), its time index), none at the first processed step: h₀ = 0)
    /// and dL/dh (B, T, H) plus `carry` (B, H); writes dgi into `dgi` (B, T, 3H), dgh into `dgh`
    /// (B, T, 3H), h_prev into `h_prev` (B, T, H) and the direct part of dL/dh_prev into `carry`.
    fn backward_gates => backward_gates_generic(
        gates: &[f32],
        prev: Option<(&[f32], usize)>,
        grad: &[f32],
        carry: &mut [f32],
        dgi: &mut [f32],
        dgh: &mut [f32],
        h_prev: &mut [f32],
        t: usize,
        ti: usize,
        h: usize,
    )
}

#[inline(always)]
#[allow(clippy::too_many_arguments)]
fn backward_gates_generic(
    gates: &[f32],
    prev: Option<(&[f32], usize)>,
    grad: &[f32],
    carry: &mut [f32],
    dgi: &mut [f32],
    dgh: &mut [f32],
    h_prev: &mut [f32],
    t: usize,
    ti: usize,
    h: usize,
) {
    let (g3, gw) = (3 * h, GATES * h);
    for (bi, c) in carry.chunks_exact_mut(h).enumerate() {
        let at = bi * t + ti;
        let g = &gates[at * gw..(at + 1) * gw];
        let (r, rest) = g.split_at(h);
        let (z, rest) = rest.split_at(h);
        let (n, ghn) = rest.split_at(h);
        let hp = &mut h_prev[at * h..(at + 1) * h];
        if let Some((hs, tp)) = prev {
            hp.copy_from_slice(&hs[(bi * t + tp) * h..(bi * t + tp + 1) * h]);
        }
        let go = &grad[at * h..(at + 1) * h];
        let (dgi_r, rest) = dgi[at * g3..(at + 1) * g3].split_at_mut(h);
        let (dgi_z, dgi_n) = rest.split_at_mut(h);
        let (dgh_r, rest) = dgh[at * g3..(at + 1) * g3].split_at_mut(h);
        let (dgh_z, dgh_n) = rest.split_at_mut(h);
        for j in 0..h {
            let dh = go[j] + c[j];
            let dz = dh * (hp[j] - n[j]);
            let dn = dh * (1.0 - z[j]);
            c[j] = dh * z[j];
            let da_n = dn * (1.0 - n[j] * n[j]);
            let da_r = da_n * ghn[j] * r[j] * (1.0 - r[j]);
            let da_z = dz * z[j] * (1.0 - z[j]);
            dgi_r[j] = da_r;
            dgi_z[j] = da_z;
            dgi_n[j] = da_n;
            dgh_r[j] = da_r;
            dgh_z[j] = da_z;
            dgh_n[j] = da_n * r[j];
        }
    }
}
