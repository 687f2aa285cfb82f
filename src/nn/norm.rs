//! LayerNorm that is safe to train.
//!
//! candle-nn's fused `layer_norm` kernel has no backward pass: using it while training silently
//! leaves every parameter upstream of the norm unchanged. [`LayerNorm::forward`] therefore uses
//! the fused kernel only when the input carries no autograd graph (inference on plain tensors)
//! and otherwise a formulation built from differentiable basic ops.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

/// Default epsilon (PyTorch's).
pub const LAYER_NORM_EPS: f64 = 1e-5;

/// Layer normalisation over the last dimension with learned scale (`weight`) and shift (`bias`).
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    /// Creates a norm over vectors of length `dim`; parameters `weight` (ones) and `bias` (zeros).
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self { weight, bias, eps: LAYER_NORM_EPS })
    }

    /// The scale (`weight`), the shift (`bias`), each (dim,), and ε.
    pub fn parameters(&self) -> (&Tensor, &Tensor, f64) {
        (&self.weight, &self.bias, self.eps)
    }

    /// The differentiable formulation, used whenever gradients may be needed.
    ///
    /// # Shapes
    /// `x`: (..., dim) → (..., dim).
    pub fn forward_differentiable(&self, x: &Tensor) -> Result<Tensor> {
        let last = candle_core::D::Minus1;
        let mean = x.mean_keepdim(last)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(last)?;
        xc.broadcast_div(&(var + self.eps)?.sqrt()?)?
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

impl Module for LayerNorm {
    /// # Shapes
    /// `x`: (..., dim) → (..., dim).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let needs_grad = x.track_op() || self.weight.track_op() || self.bias.track_op();
        if needs_grad || !x.is_contiguous() {
            self.forward_differentiable(x)
        } else {
            candle_nn::ops::layer_norm(x, &self.weight, &self.bias, self.eps as f32)
        }
    }
}
