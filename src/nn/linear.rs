//! A Linear layer whose bias (and, through [`Linear::forward_act`], activation) is one fused op
//! ([`super::bias_act`]) on CPU f32 tensors. Parameters, names (`weight` (out, in), `bias`
//! (out,)) and initialisation are candle-nn's `linear`'s.

use candle_core::{Module, Result, Tensor};
use candle_nn::VarBuilder;

use super::Activation;
use super::bias_act::{FusedAct, bias_act, supported};

/// `y = x·Wᵀ + b`.
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Tensor,
}

/// Creates a Linear layer from `in_dim` to `out_dim` with candle-nn's names and initialisation.
pub fn linear(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    let l = candle_nn::linear(in_dim, out_dim, vb)?;
    let Some(bias) = l.bias().cloned() else {
        candle_core::bail!("candle_nn::linear made a layer without a bias. This is a bug.")
    };
    Ok(Linear { weight: l.weight().clone(), bias })
}

impl Linear {
    /// The weight, (out, in).
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias, (out,).
    pub fn bias(&self) -> &Tensor {
        &self.bias
    }

    /// `act(x·Wᵀ + b)`, the bias and activation fused where they can be (ReLU, exact GELU, none).
    ///
    /// # Shapes
    /// `x`: (..., in) → (..., out).
    pub fn forward_act(&self, x: &Tensor, act: Option<Activation>) -> Result<Tensor> {
        let fused = match act {
            None => Some(FusedAct::Identity),
            Some(Activation::Relu) => Some(FusedAct::Relu),
            Some(Activation::GeluErf) => Some(FusedAct::GeluErf),
            Some(_) => None,
        };
        let (fused, rest) = match fused {
            Some(f) if supported(x) => (f, None),
            _ => (FusedAct::Identity, act),
        };
        let dims = x.dims();
        let Some((&in_dim, lead)) = dims.split_last() else {
            candle_core::bail!("linear layer on a scalar")
        };
        let rows: usize = lead.iter().product();
        let y = x.contiguous()?.reshape((rows, in_dim))?.matmul(&self.weight.t()?)?;
        let y = if supported(&y) { bias_act(&y, &self.bias, fused)? } else { y.broadcast_add(&self.bias)? };
        let mut out_dims = lead.to_vec();
        out_dims.push(self.weight.dim(0)?);
        let y = y.reshape(out_dims)?;
        match rest {
            Some(a) => a.apply(&y),
            None => Ok(y),
        }
    }
}

impl Module for Linear {
    /// # Shapes
    /// `x`: (..., in) → (..., out).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        self.forward_act(x, None)
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{DType, Device, Module, Tensor, Var};
    use candle_nn::{VarBuilder, VarMap};

    use super::*;
    use crate::nn::test_util::{assert_same_grads, rel_err};

    /// The fused layer against candle-nn's Linear + activation on the same parameters, 2-D and
    /// 3-D inputs, forward and backward (weight, bias, input).
    #[test]
    fn fused_linear_matches_candle_nn_linear_and_activation() {
        let dev = Device::Cpu;
        for act in [None, Some(Activation::Relu), Some(Activation::GeluErf), Some(Activation::Silu)] {
            for shape in [vec![13, 7], vec![3, 5, 7]] {
                let vm = VarMap::new();
                let ours = linear(7, 11, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
                let theirs = candle_nn::Linear::new(ours.weight().clone(), Some(ours.bias().clone()));
                let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, shape.as_slice(), &dev).unwrap()).unwrap();
                let mut out_shape = shape.clone();
                *out_shape.last_mut().unwrap() = 11;
                let w = Tensor::randn(0f32, 1.0, out_shape.as_slice(), &dev).unwrap();
                let run = |fused: bool| {
                    let out = if fused {
                        ours.forward_act(x.as_tensor(), act).unwrap()
                    } else {
                        let y = theirs.forward(x.as_tensor()).unwrap();
                        match act {
                            Some(a) => a.apply(&y).unwrap(),
                            None => y,
                        }
                    };
                    let g = (&out * &w).unwrap().sum_all().unwrap().backward().unwrap();
                    (out, g)
                };
                let ((of, gf), (or, gr)) = (run(true), run(false));
                assert!(rel_err(&of, &or) < 1e-5, "{act:?} {shape:?} forward");
                let mut vars: Vec<(String, Var)> = vm.data().lock().unwrap().iter().map(|(k, v)| (k.clone(), v.clone())).collect();
                vars.push(("input".into(), x));
                assert_same_grads(&vars, &gf, &gr, 1e-5);
            }
        }
    }
}
