//! A dense layer for the fused CPU path: `y = x·Wᵀ` through the `gemm` crate (the GEMM candle's
//! CPU backend uses), with the weight stored once as a contiguous (in, out) matrix so every call
//! reads it row-major. The bias is not added here: the caller adds it in the epilogue that follows
//! each GEMM, in the same pass as the LayerNorm and the activation.

use candle_core::{DType, Result, Tensor};
use super::rows::{Epilogue, RowAdd};
use crate::nn::Linear;
use crate::nn::kernel::{self, Mat};

/// Wᵀ of a `Linear` as (in, out) row-major, and its bias.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    /// (in, out) row-major.
    wt: Vec<f32>,
    /// (out,), zeros when the layer has none.
    pub bias: Vec<f32>,
    /// Input width.
    pub input: usize,
    /// Output width.
    pub output: usize,
}

impl Dense {
    /// From a `Linear` (weight (out, in), bias (out,)).
    pub fn from_linear(l: &Linear) -> Result<Self> {
        Self::from_parts(l.weight(), Some(l.bias()))
    }

    /// From a weight (out, in) and an optional bias (out,).
    pub fn from_parts(weight: &Tensor, bias: Option<&Tensor>) -> Result<Self> {
        let (output, input) = weight.dims2()?;
        let wt = weight.to_dtype(DType::F32)?.t()?.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let bias = match bias {
            Some(b) => b.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?,
            None => vec![0.0; output],
        };
        if bias.len() != output {
            candle_core::bail!("bias of {} for a layer of {output} outputs", bias.len())
        }
        Ok(Self { wt, bias, input, output })
    }

    /// Splits the input columns at `at`: (the layer over inputs `..at`, over inputs `at..`), each
    /// carrying this layer's bias (use it once).
    pub fn split_inputs(&self, at: usize) -> (Self, Self) {
        let part = |lo: usize, hi: usize| Self {
            wt: self.wt[lo * self.output..hi * self.output].to_vec(),
            bias: self.bias.clone(),
            input: hi - lo,
            output: self.output,
        };
        (part(0, at), part(at, self.input))
    }

    /// `y = x·Wᵀ` (no bias) for `rows` rows: `x` is (rows, in), `y` is (rows, out), both
    /// row-major. Single-threaded: the fused path parallelises over rows, not inside a GEMM.
    /// Panics on buffers too short for `rows` (the fused path sizes them itself: a bug).
    pub fn matmul(&self, x: &[f32], rows: usize, y: &mut [f32]) {
        let (i, o) = (self.input, self.output);
        kernel::matmul_into_serial(y, Mat::rows(0, rows, o, o), x, Mat::rows(0, rows, i, i), &self.wt, Mat::rows(0, i, o, o), false)
            .expect("dense buffer sizes. This is a bug.");
    }

    /// The input gradient `dx = dy·W` for `rows` rows: `dy` is (rows, out), `dx` is (rows, in),
    /// both row-major (the backward of [`Self::matmul`]; single-threaded like it).
    pub fn matmul_input_grad(&self, dy: &[f32], rows: usize, dx: &mut [f32]) {
        let (i, o) = (self.input, self.output);
        kernel::matmul_into_serial(dx, Mat::rows(0, rows, i, i), dy, Mat::rows(0, rows, o, o), &self.wt, Mat::rows(0, i, o, o).t(), false)
            .expect("dense buffer sizes. This is a bug.");
    }

    /// `x·Wᵀ + b` for rows (a convenience for per-plan and per-step terms).
    pub fn forward(&self, x: &[f32], rows: usize) -> Vec<f32> {
        let mut y = vec![0.0; rows * self.output];
        self.matmul(x, rows, &mut y);
        Epilogue::NONE.apply_rows(&mut y, self.output, RowAdd::Same(&self.bias), None);
        y
    }
}
