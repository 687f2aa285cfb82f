//! The Q-ascent planner option: each candidate climbs min(Q1, Q2) by normalised gradient steps
//! before ranking; off by default, seeded, bounded in how far it moves a latent, refused when
//! out of range; with `when = stuck`, only for plans that still lead below the present state.
//! And episodes with different planning options, stepped in one batch, decide as they do alone.

use std::sync::Arc;

use candle_core::{Device, Tensor};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::planner::{AscentWhen, Decision, EpisodeOptions, Mode, Planner, Policy, PolicyNetworks, QAscent, Ranker};

fn tiny() -> (tempfile::TempDir, Arc<Planner>) {
    let tmp = tempfile::tempdir().unwrap();
    write_random_bundle(tmp.path(), &RandomBundleSpec::tiny("tiny"), 11).unwrap();
    let p = Planner::from_policy(Policy::load(tmp.path(), &Device::Cpu).unwrap()).unwrap();
    (tmp, Arc::new(p))
}

fn opts(p: &Planner, steps: u32, step_size: f64) -> EpisodeOptions {
    EpisodeOptions { mode: Mode::NoRevaluation, q_ascent: QAscent { steps, step_size, ..Default::default() }, ..p.defaults().clone() }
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

/// Q-ascent 4 × 0.05 only when stuck, in `mode`, with revaluation's `margin`.
fn stuck(p: &Planner, mode: Mode, margin: f64) -> EpisodeOptions {
    let mut o = opts(p, 4, 0.05);
    o.mode = mode;
    o.q_ascent.when = AscentWhen::Stuck;
    o.revaluation.margin = margin;
    o
}

/// A trajectory of observations, one step past the tiny bundle's horizon of 30 (so it has a
/// horizon re-plan).
fn observations() -> Vec<[f32; 4]> {
    (0..32).map(|t| [0.2 - 0.01 * t as f32, -0.1 + 0.01 * t as f32, 0.3, 0.005 * t as f32]).collect()
}

fn run(p: &Arc<Planner>, o: EpisodeOptions, seed: u64) -> Vec<Decision> {
    let mut ep = p.start_episode(o, seed).unwrap();
    observations().iter().map(|obs| ep.act(obs).unwrap()).collect()
}

#[test]
fn stuck_ascent_climbs_only_the_plans_that_lead_below_the_present_state() {
    let (_tmp, p) = tiny();
    for mode in [Mode::Diar, Mode::NoRevaluation] {
        // Never stuck (no V difference reaches the margin): the episode of Q-ascent off, exactly.
        let off = EpisodeOptions { mode, revaluation: stuck(&p, mode, 1e9).revaluation, ..p.defaults().clone() };
        assert_eq!(run(&p, stuck(&p, mode, 1e9), 3), run(&p, off, 3), "{mode:?}: never stuck, never climbed");
    }
    // Always stuck, without revaluation: every plan's own candidates climb, so the episode is the
    // one of Q-ascent on every plan, with one re-sample more at each plan.
    let climbed = run(&p, stuck(&p, Mode::NoRevaluation, -1e9), 3);
    let always = EpisodeOptions { q_ascent: QAscent { when: AscentWhen::Always, ..stuck(&p, Mode::NoRevaluation, -1e9).q_ascent }, ..stuck(&p, Mode::NoRevaluation, -1e9) };
    let every = run(&p, always.clone(), 3);
    assert!(climbed.iter().filter(|d| d.replanned.is_some()).count() >= 2, "the trajectory spans a horizon re-plan");
    for (t, (c, e)) in climbed.iter().zip(&every).enumerate() {
        assert_eq!(c.action, e.action, "step {t}");
        assert_eq!(c.q_best, e.q_best, "step {t}");
        assert_eq!(c.resamples, e.resamples + u32::from(c.replanned.is_some()), "step {t}: the climbed plan counts as a re-sample");
    }
    // With revaluation, always stuck: every step re-plans, re-samples, then climbs.
    let diar = run(&p, stuck(&p, Mode::Diar, -1e9), 3);
    for (t, d) in diar.iter().enumerate() {
        assert!(d.replanned.is_some(), "step {t}: the test fails at every step");
        assert_eq!(d.resamples, p.defaults().revaluation.max_resamples + 1, "step {t}");
    }
    // The stateless Plan API gates the same way.
    let obs = [0.2f32, -0.1, 0.3, 0.0];
    let plan = |o: &EpisodeOptions| p.plan(&[&obs], o, &[5]).unwrap().pop().unwrap();
    assert_eq!(plan(&stuck(&p, Mode::NoRevaluation, 1e9)).latents, plan(&opts(&p, 0, 0.0)).latents);
    let (s, a) = (plan(&stuck(&p, Mode::NoRevaluation, -1e9)), plan(&always));
    assert_eq!((s.latents, s.best, s.first_action), (a.latents, a.best, a.first_action));
    assert_ne!(plan(&always).latents, plan(&opts(&p, 0, 0.0)).latents);
}

#[test]
fn stuck_ascent_never_climbs_where_v_is_never_evaluated() {
    // Mode ldcq never evaluates V, so the test never holds: its episodes are those of ascent off,
    // and a manifest that climbs when stuck leaves that mode usable as it was.
    let (_tmp, p) = tiny();
    let off = EpisodeOptions { mode: Mode::Ldcq, ..p.defaults().clone() };
    assert_eq!(run(&p, stuck(&p, Mode::Ldcq, -1e9), 3), run(&p, off, 3));
    assert!(AscentWhen::parse("sometimes").unwrap_err().to_string().contains("q_ascent_when"));
    assert_eq!(AscentWhen::parse("STUCK").unwrap(), AscentWhen::Stuck);
}

#[test]
fn episodes_with_other_ascent_or_ranker_options_stepped_in_one_batch_decide_as_alone() {
    let (_tmp, p) = tiny();
    let variants = [
        opts(&p, 0, 0.0),
        opts(&p, 4, 0.05),
        EpisodeOptions { ranker: Ranker::FutureValue, ..opts(&p, 0, 0.0) },
        stuck(&p, Mode::NoRevaluation, -1e9),
    ];
    let alone: Vec<Vec<Decision>> = variants.iter().map(|o| run(&p, o.clone(), 9)).collect();
    let mut eps: Vec<_> = variants.iter().map(|o| p.start_episode(o.clone(), 9).unwrap()).collect();
    for (t, obs) in observations().iter().enumerate() {
        let mut refs: Vec<&mut _> = eps.iter_mut().collect();
        let obs_rows: Vec<&[f32]> = vec![obs.as_slice(); refs.len()];
        for (v, d) in p.act_batch(&mut refs, &obs_rows).into_iter().enumerate() {
            let (got, want) = (d.unwrap(), &alone[v][t]);
            let diff = got.action.iter().zip(&want.action).map(|(a, b)| (a - b).abs()).fold(0.0, f32::max);
            assert!(diff <= 1e-4, "variant {v} step {t}: batched action differs from alone by {diff}");
            assert_eq!(got.resamples, want.resamples, "variant {v} step {t}");
        }
    }
}

