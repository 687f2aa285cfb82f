//! An [`Mlp`] on the fused CPU path: each layer is one GEMM and one epilogue pass per row.

use candle_core::Result;

use super::dense::Dense;
use super::rows::{Epilogue, Norm};
use crate::nn::{Activation, Mlp};

/// One layer: the GEMM, the optional LayerNorm, whether the activation follows.
#[derive(Debug, Clone)]
pub(crate) struct Layer {
    pub dense: Dense,
    pub norm: Option<Norm>,
    pub activated: bool,
}

impl Layer {
    /// The epilogue of this layer with activation `act`.
    pub fn epilogue(&self, act: Activation) -> Epilogue<'_> {
        Epilogue { norm: self.norm.as_ref(), film: None, act: self.activated.then_some(act) }
    }

    /// `out = epilogue(x·Wᵀ + b)`; `x` (rows, in), `out` (rows, out).
    pub fn run(&self, x: &[f32], rows: usize, act: Activation, out: &mut [f32]) {
        self.dense.matmul(x, rows, out);
        let ep = self.epilogue(act);
        for row in out.chunks_exact_mut(self.dense.output).take(rows) {
            ep.apply(row, &self.dense.bias, None);
        }
    }
}

/// The fused twin of an [`Mlp`].
#[derive(Debug, Clone)]
pub(crate) struct FusedMlp {
    pub layers: Vec<Layer>,
    pub act: Activation,
}

impl FusedMlp {
    /// Copies the weights of `mlp`.
    pub fn new(mlp: &Mlp) -> Result<Self> {
        let layers = mlp
            .layers()
            .iter()
            .map(|(fc, ln, activated)| {
                Ok(Layer {
                    dense: Dense::from_linear(fc)?,
                    norm: ln.as_ref().map(Norm::from_layer_norm).transpose()?,
                    activated: *activated,
                })
            })
            .collect::<Result<_>>()?;
        Ok(Self { layers, act: mlp.activation() })
    }

    /// Output width.
    pub fn output(&self) -> usize {
        self.layers.last().map_or(0, |l| l.dense.output)
    }

    /// Runs the layers from `from` on: `x` (rows, layers[from].in) → (rows, out).
    pub fn forward_from(&self, from: usize, x: &[f32], rows: usize) -> Vec<f32> {
        let mut cur = x.to_vec();
        for layer in &self.layers[from..] {
            let mut next = vec![0.0; rows * layer.dense.output];
            layer.run(&cur, rows, self.act, &mut next);
            cur = next;
        }
        cur
    }

    /// `x` (rows, in) → (rows, out).
    pub fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        self.forward_from(0, x, rows)
    }
}
