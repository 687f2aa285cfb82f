//! Cross-language parity fixture: a tiny seeded bundle and the Rust outputs of its networks on
//! fixed inputs, committed under `fixtures/bundles/tiny-parity/`. This test fails when the Rust
//! networks' outputs drift from the committed values; the Python package's numpy re-implementation
//! (`client/python/tests/test_model_np.py` for the skill model and V,
//! the same file for twin Q and the latent denoiser) is checked
//! against the same values.
//! Regenerate with `DIAR_REGEN_FIXTURES=1 cargo test --release -p diar-e2e np_parity`.

use std::path::PathBuf;

use candle_core::{Device, Module, Tensor};
use diar::bundle::Bundle;
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};

use crate::common::values;

fn dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/bundles/tiny-parity")
}

fn input(shape: &[usize], seed: u64) -> Tensor {
    let mut noise = diar::diffusion::SeededNoise::new(seed);
    let mut v = vec![0f32; shape.iter().product()];
    diar::diffusion::NoiseSource::fill_standard_normal(&mut noise, &mut v);
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn json(t: &Tensor) -> serde_json::Value {
    serde_json::json!({ "shape": t.dims(), "data": values(t) })
}

#[test]
fn rust_network_outputs_match_the_committed_parity_fixture() {
    let regen = std::env::var_os("DIAR_REGEN_FIXTURES").is_some();
    if regen {
        let _ = std::fs::remove_dir_all(dir());
        write_random_bundle(&dir(), &RandomBundleSpec::tiny("tiny-parity"), 5).unwrap();
    }
    let b = Bundle::load(&dir(), &Device::Cpu).unwrap();
    let h = b.manifest.horizon;
    let (states, actions) = (input(&[2, h, 4], 1), input(&[2, h, 2], 2));
    let post = b.skill.encode(&states, &actions).unwrap();
    let s = input(&[3, 4], 3);
    let z = input(&[3, 16], 4);
    let pol = b.skill.policy(&s, &z).unwrap();
    let fut = b.skill.predict_future(&s, &z).unwrap();
    let state_prior = b.skill.state_prior(&s).unwrap();
    let v = b.value.forward(&s).unwrap();
    let q = b.q.min_q(&s, &z).unwrap();
    let (q1, q2) = b.q.forward(&s, &z).unwrap();
    // The latent denoiser at three diffusion steps, the middle row unconditional (null state).
    let z_t = input(&[3, 16], 6);
    let steps = Tensor::new(&[0f32, 7.0, 31.0], &Device::Cpu).unwrap();
    let keep = Tensor::new(&[[1f32], [0.0], [1.0]], &Device::Cpu).unwrap();
    let x0 = b.denoiser.forward(&z_t, &steps, &s, Some(&keep)).unwrap();
    let outputs = serde_json::json!({
        "segment_states": json(&states),
        "segment_actions": json(&actions),
        "encoder_mean": json(&post.mean),
        "encoder_std": json(&post.std),
        "s": json(&s),
        "z": json(&z),
        "policy_mean": json(&pol.mean),
        "policy_std": json(&pol.std),
        "state_decoder_mean": json(&fut.mean),
        "state_prior_mean": json(&state_prior.mean),
        "value": json(&v),
        "min_q": json(&q),
        "q1": json(&q1),
        "q2": json(&q2),
        "denoiser_z_t": json(&z_t),
        "denoiser_steps": json(&steps),
        "denoiser_keep": json(&keep),
        "denoiser_x0": json(&x0),
    });
    let path = dir().join("outputs.json");
    if regen {
        std::fs::write(&path, serde_json::to_vec(&outputs).unwrap()).unwrap();
    }
    let committed: serde_json::Value = serde_json::from_slice(&std::fs::read(&path).unwrap()).unwrap();
    let committed = committed.as_object().unwrap();
    for key in outputs.as_object().unwrap().keys() {
        assert!(committed.contains_key(key), "{key} is not in the committed fixture: regenerate it");
    }
    for (key, want) in committed {
        let got = &outputs[key];
        assert_eq!(got["shape"], want["shape"], "{key}");
        let (g, w) = (got["data"].as_array().unwrap(), want["data"].as_array().unwrap());
        for (i, (a, b)) in g.iter().zip(w).enumerate() {
            let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{key}[{i}]: {a} vs committed {b}");
        }
    }
}
