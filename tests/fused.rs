//! The fused CPU planner path (`diar::fused`) against the candle networks it copies: the same
//! latents from the same noise, the same min(Q1, Q2), for every sampler, with and without
//! guidance, for each activation, on random weights (LayerNorm parameters perturbed so a swapped
//! norm would show) and on the shipped maze2d bundles.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use diar::Bundle;
use diar::bundle::random::RandomBundleSpec;
use diar::diffusion::{SamplerConfig, Schedule, SeededNoise, Variance, sample_latents};
use diar::fused::FusedNetworks;
use diar::models::{Denoiser, DenoiserConfig, QConfig, TwinQ};
use diar::nn::Activation;
use diar::nn::init::seeded_parameters;

use crate::common::values;

/// Seeded weights with every tensor (LayerNorm scales and shifts included) perturbed by a
/// deterministic pattern, so that no two LayerNorms are equal.
fn weights<T>(build: impl FnOnce(VarBuilder) -> candle_core::Result<T>, seed: u64) -> HashMap<String, Tensor> {
    let mut w = seeded_parameters(build, seed, &Device::Cpu).unwrap();
    for (i, t) in w.values_mut().enumerate() {
        let n = t.elem_count();
        let bump: Vec<f32> = (0..n).map(|j| 0.05 * (((i * 7919 + j * 104729) % 1000) as f32 / 500.0 - 1.0)).collect();
        *t = (t.clone() + Tensor::from_vec(bump, t.shape(), &Device::Cpu).unwrap()).unwrap();
    }
    w
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f32::max)
}

fn samplers() -> Vec<SamplerConfig> {
    vec![
        SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 },
        SamplerConfig::Ddim { steps: 7, eta: 1.0, extra_steps: 2 },
        SamplerConfig::Ddpm { extra_steps: 3, variance: Variance::Beta },
        SamplerConfig::Ddpm { extra_steps: 0, variance: Variance::BetaTilde },
    ]
}

fn networks(act: Activation) -> (Denoiser, TwinQ, Schedule) {
    let m = RandomBundleSpec::tiny("f").manifest();
    let dc = DenoiserConfig { activation: act, widths: vec![24, 12, 8], ..m.networks.denoiser.config.clone() };
    let qc = QConfig { activation: act, ..m.networks.q.config.clone() };
    let dw = weights(|vb| Denoiser::new(&dc, vb), 3);
    let qw = weights(|vb| TwinQ::new(&qc, vb), 4);
    let den = Denoiser::new(&dc, VarBuilder::from_tensors(dw, DType::F32, &Device::Cpu)).unwrap();
    let q = TwinQ::new(&qc, VarBuilder::from_tensors(qw, DType::F32, &Device::Cpu)).unwrap();
    (den, q, Schedule::new(&m.diffusion).unwrap())
}

const STATES: [f32; 12] = [0.1, 0.2, 0.0, 0.0, 2.5, -1.0, 0.3, -0.2, -1.0, 1.0, 0.0, 0.7];

/// Candle's and the fused path's latents for 3 states × `n`.
fn both(den: &Denoiser, fused: &FusedNetworks, sched: &Schedule, cfg: &SamplerConfig, n: usize, w: f64) -> (Vec<f32>, Vec<f32>) {
    let states = Tensor::from_slice(&STATES, (3, 4), &Device::Cpu).unwrap();
    let mut noise = [1u64, 2, 3].map(SeededNoise::new);
    let want = values(&sample_latents(den, sched, cfg, &states, n, w, &mut noise).unwrap());
    let mut noise = [1u64, 2, 3].map(SeededNoise::new);
    let got = fused.sample(sched, cfg, &STATES, n, w, &mut noise).unwrap();
    (want, got)
}

#[test]
fn fused_sampling_and_ranking_match_candle_for_every_sampler_activation_and_guidance() {
    for act in [Activation::GeluErf, Activation::GeluTanh, Activation::Relu, Activation::Silu] {
        let (den, q, sched) = networks(act);
        let fused = FusedNetworks::new(&den, &q, &Device::Cpu, DType::F32).unwrap().unwrap();
        for cfg in samplers() {
            for w in [0.0, 1.5] {
                // 37 rows per state: groups straddle the row chunks of a 2-thread pool.
                let (want, got) = both(&den, &fused, &sched, &cfg, 37, w);
                let d = max_abs_diff(&want, &got);
                let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
                assert!(d <= 1e-4 * scale.max(1.0), "{act:?} {cfg:?} w={w}: latents differ by {d} (scale {scale})");

                let states = Tensor::from_slice(&STATES, (3, 4), &Device::Cpu).unwrap();
                let lat = Tensor::from_slice(&want, (3, 37, 16), &Device::Cpu).unwrap();
                let q_want = values(&q.min_q_grouped(&states, &lat).unwrap());
                let q_got = fused.min_q(&STATES, &want, 37).unwrap();
                let dq = max_abs_diff(&q_want, &q_got);
                assert!(dq <= 1e-4, "{act:?} {cfg:?} w={w}: min Q differs by {dq}");
            }
        }
    }
}

/// ∇_z Σ min(Q1, Q2) by candle's autograd: (k, obs) states, (k, n, latent) latents.
fn candle_grad(q: &TwinQ, states: &[f32], lat: &[f32], n: usize) -> Vec<f32> {
    let k = states.len() / 4;
    let st = Tensor::from_slice(states, (k, 4), &Device::Cpu).unwrap();
    let z = candle_core::Var::from_tensor(&Tensor::from_slice(lat, (k, n, 16), &Device::Cpu).unwrap()).unwrap();
    let grads = q.min_q_grouped(&st, z.as_tensor()).unwrap().sum_all().unwrap().backward().unwrap();
    values(grads.get(z.as_tensor()).unwrap())
}

/// The largest gradient difference relative to the gradient's own largest entry.
fn relative_grad_diff(want: &[f32], got: &[f32]) -> f32 {
    let scale = want.iter().fold(0f32, |m, x| m.max(x.abs()));
    assert!(scale > 0.0, "a zero gradient tests nothing");
    max_abs_diff(want, got) / scale
}

#[test]
fn fused_q_gradient_matches_candle_autograd_for_every_activation() {
    for act in [Activation::GeluErf, Activation::GeluTanh, Activation::Relu, Activation::Silu] {
        let (den, q, sched) = networks(act);
        let fused = FusedNetworks::new(&den, &q, &Device::Cpu, DType::F32).unwrap().unwrap();
        // Latents from the prior, spread by a pattern so both heads win some rows; 37 rows per
        // state straddle a 2-thread pool's chunks.
        let (lat, _) = both(&den, &fused, &sched, &SamplerConfig::default(), 37, 0.0);
        let lat: Vec<f32> = lat.iter().enumerate().map(|(i, x)| x + 0.7 * ((i * 31 % 17) as f32 / 8.5 - 1.0)).collect();
        let want = candle_grad(&q, &STATES, &lat, 37);
        let got = fused.min_q_grad(&STATES, &lat, 37).unwrap();
        let d = relative_grad_diff(&want, &got);
        assert!(d <= 1e-3, "{act:?}: the Q gradient differs by {d} of its scale");
    }
}

#[test]
fn fused_networks_are_built_only_for_cpu_f32() {
    let (den, q, _) = networks(Activation::GeluErf);
    assert!(FusedNetworks::new(&den, &q, &Device::Cpu, DType::F64).unwrap().is_none());
    assert!(FusedNetworks::new(&den, &q, &Device::Cpu, DType::F32).unwrap().is_some());
}

#[test]
fn fused_path_rejects_mismatched_buffers() {
    let (den, q, sched) = networks(Activation::GeluErf);
    let fused = FusedNetworks::new(&den, &q, &Device::Cpu, DType::F32).unwrap().unwrap();
    let cfg = SamplerConfig::default();
    let mut noise = [SeededNoise::new(1)];
    assert!(fused.sample(&sched, &cfg, &STATES[..5], 4, 0.0, &mut noise).is_err(), "5 values are not rows of 4");
    assert!(fused.sample(&sched, &cfg, &STATES, 4, 0.0, &mut noise).is_err(), "3 states, 1 stream");
    assert!(fused.sample(&sched, &cfg, &STATES[..4], 0, 0.0, &mut noise).is_err(), "n = 0");
    assert!(fused.min_q(&STATES[..4], &[0.0; 16 * 3], 4).is_err(), "3 latents for n = 4");
    assert!(fused.min_q_grad(&STATES[..4], &[0.0; 16 * 3], 4).is_err(), "3 latents for n = 4");
}

/// The shipped bundles (trained weights), at their own defaults (n = 500, DDIM-10): the same
/// latents to float rounding, and the same chosen latent.
#[test]
fn fused_path_matches_candle_on_the_shipped_bundles() {
    for name in ["maze2d-umaze", "maze2d-medium", "maze2d-large"] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models").join(name);
        let b = Bundle::load(&dir, &Device::Cpu).unwrap();
        let fused = b.fused.clone().expect("a CPU bundle has the fused networks");
        let p = &b.manifest.planner;
        let n = p.num_samples;
        let (want, got) = both(&b.denoiser, &fused, &b.schedule, &p.sampler, n, p.guidance_weight);
        let d = max_abs_diff(&want, &got);
        assert!(d <= 1e-3, "{name}: latents differ by {d}");
        let states = Tensor::from_slice(&STATES, (3, 4), &Device::Cpu).unwrap();
        let q_want = values(&b.q.min_q_grouped(&states, &Tensor::from_slice(&want, (3, n, 16), &Device::Cpu).unwrap()).unwrap());
        let q_got = fused.min_q(&STATES, &got, n).unwrap();
        let argmax = |v: &[f32]| v.iter().enumerate().max_by(|a, b| a.1.total_cmp(b.1)).unwrap().0;
        for s in 0..3 {
            let (w, g) = (&q_want[s * n..(s + 1) * n], &q_got[s * n..(s + 1) * n]);
            assert!(max_abs_diff(w, g) <= 1e-3, "{name}: Q differs by {}", max_abs_diff(w, g));
            assert_eq!(argmax(w), argmax(g), "{name}: state {s} picks another latent");
        }
        let d = relative_grad_diff(&candle_grad(&b.q, &STATES, &want, n), &fused.min_q_grad(&STATES, &want, n).unwrap());
        assert!(d <= 1e-3, "{name}: the Q gradient differs by {d} of its scale");
    }
}
