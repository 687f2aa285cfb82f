//! Adaptive Revaluation with hand-built networks, batching, modes, and a real (random) bundle.

use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};

use candle_core::{Device, Tensor};
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::bundle::{Bundle, Manifest, Normalization};
use diar::diffusion::{SamplerConfig, Schedule, ScheduleConfig, SeededNoise};
use diar::planner::{Decision, EpisodeOptions, Mode, Normalizer, Planner, PolicyNetworks, ReplanReason, RevaluationOptions};

const H: usize = 5;

/// Hand-built networks on 2-d states: z ~ N(0, 1) from the noise stream, Q(s, z) = z₀,
/// f(s, z) = s + shift + (z₀, 0), V(s) = s₀, π(s, z) = z. `shift` lets a test make every
/// predicted future worse than the present.
struct Toy {
    shift: f32,
    v_rows: AtomicUsize,
    /// Sets of n latents sampled (one per state per call).
    draws: AtomicUsize,
}

impl Toy {
    fn new(shift: f32) -> Self {
        Self { shift, v_rows: AtomicUsize::new(0), draws: AtomicUsize::new(0) }
    }
}

impl PolicyNetworks for Toy {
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
        H
    }
    fn sample_latents(&self, states: &Tensor, n: usize, _s: &SamplerConfig, _g: f64, noise: &mut [SeededNoise]) -> diar::Result<Tensor> {
        self.draws.fetch_add(states.dim(0)?, Ordering::SeqCst);
        crate::common::normal_latents(n, 2, noise)
    }
    fn min_q(&self, _states: &Tensor, latents: &Tensor) -> diar::Result<Tensor> {
        Ok(latents.narrow(2, 0, 1)?.squeeze(2)?)
    }
    fn value(&self, states: &Tensor) -> diar::Result<Tensor> {
        self.v_rows.fetch_add(states.dim(0)?, Ordering::SeqCst);
        Ok(states.narrow(1, 0, 1)?.squeeze(1)?)
    }
    fn predict_future(&self, states: &Tensor, z: &Tensor) -> diar::Result<Tensor> {
        let z0 = Tensor::cat(&[z.narrow(1, 0, 1)?, z.narrow(1, 0, 1)?.zeros_like()?], 1)?;
        Ok(((states + z0)? + self.shift as f64)?)
    }
    fn policy_mean(&self, _states: &Tensor, z: &Tensor) -> diar::Result<Tensor> {
        Ok(z.clone())
    }
}

fn options(mode: Mode) -> EpisodeOptions {
    EpisodeOptions {
        num_samples: 8,
        sampler: SamplerConfig::Ddim { steps: 2, eta: 0.0, extra_steps: 0 },
        guidance_weight: 0.0,
        mode,
        revaluation: RevaluationOptions::default(),
        q_ascent: Default::default(),
        ranker: Default::default(),
    }
}

fn toy_planner(shift: f32) -> Arc<Planner<Toy>> {
    let m = Manifest {
        obs_dim: 2,
        act_dim: 2,
        normalization: Normalization::identity(2, 2),
        action_low: vec![-0.5, -0.5],
        action_high: vec![0.5, 0.5],
        ..RandomBundleSpec::tiny("toy").manifest()
    };
    let schedule = Schedule::new(&ScheduleConfig { steps: 10, ..Default::default() }).unwrap();
    Arc::new(Planner::new(Toy::new(shift), Normalizer::from_manifest(&m), options(Mode::Diar), schedule, Device::Cpu).unwrap())
}

fn reasons(ds: &[Decision]) -> Vec<Option<ReplanReason>> {
    ds.iter().map(|d| d.replanned).collect()
}

#[test]
fn the_scheduled_replan_predicts_every_start_and_horizon_replan() {
    // What a scheduler is told before a step (Episode::scheduled_replan) agrees with what the step
    // then does, in every mode; revaluation re-plans are the only ones it cannot announce.
    for (mode, shift) in [(Mode::NoRevaluation, 0.0), (Mode::Ldcq, 0.0), (Mode::Diar, -10.0)] {
        let p = toy_planner(shift);
        let mut ep = p.start_episode(options(mode), 3).unwrap();
        assert_eq!(ep.plan_cost_rows(), 8);
        for t in 0..3 * H {
            let announced = ep.scheduled_replan();
            let d = ep.act(&[0.001 * t as f32, 0.0]).unwrap();
            match announced {
                Some(r) => assert_eq!(d.replanned, Some(r), "{mode:?} step {t}"),
                None => assert_ne!(d.replanned.map(|r| r != ReplanReason::Revaluation), Some(true), "{mode:?} step {t}"),
            }
            let want = if t == 0 { Some(ReplanReason::Start) } else if t % H == 0 && mode != Mode::Diar { Some(ReplanReason::Horizon) } else { None };
            if mode != Mode::Diar {
                assert_eq!(announced, want, "{mode:?} step {t}");
            }
        }
    }
}

#[test]
fn the_revaluation_forecast_names_exactly_the_steps_that_revaluate() {
    // A scheduler that evaluates V(s_now) itself (Toy: V(s) = s₀) learns from
    // Episode::revaluation_due which unscheduled steps will re-plan, before deciding them.
    let p = toy_planner(0.0);
    for mode in [Mode::Diar, Mode::NoRevaluation, Mode::Ldcq] {
        let mut opts = options(mode);
        opts.revaluation.min_steps_between = 1;
        let mut ep = p.start_episode(opts, 5).unwrap();
        assert!(!ep.revaluation_due(Some(1e9)), "no plan yet: the re-plan is scheduled, not a revaluation");
        let mut seen = 0;
        for t in 0..6 * H {
            // Alternately far above and below any predicted future.
            let s0 = if t % 3 == 2 { 50.0 } else { -50.0 };
            let forecast = ep.revaluation_due(Some(s0));
            let d = ep.act(&[s0, 0.0]).unwrap();
            assert_eq!(forecast, d.replanned == Some(ReplanReason::Revaluation), "{mode:?} step {t}");
            seen += usize::from(forecast);
        }
        assert_eq!(seen > 0, mode == Mode::Diar, "{mode:?}: only diar revaluates");
        assert!(!ep.revaluation_due(None), "no V, no revaluation");
    }
}

#[test]
fn reused_draws_replace_sampling_only_for_revaluations_within_reuse_steps() {
    // shift −10: every predicted future is worse than the present, so every step revaluates and
    // re-samples twice (three sets of latents per step without reuse).
    let draws_per_step = |reuse_steps: u32, mode: Mode| {
        let p = toy_planner(-10.0);
        let mut opts = options(mode);
        opts.revaluation.reuse_steps = reuse_steps;
        let mut ep = p.start_episode(opts, 9).unwrap();
        let mut out = Vec::new();
        for t in 0..2 * H {
            let before = p.networks().draws.load(Ordering::SeqCst);
            let d = ep.act(&[0.01 * t as f32, 0.0]).unwrap();
            out.push((p.networks().draws.load(Ordering::SeqCst) - before, d));
        }
        out
    };
    let fresh = draws_per_step(0, Mode::Diar);
    assert!(fresh.iter().all(|(n, d)| *n == 3 && d.resamples == 2 && d.replanned.is_some()), "off by default: every plan samples");
    let reused = draws_per_step(3, Mode::Diar);
    // Steps 1–3 re-rank step 0's three sets; step 4 (4 steps on) samples again, and so on.
    let sampled: Vec<usize> = reused.iter().map(|(n, _)| *n).collect();
    assert_eq!(sampled, [3, 0, 0, 0, 3, 0, 0, 0, 3, 0]);
    for (t, ((_, d), (_, f))) in reused.iter().zip(&fresh).enumerate() {
        assert_eq!(d.replanned, f.replanned, "step {t}: the same re-plans");
        assert_eq!(d.resamples, 2, "step {t}: the kept sets stand in for the re-samples too");
    }
    // Q(s, z) = z₀ does not depend on s: re-ranking a kept draw picks that draw's latent again.
    assert_eq!(reused[1].1.action, reused[0].1.action);
    assert_eq!(reused[1].1.q_best, reused[0].1.q_best);
    // Horizon re-plans always sample, whatever reuse_steps says.
    let norev = draws_per_step(100, Mode::NoRevaluation);
    let sampled: Vec<usize> = norev.iter().map(|(n, _)| *n).collect();
    assert_eq!(sampled, [1, 0, 0, 0, 0, 1, 0, 0, 0, 0]);
}

#[test]
fn no_replan_before_the_horizon_while_value_rises_along_the_plan() {
    let p = toy_planner(0.0);
    let mut ep = p.start_episode(options(Mode::Diar), 1).unwrap();
    // The state creeps forward by 0.001 per step: always below the predicted future
    // s_t + max z₀ (≈ +1.4 for 8 normal draws).
    let ds: Vec<Decision> = (0..3 * H).map(|t| ep.act(&[0.001 * t as f32, 0.0]).unwrap()).collect();
    let mut want = vec![None; 3 * H];
    want[0] = Some(ReplanReason::Start);
    want[H] = Some(ReplanReason::Horizon);
    want[2 * H] = Some(ReplanReason::Horizon);
    assert_eq!(reasons(&ds), want);
    assert_eq!(ds.iter().map(|d| d.plan_step).collect::<Vec<_>>(), (0..3 * H).map(|t| t % H).collect::<Vec<_>>());
    let c = ep.counters();
    assert_eq!((c.steps, c.replans_start, c.replans_horizon, c.replans_revaluation, c.resamples), (15, 1, 2, 0, 0));
    // Actions are the chosen latent, clipped to ±0.5.
    assert!(ds.iter().all(|d| d.action.iter().all(|a| a.abs() <= 0.5)));
}

#[test]
fn replans_on_exactly_the_step_where_the_present_beats_the_predicted_future() {
    let p = toy_planner(0.0);
    let mut ep = p.start_episode(options(Mode::Diar), 2).unwrap();
    let first = ep.act(&[0.0, 0.0]).unwrap();
    let v_future = first.v_future.unwrap();
    assert!(v_future > 0.0);
    // Steps 1, 2: V(s) just below V(ŝ); step 3: just above.
    let below = ep.act(&[v_future - 1e-3, 0.0]).unwrap();
    let below2 = ep.act(&[v_future - 1e-4, 0.0]).unwrap();
    assert_eq!((below.replanned, below2.replanned), (None, None));
    let above = ep.act(&[v_future + 1e-3, 0.0]).unwrap();
    assert_eq!(above.replanned, Some(ReplanReason::Revaluation));
    assert_eq!(above.plan_step, 0);
    assert_eq!(above.v_now, Some(v_future + 1e-3));
    assert_eq!(ep.counters().replans_revaluation, 1);
    // A margin delays the same trigger.
    let mut opts = options(Mode::Diar);
    opts.revaluation.margin = 0.01;
    let mut ep = p.start_episode(opts, 2).unwrap();
    let v = ep.act(&[0.0, 0.0]).unwrap().v_future.unwrap();
    assert_eq!(ep.act(&[v + 0.005, 0.0]).unwrap().replanned, None);
    assert_eq!(ep.act(&[v + 0.02, 0.0]).unwrap().replanned, Some(ReplanReason::Revaluation));
}

#[test]
fn resampling_right_after_a_plan_is_bounded_and_keeps_the_best_plan() {
    // Every predicted future is 10 below the present: the check always fails.
    let p = toy_planner(-10.0);
    for max in [0u32, 1, 3] {
        let mut opts = options(Mode::Diar);
        opts.revaluation.max_resamples = max;
        let mut ep = p.start_episode(opts.clone(), 3).unwrap();
        let d = ep.act(&[0.0, 0.0]).unwrap();
        assert_eq!((d.replanned, d.resamples), (Some(ReplanReason::Start), max));
        // The next step fails the within-horizon test again: a revaluation re-plan, bounded too.
        let d2 = ep.act(&[0.0, 0.0]).unwrap();
        assert_eq!((d2.replanned, d2.resamples), (Some(ReplanReason::Revaluation), max));
        let c = ep.counters();
        assert_eq!((c.plans, c.resamples), (2 * (1 + u64::from(max)), 2 * u64::from(max)));
        // Keeping the best: V(ŝ) = max z₀ − 10 of the kept plan is the best of the tries, so it is
        // at least the first try's (the same seed without re-samples).
        let mut single = opts.clone();
        single.revaluation.max_resamples = 0;
        let mut ep0 = p.start_episode(single, 3).unwrap();
        assert!(d.v_future.unwrap() >= ep0.act(&[0.0, 0.0]).unwrap().v_future.unwrap());
    }
    // With the check right after a plan switched off there is no re-sample.
    let mut opts = options(Mode::Diar);
    opts.revaluation.check_after_plan = false;
    let mut ep = p.start_episode(opts, 3).unwrap();
    assert_eq!(ep.act(&[0.0, 0.0]).unwrap().resamples, 0);
}

#[test]
fn ldcq_mode_never_evaluates_v_and_no_revaluation_never_revalues() {
    for mode in [Mode::Ldcq, Mode::NoRevaluation] {
        let p = toy_planner(-10.0);
        let mut ep = p.start_episode(options(mode), 4).unwrap();
        let ds: Vec<Decision> = (0..2 * H + 1).map(|t| ep.act(&[t as f32, 0.0]).unwrap()).collect();
        let mut want = vec![None; 2 * H + 1];
        want[0] = Some(ReplanReason::Start);
        want[H] = Some(ReplanReason::Horizon);
        want[2 * H] = Some(ReplanReason::Horizon);
        assert_eq!(reasons(&ds), want, "{mode:?}");
        assert!(ds.iter().all(|d| d.resamples == 0));
        let v_rows = p.networks().v_rows.load(Ordering::SeqCst);
        if mode == Mode::Ldcq {
            assert_eq!(v_rows, 0, "ldcq evaluated V");
            assert!(ds.iter().all(|d| d.v_now.is_none() && d.v_future.is_none()));
        } else {
            assert!(v_rows > 0);
            assert!(ds.iter().all(|d| d.v_now.is_some()));
        }
    }
}

#[test]
fn batched_and_unbatched_steps_give_identical_decisions() {
    let p = toy_planner(0.0);
    let seeds = [10u64, 11, 12, 13];
    let modes = [Mode::Diar, Mode::Diar, Mode::Ldcq, Mode::NoRevaluation];
    let mut batched: Vec<_> = seeds.iter().zip(modes).map(|(&s, m)| p.start_episode(options(m), s).unwrap()).collect();
    let mut single: Vec<_> = seeds.iter().zip(modes).map(|(&s, m)| p.start_episode(options(m), s).unwrap()).collect();
    for t in 0..12 {
        let obs: Vec<[f32; 2]> = (0..4).map(|i| [((t * 7 + i * 3) % 5) as f32 * 0.4, i as f32]).collect();
        let obs_refs: Vec<&[f32]> = obs.iter().map(|o| o.as_slice()).collect();
        let mut refs: Vec<&mut _> = batched.iter_mut().collect();
        let b: Vec<Decision> = p.act_batch(&mut refs, &obs_refs).into_iter().map(Result::unwrap).collect();
        for i in 0..4 {
            assert_eq!(b[i], single[i].act(&obs[i]).unwrap(), "step {t} episode {i}");
        }
    }
}

#[test]
fn bad_observations_fail_their_own_slot_and_change_nothing() {
    let p = toy_planner(0.0);
    let mut a = p.start_episode(options(Mode::Diar), 5).unwrap();
    let mut b = p.start_episode(options(Mode::Diar), 6).unwrap();
    let mut b_ref = p.start_episode(options(Mode::Diar), 6).unwrap();
    let bad_len = [0.0f32, 0.0, 0.0];
    let nan = [f32::NAN, 0.0];
    for bad in [&bad_len[..], &nan[..]] {
        let r = p.act_batch(&mut [&mut a, &mut b], &[bad, &[0.0, 0.0]]);
        assert!(matches!(&r[0], Err(diar::Error::InvalidInput { field, .. }) if field == "observation"));
        assert_eq!(r[1].as_ref().unwrap(), &b_ref.act(&[0.0, 0.0]).unwrap());
    }
    assert_eq!(a.counters().steps, 0);
    assert_eq!(a.act(&[0.0, 0.0]).unwrap().replanned, Some(ReplanReason::Start));
}

#[test]
fn invalid_episode_options_are_rejected_naming_the_field() {
    let p = toy_planner(0.0);
    let mut o = options(Mode::Diar);
    o.num_samples = 0;
    assert!(matches!(p.start_episode(o, 1), Err(diar::Error::InvalidInput { field, .. }) if field == "num_samples"));
    let mut o = options(Mode::Diar);
    o.guidance_weight = f64::NAN;
    assert!(matches!(p.start_episode(o, 1), Err(diar::Error::InvalidInput { field, .. }) if field == "guidance_weight"));
    assert!(matches!(Mode::parse("greedy"), Err(diar::Error::InvalidInput { .. })));
    assert_eq!(Mode::parse("no-revaluation").unwrap(), Mode::NoRevaluation);
}

#[test]
fn a_real_bundle_plans_acts_within_bounds_and_batches_consistently() {
    let tmp = tempfile::tempdir().unwrap();
    write_random_bundle(tmp.path(), &RandomBundleSpec::tiny("maze2d-test"), 3).unwrap();
    let p = Arc::new(Planner::from_bundle(Bundle::load(tmp.path(), &Device::Cpu).unwrap()).unwrap());
    let mut eps: Vec<_> = (0..3).map(|s| p.start_episode(p.defaults().clone(), s).unwrap()).collect();
    let mut solo: Vec<_> = (0..3).map(|s| p.start_episode(p.defaults().clone(), s).unwrap()).collect();
    for t in 0..35 {
        let obs: Vec<[f32; 4]> = (0..3).map(|i| [1.0 + 0.01 * t as f32, 1.0 + i as f32, 0.1, -0.1]).collect();
        let refs: Vec<&[f32]> = obs.iter().map(|o| o.as_slice()).collect();
        let mut er: Vec<&mut _> = eps.iter_mut().collect();
        for (i, r) in p.act_batch(&mut er, &refs).into_iter().enumerate() {
            let d = r.unwrap();
            let s = solo[i].act(&obs[i]).unwrap();
            assert!(d.action.iter().all(|a| (-1.0..=1.0).contains(a) && a.is_finite()));
            assert_eq!(d.replanned, s.replanned, "step {t} episode {i}");
            for (x, y) in d.action.iter().zip(&s.action) {
                assert!((x - y).abs() < 1e-4, "step {t} episode {i}: {x} vs {y}");
            }
        }
    }
    assert!(eps.iter().all(|e| e.counters().replans_horizon >= 1));
    // Stateless plan: n candidates, best = argmax, first action within bounds.
    let plans = p.plan(&[&[1.0, 2.0, 0.0, 0.0]], p.defaults(), &[9]).unwrap();
    let pl = &plans[0];
    assert_eq!(pl.q.len(), p.defaults().num_samples);
    assert_eq!(pl.latents.len(), p.defaults().num_samples * 16);
    assert!(pl.q.iter().all(|&q| q <= pl.q[pl.best]));
    assert_eq!(pl.q_best, pl.q[pl.best]);
    assert_eq!(&pl.latents[pl.best * 16..(pl.best + 1) * 16], pl.z.as_slice());
    assert!(pl.first_action.iter().all(|a| a.abs() <= 1.0));
    assert_eq!(pl.predicted_future.len(), 4);
}
