//! Network shapes, seeded initialisation, trainability of every parameter, and guidance.

use std::collections::HashMap;

use candle_core::{DType, Device, Module, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarBuilder, VarMap};
use diar::bundle::random::{RandomBundleSpec, random_weights};
use diar::models::{Denoiser, AuxDenoiser, SkillModel, TwinQ, ValueNet};
use diar::nn::init::{reseed_varmap, seeded_parameters, varmap_tensors};

use crate::common::values;

fn randn(shape: &[usize], seed: u64) -> Tensor {
    let mut noise = diar::diffusion::SeededNoise::new(seed);
    let mut v = vec![0f32; shape.iter().product()];
    diar::diffusion::NoiseSource::fill_standard_normal(&mut noise, &mut v);
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

fn tiny() -> diar::Manifest {
    RandomBundleSpec { with_aux_denoiser: true, ..RandomBundleSpec::tiny("t") }.manifest()
}

#[test]
fn every_network_has_the_documented_shapes() {
    let m = RandomBundleSpec::paper_sized("p").manifest();
    let w = random_weights(&m, 7).unwrap();
    let dev = Device::Cpu;
    let n = &m.networks;
    let (b, h) = (5, m.horizon);
    let skill = SkillModel::new(&n.skill.config, VarBuilder::from_tensors(w.skill, DType::F32, &dev)).unwrap();
    let post = skill.encode(&randn(&[b, h, 4], 1), &randn(&[b, h, 2], 2)).unwrap();
    assert_eq!(post.mean.dims(), &[b, 16]);
    assert_eq!(post.std.dims(), &[b, 16]);
    assert!(values(&post.std).iter().all(|&s| s > 0.0));
    let z = post.mean.clone();
    assert_eq!(skill.policy(&randn(&[b, 4], 3), &z).unwrap().mean.dims(), &[b, 2]);
    let zz = z.unsqueeze(1).unwrap().broadcast_as((b, h, 16)).unwrap().contiguous().unwrap();
    assert_eq!(skill.policy(&randn(&[b, h, 4], 3), &zz).unwrap().mean.dims(), &[b, h, 2]);
    assert_eq!(skill.predict_future(&randn(&[b, 4], 4), &z).unwrap().mean.dims(), &[b, 4]);
    assert_eq!(skill.state_prior(&randn(&[b, 4], 5)).unwrap().std.dims(), &[b, 16]);

    let den = Denoiser::new(&n.denoiser.config, VarBuilder::from_tensors(w.denoiser, DType::F32, &dev)).unwrap();
    let steps = Tensor::from_vec(vec![1f32, 10., 100., 250., 500.], b, &dev).unwrap();
    assert_eq!(den.forward(&randn(&[b, 16], 6), &steps, &randn(&[b, 4], 7), None).unwrap().dims(), &[b, 16]);

    let q = TwinQ::new(&n.q.config, VarBuilder::from_tensors(w.q, DType::F32, &dev)).unwrap();
    let (q1, q2) = q.forward(&randn(&[b, 4], 8), &randn(&[b, 16], 9)).unwrap();
    assert_eq!((q1.dims(), q2.dims()), (&[b][..], &[b][..]));
    assert_ne!(values(&q1), values(&q2), "the twins must be independent networks");
    // Grouped scoring equals row-wise scoring.
    let states = randn(&[2, 4], 10);
    let lat = randn(&[2, 3, 16], 11);
    let grouped = values(&q.min_q_grouped(&states, &lat).unwrap());
    let rep = states.unsqueeze(1).unwrap().broadcast_as((2, 3, 4)).unwrap().contiguous().unwrap().reshape((6, 4)).unwrap();
    let flat = values(&q.min_q(&rep, &lat.reshape((6, 16)).unwrap()).unwrap());
    for (a, b) in grouped.iter().zip(&flat) {
        assert!((a - b).abs() < 1e-5, "{a} vs {b}");
    }

    let v = ValueNet::new(&n.value.config, VarBuilder::from_tensors(w.value, DType::F32, &dev)).unwrap();
    assert_eq!(v.forward(&randn(&[b, 4], 12)).unwrap().dims(), &[b]);

    let p = n.aux_denoiser.as_ref().unwrap();
    let aux = AuxDenoiser::new(&p.config, VarBuilder::from_tensors(w.aux_denoiser.unwrap(), DType::F32, &dev)).unwrap();
    assert_eq!(aux.forward(&randn(&[b, 16], 13), &steps, &randn(&[b, 4], 14)).unwrap().dims(), &[b, 16]);
}

#[test]
fn seeded_initialisation_is_deterministic_and_seed_dependent() {
    let m = tiny();
    let a = random_weights(&m, 3).unwrap();
    let b = random_weights(&m, 3).unwrap();
    let c = random_weights(&m, 4).unwrap();
    for (name, t) in &a.denoiser {
        assert_eq!(values(t), values(&b.denoiser[name]), "{name}");
    }
    let differs = a.denoiser.iter().any(|(name, t)| values(t) != values(&c.denoiser[name]));
    assert!(differs, "a different seed must give different weights");
    // reseed_varmap gives a VarMap the same values.
    let vm = VarMap::new();
    let cfg = &m.networks.denoiser.config;
    Denoiser::new(cfg, VarBuilder::from_varmap(&vm, DType::F32, &Device::Cpu)).unwrap();
    reseed_varmap(&vm, |vb| Denoiser::new(cfg, vb), 3 ^ 1).unwrap();
    for (name, t) in varmap_tensors(&vm) {
        assert_eq!(values(&t), values(&a.denoiser[&name]), "{name}");
    }
}

/// Trains `loss` for a few AdamW steps and asserts that every variable of `vm` moved.
fn assert_all_parameters_train(what: &str, vm: &VarMap, loss: impl Fn() -> Tensor) {
    let before: HashMap<String, Vec<f32>> = varmap_tensors(vm).iter().map(|(k, t)| (k.clone(), values(t))).collect();
    assert!(!before.is_empty());
    let mut opt = AdamW::new(vm.all_vars(), ParamsAdamW { lr: 1e-2, weight_decay: 0.0, ..Default::default() }).unwrap();
    let first = loss().to_scalar::<f32>().unwrap();
    for _ in 0..3 {
        opt.backward_step(&loss()).unwrap();
    }
    let last = loss().to_scalar::<f32>().unwrap();
    let mut frozen = Vec::new();
    for (name, t) in varmap_tensors(vm) {
        if values(&t) == before[&name] {
            frozen.push(name);
        }
    }
    assert!(frozen.is_empty(), "{what}: parameters did not change after training: {frozen:?}");
    assert!(last < first, "{what}: loss did not decrease ({first} -> {last})");
}

#[test]
fn every_parameter_of_every_network_trains() {
    let m = tiny();
    let n = &m.networks;
    let dev = Device::Cpu;
    let (b, h) = (8, m.horizon);
    let (s_seq, a_seq) = (randn(&[b, h, 4], 20), randn(&[b, h, 2], 21));
    let (s0, target) = (randn(&[b, 4], 22), randn(&[b, 4], 23));
    let eps = randn(&[b, 16], 24);

    let vm = VarMap::new();
    let skill = SkillModel::new(&n.skill.config, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    assert_all_parameters_train("skill", &vm, || {
        let post = skill.encode(&s_seq, &a_seq).unwrap();
        let z = post.sample_with(&eps).unwrap();
        let zz = z.unsqueeze(1).unwrap().broadcast_as((b, h, 16)).unwrap().contiguous().unwrap();
        let a = skill.policy(&s_seq, &zz).unwrap().log_prob(&a_seq).unwrap().mean_all().unwrap();
        let s = skill.predict_future(&s0, &z).unwrap().log_prob(&target).unwrap().mean_all().unwrap();
        let kl = post.kl(&skill.state_prior(&s0).unwrap()).unwrap().mean_all().unwrap();
        ((kl * 0.1).unwrap() - a - s).unwrap()
    });

    let vm = VarMap::new();
    let den = Denoiser::new(&n.denoiser.config, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    let steps = Tensor::from_vec((1..=b).map(|j| j as f32 * 5.0).collect::<Vec<_>>(), b, &dev).unwrap();
    let keep = Tensor::from_vec((0..b).map(|i| (i % 2) as f32).collect::<Vec<_>>(), (b, 1), &dev).unwrap();
    let (z0, zt) = (randn(&[b, 16], 25), randn(&[b, 16], 26));
    assert_all_parameters_train("denoiser", &vm, || {
        (den.forward(&zt, &steps, &s0, Some(&keep)).unwrap() - &z0).unwrap().sqr().unwrap().mean_all().unwrap()
    });

    let vm = VarMap::new();
    let q = TwinQ::new(&n.q.config, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    let y = randn(&[b], 27);
    assert_all_parameters_train("twin q", &vm, || {
        let (a, c) = q.forward(&s0, &z0).unwrap();
        ((a - &y).unwrap().sqr().unwrap().mean_all().unwrap() + (c - &y).unwrap().sqr().unwrap().mean_all().unwrap())
            .unwrap()
    });

    let vm = VarMap::new();
    let v = ValueNet::new(&n.value.config, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    assert_all_parameters_train("value", &vm, || (v.forward(&s0).unwrap() - &y).unwrap().sqr().unwrap().mean_all().unwrap());

    let vm = VarMap::new();
    let p = &n.aux_denoiser.as_ref().unwrap().config;
    let aux = AuxDenoiser::new(p, VarBuilder::from_varmap(&vm, DType::F32, &dev)).unwrap();
    assert_all_parameters_train("auxiliary denoiser", &vm, || {
        (aux.forward(&zt, &steps, &s0).unwrap() - &z0).unwrap().sqr().unwrap().mean_all().unwrap()
    });
}

#[test]
fn classifier_free_guidance_uses_a_working_null_path() {
    let m = tiny();
    let w = seeded_parameters(|vb| Denoiser::new(&m.networks.denoiser.config, vb), 5, &Device::Cpu).unwrap();
    let den =
        Denoiser::new(&m.networks.denoiser.config, VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)).unwrap();
    let dev = Device::Cpu;
    let b = 4;
    let z = randn(&[b, 16], 30);
    let steps = Tensor::full(7f32, b, &dev).unwrap();
    let (s1, s2) = (randn(&[b, 4], 31), randn(&[b, 4], 32));
    let drop = Tensor::zeros((b, 1), DType::F32, &dev).unwrap();
    let keep = Tensor::ones((b, 1), DType::F32, &dev).unwrap();
    let cond1 = values(&den.forward(&z, &steps, &s1, Some(&keep)).unwrap());
    let cond2 = values(&den.forward(&z, &steps, &s2, Some(&keep)).unwrap());
    let unc1 = values(&den.forward(&z, &steps, &s1, Some(&drop)).unwrap());
    let unc2 = values(&den.forward(&z, &steps, &s2, Some(&drop)).unwrap());
    assert_eq!(cond1, values(&den.forward(&z, &steps, &s1, None).unwrap()), "keep=1 equals no mask");
    assert_ne!(cond1, cond2, "the conditioned path depends on the state");
    assert_eq!(unc1, unc2, "the dropped path ignores the state");
    assert_ne!(cond1, unc1, "dropping the condition changes the prediction");
}

#[test]
fn grouped_denoiser_path_equals_the_row_wise_forward() {
    let m = RandomBundleSpec::paper_sized("g").manifest();
    let cfg = &m.networks.denoiser.config;
    let w = seeded_parameters(|vb| Denoiser::new(cfg, vb), 5, &Device::Cpu).unwrap();
    let den = Denoiser::new(cfg, VarBuilder::from_tensors(w, DType::F32, &Device::Cpu)).unwrap();
    let (k, n) = (3, 5);
    let states = randn(&[k, 4], 40);
    let z = randn(&[k * n, 16], 41);
    let rep = states.unsqueeze(1).unwrap().broadcast_as((k, n, 4)).unwrap().contiguous().unwrap().reshape((k * n, 4)).unwrap();
    let keep_g = Tensor::from_vec(vec![1f32, 0., 1.], (k, 1), &Device::Cpu).unwrap();
    let keep_r = keep_g.unsqueeze(1).unwrap().broadcast_as((k, n, 1)).unwrap().contiguous().unwrap().reshape((k * n, 1)).unwrap();
    for step in [1usize, 37, 500] {
        let steps = Tensor::full(step as f32, k * n, &Device::Cpu).unwrap();
        for (kg, kr) in [(None, None), (Some(&keep_g), Some(&keep_r))] {
            let a = values(&den.forward_grouped(&z, step, &states, kg).unwrap());
            let b = values(&den.forward(&z, &steps, &rep, kr).unwrap());
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() < 1e-4 * (1.0 + y.abs()), "step {step}: {x} vs {y}");
            }
        }
    }
}
