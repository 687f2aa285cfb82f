//! Loss functions of the three training stages.

use candle_core::{Result, Tensor};

/// Expectile loss `|τ − 1(u < 0)|·u²`, element-wise (paper Eq. 6). Any shape.
pub fn expectile(u: &Tensor, tau: f64) -> Result<Tensor> {
    // weight = τ where u ≥ 0, 1 − τ where u < 0
    let neg = u.lt(0.0)?.to_dtype(u.dtype())?;
    let weight = neg.affine(1.0 - 2.0 * tau, tau)?;
    weight * u.sqr()?
}

/// Min-SNR-γ weighted z_0-prediction loss: mean over the batch of `w_j·‖z_0 − ẑ_0‖²`
/// (summed over latent dims), with `weights` (B,) = min(SNR(j), γ).
///
/// # Shapes
/// `pred`, `target`: (B, latent), `weights`: (B,) → scalar.
pub fn weighted_x0_loss(pred: &Tensor, target: &Tensor, weights: &Tensor) -> Result<Tensor> {
    let per_row = (pred - target)?.sqr()?.sum(1)?;
    (per_row * weights)?.mean_all()
}
