//! Activation functions selectable from configs.

use candle_core::{Result, Tensor};
use serde::{Deserialize, Serialize};

/// An element-wise activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Activation {
    /// max(x, 0).
    Relu,
    /// Exact GELU, `0.5·x·(1 + erf(x/√2))` (PyTorch's `nn.GELU()` default).
    #[default]
    GeluErf,
    /// GELU's tanh approximation (candle's `Tensor::gelu`).
    GeluTanh,
    /// x·σ(x).
    Silu,
}

impl Activation {
    /// Applies the activation element-wise; any shape.
    pub fn apply(self, x: &Tensor) -> Result<Tensor> {
        match self {
            Self::Relu => x.relu(),
            Self::GeluErf => super::gelu::gelu_erf(x),
            Self::GeluTanh => x.gelu(),
            Self::Silu => x.silu(),
        }
    }
}

/// Numerically stable softplus `log(1 + eˣ)` built from differentiable ops:
/// `relu(x) + log(1 + e^{−|x|})`. Any shape.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    let relu = x.relu()?;
    let tail = x.abs()?.neg()?.exp()?.affine(1.0, 1.0)?.log()?;
    relu + tail
}
