//! Parity with the independent float64 numpy reference.

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::VarBuilder;
use diar::diffusion::noise::ReplayNoise;
use diar::diffusion::{Denoise, SamplerConfig, Schedule, ScheduleConfig, Variance, sample_latents};
use diar::models::DiagGaussian;
use diar::nn::{BiGru, BiGruConfig, LayerNorm, sinusoidal_embedding};

use crate::common::{arr, assert_close, reference, tensor, values};

#[test]
fn bigru_matches_numpy_reference() {
    let g = &reference()["gru"];
    let mut weights = HashMap::new();
    for (name, v) in g["weights"].as_object().unwrap() {
        weights.insert(name.clone(), tensor(v));
    }
    let vb = VarBuilder::from_tensors(weights, DType::F32, &Device::Cpu);
    let cfg = BiGruConfig {
        input_size: g["input_size"].as_u64().unwrap() as usize,
        hidden_size: g["hidden"].as_u64().unwrap() as usize,
        layers: g["layers"].as_u64().unwrap() as usize,
    };
    let gru = BiGru::new(&cfg, vb).unwrap();
    let out = gru.forward(&tensor(&g["x"])).unwrap();
    let (shape, want) = arr(&g["output"]);
    assert_eq!(out.output.dims(), shape.as_slice());
    assert_close("output", &values(&out.output), &want, 1e-5, 1e-5);
    let (shape, want) = arr(&g["h_n"]);
    assert_eq!(out.h_n.dims(), shape.as_slice());
    assert_close("h_n", &values(&out.h_n), &want, 1e-5, 1e-5);
    // The summary is [last-layer forward final | last-layer backward final].
    let s = values(&out.summary().unwrap());
    let h = &want;
    let (b, hid) = (2, cfg.hidden_size);
    for bi in 0..b {
        for k in 0..hid {
            assert!((s[bi * 2 * hid + k] as f64 - h[(2 * b + bi) * hid + k]).abs() < 1e-5);
            assert!((s[bi * 2 * hid + hid + k] as f64 - h[(3 * b + bi) * hid + k]).abs() < 1e-5);
        }
    }
}

#[test]
fn linear_schedule_matches_numpy_reference() {
    for t in [100usize, 500] {
        let r = &reference()["schedule"][format!("T{t}")];
        let s = Schedule::new(&ScheduleConfig { steps: t, ..Default::default() }).unwrap();
        let (_, betas) = arr(&r["betas"]);
        let (_, abar) = arr(&r["alpha_bars"]);
        let (_, snr) = arr(&r["snr"]);
        let (_, w) = arr(&r["min_snr_5"]);
        for j in 1..=t {
            assert!((s.beta(j) - betas[j - 1]).abs() < 1e-15, "beta_{j}");
            assert!((s.alpha_bar(j) - abar[j - 1]).abs() < 1e-13 * abar[j - 1].max(1e-3), "alpha_bar_{j}");
            assert!((s.snr(j) - snr[j - 1]).abs() <= 1e-9 * snr[j - 1].abs().max(1.0), "snr_{j}");
            assert!((s.min_snr_weight(j, 5.0) - w[j - 1]).abs() <= 1e-9 * w[j - 1].max(1.0), "min_snr_{j}");
        }
        assert_eq!(s.alpha_bar(0), 1.0);
    }
}

#[test]
fn ddpm_step_matches_numpy_reference() {
    let r = &reference()["ddpm_step"];
    let s = Schedule::new(&ScheduleConfig { steps: 500, ..Default::default() }).unwrap();
    let (_, z) = arr(&r["z"]);
    let (_, x0) = arr(&r["x0_hat"]);
    let (_, eps) = arr(&r["noise"]);
    for step in r["steps"].as_array().unwrap() {
        let j = step["j"].as_u64().unwrap() as usize;
        let c = s.ddpm_coefficients(j);
        for (key, var) in [("out_beta", c.var_beta), ("out_beta_tilde", c.var_beta_tilde)] {
            let (_, want) = arr(&step[key]);
            for i in 0..z.len() {
                let mut got = c.c0 * x0[i] + c.ct * z[i];
                if j > 1 {
                    got += var.sqrt() * eps[i];
                }
                assert!((got - want[i]).abs() < 1e-12, "j={j} {key}[{i}]: {got} vs {}", want[i]);
            }
        }
    }
}

#[test]
fn ddim_step_matches_numpy_reference() {
    let r = &reference()["ddim_step"];
    let d = &reference()["ddpm_step"];
    let s = Schedule::new(&ScheduleConfig { steps: 500, ..Default::default() }).unwrap();
    let (_, z) = arr(&d["z"]);
    let (_, x0) = arr(&d["x0_hat"]);
    let (_, eps) = arr(&d["noise"]);
    for step in r["steps"].as_array().unwrap() {
        let t = step["t"].as_u64().unwrap() as usize;
        let tp = step["t_prev"].as_u64().unwrap() as usize;
        let eta = step["eta"].as_f64().unwrap();
        let c = s.ddim_coefficients(t, tp, eta);
        assert!((c.sigma - step["sigma"].as_f64().unwrap()).abs() < 1e-12, "sigma {t}->{tp} eta {eta}");
        let (_, want) = arr(&step["out"]);
        for i in 0..z.len() {
            let got = c.a * x0[i] + c.b * z[i] + c.sigma * eps[i];
            assert!((got - want[i]).abs() < 1e-11, "{t}->{tp} eta {eta} [{i}]: {got} vs {}", want[i]);
        }
    }
}

/// The reference's analytic denoiser: ẑ_0(z, j) = 0.6·z + 0.001·j.
struct Toy;

impl Denoise for Toy {
    fn latent_dim(&self) -> usize {
        4
    }
    fn predict_z0_grouped(&self, z: &Tensor, step: usize, _s: &Tensor, _k: Option<&Tensor>) -> candle_core::Result<Tensor> {
        (z * 0.6)? + 0.001 * step as f64
    }
}

#[test]
fn ddim_chain_matches_numpy_reference() {
    let r = &reference()["ddim_chain"];
    let s = Schedule::new(&ScheduleConfig { steps: 500, ..Default::default() }).unwrap();
    let ts: Vec<usize> = r["timesteps"].as_array().unwrap().iter().map(|v| v.as_u64().unwrap() as usize).collect();
    assert_eq!(s.ddim_timesteps(10), ts);
    let (_, z_t) = arr(&r["z_T"]);
    let mut noise = [ReplayNoise::new(z_t.iter().map(|&v| v as f32).collect())];
    let states = Tensor::zeros((1, 3), DType::F32, &Device::Cpu).unwrap();
    let cfg = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
    let out = sample_latents(&Toy, &s, &cfg, &states, 2, 0.0, &mut noise).unwrap();
    assert_eq!(out.dims(), &[1, 2, 4]);
    let (_, want) = arr(&r["z_0"]);
    assert_close("ddim z_0", &values(&out), &want, 1e-5, 1e-5);
}

#[test]
fn ddpm_chain_with_extra_steps_matches_numpy_reference() {
    let r = &reference()["ddpm_chain"];
    let t = r["T"].as_u64().unwrap() as usize;
    let extra = r["extra_steps"].as_u64().unwrap() as usize;
    let s = Schedule::new(&ScheduleConfig { steps: t, ..Default::default() }).unwrap();
    let mut seq: Vec<f32> = arr(&r["z_T"]).1.iter().map(|&v| v as f32).collect();
    for n in r["noises"].as_array().unwrap() {
        seq.extend(arr(n).1.iter().map(|&v| v as f32));
    }
    let mut noise = [ReplayNoise::new(seq)];
    let states = Tensor::zeros((1, 3), DType::F32, &Device::Cpu).unwrap();
    let cfg = SamplerConfig::Ddpm { extra_steps: extra, variance: Variance::Beta };
    assert_eq!(cfg.network_evaluations(&s), t + extra);
    let out = sample_latents(&Toy, &s, &cfg, &states, 2, 0.0, &mut noise).unwrap();
    let (_, want) = arr(&r["z_0"]);
    assert_close("ddpm z_0", &values(&out), &want, 1e-5, 1e-5);
}

#[test]
fn time_embedding_matches_numpy_reference() {
    let r = &reference()["time_embedding"];
    let js: Vec<f32> = r["js"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32).collect();
    let steps = Tensor::from_vec(js.clone(), js.len(), &Device::Cpu).unwrap();
    let emb = sinusoidal_embedding(&steps, r["dim"].as_u64().unwrap() as usize).unwrap();
    let (shape, want) = arr(&r["emb"]);
    assert_eq!(emb.dims(), shape.as_slice());
    // sin/cos of arguments up to 500 in f32: absolute error ~ 500·ε_f32.
    assert_close("time embedding", &values(&emb), &want, 1e-4, 0.0);
}

#[test]
fn gaussian_kl_and_log_prob_match_numpy_reference() {
    let r = &reference()["losses"];
    let k = &r["kl_diag"];
    let p = DiagGaussian { mean: tensor(&k["mu1"]), std: tensor(&k["sigma1"]) };
    let q = DiagGaussian { mean: tensor(&k["mu2"]), std: tensor(&k["sigma2"]) };
    assert_close("kl", &values(&p.kl(&q).unwrap()), &arr(&k["value"]).1, 1e-5, 1e-5);
    let l = &r["gauss_logprob"];
    let g = DiagGaussian { mean: tensor(&l["mu"]), std: tensor(&l["sigma"]) };
    assert_close("log_prob", &values(&g.log_prob(&tensor(&l["x"])).unwrap()), &arr(&l["value"]).1, 1e-5, 1e-5);
}

#[test]
fn softplus_gelu_and_layer_norm_match_numpy_reference() {
    let r = &reference()["losses"];
    let sp = &r["softplus"];
    let y = diar::nn::activation::softplus(&tensor(&sp["x"])).unwrap();
    assert_close("softplus", &values(&y), &arr(&sp["y"]).1, 1e-6, 1e-6);
    let ge = &r["gelu_erf"];
    let y = diar::nn::Activation::GeluErf.apply(&tensor(&ge["x"])).unwrap();
    assert_close("gelu_erf", &values(&y), &arr(&ge["y"]).1, 1e-5, 1e-5);
    let ln = &r["layer_norm"];
    let mut w = HashMap::new();
    w.insert("weight".to_string(), tensor(&ln["weight"]));
    w.insert("bias".to_string(), tensor(&ln["bias"]));
    let norm = LayerNorm::new(6, VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)).unwrap();
    let x = tensor(&ln["x"]);
    let want = arr(&ln["y"]).1;
    // Both code paths: fused (plain tensors) and differentiable.
    assert_close("layer_norm fused", &values(&norm.forward(&x).unwrap()), &want, 1e-5, 1e-5);
    assert_close("layer_norm diff", &values(&norm.forward_differentiable(&x).unwrap()), &want, 1e-5, 1e-5);
}

#[test]
fn fast_gelu_matches_candle_gelu_erf_and_its_gradient() {
    use candle_core::Var;
    let xs: Vec<f32> = (0..4001).map(|i| -10.0 + i as f32 * 0.005).collect();
    let x = Var::from_vec(xs.clone(), xs.len(), &Device::Cpu).unwrap();
    let fast = diar::nn::gelu::gelu_erf(x.as_tensor()).unwrap();
    let exact = x.as_tensor().gelu_erf().unwrap();
    let want: Vec<f64> = values(&exact).iter().map(|&v| v as f64).collect();
    assert_close("gelu", &values(&fast), &want, 2e-6, 1e-6);
    let g_fast = fast.sum_all().unwrap().backward().unwrap();
    let g_exact = exact.sum_all().unwrap().backward().unwrap();
    let gf = values(g_fast.get(&x).unwrap());
    let ge: Vec<f64> = values(g_exact.get(&x).unwrap()).iter().map(|&v| v as f64).collect();
    assert_close("gelu'", &gf, &ge, 2e-6, 1e-5);
}
