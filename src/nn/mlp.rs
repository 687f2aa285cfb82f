//! A stack of `Linear → [LayerNorm] → activation` layers, the shape shared by the decoders, the Q
//! and V networks and the denoiser's embeddings.

use candle_core::{Module, Result, Tensor};
use candle_nn::{Linear, VarBuilder, linear};
use serde::{Deserialize, Serialize};

use super::{Activation, LayerNorm};

/// Configuration of an [`Mlp`].
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MlpConfig {
    /// Layer widths including input and output: `[in, h1, ..., out]` (at least two entries).
    pub dims: Vec<usize>,
    /// Activation after every hidden layer.
    pub activation: Activation,
    /// Insert a LayerNorm between each Linear and its activation.
    pub layer_norm: bool,
    /// When true the last Linear is left plain (a regression head); otherwise it is followed by
    /// LayerNorm (if enabled) and the activation like the others (an embedding).
    pub plain_last: bool,
}

impl MlpConfig {
    /// A regression head: hidden layers with norm + activation, plain output layer.
    pub fn head(dims: &[usize], activation: Activation, layer_norm: bool) -> Self {
        Self { dims: dims.to_vec(), activation, layer_norm, plain_last: true }
    }

    /// An embedding: every layer, including the last, is followed by norm + activation.
    pub fn embedding(dims: &[usize], activation: Activation, layer_norm: bool) -> Self {
        Self { dims: dims.to_vec(), activation, layer_norm, plain_last: false }
    }

    /// Output width.
    pub fn output_dim(&self) -> usize {
        *self.dims.last().unwrap_or(&0)
    }
}

/// A multi-layer perceptron. Parameters are named `fc{i}.{weight,bias}` and `ln{i}.{weight,bias}`.
#[derive(Debug, Clone)]
pub struct Mlp {
    layers: Vec<(Linear, Option<LayerNorm>, bool)>,
    activation: Activation,
}

impl Mlp {
    /// Builds the MLP.
    pub fn new(cfg: &MlpConfig, vb: VarBuilder) -> Result<Self> {
        if cfg.dims.len() < 2 {
            candle_core::bail!("mlp needs at least input and output dims, got {:?}", cfg.dims)
        }
        let n = cfg.dims.len() - 1;
        let mut layers = Vec::with_capacity(n);
        for i in 0..n {
            let fc = linear(cfg.dims[i], cfg.dims[i + 1], vb.pp(format!("fc{i}")))?;
            let activated = i + 1 < n || !cfg.plain_last;
            let ln = if cfg.layer_norm && activated {
                Some(LayerNorm::new(cfg.dims[i + 1], vb.pp(format!("ln{i}")))?)
            } else {
                None
            };
            layers.push((fc, ln, activated));
        }
        Ok(Self { layers, activation: cfg.activation })
    }

    /// The layers in order: each Linear, its optional LayerNorm and whether the activation
    /// follows it.
    pub fn layers(&self) -> &[(Linear, Option<LayerNorm>, bool)] {
        &self.layers
    }

    /// The activation after every activated layer.
    pub fn activation(&self) -> Activation {
        self.activation
    }
}

impl Module for Mlp {
    /// # Shapes
    /// `x`: (..., dims[0]) → (..., dims[last]).
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let mut h = x.clone();
        for (fc, ln, activated) in &self.layers {
            h = fc.forward(&h)?;
            if let Some(ln) = ln {
                h = ln.forward(&h)?;
            }
            if *activated {
                h = self.activation.apply(&h)?;
            }
        }
        Ok(h)
    }
}
