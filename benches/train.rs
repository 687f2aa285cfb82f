//! Training-speed benchmark: optimiser steps per second of each stage, `cpu` and `paper` presets.
//!
//! `cargo bench --bench train` (set `RAYON_NUM_THREADS`; it defaults to 1 here; `--quick` times
//! fewer steps; `--preset cpu|paper` and `--stage vae|diffusion|qv` time only those). Each stage runs through the real `diar::train::train` entry point on a synthetic
//! maze2d-shaped dataset (obs 4, act 2, H = 30), so a timed step is exactly what a training run
//! does: batch gather, forward, backward, Adam, and (Q/V) PER and Polyak updates. Step times come
//! from the gaps between consecutive `Progress::step` events; the first steps are warm-up and
//! dropped, and evaluation/checkpoint steps are pushed out of the timed window.
//!
//! The one-off set-up of each stage (encoding segments, the replay buffer, the V-target latent
//! pool) scales with the dataset, not with the step count, and is reported per item.
//! The Q/V latent pool is sampled with DDIM-10 in both presets here; the paper's DDPM-(T+5) cost
//! per state is `benches/core.rs`'s DDPM row.
//!
//! `cpu ms` is the process's CPU time (all threads) per step over the same window: on a shared
//! machine it does not count the time other jobs held the cores.
//!
//! The last column projects each preset's full budget on maze2d-umaze (999 970 segments): the
//! `cpu` preset's `max_steps`/`steps`, the paper's epochs × segments / batch.

use std::time::Instant;

use diar::data::Dataset;
use diar::diffusion::SamplerConfig;
use diar::train::{Progress, Stages, TrainConfig, TrainOptions, train};

/// Segments of maze2d-umaze (1M transitions, H = 30), for the full-budget projection.
const UMAZE_SEGMENTS: f64 = 999_970.0;

/// `/proc/loadavg`'s 1/5/15-minute figures: the machine is shared, so every table says how busy.
fn load_average() -> String {
    std::fs::read_to_string("/proc/loadavg")
        .map(|s| s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
        .unwrap_or_else(|_| "unknown".into())
}

/// CPU time of this process, all threads (user + system), in ms: `/proc/self/stat`'s utime and
/// stime, in USER_HZ = 100 ticks. Wall time alone misleads on a shared machine; CPU time over
/// the timed window does not count the time other jobs held the cores.
fn process_cpu_ms() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the parenthesised command name; utime and stime are fields 14 and 15.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest.split_whitespace().skip(11).take(2).filter_map(|v| v.parse().ok()).collect();
    f.iter().sum::<f64>() * 10.0
}

/// Records when each step finished (wall clock and process CPU time).
#[derive(Default)]
struct StepClock {
    stamps: Vec<Instant>,
    cpu_ms: Vec<f64>,
}

impl Progress for StepClock {
    fn stage_start(&mut self, _stage: &str, _total: u64, _start: u64) {
        self.stamps.clear();
        self.cpu_ms.clear();
    }
    fn step(&mut self, _step: u64, _metrics: &[(&str, f64)]) {
        self.stamps.push(Instant::now());
        self.cpu_ms.push(process_cpu_ms());
    }
    fn message(&mut self, _msg: &str) {}
    fn stage_end(&mut self) {}
}

impl StepClock {
    /// Median and 90th-percentile step time in ms, skipping `warmup` steps.
    fn step_ms(&self, warmup: usize) -> (f64, f64, usize) {
        let mut gaps: Vec<f64> =
            self.stamps.windows(2).skip(warmup).map(|w| (w[1] - w[0]).as_secs_f64() * 1e3).collect();
        gaps.sort_by(f64::total_cmp);
        let n = gaps.len();
        (gaps[n / 2], gaps[(n * 9 / 10).min(n - 1)], n)
    }

    /// Mean CPU time per step in ms over the same window as [`StepClock::step_ms`].
    fn cpu_ms_per_step(&self, warmup: usize) -> f64 {
        let c = &self.cpu_ms[warmup..];
        (c[c.len() - 1] - c[0]) / (c.len() - 1) as f64
    }
}

/// A point mass wandering a 4×4 box toward a goal: maze2d's shapes, nothing more.
fn synthetic_maze(n: usize) -> Dataset {
    let mut rng = 0x2545_f491_4f6c_dd1du64;
    let mut uniform = move || {
        rng ^= rng << 13;
        rng ^= rng >> 7;
        rng ^= rng << 17;
        (rng >> 11) as f32 / (1u64 << 53) as f32 * 2.0 - 1.0
    };
    let (mut obs, mut act, mut rew) = (Vec::with_capacity(4 * n), Vec::with_capacity(2 * n), Vec::with_capacity(n));
    let mut timeouts = vec![false; n];
    let (mut p, mut v) = ([0.0f32; 2], [0.0f32; 2]);
    let goal = [3.0f32, 3.0];
    for t in 0..n {
        if t % 1000 == 0 {
            p = [2.0 + 2.0 * uniform(), 2.0 + 2.0 * uniform()];
            v = [0.0; 2];
        }
        timeouts[t] = t % 1000 == 999;
        let a = [
            ((goal[0] - p[0]) - v[0] + 0.5 * uniform()).clamp(-1.0, 1.0),
            ((goal[1] - p[1]) - v[1] + 0.5 * uniform()).clamp(-1.0, 1.0),
        ];
        obs.extend([p[0], p[1], v[0], v[1]]);
        act.extend(a);
        let d = ((p[0] - goal[0]).powi(2) + (p[1] - goal[1]).powi(2)).sqrt();
        rew.push(if d < 0.5 { 1.0 } else { 0.0 });
        for k in 0..2 {
            v[k] = (v[k] + 0.1 * a[k]).clamp(-5.0, 5.0);
            p[k] = (p[k] + 0.01 * v[k]).clamp(0.0, 4.0);
        }
    }
    Dataset::new(4, obs, 2, act, rew, vec![false; n], timeouts).expect("synthetic dataset is valid")
}

fn main() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "1") };
    }
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    // `--preset P` / `--stage S` (repeatable) restrict the table; none means all.
    let picked = |flag: &str, name: &str| {
        let chosen: Vec<&String> = args.windows(2).filter(|w| w[0] == flag).map(|w| &w[1]).collect();
        chosen.is_empty() || chosen.iter().any(|c| *c == name)
    };
    let (warmup, timed) = if quick { (2, 8) } else { (3, 30) };
    let data = synthetic_maze(40_000);
    let out = std::env::temp_dir().join(format!("diar-train-bench-{}", std::process::id()));

    println!(
        "RAYON_NUM_THREADS={} | synthetic maze2d-shaped data, {} transitions | step times in ms after {warmup} warm-up steps | load average {}",
        std::env::var("RAYON_NUM_THREADS").unwrap_or_default(),
        data.len(),
        load_average()
    );
    println!("| preset | stage     | batch | rows/step | steps | median ms | p90 ms | cpu ms | steps/s | set-up            | full budget (umaze) |");
    println!("|--------|-----------|-------|-----------|-------|-----------|--------|--------|---------|-------------------|---------------------|");
    for preset in ["cpu", "paper"].into_iter().filter(|p| picked("--preset", p)) {
        let full = TrainConfig::preset(preset).expect("known preset");
        let mut cfg = full.clone();
        let steps = (warmup + timed + 1) as u64;
        cfg.vae.max_steps = steps;
        cfg.vae.eval_every = u64::MAX / 2;
        cfg.vae.checkpoint_every = u64::MAX / 2;
        cfg.diffusion.max_steps = steps;
        cfg.diffusion.eval_every = u64::MAX / 2;
        cfg.diffusion.checkpoint_every = u64::MAX / 2;
        cfg.qv.steps = steps;
        cfg.qv.eval_every = u64::MAX / 2;
        cfg.qv.checkpoint_every = u64::MAX / 2;
        cfg.qv.pool_states = 32;
        cfg.qv.buffer_stride = cfg.qv.buffer_stride.max(8);
        cfg.qv.sampler = SamplerConfig::Ddim { steps: 10, eta: 0.0, extra_steps: 0 };
        let _ = std::fs::remove_dir_all(&out);

        let stages = [(Stages::Vae, "vae"), (Stages::Diffusion, "diffusion"), (Stages::Qv, "qv")];
        // A stage left out of the table but needed by a later one trains for two untimed steps.
        let last = stages.iter().rposition(|(_, n)| picked("--stage", n)).map_or(0, |i| i + 1);
        for (stage, name) in stages.into_iter().take(last) {
            let opts = TrainOptions::new(&out).dataset_name("bench").stages(stage);
            if !picked("--stage", name) {
                let mut short = cfg.clone();
                (short.vae.max_steps, short.diffusion.max_steps, short.qv.steps) = (2, 2, 2);
                train(&short, &data, &opts, &mut StepClock::default()).expect("stage trains");
                continue;
            }
            let mut clock = StepClock::default();
            train(&cfg, &data, &opts, &mut clock).expect("stage trains");
            let summary: serde_json::Value =
                serde_json::from_slice(&std::fs::read(out.join("summary.json")).expect("summary written")).expect("summary is JSON");
            let s = &summary[name];
            let (median, p90, n) = clock.step_ms(warmup);
            let cpu = clock.cpu_ms_per_step(warmup);
            let (batch, rows, budget, setup) = match name {
                "vae" => {
                    let b = full.vae.batch;
                    let budget = if full.vae.max_steps > 0 { full.vae.max_steps as f64 } else { full.vae.epochs * UMAZE_SEGMENTS / b as f64 };
                    (b, b * full.data.horizon, budget, String::from("—"))
                }
                "diffusion" => {
                    let b = full.diffusion.batch;
                    let budget = if full.diffusion.max_steps > 0 {
                        full.diffusion.max_steps as f64
                    } else {
                        full.diffusion.epochs * UMAZE_SEGMENTS / full.diffusion.encode_stride.max(1) as f64 / b as f64
                    };
                    let per = s["encode_seconds"].as_f64().unwrap_or(0.0) / s["segments_encoded"].as_f64().unwrap_or(1.0);
                    (b, b, budget, format!("encode {:.2} ms/seg", per * 1e3))
                }
                _ => {
                    let b = full.qv.batch;
                    let per_state = s["pool_seconds"].as_f64().unwrap_or(0.0) / s["pool_states"].as_f64().unwrap_or(1.0);
                    (b, b * full.qv.num_latents, full.qv.steps as f64, format!("pool {:.0} ms/state", per_state * 1e3))
                }
            };
            let hours = budget * median / 1e3 / 3600.0;
            println!(
                "| {preset:<6} | {name:<9} | {batch:>5} | {rows:>9} | {n:>5} | {median:>9.1} | {p90:>6.1} | {cpu:>6.1} | {:>7.2} | {setup:<17} | {budget:>8.0} steps {hours:>6.2} h |",
                1e3 / median
            );
        }
    }
    let _ = std::fs::remove_dir_all(&out);
}
