//! `act(y + b)` over the rows of a matrix as one op: a Linear layer's bias and activation.
//!
//! candle's `broadcast_add` back-propagates to the bias through a strided `sum_keepdim` over
//! the rows, which costs as much as the layer's matmul; the activation is one more op with its
//! own pass (ReLU's backward is four). [`bias_act`] adds the bias and applies the activation in
//! one pass, keeps the pre-activation inside the op, and its backward computes
//! `dy = grad ⊙ act'(y + b)` and the bias gradient (the column sums of `dy`) in one pass each.

use std::sync::OnceLock;

use candle_core::{CpuStorage, CustomOp1, CustomOp2, DType, Layout, Result, Shape, Tensor};

use super::gelu::{gelu_derivative, gelu_value};
use super::kernel::{contiguous_f32, simd_dispatch};

/// The activations [`bias_act`] fuses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FusedAct {
    /// None: `y + b`.
    Identity,
    /// max(x, 0) (gradient 1 at x = 0, as candle's).
    Relu,
    /// Exact GELU, [`super::gelu`]'s polynomial erf.
    GeluErf,
}

/// `act(y + b)`, differentiable with respect to `y` and `b`. CPU f32 only (see [`supported`]).
///
/// # Shapes
/// `y`: (N, D), `b`: (D,) → (N, D).
pub fn bias_act(y: &Tensor, b: &Tensor, act: FusedAct) -> Result<Tensor> {
    let (_, d) = y.dims2()?;
    if b.dims() != [d] {
        candle_core::bail!("bias of shape {:?} for rows of {d}", b.dims())
    }
    y.contiguous()?.apply_op2(&b.contiguous()?, BiasAct { act, pre: OnceLock::new() })
}

/// Whether [`bias_act`] runs on tensors of this kind.
pub fn supported(t: &Tensor) -> bool {
    t.device().is_cpu() && t.dtype() == DType::F32
}

#[inline(always)]
fn apply(act: FusedAct, x: f32) -> f32 {
    match act {
        FusedAct::Identity => x,
        FusedAct::Relu => x.max(0.0),
        FusedAct::GeluErf => gelu_value(x),
    }
}

#[inline(always)]
fn derivative(act: FusedAct, x: f32) -> f32 {
    match act {
        FusedAct::Identity => 1.0,
        FusedAct::Relu => {
            if x >= 0.0 {
                1.0
            } else {
                0.0
            }
        }
        FusedAct::GeluErf => gelu_derivative(x),
    }
}

simd_dispatch! {
    /// `pre = y + b` per row, `out = act(pre)`; `pre` is left empty for the identity.
    fn forward_rows => forward_rows_generic(y: &[f32], b: &[f32], act: FusedAct, pre: &mut [f32], out: &mut [f32])
}

#[inline(always)]
fn forward_rows_generic(y: &[f32], b: &[f32], act: FusedAct, pre: &mut [f32], out: &mut [f32]) {
    let d = b.len();
    for (i, (yr, or)) in y.chunks_exact(d).zip(out.chunks_exact_mut(d)).enumerate() {
        if act == FusedAct::Identity {
            for j in 0..d {
                or[j] = yr[j] + b[j];
            }
        } else {
            let pr = &mut pre[i * d..(i + 1) * d];
            for j in 0..d {
                let x = yr[j] + b[j];
                pr[j] = x;
                or[j] = apply(act, x);
            }
        }
    }
}

simd_dispatch! {
    /// `dy = grad ⊙ act'(pre)`.
    fn backward_rows => backward_rows_generic(grad: &[f32], pre: &[f32], act: FusedAct, dy: &mut [f32])
}

#[inline(always)]
fn backward_rows_generic(grad: &[f32], pre: &[f32], act: FusedAct, dy: &mut [f32]) {
    for ((o, g), x) in dy.iter_mut().zip(grad).zip(pre) {
        *o = g * derivative(act, *x);
    }
}

simd_dispatch! {
    /// Column sums of a row-major (N, D) matrix, rows added in order.
    fn column_sums => column_sums_generic(m: &[f32], acc: &mut [f32])
}

#[inline(always)]
fn column_sums_generic(m: &[f32], acc: &mut [f32]) {
    let d = acc.len();
    for row in m.chunks_exact(d) {
        for j in 0..d {
            acc[j] += row[j];
        }
    }
}

struct BiasAct {
    act: FusedAct,
    /// The pre-activation `y + b` (N·D; empty for the identity).
    pre: OnceLock<Vec<f32>>,
}

impl CustomOp2 for BiasAct {
    fn name(&self) -> &'static str {
        "bias-act"
    }

    fn cpu_fwd(&self, s1: &CpuStorage, l1: &Layout, s2: &CpuStorage, l2: &Layout) -> Result<(CpuStorage, Shape)> {
        let y = contiguous_f32(s1, l1, self.name())?;
        let b = contiguous_f32(s2, l2, self.name())?;
        let mut out = vec![0f32; y.len()];
        let mut pre = if self.act == FusedAct::Identity { Vec::new() } else { vec![0f32; y.len()] };
        if !b.is_empty() {
            forward_rows(y, b, self.act, &mut pre, &mut out);
        }
        if self.pre.set(pre).is_err() {
            candle_core::bail!("{} ran twice. This is a bug.", self.name())
        }
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(&self, _y: &Tensor, _b: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<(Option<Tensor>, Option<Tensor>)> {
        let grad = grad_res.contiguous()?;
        let dy = match self.act {
            FusedAct::Identity => grad,
            act => {
                let Some(pre) = self.pre.get() else {
                    candle_core::bail!("{}: backward before forward. This is a bug.", self.name())
                };
                grad.apply_op1_no_bwd(&ActGrad { act, pre })?
            }
        };
        let db = dy.apply_op1_no_bwd(&ColumnSums)?;
        Ok((Some(dy), Some(db)))
    }
}

/// `grad ⊙ act'(pre)` for the saved pre-activation: (N, D) → (N, D).
struct ActGrad<'a> {
    act: FusedAct,
    pre: &'a [f32],
}

impl CustomOp1 for ActGrad<'_> {
    fn name(&self) -> &'static str {
        "bias-act-grad"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let grad = contiguous_f32(storage, layout, self.name())?;
        if grad.len() != self.pre.len() {
            candle_core::bail!("{}: gradient of {} for {} saved values. This is a bug.", self.name(), grad.len(), self.pre.len())
        }
        let mut dy = vec![0f32; grad.len()];
        backward_rows(grad, self.pre, self.act, &mut dy);
        Ok((CpuStorage::F32(dy), layout.shape().clone()))
    }
}

/// Column sums: (N, D) → (D,).
struct ColumnSums;

impl CustomOp1 for ColumnSums {
    fn name(&self) -> &'static str {
        "column-sums"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        let m = contiguous_f32(storage, layout, self.name())?;
        let (_, d) = layout.shape().dims2()?;
        let mut acc = vec![0f32; d];
        if d > 0 {
            column_sums(m, &mut acc);
        }
        Ok((CpuStorage::F32(acc), Shape::from(d)))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::nn::Activation;
    use crate::nn::test_util::{assert_same_grads, randn_var, rel_err};

    /// `act(y + b)` fused against broadcast_add + candle activation, forward and backward.
    #[test]
    fn bias_act_matches_broadcast_add_and_activation() {
        for (fused, act) in [(FusedAct::Identity, None), (FusedAct::Relu, Some(Activation::Relu)), (FusedAct::GeluErf, Some(Activation::GeluErf))] {
            let (y, b) = (randn_var(&[37, 19]), randn_var(&[19]));
            let w = Tensor::randn(0f32, 1.0, (37, 19), &candle_core::Device::Cpu).unwrap();
            let run = |use_fused: bool| {
                let out = if use_fused {
                    bias_act(y.as_tensor(), b.as_tensor(), fused).unwrap()
                } else {
                    let s = y.as_tensor().broadcast_add(b.as_tensor()).unwrap();
                    match act {
                        Some(a) => a.apply(&s).unwrap(),
                        None => s,
                    }
                };
                let g = (&out * &w).unwrap().sum_all().unwrap().backward().unwrap();
                (out, g)
            };
            let ((of, gf), (or, gr)) = (run(true), run(false));
            assert!(rel_err(&of, &or) < 1e-6, "{fused:?} forward");
            assert_same_grads(&[("y".into(), y), ("b".into(), b)], &gf, &gr, 1e-6);
        }
    }
}
