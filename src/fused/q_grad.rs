//! ∇_z min(Q1, Q2)(s, z) on the fused CPU path, for Q-ascent (`planner.q_ascent`): each head's
//! forward keeps what its backward needs (every layer's activation input and LayerNorm
//! statistics), then the latent's gradient flows back through the head's layers, the latent half
//! of its first layer and the latent encoder. Only input gradients: the weights stay as they are.
//!
//! The min's gradient follows candle's rule: the smaller head's, half of each on a tie.

use super::mlp::{FusedMlp, Layer};
use super::q::{FusedTwinQ, Head, QCondition};
use super::rows::{activate, add_to, row_stats};
use crate::nn::Activation;
use crate::nn::gelu::erf_rational;

/// What one layer's backward needs, for its rows.
struct Tape {
    /// The activation's input (the LayerNorm's output when there is one), (rows, out); empty
    /// when the layer is not activated.
    pre: Vec<f32>,
    /// x̂ = (h − μ)·rstd per row, (rows, out); empty without a LayerNorm.
    xhat: Vec<f32>,
    /// 1 / √(σ² + ε) per row; empty without a LayerNorm.
    rstd: Vec<f32>,
}

/// The rest of a layer after its GEMM: `h` (rows, out) already holds the GEMM plus its add (bias
/// or per-group term); applies LayerNorm and activation as [`super::rows::Epilogue`] does and
/// keeps the tape.
fn finish(layer: &Layer, act: Activation, mut h: Vec<f32>, rows: usize) -> (Vec<f32>, Tape) {
    let d = layer.dense.output;
    let (mut xhat, mut rstd) = (Vec::new(), Vec::new());
    if let Some(norm) = &layer.norm {
        xhat = vec![0.0; rows * d];
        rstd = vec![0.0; rows];
        for (r, row) in h.chunks_exact_mut(d).enumerate() {
            let (mean, s) = row_stats(row, norm.eps);
            rstd[r] = s;
            for (j, x) in row.iter_mut().enumerate() {
                let xh = (*x - mean) * s;
                xhat[r * d + j] = xh;
                *x = xh * norm.weight[j] + norm.bias[j];
            }
        }
    }
    if !layer.activated {
        return (h, Tape { pre: Vec::new(), xhat, rstd });
    }
    let pre = h.clone();
    activate::<false>(&mut h, act);
    (h, Tape { pre, xhat, rstd })
}

/// d act(x) / dx.
fn act_grad(act: Activation, x: f32) -> f32 {
    match act {
        Activation::Relu => {
            if x > 0.0 {
                1.0
            } else {
                0.0
            }
        }
        Activation::GeluErf => {
            let cdf = 0.5 * (1.0 + erf_rational::<false>(x * std::f32::consts::FRAC_1_SQRT_2));
            let pdf = (-0.5 * x * x).exp() * 0.398_942_3; // 1/√(2π)
            cdf + x * pdf
        }
        Activation::GeluTanh => {
            const C: f32 = 0.797_884_6; // √(2/π)
            let t = (C * (x + 0.044_715 * x * x * x)).tanh();
            0.5 * (1.0 + t) + 0.5 * x * (1.0 - t * t) * C * (1.0 + 3.0 * 0.044_715 * x * x)
        }
        Activation::Silu => {
            let s = 1.0 / (1.0 + (-x).exp());
            s * (1.0 + x * (1.0 - s))
        }
    }
}

/// Back through a layer's activation and LayerNorm: `g` (rows, out) is ∂/∂(output), returned as
/// ∂/∂(GEMM output + add).
fn back_epilogue(layer: &Layer, act: Activation, tape: &Tape, mut g: Vec<f32>) -> Vec<f32> {
    let d = layer.dense.output;
    if layer.activated {
        for (gi, &p) in g.iter_mut().zip(&tape.pre) {
            *gi *= act_grad(act, p);
        }
    }
    if let Some(norm) = &layer.norm {
        for (r, gr) in g.chunks_exact_mut(d).enumerate() {
            let xr = &tape.xhat[r * d..(r + 1) * d];
            let (mut m1, mut m2) = (0.0f32, 0.0f32);
            for j in 0..d {
                let gh = gr[j] * norm.weight[j];
                m1 += gh;
                m2 += gh * xr[j];
            }
            let (m1, m2) = (m1 / d as f32, m2 / d as f32);
            for j in 0..d {
                gr[j] = tape.rstd[r] * (gr[j] * norm.weight[j] - m1 - xr[j] * m2);
            }
        }
    }
    g
}

/// Back through a whole layer: ∂/∂(output) → ∂/∂(input), (rows, in).
fn back_layer(layer: &Layer, act: Activation, tape: &Tape, g: Vec<f32>, rows: usize) -> Vec<f32> {
    let g = back_epilogue(layer, act, tape, g);
    let mut dx = vec![0.0; rows * layer.dense.input];
    layer.dense.matmul_input_grad(&g, rows, &mut dx);
    dx
}

/// Layers `from..` of `mlp` on `x` (rows, in of layer `from`), keeping each layer's tape.
fn forward_taped(mlp: &FusedMlp, from: usize, x: Vec<f32>, rows: usize, tapes: &mut Vec<Tape>) -> Vec<f32> {
    let mut cur = x;
    for layer in &mlp.layers[from..] {
        let mut h = vec![0.0; rows * layer.dense.output];
        layer.dense.matmul(&cur, rows, &mut h);
        for row in h.chunks_exact_mut(layer.dense.output) {
            add_to(row, &layer.dense.bias);
        }
        let (out, tape) = finish(layer, mlp.act, h, rows);
        tapes.push(tape);
        cur = out;
    }
    cur
}

/// Back through layers `from..` of `mlp`, whose tapes are `tapes` (in forward order).
fn backward(mlp: &FusedMlp, from: usize, tapes: &[Tape], mut g: Vec<f32>, rows: usize) -> Vec<f32> {
    for (layer, tape) in mlp.layers[from..].iter().zip(tapes).rev() {
        g = back_layer(layer, mlp.act, tape, g, rows);
    }
    g
}

impl Head {
    /// Q of `rows` latents (row `r` uses row `group(r)` of `term`) and a function that turns
    /// ∂/∂Q per row into ∂/∂z, (rows, latent).
    fn q_taped(&self, z: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, term: &[f32]) -> (Vec<f32>, HeadTape) {
        let mut enc = Vec::new();
        let zf = forward_taped(&self.latent_enc, 0, z.to_vec(), rows, &mut enc);
        let first = &self.head.layers[0];
        let d = first.dense.output;
        let mut h = vec![0.0; rows * d];
        self.first_z.matmul(&zf, rows, &mut h);
        for (r, row) in h.chunks_exact_mut(d).enumerate() {
            let g = group(r);
            add_to(row, &term[g * d..(g + 1) * d]);
        }
        let (h, first_tape) = finish(first, self.head.act, h, rows);
        let mut rest = Vec::new();
        let q = forward_taped(&self.head, 1, h, rows, &mut rest);
        (q, HeadTape { enc, first: first_tape, rest })
    }

    /// ∂/∂z of `dq`·Q for the taped rows: `dq` (rows,) → (rows, latent).
    fn grad(&self, tape: &HeadTape, dq: Vec<f32>, rows: usize) -> Vec<f32> {
        let g = backward(&self.head, 1, &tape.rest, dq, rows);
        let g = back_epilogue(&self.head.layers[0], self.head.act, &tape.first, g);
        let mut gz = vec![0.0; rows * self.first_z.input];
        self.first_z.matmul_input_grad(&g, rows, &mut gz);
        backward(&self.latent_enc, 0, &tape.enc, gz, rows)
    }
}

/// One head's tapes: the latent encoder's layers, the first head layer's, the rest's.
struct HeadTape {
    enc: Vec<Tape>,
    first: Tape,
    rest: Vec<Tape>,
}

impl FusedTwinQ {
    /// ∇_z min(Q1, Q2) of `rows` latents (rows, latent), row `r` in group `group(r)`: the
    /// smaller head's gradient, the mean of both on a tie, NaN where either Q is NaN.
    pub fn min_q_grad(&self, z: &[f32], rows: usize, group: &dyn Fn(usize) -> usize, cond: &QCondition) -> Vec<f32> {
        let [h1, h2] = &self.heads;
        let (q1, t1) = h1.q_taped(z, rows, group, &cond.terms[0]);
        let (q2, t2) = h2.q_taped(z, rows, group, &cond.terms[1]);
        let w1: Vec<f32> = q1
            .iter()
            .zip(&q2)
            .map(|(&a, &b)| if a.is_nan() || b.is_nan() { f32::NAN } else if a < b { 1.0 } else if a > b { 0.0 } else { 0.5 })
            .collect();
        let w2: Vec<f32> = w1.iter().map(|&w| 1.0 - w).collect();
        let mut g = h1.grad(&t1, w1, rows);
        let g2 = h2.grad(&t2, w2, rows);
        add_to(&mut g, &g2);
        g
    }
}
