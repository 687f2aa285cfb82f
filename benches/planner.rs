//! Planner benchmark: prints p50/p99 of a plain `act` (no re-plan) and of a re-plan for
//! n ∈ {50, 100, 300, 500} × sampler ∈ {DDPM T+5, DDIM 10, DDIM 20} on a paper-sized random
//! bundle (T = 500), with the FLOPs each implies and the GFLOP/s achieved.
//!
//! `cargo bench --bench planner [-- --quick]` (RAYON_NUM_THREADS defaults to 1).

use std::sync::Arc;
use std::time::{Duration, Instant};

use candle_core::Device;
use diar::bundle::Bundle;
use diar::bundle::random::{RandomBundleSpec, write_random_bundle};
use diar::diffusion::{SamplerConfig, Variance};
use diar::models::Denoiser;
use diar::nn::init::record_parameters;
use diar::planner::Planner;

fn percentiles(mut v: Vec<Duration>) -> (f64, f64) {
    v.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let p = |q: f64| ms(v[((v.len() as f64 - 1.0) * q).round() as usize]);
    (p(0.5), p(0.99))
}

fn linear_flops<T>(build: impl FnOnce(candle_nn::VarBuilder) -> candle_core::Result<T>, keep: impl Fn(&str) -> f64) -> f64 {
    record_parameters(build)
        .unwrap()
        .iter()
        .filter(|(n, s)| s.shape.len() == 2 && n.ends_with("weight"))
        .map(|(n, s)| 2.0 * (s.shape[0] * s.shape[1]) as f64 * keep(n))
        .sum()
}

fn main() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let quick = std::env::args().any(|a| a == "--quick");
    let dir = tempfile::tempdir().unwrap();
    let spec = RandomBundleSpec { with_aux_denoiser: false, ..RandomBundleSpec::paper_sized("bench") };
    write_random_bundle(dir.path(), &spec, 1).unwrap();
    let bundle = Bundle::load(dir.path(), &Device::Cpu).unwrap();
    let m = bundle.manifest.clone();
    let planner = Arc::new(Planner::from_bundle(bundle).unwrap());
    let obs = [1.0f32, 2.0, 0.1, -0.1];

    // Per-latent FLOPs of one grouped denoiser evaluation and of the Q ranking.
    let den_row = linear_flops(|vb| Denoiser::new(&m.networks.denoiser.config, vb), |n| {
        if n.starts_with("time.") || n.starts_with("state.") || n.contains(".film.") || n.contains(".state_proj.") {
            0.0
        } else if n.ends_with(".fc1.weight") && !n.contains("proj") {
            0.5
        } else {
            1.0
        }
    });
    let q_row = linear_flops(|vb| diar::models::TwinQ::new(&m.networks.q.config, vb), |n| if n.contains("state_enc") { 0.0 } else { 1.0 });

    println!("RAYON_NUM_THREADS={} | paper-sized random bundle, T={}, H={}", std::env::var("RAYON_NUM_THREADS").unwrap_or_default(), m.diffusion.steps, m.horizon);
    println!("| {:<34} | {:>5} | {:>10} | {:>10} | {:>9} | {:>8} |", "operation", "reps", "p50 ms", "p99 ms", "GFLOP", "GFLOP/s");
    println!("|{}|-------|------------|------------|-----------|----------|", "-".repeat(36));

    // Plain act: V(s_now) + π(s, z*) once a plan exists and the check passes.
    let mut opts = planner.defaults().clone();
    opts.mode = diar::planner::Mode::NoRevaluation;
    opts.num_samples = 50;
    let mut ep = planner.start_episode(opts, 0).unwrap();
    ep.act(&obs).unwrap();
    let reps = if quick { 200 } else { 2000 };
    let mut times = Vec::with_capacity(reps);
    let mut done = 0;
    while done < reps {
        let t = Instant::now();
        let d = ep.act(&obs).unwrap();
        let e = t.elapsed();
        if d.replanned.is_none() {
            times.push(e);
            done += 1;
        }
    }
    let (p50, p99) = percentiles(times);
    println!("| {:<34} | {:>5} | {:>10.3} | {:>10.3} | {:>9} | {:>8} |", "act, no re-plan (V + pi)", reps, p50, p99, "-", "-");

    let samplers = [
        ("DDPM T+5", SamplerConfig::Ddpm { extra_steps: 5, variance: Variance::Beta }),
        ("DDIM 10", SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 }),
        ("DDIM 20", SamplerConfig::Ddim { steps: 20, eta: 0.0, extra_steps: 0 }),
    ];
    for (label, sampler) in samplers {
        for n in [50usize, 100, 300, 500] {
            let mut o = planner.defaults().clone();
            o.sampler = sampler.clone();
            o.num_samples = n;
            let evals = sampler.network_evaluations(planner.schedule()) as f64;
            let flops = den_row * n as f64 * evals + q_row * n as f64;
            let reps = match (&sampler, quick) {
                (SamplerConfig::Ddpm { .. }, true) => 1,
                (SamplerConfig::Ddpm { .. }, false) => 5,
                (_, true) => 5,
                (_, false) => 30,
            };
            let times: Vec<Duration> = (0..reps)
                .map(|i| {
                    let t = Instant::now();
                    planner.plan(&[&obs], &o, &[i as u64]).unwrap();
                    t.elapsed()
                })
                .collect();
            let (p50, p99) = percentiles(times);
            println!(
                "| {:<34} | {:>5} | {:>10.2} | {:>10.2} | {:>9.3} | {:>8.2} |",
                format!("re-plan n={n}, {label}"),
                reps,
                p50,
                p99,
                flops / 1e9,
                flops / (p50 / 1e3) / 1e9
            );
        }
    }
}
