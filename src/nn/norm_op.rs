//! Layer normalisation over the last dimension as one differentiable op.
//!
//! The formulation of [`super::LayerNorm::forward_differentiable`] is eight basic ops forward
//! and more backward, each a pass over the activations with its own allocation; this op makes
//! one pass forward and two backward, and keeps the per-row mean and 1/σ inside the op:
//!
//! ```text
//! forward:  μ = mean(x),  σ = √(mean((x − μ)²) + ε),  x̂ = (x − μ)/σ,  y = x̂ ⊙ w + b
//! backward: g = dy ⊙ w,  dx = (g − mean(g) − x̂ ⊙ mean(g ⊙ x̂)) / σ,
//!           dw = Σ_rows dy ⊙ x̂,  db = Σ_rows dy
//! ```

use std::sync::OnceLock;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Result, Shape, Tensor};

use super::kernel::{contiguous_f32, lane_sum, simd_dispatch};

/// `(x − μ)/σ ⊙ weight + bias` over the last dimension; differentiable with respect to all three
/// inputs. CPU f32 only (see [`supported`]).
///
/// # Shapes
/// `x`: (..., D), `weight`, `bias`: (D,) → (..., D).
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let d = x.dim(candle_core::D::Minus1)?;
    if weight.dims() != [d] || bias.dims() != [d] {
        candle_core::bail!("layer norm over {d} with weight {:?} and bias {:?}", weight.dims(), bias.dims())
    }
    let op = LayerNormOp { eps: eps as f32, stats: OnceLock::new() };
    x.contiguous()?.apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)
}

/// Whether [`layer_norm`] runs on tensors of this kind.
pub fn supported(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

simd_dispatch! {
    /// Normalises every row of `x` (rows of `w.len()`) into `y`; writes each row's (μ, σ) into
    /// `stats`.
    fn forward_rows => forward_rows_generic(x: &[f32], w: &[f32], b: &[f32], eps: f32, y: &mut [f32], stats: &mut [f32])
}

#[inline(always)]
fn forward_rows_generic(x: &[f32], w: &[f32], b: &[f32], eps: f32, y: &mut [f32], stats: &mut [f32]) {
    let d = w.len();
    let inv_d = 1.0 / d as f32;
    for ((xr, yr), st) in x.chunks_exact(d).zip(y.chunks_exact_mut(d)).zip(stats.chunks_exact_mut(2)) {
        let mean = lane_sum(d, |j| xr[j]) * inv_d;
        let var = lane_sum(d, |j| (xr[j] - mean) * (xr[j] - mean)) * inv_d;
        let sigma = (var + eps).sqrt();
        for j in 0..d {
            yr[j] = (xr[j] - mean) / sigma * w[j] + b[j];
        }
        st[0] = mean;
        st[1] = sigma;
    }
}

simd_dispatch! {
    /// dx per row into `dx`; dw and db accumulated into `dwb` = [dw (D) | db (D)].
    fn backward_rows => backward_rows_generic(x: &[f32], w: &[f32], dy: &[f32], stats: &[f32], dx: &mut [f32], dwb: &mut [f32])
}

#[inline(always)]
fn backward_rows_generic(x: &[f32], w: &[f32], dy: &[f32], stats: &[f32], dx: &mut [f32], dwb: &mut [f32]) {
    let d = w.len();
    let inv_d = 1.0 / d as f32;
    let (dw, db) = dwb.split_at_mut(d);
    for (((xr, gr), dxr), st) in x.chunks_exact(d).zip(dy.chunks_exact(d)).zip(dx.chunks_exact_mut(d)).zip(stats.chunks_exact(2)) {
        let (mean, sigma) = (st[0], st[1]);
        let inv_sigma = 1.0 / sigma;
        let sum_g = lane_sum(d, |j| gr[j] * w[j]);
        let sum_gx = lane_sum(d, |j| gr[j] * w[j] * ((xr[j] - mean) * inv_sigma));
        for j in 0..d {
            dw[j] += gr[j] * ((xr[j] - mean) * inv_sigma);
            db[j] += gr[j];
        }
        let (mg, mgx) = (sum_g * inv_d, sum_gx * inv_d);
        for j in 0..d {
            let xh = (xr[j] - mean) * inv_sigma;
            dxr[j] = (gr[j] * w[j] - mg - xh * mgx) * inv_sigma;
        }
    }
}

struct LayerNormOp {
    eps: f32,
    /// (μ, σ) per row.
    stats: OnceLock<Vec<f32>>,
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let w = contiguous_f32(s2, l2, self.name())?;
        let b = contiguous_f32(s3, l3, self.name())?;
        let d = w.len();
        let rows = if d == 0 { 0 } else { x.len() / d };
        let mut y = vec![0f32; x.len()];
        let mut stats = vec![0f32; 2 * rows];
        if d > 0 {
            forward_rows(x, w, b, self.eps, &mut y, &mut stats);
        }
        if self.stats.set(stats).is_err() {
            candle_core::bail!("{} ran twice. This is a bug.", self.name())
        }
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(&self, x: &Tensor, weight: &Tensor, _bias: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let Some(stats) = self.stats.get() else {
            candle_core::bail!("{}: backward before forward. This is a bug.", self.name())
        };
        let d = weight.dim(0)?;
        let n = x.elem_count();
        let flat = x.contiguous()?.apply_op3_no_bwd(&weight.contiguous()?, &grad_res.contiguous()?, &LayerNormGrad { stats })?;
        let dx = flat.narrow(0, 0, n)?.reshape(x.shape())?;
        let dw = flat.narrow(0, n, d)?;
        let db = flat.narrow(0, n + d, d)?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

/// Backward op: (x, weight, dL/dy) with the forward's (μ, σ) → flat [dx (N·D) | dw (D) | db (D)].
struct LayerNormGrad<'a> {
    stats: &'a [f32],
}

impl CustomOp3 for LayerNormGrad<'_> {
    fn name(&self) -> &'static str {
        "layer-norm-grad"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout, s3: &CpuStorage, l3: &Layout) -> Result<(CpuStorage, Shape)> {
        let x = contiguous_f32(s1, l1, self.name())?;
        let w = contiguous_f32(s2, l2, self.name())?;
        let dy = contiguous_f32(s3, l3, self.name())?;
        let d = w.len();
        let n = x.len();
        if dy.len() != n || (d > 0 && self.stats.len() != 2 * (n / d)) {
            candle_core::bail!("{}: gradient or saved statistics of the wrong size. This is a bug.", self.name())
        }
        let mut out = vec![0f32; n + 2 * d];
        if d > 0 {
            let (dx, dwb) = out.split_at_mut(n);
            backward_rows(x, w, dy, self.stats, dx, dwb);
        }
        Ok((CpuStorage::F32(out), Shape::from(n + 2 * d)))
    }
}
