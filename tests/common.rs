//! Shared helpers: fixture access and tensor comparison.

use candle_core::{Device, Tensor};
use serde_json::Value;

/// The numpy reference fixture.
pub fn reference() -> &'static Value {
    static REF: std::sync::OnceLock<Value> = std::sync::OnceLock::new();
    REF.get_or_init(|| {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/reference.json");
        serde_json::from_str(&std::fs::read_to_string(path).expect("fixture present")).expect("fixture parses")
    })
}

/// An `{"shape", "data"}` array as (shape, f64 data).
pub fn arr(v: &Value) -> (Vec<usize>, Vec<f64>) {
    let shape = v["shape"].as_array().expect("shape").iter().map(|x| x.as_u64().unwrap() as usize).collect();
    let data = v["data"].as_array().expect("data").iter().map(|x| x.as_f64().unwrap()).collect();
    (shape, data)
}

/// An `{"shape", "data"}` array as an f32 tensor on the CPU.
pub fn tensor(v: &Value) -> Tensor {
    let (shape, data) = arr(v);
    let data: Vec<f32> = data.iter().map(|&x| x as f32).collect();
    Tensor::from_vec(data, shape, &Device::Cpu).unwrap()
}

/// Flattened f32 values of a tensor.
pub fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

/// Asserts element-wise |a − b| ≤ atol + rtol·|b|.
pub fn assert_close(what: &str, got: &[f32], want: &[f64], atol: f64, rtol: f64) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (&g, &w)) in got.iter().zip(want).enumerate() {
        let err = (g as f64 - w).abs();
        assert!(err <= atol + rtol * w.abs(), "{what}[{i}]: got {g}, want {w} (err {err:e})");
    }
}

/// Test doubles' latents: `n` standard-normal draws of width `latent` per state, each state's
/// from its own noise stream. (k, n, latent) with k = `noise.len()`.
pub fn normal_latents(n: usize, latent: usize, noise: &mut [diar::diffusion::SeededNoise]) -> diar::Result<Tensor> {
    use diar::diffusion::NoiseSource;
    let k = noise.len();
    let mut v = vec![0f32; k * n * latent];
    for (i, ns) in noise.iter_mut().enumerate() {
        ns.fill_standard_normal(&mut v[i * n * latent..(i + 1) * n * latent]);
    }
    Ok(Tensor::from_vec(v, (k, n, latent), &Device::Cpu)?)
}
