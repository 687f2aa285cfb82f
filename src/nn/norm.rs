//! LayerNorm that is safe to train.
//!
//! candle-nn's fused `layer_norm` kernel has no backward pass: using it while training silently
//! leaves every parameter upstream of the norm unchanged. [`LayerNorm::forward`] therefore uses
//! the fused kernel only when the input carries no autograd graph (inference on plain tensors)
//! and otherwise our differentiable op ([`super::norm_op`], CPU f32) or, elsewhere, a
//! formulation built from differentiable basic ops.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::norm_op;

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
        if needs_grad && norm_op::supported(x) {
            norm_op::layer_norm(x, &self.weight, &self.bias, self.eps)
        } else if needs_grad || !x.is_contiguous() {
            self.forward_differentiable(x)
        } else {
            candle_nn::ops::layer_norm(x, &self.weight, &self.bias, self.eps as f32)
        }
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Tensor, Var};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::nn::test_util::{assert_same_grads, rel_err};

    /// The fused op against the differentiable formulation from basic ops, forward and backward
    /// (weight, bias, input), on 2-D and 3-D inputs with non-trivial weight and bias.
    #[test]
    fn fused_layer_norm_matches_the_basic_op_formulation() {
        let dev = Device::Cpu;
        for shape in [vec![9, 37], vec![2, 3, 8], vec![4, 1]] {
            let d = *shape.last().unwrap();
            let vm = VarMap::new();
            let ln = LayerNorm::new(d, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
            for (_, v) in vm.data().lock().unwrap().iter() {
                v.set(&Tensor::randn(0f32, 1.0, d, &dev).unwrap()).unwrap();
            }
            let x = Var::from_tensor(&(Tensor::randn(0f32, 2.0, shape.as_slice(), &dev).unwrap() + 0.7).unwrap()).unwrap();
            let w = Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap();
            let run = |fused: bool| {
                let y = if fused { ln.forward(x.as_tensor()).unwrap() } else { ln.forward_differentiable(x.as_tensor()).unwrap() };
                let g = (&y * &w).unwrap().sum_all().unwrap().backward().unwrap();
                (y, g)
            };
            let ((yf, gf), (yr, gr)) = (run(true), run(false));
            assert!(rel_err(&yf, &yr) < 1e-5, "{shape:?} forward");
            let mut vars: Vec<(String, Var)> = vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
            vars.push(("input".into(), x));
            assert_same_grads(&vars, &gf, &gr, 1e-5);
        }
    }
}
