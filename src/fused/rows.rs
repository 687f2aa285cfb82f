//! Row epilogues of the fused CPU path: one pass per row after each GEMM that adds the bias (or a
//! per-group term), normalises, applies FiLM and the activation, and adds the residual, instead of
//! one candle op (and one allocation) per step of the chain.

use candle_core::{DType, Result};

use crate::nn::gelu::erf_rational;
use crate::nn::kernel::lane_sum;
use crate::nn::{Activation, LayerNorm};

/// A LayerNorm's scale and shift, (d,) each.
#[derive(Debug, Clone)]
pub(crate) struct Norm {
    pub(super) weight: Vec<f32>,
    pub(super) bias: Vec<f32>,
    pub(super) eps: f32,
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

/// What a row gets added first: one vector for every row (a bias), or a per-group term (a bias
/// plus a state's share of the layer): row `r` adds row `group(r)` of `terms` (groups, width).
#[derive(Clone, Copy)]
pub(crate) enum RowAdd<'a> {
    Same(&'a [f32]),
    Grouped { terms: &'a [f32], group: &'a dyn Fn(usize) -> usize },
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
    /// Only the add: no LayerNorm, FiLM or activation.
    pub const NONE: Epilogue<'static> = Epilogue { norm: None, film: None, act: None };

    /// Applies the chain to every row of `out` (rows, width) in place; `residual`, when given, is
    /// (rows, width) too. Runs the AVX2 + FMA build of the loop where the CPU has them.
    pub fn apply_rows(&self, out: &mut [f32], width: usize, add: RowAdd<'_>, residual: Option<&[f32]>) {
        #[cfg(target_arch = "x86_64")]
        if crate::nn::kernel::has_avx2() {
            // SAFETY: the CPU supports the features the function is compiled for.
            return unsafe { self.apply_rows_avx2(out, width, add, residual) };
        }
        self.apply_rows_generic::<false>(out, width, add, residual)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn apply_rows_avx2(&self, out: &mut [f32], width: usize, add: RowAdd<'_>, residual: Option<&[f32]>) {
        self.apply_rows_generic::<true>(out, width, add, residual)
    }

    /// The loop, inlined into each build; `FMA` selects fused multiply-adds in the polynomials.
    #[inline(always)]
    fn apply_rows_generic<const FMA: bool>(&self, out: &mut [f32], width: usize, add: RowAdd<'_>, residual: Option<&[f32]>) {
        for (r, row) in out.chunks_exact_mut(width).enumerate() {
            let a = match add {
                RowAdd::Same(v) => v,
                RowAdd::Grouped { terms, group } => {
                    let g = group(r);
                    &terms[g * width..(g + 1) * width]
                }
            };
            add_to(row, a);
            if let Some(norm) = self.norm {
                layer_norm(row, norm);
            }
            if let Some(f) = self.film {
                for ((x, &s), &b) in row.iter_mut().zip(f.scale1p).zip(f.shift) {
                    *x = *x * s + b;
                }
            }
            if let Some(act) = self.act {
                activate::<FMA>(row, act);
            }
            if let Some(res) = residual {
                add_to(row, &res[r * width..(r + 1) * width]);
            }
        }
    }
}

/// `row += v`.
#[inline(always)]
pub(crate) fn add_to(row: &mut [f32], v: &[f32]) {
    for (x, &b) in row.iter_mut().zip(v) {
        *x += b;
    }
}

/// A row's mean and 1 / √(σ² + ε), two-pass (the LayerNorm's statistics).
#[inline(always)]
pub(super) fn row_stats(row: &[f32], eps: f32) -> (f32, f32) {
    let d = row.len() as f32;
    let mean = lane_sum(row.len(), |j| row[j]) / d;
    let var = lane_sum(row.len(), |j| (row[j] - mean) * (row[j] - mean)) / d;
    (mean, 1.0 / (var + eps).sqrt())
}

/// In-place LayerNorm of one row.
#[inline(always)]
fn layer_norm(row: &mut [f32], norm: &Norm) {
    let (mean, rstd) = row_stats(row, norm.eps);
    for ((x, &w), &b) in row.iter_mut().zip(&norm.weight).zip(&norm.bias) {
        *x = (*x - mean) * rstd * w + b;
    }
}

/// GELU(x) = x·Φ(x) = ½x(1 + erf(x/√2)).
#[inline(always)]
fn gelu_erf<const FMA: bool>(x: f32) -> f32 {
    0.5 * x * (1.0 + erf_rational::<FMA>(x * std::f32::consts::FRAC_1_SQRT_2))
}

/// In-place activation of a slice.
#[inline(always)]
pub(super) fn activate<const FMA: bool>(xs: &mut [f32], act: Activation) {
    match act {
        Activation::Relu => xs.iter_mut().for_each(|x| *x = x.max(0.0)),
        Activation::GeluErf => xs.iter_mut().for_each(|x| *x = gelu_erf::<FMA>(*x)),
        Activation::GeluTanh => xs.iter_mut().for_each(|x| {
            const C: f32 = 0.797_884_6; // √(2/π)
            *x = 0.5 * *x * (1.0 + (C * (*x + 0.044_715 * *x * *x * *x)).tanh())
        }),
        Activation::Silu => xs.iter_mut().for_each(|x| *x /= 1.0 + (-*x).exp()),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_norm_by_lanes_matches_the_definition_for_any_width() {
        for d in [1usize, 3, 8, 13, 128] {
            let x: Vec<f32> = (0..d).map(|i| ((i * 37 % 11) as f32 - 5.0) * 0.3).collect();
            let norm = Norm { weight: (0..d).map(|i| 1.0 + i as f32 * 0.01).collect(), bias: vec![0.5; d], eps: 1e-5 };
            let mut got = x.clone();
            layer_norm(&mut got, &norm);
            let mean = x.iter().map(|&v| v as f64).sum::<f64>() / d as f64;
            let var = x.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / d as f64;
            for i in 0..d {
                let want = (x[i] as f64 - mean) / (var + 1e-5).sqrt() * norm.weight[i] as f64 + 0.5;
                assert!((got[i] as f64 - want).abs() < 1e-5, "d={d} i={i}: {} vs {want}", got[i]);
            }
        }
    }
}
