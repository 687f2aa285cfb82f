//! Latent sampling: seeded determinism, batching invariance, guidance.

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use diar::bundle::random::RandomBundleSpec;
use diar::diffusion::{SamplerConfig, Schedule, SeededNoise, Variance, sample_latents};
use diar::models::Denoiser;
use diar::nn::init::seeded_parameters;

use crate::common::values;

fn setup() -> (Denoiser, Schedule) {
    let m = RandomBundleSpec::tiny("s").manifest();
    let cfg = &m.networks.denoiser.config;
    let w = seeded_parameters(|vb| Denoiser::new(cfg, vb), 9, &Device::Cpu).unwrap();
    let den = Denoiser::new(cfg, VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)).unwrap();
    (den, Schedule::new(&m.diffusion).unwrap())
}

fn states() -> Tensor {
    Tensor::from_vec(vec![0.1f32, 0.2, 0.0, 0.0, 2.5, -1.0, 0.3, -0.2, 1.0, 1.0, 0.0, 0.0], (3, 4), &Device::Cpu).unwrap()
}

fn samplers() -> Vec<SamplerConfig> {
    vec![
        SamplerConfig::Ddpm { extra_steps: 5, variance: Variance::Beta },
        SamplerConfig::Ddpm { extra_steps: 0, variance: Variance::BetaTilde },
        SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 },
        SamplerConfig::Ddim { steps: 7, eta: 1.0, extra_steps: 2 },
    ]
}

#[test]
fn same_seeds_give_identical_latents_and_other_seeds_do_not() {
    let (den, sched) = setup();
    for cfg in samplers() {
        let run = |seeds: [u64; 3]| {
            let mut noise = seeds.map(SeededNoise::new);
            values(&sample_latents(&den, &sched, &cfg, &states(), 6, 0.0, &mut noise).unwrap())
        };
        let a = run([1, 2, 3]);
        assert_eq!(a.len(), 3 * 6 * 16);
        assert!(a.iter().all(|v| v.is_finite()));
        assert_eq!(a, run([1, 2, 3]), "{cfg:?}");
        assert_ne!(a, run([1, 2, 4]), "{cfg:?}");
    }
}

#[test]
fn batching_does_not_change_any_state_s_latents_beyond_float_rounding() {
    let (den, sched) = setup();
    for cfg in samplers() {
        let mut noise = [1u64, 2, 3].map(SeededNoise::new);
        let batched = sample_latents(&den, &sched, &cfg, &states(), 5, 0.0, &mut noise).unwrap();
        for i in 0..3 {
            let mut one = [SeededNoise::new(i as u64 + 1)];
            let single = sample_latents(&den, &sched, &cfg, &states().narrow(0, i, 1).unwrap(), 5, 0.0, &mut one).unwrap();
            // The noise streams are per state, so the draws are identical; what may differ is the
            // last bits of candle's GEMM, whose kernel choice for narrow layers depends on the
            // batch size (measured: ≤ 1e-6 relative).
            let (a, b) = (values(&batched.get(i).unwrap()), values(&single.get(0).unwrap()));
            let scale = b.iter().fold(1f32, |m, v| m.max(v.abs()));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-4 * scale, "{cfg:?} state {i}: {x} vs {y}");
            }
        }
    }
}

#[test]
fn guidance_weight_changes_samples_and_matches_its_formula() {
    let (den, sched) = setup();
    let cfg = SamplerConfig::Ddim { steps: 1, eta: 0.0, extra_steps: 0 };
    let s = states();
    let run = |w: f64| values(&sample_latents(&den, &sched, &cfg, &s, 4, w, &mut [7u64, 8, 9].map(SeededNoise::new)).unwrap());
    let (g0, g2) = (run(0.0), run(2.0));
    assert_ne!(g0, g2, "guidance must change the samples");
    // One DDIM step from T to 0 returns ẑ_0 = (1 + w)·cond − w·uncond exactly.
    let mut z = vec![0f32; 3 * 4 * 16];
    for (i, seed) in [7u64, 8, 9].into_iter().enumerate() {
        diar::diffusion::NoiseSource::fill_standard_normal(&mut SeededNoise::new(seed), &mut z[i * 64..(i + 1) * 64]);
    }
    let z = Tensor::from_vec(z, (12, 16), &Device::Cpu).unwrap();
    let rep = s.unsqueeze(1).unwrap().broadcast_as((3, 4, 4)).unwrap().contiguous().unwrap().reshape((12, 4)).unwrap();
    let t = Tensor::full(sched.steps() as f32, 12, &Device::Cpu).unwrap();
    let cond = values(&den.forward(&z, &t, &rep, None).unwrap());
    let unc = values(&den.forward(&z, &t, &rep, Some(&Tensor::zeros((12, 1), DType::F32, &Device::Cpu).unwrap())).unwrap());
    for i in 0..cond.len() {
        let want = 3.0 * cond[i] - 2.0 * unc[i];
        assert!((g2[i] - want).abs() < 1e-4, "[{i}] {} vs {want}", g2[i]);
        assert!((g0[i] - cond[i]).abs() < 1e-5);
    }
}

#[test]
fn invalid_sampler_settings_are_rejected() {
    let (den, sched) = setup();
    let bad = SamplerConfig::Ddim { steps: 0, eta: 0.0, extra_steps: 0 };
    let mut noise = [1u64, 2, 3].map(SeededNoise::new);
    assert!(matches!(
        sample_latents(&den, &sched, &bad, &states(), 4, 0.0, &mut noise),
        Err(diar::Error::InvalidInput { .. })
    ));
    let too_many = SamplerConfig::Ddim { steps: sched.steps() + 1, eta: 0.0, extra_steps: 0 };
    assert!(sample_latents(&den, &sched, &too_many, &states(), 4, 0.0, &mut noise).is_err());
    let mut two = [1u64, 2].map(SeededNoise::new);
    assert!(sample_latents(&den, &sched, &SamplerConfig::default(), &states(), 4, 0.0, &mut two).is_err());
}
