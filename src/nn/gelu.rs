//! A fast exact-GELU for the CPU.
//!
//! candle's `gelu_erf` evaluates a scalar `erf` per element and dominates the time of the MLPs
//! here. This op computes `GELU(x) = x·Φ(x)`, `Φ(x) = ½(1 + erf(x/√2))`, with a branch-free
//! polynomial erf the compiler vectorises: `erf(t) ≈ t·P(2t²/C² − 1)` for |t| ≤ C = 3.9 (t is
//! clamped beyond, where |erf| = 1 to within 3.5e-8), P of degree 14 fitted in float64 by
//! `scripts/fit_erf.py`; measured max |erf error| 3.2e-7 in f32 over [−8, 8]. The backward pass
//! uses `GELU'(x) = Φ(x) + x·φ(x)`. Both loops run compiled for AVX2 where the CPU has it
//! ([`super::kernel::simd_dispatch`]: 8 lanes, the same arithmetic).

use candle_core::{CpuStorage, CustomOp1, DType, Layout, Result, Shape, Tensor};

use super::kernel::{contiguous_f32, simd_dispatch};

/// Chebyshev-fitted coefficients, highest degree first (see `scripts/fit_erf.py`).
const ERF_POLY: [f32; 15] = [
    0.001_948_300_5,
    -0.004_219_215,
    0.001_816_456_6,
    -0.002_949_935_6,
    0.013_700_585,
    -0.022_758_626,
    0.029_055_711,
    -0.041_454_52,
    0.057_932_593,
    -0.074_084_2,
    0.090_665_75,
    -0.109_506_115,
    0.134_691_33,
    -0.181_011_8,
    0.362_583_97,
];
const CLAMP: f32 = 3.9;
const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// erf(t), |error| ≤ 3.2e-7.
#[inline(always)]
pub fn erf_f32(t: f32) -> f32 {
    let t = t.clamp(-CLAMP, CLAMP);
    let s = (2.0 / (CLAMP * CLAMP)) * t * t - 1.0;
    let mut acc = ERF_POLY[0];
    for &c in &ERF_POLY[1..] {
        acc = acc * s + c;
    }
    t * acc
}

#[inline(always)]
fn phi_cdf(x: f32) -> f32 {
    0.5 * (1.0 + erf_f32(x * FRAC_1_SQRT_2))
}

/// GELU(x) = x·Φ(x).
#[inline(always)]
pub(crate) fn gelu_value(x: f32) -> f32 {
    x * phi_cdf(x)
}

/// GELU'(x) = Φ(x) + x·φ(x).
#[inline(always)]
pub(crate) fn gelu_derivative(x: f32) -> f32 {
    const INV_SQRT_2PI: f32 = 0.398_942_3;
    phi_cdf(x) + x * INV_SQRT_2PI * super::fastmath::exp(-0.5 * x * x)
}

simd_dispatch! {
    /// `y[i] = GELU(x[i])`.
    fn gelu_into => gelu_into_generic(x: &[f32], y: &mut [f32])
}

#[inline(always)]
fn gelu_into_generic(x: &[f32], y: &mut [f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = gelu_value(v);
    }
}

simd_dispatch! {
    /// `y[i] = GELU'(x[i])`.
    fn gelu_derivative_into => gelu_derivative_into_generic(x: &[f32], y: &mut [f32])
}

#[inline(always)]
fn gelu_derivative_into_generic(x: &[f32], y: &mut [f32]) {
    for (o, &v) in y.iter_mut().zip(x) {
        *o = gelu_derivative(v);
    }
}

/// `kernel` over the contiguous f32 elements of `storage`, into a new tensor of the same shape.
fn map_f32(storage: &CpuStorage, layout: &Layout, kernel: fn(&[f32], &mut [f32])) -> Result<(CpuStorage, Shape)> {
    let x = contiguous_f32(storage, layout, "fast gelu")?;
    let mut out = vec![0f32; x.len()];
    kernel(x, &mut out);
    Ok((CpuStorage::F32(out), layout.shape().clone()))
}

struct GeluErfFast;

impl CustomOp1 for GeluErfFast {
    fn name(&self) -> &'static str {
        "gelu-erf-fast"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        map_f32(storage, layout, gelu_into)
    }

    fn bwd(&self, arg: &Tensor, _res: &Tensor, grad_res: &Tensor) -> Result<Option<Tensor>> {
        let d = arg.contiguous()?.apply_op1_no_bwd(&GeluErfFastGrad)?;
        Ok(Some(grad_res.mul(&d)?))
    }
}

struct GeluErfFastGrad;

impl CustomOp1 for GeluErfFastGrad {
    fn name(&self) -> &'static str {
        "gelu-erf-fast-grad"
    }

    fn cpu_fwd(&self, storage: &CpuStorage, layout: &Layout) -> Result<(CpuStorage, Shape)> {
        map_f32(storage, layout, gelu_derivative_into)
    }
}

/// Exact (erf) GELU: the fast op on CPU f32 tensors, candle's `gelu_erf` elsewhere.
/// Differentiable. Any shape.
pub fn gelu_erf(x: &Tensor) -> Result<Tensor> {
    if x.device().is_cpu() && x.dtype() == DType::F32 {
        x.contiguous()?.apply_op1(GeluErfFast)
    } else {
        x.gelu_erf()
    }
}

#[cfg(test)]
mod tests {
    use candle_core::{Device, Tensor, Var};

    use super::*;

    /// The fast op against candle's `gelu_erf`, forward and gradient, over [−6, 6] and out to
    /// ±10, beyond the erf clamp; the dispatched (AVX2 where available) loops equal the generic ones bit for
    /// bit.
    #[test]
    fn fast_gelu_matches_candle_forward_and_backward() {
        let xs: Vec<f32> = (0..1001).map(|i| -6.0 + 0.012 * i as f32).chain([-10.0, -9.0, 9.0, 10.0]).collect();
        let x = Var::from_tensor(&Tensor::new(xs.as_slice(), &Device::Cpu).unwrap()).unwrap();
        let ours = gelu_erf(x.as_tensor()).unwrap();
        let theirs = x.as_tensor().gelu_erf().unwrap();
        let g_ours = ours.sum_all().unwrap().backward().unwrap().get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        let g_theirs = theirs.sum_all().unwrap().backward().unwrap().get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap();
        for (i, (a, b)) in ours.to_vec1::<f32>().unwrap().iter().zip(theirs.to_vec1::<f32>().unwrap()).enumerate() {
            assert!((a - b).abs() <= 2e-6 + 1e-6 * b.abs(), "GELU({}) = {a}, candle {b}", xs[i]);
            assert!((g_ours[i] - g_theirs[i]).abs() <= 2e-6, "GELU'({}) = {}, candle {}", xs[i], g_ours[i], g_theirs[i]);
        }
        let (mut fast, mut generic) = (vec![0f32; xs.len()], vec![0f32; xs.len()]);
        gelu_into(&xs, &mut fast);
        gelu_into_generic(&xs, &mut generic);
        assert_eq!(fast, generic);
        gelu_derivative_into(&xs, &mut fast);
        gelu_derivative_into_generic(&xs, &mut generic);
        assert_eq!(fast, generic);
    }
}
