//! Branch-free f32 `exp`, `sigmoid` and `tanh` that the compiler vectorises (libm's scalar
//! `expf`/`tanhf` calls dominated the fused GRU's gate arithmetic).
//!
//! `exp` is Cephes' `expf`: x = n·ln2 + r, |r| ≤ ln2/2, e^r by a degree-7 polynomial, 2ⁿ by
//! exponent bits; relative error ≲ 2 ulp on [−87, 88] (inputs are clamped there: the result
//! saturates at ~6e-39 and ~1.6e38 instead of reaching 0 and ∞). `tanh` is Cephes' `tanhf`: an
//! odd polynomial for |x| < 0.625, `1 − 2/(e^{2|x|} + 1)` beyond; `sigmoid` is `1/(1 + e^{−x})`.

const LOG2E: f32 = std::f32::consts::LOG2_E;
const LN2_HI: f32 = 0.693_359_4;
const LN2_LO: f32 = -2.121_944_4e-4;
const EXP_MIN: f32 = -87.0;
const EXP_MAX: f32 = 88.0;
const ROUND: f32 = 12_582_912.0;

/// e^x, |relative error| ≲ 2 ulp for x in [−87, 88].
#[inline(always)]
pub fn exp(x: f32) -> f32 {
    let x = x.clamp(EXP_MIN, EXP_MAX);
    // Round to nearest by the 1.5·2²³ trick (`f32::round` is a libm call that stops the loop
    // from vectorising).
    let n = (x * LOG2E + ROUND) - ROUND;
    let r = x - n * LN2_HI - n * LN2_LO;
    let mut p = 1.987_569_1e-4f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 1.666_666_5e-1;
    p = p * r + 5.000_000_1e-1;
    let e = p * r * r + r + 1.0;
    // n ∈ [−126, 127]: a normal power of two.
    e * f32::from_bits(((n as i32 + 127) as u32) << 23)
}

/// σ(x) = 1 / (1 + e^{−x}).
#[inline(always)]
pub fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp(-x))
}

/// tanh(x).
#[inline(always)]
pub fn tanh(x: f32) -> f32 {
    let a = x.abs();
    let z = x * x;
    let small = ((((-5.704_988_7e-3 * z + 2.063_908_9e-2) * z - 5.373_971_6e-2) * z + 1.333_144_2e-1) * z - 3.333_328_2e-1) * z * x + x;
    let large = (1.0 - 2.0 / (exp(2.0 * a) + 1.0)).copysign(x);
    if a < 0.625 { small } else { large }
}

#[cfg(test)]
mod tests {
    /// Worst relative error (against f64) over a dense grid of [lo, hi].
    fn worst(f: impl Fn(f32) -> f32, reference: impl Fn(f64) -> f64, lo: f32, hi: f32) -> f64 {
        let n = 200_000;
        (0..=n)
            .map(|i| {
                let x = lo + (hi - lo) * i as f32 / n as f32;
                let want = reference(x as f64);
                ((f(x) as f64 - want) / want.abs().max(1e-30)).abs()
            })
            .fold(0.0, f64::max)
    }

    #[test]
    fn exp_sigmoid_and_tanh_are_within_a_few_ulp_of_float64() {
        let eps = f32::EPSILON as f64;
        let e = worst(super::exp, f64::exp, -87.0, 88.0);
        assert!(e < 3.0 * eps, "exp: {e}");
        let s = worst(super::sigmoid, |x| 1.0 / (1.0 + (-x).exp()), -80.0, 80.0);
        assert!(s < 4.0 * eps, "sigmoid: {s}");
        let t = worst(super::tanh, f64::tanh, -20.0, 20.0);
        assert!(t < 4.0 * eps, "tanh: {t}");
        assert_eq!(super::tanh(0.0), 0.0);
        assert_eq!(super::tanh(-30.0), -1.0);
    }
}
