//! Episode snapshots: an episode rebuilt from its snapshot after any step decides exactly what the
//! uninterrupted episode decides (mid-plan, at a revaluation re-plan, with kept draws), the noise
//! stream continues from its position, and snapshots that do not fit the planner are refused.

use std::sync::Arc;

use candle_core::Device;
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::diffusion::{NoiseSource, SeededNoise};
use diar::planner::{Decision, EpisodeOptions, Mode, Planner, Policy, ReplanReason};

fn planner() -> (tempfile::TempDir, Arc<Planner>) {
    let tmp = tempfile::tempdir().unwrap();
    write_random_bundle(tmp.path(), &RandomBundleSpec::tiny("resume-test"), 11).unwrap();
    let p = Arc::new(Planner::from_policy(Policy::load(tmp.path(), &Device::Cpu).unwrap()).unwrap());
    (tmp, p)
}

/// Observation of step `t`: a slow deterministic walk.
fn obs(t: usize) -> Vec<f32> {
    let x = t as f32 * 0.07;
    vec![x.sin(), (0.5 * x).cos(), 0.3 * (1.3 * x).sin(), 0.1 * x.cos()]
}

fn options(p: &Planner, reuse_steps: u32) -> EpisodeOptions {
    let mut o = p.defaults().clone();
    o.mode = Mode::Diar;
    o.num_samples = 16;
    o.revaluation.reuse_steps = reuse_steps;
    o
}

/// The twin's decisions for steps 0..n.
fn run(p: &Arc<Planner>, o: &EpisodeOptions, n: usize) -> Vec<Decision> {
    let mut ep = p.start_episode(o.clone(), 5).unwrap();
    (0..n).map(|t| ep.act(&obs(t)).unwrap()).collect()
}

/// Runs steps 0..k, snapshots, resumes into a new episode and runs k..n there.
fn run_resumed(p: &Arc<Planner>, o: &EpisodeOptions, k: usize, n: usize) -> Vec<Decision> {
    let mut ep = p.start_episode(o.clone(), 5).unwrap();
    let mut out: Vec<Decision> = (0..k).map(|t| ep.act(&obs(t)).unwrap()).collect();
    let snap = ep.snapshot();
    drop(ep);
    let mut resumed = p.resume_episode(snap.clone()).unwrap();
    assert_eq!(resumed.snapshot(), snap, "a resumed episode's snapshot is the one it came from");
    out.extend((k..n).map(|t| resumed.act(&obs(t)).unwrap()));
    out
}

#[test]
fn a_resumed_episode_decides_what_the_uninterrupted_one_decides() {
    let (_tmp, p) = planner();
    for reuse in [0, 3] {
        let o = options(&p, reuse);
        let n = 45;
        let twin = run(&p, &o, n);
        let mid = (1..n).find(|&t| twin[t].replanned.is_none() && twin[t].plan_step > 0).expect("a mid-plan step");
        let reval = (1..n).find(|&t| twin[t].replanned == Some(ReplanReason::Revaluation));
        let reval = reval.expect("the random bundle's V makes some step revaluate");
        let horizon = (1..n).find(|&t| twin[t].replanned == Some(ReplanReason::Horizon));
        for k in [Some(0), Some(1), Some(mid), Some(reval), horizon].into_iter().flatten() {
            assert_eq!(run_resumed(&p, &o, k, n), twin, "reuse_steps {reuse}: resumed before step {k}");
        }
    }
}

#[test]
fn the_noise_stream_continues_from_its_state() {
    let mut a = SeededNoise::new(42);
    let mut head = vec![0f32; 7];
    a.fill_standard_normal(&mut head);
    let mut b = SeededNoise::from_state(&a.state());
    let (mut x, mut y) = (vec![0f32; 33], vec![0f32; 33]);
    a.fill_standard_normal(&mut x);
    b.fill_standard_normal(&mut y);
    assert_eq!(x, y);
    let mut fork_a = a.fork();
    let mut fork_b = b.fork();
    fork_a.fill_standard_normal(&mut x);
    fork_b.fill_standard_normal(&mut y);
    assert_eq!(x, y, "forks taken at the same position agree");
}

#[test]
fn snapshots_that_do_not_fit_the_planner_are_refused_by_field() {
    let (_tmp, p) = planner();
    let mut ep = p.start_episode(options(&p, 0), 1).unwrap();
    for t in 0..3 {
        ep.act(&obs(t)).unwrap();
    }
    let good = ep.snapshot();
    let refused = |f: &dyn Fn(&mut diar::planner::EpisodeSnapshot), want: &str| {
        let mut s = good.clone();
        f(&mut s);
        let msg = p.resume_episode(s).unwrap_err().to_string();
        assert!(msg.contains(want), "{want:?} not in {msg:?}");
    };
    refused(
        &|s| {
            s.plan.as_mut().unwrap().latent.pop();
        },
        "plan.latent",
    );
    refused(&|s| s.plan.as_mut().unwrap().future.push(0.0), "plan.future");
    refused(&|s| s.plan.as_mut().unwrap().future[0] = f32::NAN, "non-finite");
    refused(&|s| s.plan.as_mut().unwrap().executed = 31, "plan.executed");
    refused(&|s| s.counters.steps = 0, "a plan exists exactly when a step was decided");
    refused(&|s| s.options.num_samples = 0, "num_samples");
    assert!(p.resume_episode(good).is_ok());
}
