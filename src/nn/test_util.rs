//! Helpers of the fused ops' tests: each fused op against its formulation from basic candle ops.

use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};

/// max |a − b| / max(max |b|, 1e-3) over all elements.
pub fn rel_err(a: &Tensor, b: &Tensor) -> f32 {
    let a = a.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = b.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(a.len(), b.len());
    let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
    a.iter().zip(&b).fold(0f32, |m, (x, y)| m.max((x - y).abs())) / scale
}

/// Asserts that both gradient stores hold every variable's gradient, equal to within `tol`
/// relative error.
pub fn assert_same_grads(vars: &[(String, Var)], fused: &GradStore, reference: &GradStore, tol: f32) {
    for (name, var) in vars {
        let a = fused.get(var.as_tensor()).unwrap_or_else(|| panic!("fused: no gradient for {name}"));
        let b = reference.get(var.as_tensor()).unwrap_or_else(|| panic!("reference: no gradient for {name}"));
        let e = rel_err(a, b);
        assert!(e < tol, "gradient of {name}: relative error {e}");
    }
}

/// A (N, D) standard-normal variable.
pub fn randn_var(shape: &[usize]) -> Var {
    Var::from_tensor(&Tensor::randn(0f32, 1.0, shape, &candle_core::Device::Cpu).unwrap()).unwrap()
}
