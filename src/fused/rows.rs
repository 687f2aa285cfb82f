//! Row epilogues of the fused CPU path: one pass per row after each GEMM that adds the bias (or a
//! per-group term), normalises, applies FiLM and the activation, and adds the residual, instead of
//! one candle op (and one allocation) per step of the chain.

use candle_core::{DType, Result};

use crate::nn::gelu::erf_f32;
use crate::nn::{Activation, LayerNorm};

/// A LayerNorm's scale and shift, (d,) each.
#[derive(Debug, Clone)]
pub(crate) struct Norm {
    weight: Vec<f32>,
    bias: Vec<f32>,
    eps: f32,
}

impl Norm {
    /// From the network's LayerNorm.
    pub fn from_layer_norm(ln: &LayerNorm) -> Result<Self> {
        let (w, b, eps) = ln.parameters();
        Ok(Self {
            eps: eps as f32,
            weight: w.to_dtype(DType::F32)?.to_vec1::<f32>()?,
            bias: b.to_dtype(DType::F32)?.to_vec1::<f32>()?,
        })
    }
}

/// FiLM's per-channel factors: `x·(1 + scale) + shift`, stored as (1 + scale, shift), (d,) each.
#[derive(Debug, Clone)]
pub(crate) struct Film<'a> {
    pub scale1p: &'a [f32],
    pub shift: &'a [f32],
}

/// What follows one GEMM, applied to each output row in this order:
/// `+ add` → LayerNorm → FiLM → activation → `+ residual`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    pub norm: Option<&'a Norm>,
    pub film: Option<&'a Film<'a>>,
    pub act: Option<Activation>,
}

impl Epilogue<'_> {
    /// Applies the chain to one row in place. `add`: the bias or a per-group term (d,);
    /// `residual`: added after the activation (d,).
    #[inline]
    pub fn apply(&self, row: &mut [f32], add: &[f32], residual: Option<&[f32]>) {
        super::dense::add(row, add);
        if let Some(norm) = self.norm {
            layer_norm(row, norm);
        }
        if let Some(f) = self.film {
            for ((x, &a), &b) in row.iter_mut().zip(f.scale1p).zip(f.shift) {
                *x = *x * a + b;
            }
        }
        if let Some(act) = self.act {
            activate(row, act);
        }
        if let Some(r) = residual {
            super::dense::add(row, r);
        }
    }
}

/// In-place LayerNorm of one row (two-pass mean and variance).
#[inline]
pub(crate) fn layer_norm(row: &mut [f32], norm: &Norm) {
    let d = row.len() as f32;
    let mean = row.iter().sum::<f32>() / d;
    let var = row.iter().map(|&x| (x - mean) * (x - mean)).sum::<f32>() / d;
    let rstd = 1.0 / (var + norm.eps).sqrt();
    for ((x, &w), &b) in row.iter_mut().zip(&norm.weight).zip(&norm.bias) {
        *x = (*x - mean) * rstd * w + b;
    }
}

/// In-place activation of a slice.
#[inline]
pub(crate) fn activate(xs: &mut [f32], act: Activation) {
    match act {
        Activation::Relu => xs.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::GeluErf => {
            xs.iter_mut().for_each(|x| *x = *x * 0.5 * (1.0 + erf_f32(*x * std::f32::consts::FRAC_1_SQRT_2)))
        }
        Activation::GeluTanh => xs.iter_mut().for_each(|x| {
            const C: f32 = 0.797_884_6; // √(2/π)
            *x = 0.5 * *x * (1.0 + (C * (*x + 0.044_715 * *x * *x * *x)).tanh())
        }),
        Activation::Silu => xs.iter_mut().for_each(|x| *x /= 1.0 + (-*x).exp()),
    }
}
