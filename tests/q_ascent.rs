//! The Q-ascent planner option: each candidate climbs min(Q1, Q2) by normalised gradient steps
//! before ranking; off by default, seeded, bounded in how far it moves a latent, refused when
//! out of range.

use std::sync::Arc;

use candle_core::{Device, Tensor};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::planner::{EpisodeOptions, Mode, Planner, Policy, PolicyNetworks, QAscent};

fn tiny() -> (tempfile::TempDir, Arc<Planner>) {
    let tmp = tempfile::tempdir().unwrap();
    write_random_bundle(tmp.path(), &RandomBundleSpec::tiny("tiny"), 11).unwrap();
    let p = Planner::from_policy(Policy::load(tmp.path(), &Device::Cpu).unwrap()).unwrap();
    (tmp, Arc::new(p))
}

fn opts(p: &Planner, steps: u32, step_size: f64) -> EpisodeOptions {
    EpisodeOptions { mode: Mode::NoRevaluation, q_ascent: QAscent { steps, step_size }, ..p.defaults().clone() }
}

#[test]
fn q_ascent_raises_every_candidates_q_within_its_radius() {
    let (_tmp, p) = tiny();
    assert!(p.defaults().q_ascent.is_off(), "off unless the manifest sets it");
    let obs = [0.2f32, -0.1, 0.3, 0.0];
    let plain = p.plan(&[&obs], &opts(&p, 0, 0.0), &[5]).unwrap().pop().unwrap();
    let climbed = p.plan(&[&obs], &opts(&p, 4, 0.05), &[5]).unwrap().pop().unwrap();
    let latent = p.networks().latent_dim();
    assert_eq!(plain.q.len(), climbed.q.len());
    for (i, (q0, q1)) in plain.q.iter().zip(&climbed.q).enumerate() {
        assert!(q1 > q0, "candidate {i}: Q {q0} -> {q1} should rise");
        let z0 = &plain.latents[i * latent..(i + 1) * latent];
        let z1 = &climbed.latents[i * latent..(i + 1) * latent];
        let d = z0.iter().zip(z1).map(|(a, b)| (a - b).powi(2)).sum::<f32>().sqrt();
        assert!(d <= 4.0 * 0.05 + 1e-4, "candidate {i} moved {d}, beyond steps × step_size");
    }
    assert!(climbed.q_best > plain.q_best);
    let again = p.plan(&[&obs], &opts(&p, 4, 0.05), &[5]).unwrap().pop().unwrap();
    assert_eq!(again.latents, climbed.latents, "seeded: the same climb");
}

#[test]
fn the_gradient_is_each_latents_own() {
    // Batched gradients equal one-latent-at-a-time finite differences of min(Q1, Q2).
    let (_tmp, p) = tiny();
    let nets = p.networks();
    let (k, n, l) = (2, 3, nets.latent_dim());
    let states = Tensor::from_vec(vec![0.1f32, 0.2, -0.3, 0.0, -0.2, 0.4, 0.1, 0.05], (k, 4), &Device::Cpu).unwrap();
    let z: Vec<f32> = (0..k * n * l).map(|i| ((i as f32) * 0.37).sin()).collect();
    let zt = Tensor::from_vec(z.clone(), (k, n, l), &Device::Cpu).unwrap();
    let g = nets.min_q_grad(&states, &zt).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let q_of = |z: &[f32]| nets.min_q(&states, &Tensor::from_vec(z.to_vec(), (k, n, l), &Device::Cpu).unwrap()).unwrap().flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let h = 1e-2f32;
    for idx in [0, l + 3, 2 * l * n - 1] {
        let (mut up, mut down) = (z.clone(), z.clone());
        up[idx] += h;
        down[idx] -= h;
        let row = idx / l;
        let fd = (q_of(&up)[row] - q_of(&down)[row]) / (2.0 * h);
        assert!((fd - g[idx]).abs() < 2e-2 * (1.0 + fd.abs()), "d/dz[{idx}]: finite difference {fd}, gradient {}", g[idx]);
        // Other latents' Q do not move when this one does.
        let other = (row + 1) % (k * n);
        assert!((q_of(&up)[other] - q_of(&z)[other]).abs() < 1e-6);
    }
}

#[test]
fn out_of_range_q_ascent_is_refused_by_name() {
    let (_tmp, p) = tiny();
    let schedule = p.schedule();
    for (o, field) in [(opts(&p, 65, 0.1), "q_ascent_steps"), (opts(&p, 2, -1.0), "q_ascent_step"), (opts(&p, 2, f64::NAN), "q_ascent_step")] {
        let e = o.validate(schedule).unwrap_err().to_string();
        assert!(e.contains(field), "{e}");
    }
}
