//! Diagonal Gaussian distributions produced by the networks.

use candle_core::{D, Result, Tensor};

/// ½·ln(2π).
const HALF_LN_2PI: f64 = 0.918_938_533_204_672_8;

/// A batch of diagonal Gaussians, parameterised by mean and standard deviation (σ, not log-σ).
///
/// # Shapes
/// `mean`, `std`: (..., dim); reductions sum over the last dimension.
#[derive(Debug, Clone)]
pub struct DiagGaussian {
    /// Mean μ.
    pub mean: Tensor,
    /// Standard deviation σ (positive).
    pub std: Tensor,
}

impl DiagGaussian {
    /// log N(x | μ, σ) summed over the last dimension: (..., dim) → (...).
    pub fn log_prob(&self, x: &Tensor) -> Result<Tensor> {
        let zs = (x - &self.mean)?.div(&self.std)?;
        let per_dim = ((zs.sqr()? * -0.5)? - self.std.log()?)?.affine(1.0, -HALF_LN_2PI)?;
        per_dim.sum(D::Minus1)
    }

    /// KL(self ‖ other) summed over the last dimension: (..., dim) → (...).
    pub fn kl(&self, other: &DiagGaussian) -> Result<Tensor> {
        let var_ratio_term = ((self.std.sqr()? + (&self.mean - &other.mean)?.sqr()?)?
            / (other.std.sqr()? * 2.0)?)?;
        let log_term = (other.std.log()? - self.std.log()?)?;
        (log_term + var_ratio_term)?.affine(1.0, -0.5)?.sum(D::Minus1)
    }

    /// Reparameterised sample μ + σ·ε for externally drawn standard-normal `eps` (same shape).
    pub fn sample_with(&self, eps: &Tensor) -> Result<Tensor> {
        &self.mean + (&self.std * eps)?
    }
}
