//! Core benchmark: prints a table of medians for the operations a plan is made of.
//!
//! `cargo bench --bench core` (set `RAYON_NUM_THREADS`; it defaults to 1 here). Rows: a plain
//! matmul of similar size (the practical GEMM ceiling), one denoiser forward on 500 latents, a
//! DDIM-10 and a DDPM-(T+5) sampling of 500 latents, and the twin-Q ranking of 500 latents. FLOPs
//! count 2·in·out per Linear per row (element-wise work excluded), so GFLOP/s compares directly
//! with the matmul row. The samplers use the grouped denoiser path (per-step and per-state terms
//! computed once), and their FLOPs count only the per-latent work.

use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use diar::bundle::random::{RandomBundleSpec, random_weights};
use diar::diffusion::{SamplerConfig, Schedule, SeededNoise, Variance, sample_latents};
use diar::models::{Denoiser, TwinQ};
use diar::nn::init::record_parameters;

fn matmul_flops<T>(build: impl FnOnce(VarBuilder) -> candle_core::Result<T>, skip: &str) -> f64 {
    record_parameters(build)
        .unwrap()
        .iter()
        .filter(|(name, spec)| spec.shape.len() == 2 && !name.contains(skip) && name.ends_with("weight"))
        .map(|(_, spec)| 2.0 * (spec.shape[0] * spec.shape[1]) as f64)
        .sum()
}

/// Per-row FLOPs of the grouped sampling path: the time embedding, the state embedding, the FiLM
/// and state projections and the state half of each block's first Linear run once per step or
/// once per state, not once per latent, and are left out.
fn grouped_row_flops(cfg: &diar::models::DenoiserConfig) -> f64 {
    record_parameters(|vb| Denoiser::new(cfg, vb))
        .unwrap()
        .iter()
        .filter(|(name, spec)| spec.shape.len() == 2 && name.ends_with("weight"))
        .filter(|(name, _)| !(name.starts_with("time.") || name.starts_with("state.") || name.contains(".film.") || name.contains(".state_proj.")))
        .map(|(name, spec)| {
            let f = 2.0 * (spec.shape[0] * spec.shape[1]) as f64;
            if name.ends_with(".fc1.weight") && !name.contains("proj") { f / 2.0 } else { f }
        })
        .sum()
}

fn time(reps: usize, mut f: impl FnMut()) -> (Duration, Duration, Duration) {
    f(); // warm-up
    let mut v: Vec<Duration> = (0..reps)
        .map(|_| {
            let t = Instant::now();
            f();
            t.elapsed()
        })
        .collect();
    v.sort();
    (v[v.len() / 2], v[0], v[v.len() - 1])
}

fn row(name: &str, reps: usize, flops: f64, t: (Duration, Duration, Duration)) {
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    println!(
        "| {name:<38} | {reps:>4} | {:>10.3} | {:>10.3} | {:>10.3} | {:>10.3} | {:>8.2} |",
        ms(t.0),
        ms(t.1),
        ms(t.2),
        flops / 1e9,
        flops / t.0.as_secs_f64() / 1e9
    );
}

fn main() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let quick = std::env::args().any(|a| a == "--quick");
    let dev = Device::Cpu;
    let m = RandomBundleSpec::paper_sized("bench").manifest();
    let w = random_weights(&m, 1).unwrap();
    let n = &m.networks;
    let den = Denoiser::new(&n.denoiser.config, VarBuilder::from_tensors(w.denoiser, DType::F32, &dev)).unwrap();
    let q = TwinQ::new(&n.q.config, VarBuilder::from_tensors(w.q, DType::F32, &dev)).unwrap();
    let sched = Schedule::new(&m.diffusion).unwrap();
    let batch = 500;

    println!(
        "RAYON_NUM_THREADS={} | denoiser widths {:?}, T={} | times in ms (median, min, max)",
        std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
        n.denoiser.config.widths,
        sched.steps()
    );
    println!("| {:<38} | reps | {:>10} | {:>10} | {:>10} | {:>10} | {:>8} |", "operation", "median", "min", "max", "GFLOP", "GFLOP/s");
    println!("|{}|------|{}|{}|{}|{}|{}|", "-".repeat(40), "-".repeat(12), "-".repeat(12), "-".repeat(12), "-".repeat(12), "-".repeat(10));

    let a = Tensor::randn(0f32, 1.0, (batch, 256), &dev).unwrap();
    let b = Tensor::randn(0f32, 1.0, (256, 256), &dev).unwrap();
    row("matmul 500x256 @ 256x256", 50, 2.0 * 500.0 * 256.0 * 256.0, time(50, || {
        a.matmul(&b).unwrap();
    }));

    let per_row = matmul_flops(|vb| Denoiser::new(&n.denoiser.config, vb), "\u{0}");
    let z = Tensor::randn(0f32, 1.0, (batch, 16), &dev).unwrap();
    let s = Tensor::randn(0f32, 1.0, (batch, 4), &dev).unwrap();
    let steps = Tensor::full(250f32, batch, &dev).unwrap();
    row("denoiser forward, batch 500", 30, per_row * batch as f64, time(30, || {
        den.forward(&z, &steps, &s, None).unwrap();
    }));

    let per_row_grouped = grouped_row_flops(&n.denoiser.config);
    row("denoiser grouped forward, 1 state x 500", 30, per_row_grouped * batch as f64, time(30, || {
        den.forward_grouped(&z, 250, &s.narrow(0, 0, 1).unwrap(), None).unwrap();
    }));
    let per_row = per_row_grouped;

    let state = Tensor::randn(0f32, 1.0, (1, 4), &dev).unwrap();
    let ddim = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
    let evals = ddim.network_evaluations(&sched) as f64;
    row("DDIM-10 sampling, 500 latents", 10, per_row * batch as f64 * evals, time(10, || {
        sample_latents(&den, &sched, &ddim, &state, batch, 0.0, &mut [SeededNoise::new(1)]).unwrap();
    }));

    let ddpm = SamplerConfig::Ddpm { extra_steps: 5, variance: Variance::Beta };
    let evals = ddpm.network_evaluations(&sched) as f64;
    let reps = if quick { 1 } else { 3 };
    row(&format!("DDPM-(T+5)={} sampling, 500 latents", evals), reps, per_row * batch as f64 * evals, time(reps, || {
        sample_latents(&den, &sched, &ddpm, &state, batch, 0.0, &mut [SeededNoise::new(1)]).unwrap();
    }));

    let lat = Tensor::randn(0f32, 1.0, (1, batch, 16), &dev).unwrap();
    let q_row = matmul_flops(|vb| TwinQ::new(&n.q.config, vb), "state_enc");
    row("twin-Q ranking, 500 latents", 50, q_row * batch as f64, time(50, || {
        q.min_q_grouped(&state, &lat).unwrap();
    }));
}
