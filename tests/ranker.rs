//! The ranker option: how a plan picks z* among its candidates. `q` (the paper's argmax of
//! min(Q1, Q2), the default) and `future_value` (argmax of V(f(s, z)), the value of each
//! candidate's predicted end state); refused where V is never evaluated.

use std::sync::Arc;

use candle_core::{Device, Tensor};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::bundle::{Manifest, Normalization};
use diar::diffusion::{SamplerConfig, Schedule, ScheduleConfig, SeededNoise};
use diar::planner::{EpisodeOptions, Mode, Normalizer, Planner, Policy, PolicyNetworks, Ranker, RevaluationOptions};

/// 2-d states and latents where Q and V of the predicted end state disagree: Q(s, z) = z₀,
/// f(s, z) = s − (z₀, 0), V(s) = s₀; so `q` picks the largest z₀, `future_value` the smallest.
struct Disagree;

impl PolicyNetworks for Disagree {
    fn obs_dim(&self) -> usize {
        2
    }
    fn act_dim(&self) -> usize {
        2
    }
    fn latent_dim(&self) -> usize {
        2
    }
    fn horizon(&self) -> usize {
        4
    }
    fn sample_latents(&self, _states: &Tensor, n: usize, _s: &SamplerConfig, _g: f64, noise: &mut [SeededNoise]) -> diar::Result<Tensor> {
        crate::common::normal_latents(n, 2, noise)
    }
    fn min_q(&self, _states: &Tensor, latents: &Tensor) -> diar::Result<Tensor> {
        Ok(latents.narrow(2, 0, 1)?.squeeze(2)?)
    }
    fn value(&self, states: &Tensor) -> diar::Result<Tensor> {
        Ok(states.narrow(1, 0, 1)?.squeeze(1)?)
    }
    fn predict_future(&self, states: &Tensor, z: &Tensor) -> diar::Result<Tensor> {
        let z0 = Tensor::cat(&[z.narrow(1, 0, 1)?, z.narrow(1, 0, 1)?.zeros_like()?], 1)?;
        Ok((states - z0)?)
    }
    fn policy_mean(&self, _states: &Tensor, z: &Tensor) -> diar::Result<Tensor> {
        Ok(z.clone())
    }
}

fn disagree_planner() -> Planner<Disagree> {
    let m = Manifest { obs_dim: 2, act_dim: 2, normalization: Normalization::identity(2, 2), ..RandomBundleSpec::tiny("toy").manifest() };
    let schedule = Schedule::new(&ScheduleConfig { steps: 10, ..Default::default() }).unwrap();
    let opts = EpisodeOptions {
        num_samples: 16,
        sampler: SamplerConfig::Ddim { steps: 2, eta: 0.0, extra_steps: 0 },
        guidance_weight: 0.0,
        mode: Mode::NoRevaluation,
        revaluation: RevaluationOptions::default(),
        q_ascent: Default::default(),
        ranker: Default::default(),
    };
    Planner::new(Disagree, Normalizer::from_manifest(&m), opts, schedule, Device::Cpu).unwrap()
}

/// Index of the largest `sign · z₀` among (n, 2) latents.
fn argmax_z0(latents: &[f32], sign: f32) -> usize {
    let col: Vec<f32> = latents.chunks(2).map(|z| sign * z[0]).collect();
    (0..col.len()).max_by(|&a, &b| col[a].total_cmp(&col[b])).unwrap()
}

#[test]
fn each_ranker_picks_the_argmax_of_its_own_score() {
    let p = disagree_planner();
    assert_eq!(p.defaults().ranker, Ranker::Q, "the paper's ranker unless the manifest says otherwise");
    let obs = [[0.3f32, -0.2], [1.0, 0.5]];
    let rows: Vec<&[f32]> = obs.iter().map(|o| o.as_slice()).collect();
    let by_q = p.plan(&rows, p.defaults(), &[3, 4]).unwrap();
    let fv = EpisodeOptions { ranker: Ranker::FutureValue, ..p.defaults().clone() };
    let by_v = p.plan(&rows, &fv, &[3, 4]).unwrap();
    for (i, (a, b)) in by_q.iter().zip(&by_v).enumerate() {
        assert_eq!(a.latents, b.latents, "state {i}: the same seeded draw");
        assert_eq!(a.best, argmax_z0(&a.latents, 1.0), "state {i}: q takes the largest Q = z₀");
        assert_eq!(b.best, argmax_z0(&b.latents, -1.0), "state {i}: future_value takes the largest V(f) = s₀ − z₀");
        assert_ne!(a.best, b.best);
        // Whatever picked it, the plan reports the chosen latent's Q, end state and V.
        let z = &b.latents[b.best * 2..b.best * 2 + 2];
        assert_eq!(b.z, z);
        assert_eq!(b.q_best, b.q[b.best]);
        assert_eq!(b.predicted_future, vec![obs[i][0] - z[0], obs[i][1]]);
        assert_eq!(b.v_future, Some(obs[i][0] - z[0]));
    }
}

#[test]
fn future_value_on_a_real_bundle_takes_the_best_predicted_end_state() {
    let tmp = tempfile::tempdir().unwrap();
    write_random_bundle(tmp.path(), &RandomBundleSpec::tiny("tiny"), 7).unwrap();
    let p = Arc::new(Planner::from_policy(Policy::load(tmp.path(), &Device::Cpu).unwrap()).unwrap());
    let opts = EpisodeOptions { ranker: Ranker::FutureValue, mode: Mode::NoRevaluation, ..p.defaults().clone() };
    let obs = [0.2f32, -0.1, 0.3, 0.0];
    let plan = p.plan(&[&obs], &opts, &[9]).unwrap().pop().unwrap();
    // Score every candidate one at a time, through the networks directly.
    let nets = p.networks();
    let (l, o) = (nets.latent_dim(), nets.obs_dim());
    let norm = p.normalizer().observation(&obs).unwrap();
    let s = Tensor::from_vec(norm, (1, o), &Device::Cpu).unwrap();
    let v: Vec<f32> = plan
        .latents
        .chunks(l)
        .map(|z| {
            let zt = Tensor::from_vec(z.to_vec(), (1, l), &Device::Cpu).unwrap();
            let f = nets.predict_future(&s, &zt).unwrap();
            nets.value(&f).unwrap().to_vec1::<f32>().unwrap()[0]
        })
        .collect();
    let best = (0..v.len()).max_by(|&a, &b| v[a].total_cmp(&v[b])).unwrap();
    assert_eq!(plan.best, best, "V(f(s, z)) per candidate: {v:?}");
    assert!((plan.v_future.unwrap() - v[best]).abs() < 1e-5);
    let again = p.plan(&[&obs], &opts, &[9]).unwrap().pop().unwrap();
    assert_eq!((again.best, again.latents), (plan.best, plan.latents), "seeded");
}

#[test]
fn future_value_is_refused_where_v_is_never_evaluated() {
    let p = disagree_planner();
    let o = EpisodeOptions { ranker: Ranker::FutureValue, mode: Mode::Ldcq, ..p.defaults().clone() };
    let e = o.validate(p.schedule()).unwrap_err().to_string();
    assert!(e.contains("ranker"), "{e}");
    assert!(Ranker::parse("future-value").is_ok() && Ranker::parse("Q").is_ok());
    let e = Ranker::parse("vee").unwrap_err().to_string();
    assert!(e.contains("ranker") && e.contains("future_value"), "{e}");
}
