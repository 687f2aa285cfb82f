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
const ERF_CLAMP: f32 = 3.9;
const FRAC_1_SQRT_2: f32 = std::f32::consts::FRAC_1_SQRT_2;

/// erf(t), |error| ≤ 3.2e-7.
#[inline(always)]
pub fn erf_f32(t: f32) -> f32 {
    let t = t.clamp(-ERF_CLAMP, ERF_CLAMP);
    let s = (2.0 / (ERF_CLAMP * ERF_CLAMP)) * t * t - 1.0;
    let mut acc = ERF_POLY[0];
    for &c in &ERF_POLY[1..] {
        acc = acc * s + c;
    }
    t * acc
}

/// `a·b + c`, fused when `FMA` (only in the build that has the instruction).
#[inline(always)]
fn mul_add<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA { a.mul_add(b, c) } else { a * b + c }
}

/// erf(t) as the rational minimax form `t·P(t²)/Q(t²)` (P of degree 6, Q of degree 4 in t², t
/// clamped to [−4, 4] where erf is ±1 in f32), the approximation Eigen and XLA use for f32 erf;
/// max |error| 4.2e-7 (a test checks it against [`erf_f32`]), in about half the multiply-adds
/// of that polynomial. The fused inference path (`crate::fused::rows`) uses it, with `FMA` in
/// its AVX2+FMA build.
#[inline(always)]
pub(crate) fn erf_rational<const FMA: bool>(t: f32) -> f32 {
    const P: [f32; 7] = [
        -2.726_142_3e-10,
        2.770_681_4e-8,
        -2.101_024e-6,
        -5.692_506_4e-5,
        -7.349_906_3e-4,
        -2.954_6e-3,
        -1.609_603_3e-2,
    ];
    const Q: [f32; 5] = [-1.456_607_2e-5, -2.133_740_6e-4, -1.682_827e-3, -7.373_329e-3, -1.426_473_9e-2];
    let t = t.clamp(-4.0, 4.0);
    let t2 = t * t;
    let mut p = P[0];
    for &c in &P[1..] {
        p = mul_add::<FMA>(p, t2, c);
    }
    let mut q = Q[0];
    for &c in &Q[1..] {
        q = mul_add::<FMA>(q, t2, c);
    }
    t * p / q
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

    #[test]
    fn rational_erf_agrees_with_the_polynomial_erf_in_both_builds() {
        // Both approximations are within 4.2e-7 of erf; together within 1e-6.
        for i in -8000..=8000 {
            let t = i as f32 * 1e-3;
            let want = erf_f32(t);
            for got in [erf_rational::<false>(t), erf_rational::<true>(t)] {
                assert!((got - want).abs() <= 1e-6, "erf({t}): {got} vs {want}");
            }
        }
        assert!((erf_rational::<false>(f32::INFINITY) - 1.0).abs() <= 1e-6);
        assert!(erf_rational::<false>(f32::NAN).is_nan());
    }
}
