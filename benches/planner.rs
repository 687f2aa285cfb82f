//! Planner benchmark on a shipped bundle (default `models/maze2d-large`), per thread count:
//! - a plain `act` (no re-plan: V(s_now) + π(s, z*));
//! - a re-plan (n latents, the bundle's DDIM-10, Q ranking, ŝ_{t+H}, V) on the candle networks
//!   and on the fused CPU path (`diar::fused`), for one state × n = 500 and for 20 states × 100
//!   (one evaluation call of 20 envs);
//! - the plain-GEMM floor: only the GEMMs each latent row of that re-plan meets, as `gemm`-crate
//!   products on the same rayon pool;
//! - PyTorch's time for the same networks and batch, and numpy's / torch's plain-GEMM floor,
//!   measured in the same run by `scripts/torch_replan.py` (skipped, with a note, when the Python
//!   given by `DIAR_BENCH_PYTHON`, default `python3`, has no torch).
//!
//! - the same re-plans with Q-ascent (10 gradient steps on min(Q1, Q2) per candidate), its
//!   gradient on the fused path and by candle's autograd.
//!
//! Then the goals of issue #19 item 1 against those numbers.
//!
//! `cargo bench --bench planner [-- --quick] [-- --threads 1,2] [-- --bundle DIR] [-- --fused-only]`

use std::process::Command;
use std::time::{Duration, Instant};

use candle_core::Device;
use diar::Bundle;
use diar::planner::{EpisodeOptions, Mode, Planner, QAscent};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

#[derive(Clone, Copy)]
struct Stat {
    p50: f64,
    p99: f64,
}

fn stat(mut v: Vec<Duration>) -> Stat {
    v.sort();
    let ms = |d: Duration| d.as_secs_f64() * 1e3;
    let p = |q: f64| ms(v[((v.len() as f64 - 1.0) * q).round() as usize]);
    Stat { p50: p(0.5), p99: p(0.99) }
}

fn time(reps: usize, mut f: impl FnMut()) -> Stat {
    f();
    stat((0..reps).map(|_| {
        let t = Instant::now();
        f();
        t.elapsed()
    }).collect())
}

/// Plain GEMMs `X (rows, in) · W (in, out)` for every shape, on the current rayon pool.
fn gemm_floor(rows: usize, shapes: &[(usize, usize)], reps: usize) -> Stat {
    let mats: Vec<(Vec<f32>, Vec<f32>, Vec<f32>)> = shapes
        .iter()
        .map(|&(i, o)| (vec![0.5f32; rows * i], vec![0.25f32; i * o], vec![0f32; rows * o]))
        .collect();
    let mut mats = mats;
    let threads = rayon::current_num_threads();
    time(reps, || {
        for ((x, w, y), &(i, o)) in mats.iter_mut().zip(shapes) {
            // SAFETY: x is rows × i, w is i × o, y is rows × o, row-major.
            unsafe {
                gemm::gemm(rows, o, i, y.as_mut_ptr(), 1, o as isize, false, x.as_ptr(), 1, i as isize, w.as_ptr(), 1, o as isize, 0.0, 1.0, false, false, false, if threads > 1 { gemm::Parallelism::Rayon(threads) } else { gemm::Parallelism::None });
            }
        }
    })
}

fn torch(python: &str, bundle: &str, threads: usize, states: usize, n: usize, reps: usize) -> Result<serde_json::Value, String> {
    let out = Command::new(python)
        .args(["scripts/torch_replan.py", "--bundle", bundle, "--threads", &threads.to_string()])
        .args(["--states", &states.to_string(), "--n", &n.to_string(), "--reps", &reps.to_string()])
        .output()
        .map_err(|e| format!("{python}: {e}"))?;
    if !out.status.success() {
        let err = String::from_utf8_lossy(&out.stderr);
        return Err(err.lines().last().unwrap_or("failed").to_string());
    }
    serde_json::from_slice(&out.stdout).map_err(|e| e.to_string())
}

fn row(threads: usize, what: &str, s: Stat, gflop: Option<f64>, base: Option<f64>) {
    let rate = gflop.map_or("-".into(), |g| format!("{:.1}", g / (s.p50 / 1e3)));
    let ratio = base.map_or("-".into(), |b| format!("{:.2}x", s.p50 / b));
    println!("| {threads} | {what:<44} | {:>9.3} | {:>9.3} | {rate:>7} | {ratio:>8} |", s.p50, s.p99);
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    // Only the fused rows (for profiling: `perf record … --fused-only`).
    let fused_only = std::env::args().any(|a| a == "--fused-only");
    let dir = arg("--bundle").unwrap_or_else(|| format!("{}/models/maze2d-large", env!("CARGO_MANIFEST_DIR")));
    let threads: Vec<usize> = arg("--threads").unwrap_or_else(|| "1,2".into()).split(',').map(|t| t.parse().expect("--threads 1,2")).collect();
    let python = std::env::var("DIAR_BENCH_PYTHON").unwrap_or_else(|_| "python3".into());
    let reps = if quick { 10 } else { 40 };

    let bundle = Bundle::load(std::path::Path::new(&dir), &Device::Cpu).expect("load the bundle");
    let shapes_of = |evals: usize| bundle.fused.as_ref().expect("a CPU bundle has fused networks").per_latent_gemms(evals);
    let m = bundle.manifest.clone();
    let evals = m.planner.sampler.network_evaluations(&bundle.schedule);
    let shapes = shapes_of(evals);
    let flops_row: f64 = shapes.iter().map(|&(i, o)| 2.0 * (i * o) as f64).sum();
    let fused = std::sync::Arc::new(Planner::from_bundle(bundle.clone()).unwrap());
    let candle = Planner::from_bundle(bundle.without_fused()).unwrap();

    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("bundle {} ({}), sampler {:?}, {evals} denoiser calls per re-plan", m.name, m.version, m.planner.sampler);
    println!("per-latent GEMM work {:.3} MFLOP; load average {}", flops_row / 1e6, load.split_whitespace().take(3).collect::<Vec<_>>().join(" "));
    println!();
    println!("| threads | operation | p50 ms | p99 ms | GFLOP/s | vs fused |");
    println!("|---|---|---|---|---|---|");

    let obs = [1.0f32, 2.0, 0.1, -0.1];
    let mut goals = Vec::new();
    for &t in &threads {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(t).build().unwrap();
        pool.install(|| {
            // A plain act: the plan exists and the check passes (no-revaluation mode never re-plans
            // before the horizon).
            let mut opts: EpisodeOptions = fused.defaults().clone();
            opts.mode = Mode::NoRevaluation;
            let mut ep = fused.start_episode(opts, 0).unwrap();
            ep.act(&obs).unwrap();
            let mut times = Vec::new();
            while times.len() < reps * 50 {
                let t0 = Instant::now();
                let d = ep.act(&obs).unwrap();
                if d.replanned.is_none() {
                    times.push(t0.elapsed());
                }
            }
            row(t, "act, no re-plan (V + pi)", stat(times), None, None);

            for (k, n) in [(1usize, 500usize), (20, 100)] {
                let mut o = fused.defaults().clone();
                o.num_samples = n;
                let states: Vec<[f32; 4]> = (0..k).map(|i| [obs[0] + i as f32 * 0.1, obs[1], obs[2], obs[3]]).collect();
                let refs: Vec<&[f32]> = states.iter().map(|s| s.as_slice()).collect();
                let seeds: Vec<u64> = (0..k as u64).collect();
                let gflop = flops_row * (k * n) as f64 / 1e9;
                let f = time(reps, || drop(fused.plan(&refs, &o, &seeds).unwrap()));
                let label = |w: &str| format!("re-plan {k} x n={n}, {w}");
                row(t, &label("fused"), f, Some(gflop), Some(f.p50));
                if fused_only {
                    continue;
                }
                let c = time(reps.min(20), || drop(candle.plan(&refs, &o, &seeds).unwrap()));
                let floor = gemm_floor(k * n, &shapes, reps);
                row(t, &label("candle"), c, Some(gflop), Some(f.p50));
                row(t, &label("GEMM floor (gemm crate)"), floor, Some(gflop), Some(f.p50));
                let mut floor_best = floor.p50;
                let mut torch_best = None;
                match torch(&python, &dir, t, k, n, reps.min(20)) {
                    Ok(j) => {
                        for (key, what) in [("torch_mirror", "PyTorch, mirror"), ("torch_split", "PyTorch, split as fused"), ("gemm_numpy", "GEMM floor (numpy)"), ("gemm_torch", "GEMM floor (torch.mm)")] {
                            let s = Stat { p50: j[key]["p50"].as_f64().unwrap_or(f64::NAN), p99: j[key]["p99"].as_f64().unwrap_or(f64::NAN) };
                            row(t, &label(what), s, Some(gflop), Some(f.p50));
                            if key.starts_with("gemm") {
                                floor_best = floor_best.min(s.p50);
                            } else {
                                torch_best = Some(torch_best.map_or(s.p50, |b: f64| b.min(s.p50)));
                            }
                        }
                    }
                    Err(e) => println!("| {t} | {} | PyTorch not measured: {e} | | | |", label("PyTorch")),
                }
                if k == 1 {
                    goals.push((t, f.p50, torch_best, floor_best));
                }
                // Q-ascent (`planner.q_ascent`, 10 steps): the same re-plan with each candidate
                // climbed on min(Q1, Q2); the gradient on the fused path and by candle's autograd.
                let mut qa = o.clone();
                qa.q_ascent = QAscent { steps: 10, step_size: 0.4, ..Default::default() };
                let fa = time(reps.min(20), || drop(fused.plan(&refs, &qa, &seeds).unwrap()));
                row(t, &label("Q-ascent 10 steps, fused"), fa, None, Some(f.p50));
                let ca = time(reps.min(5), || drop(candle.plan(&refs, &qa, &seeds).unwrap()));
                row(t, &label("Q-ascent 10 steps, candle autograd"), ca, None, Some(f.p50));
            }
        });
    }
    println!();
    println!("Goals (issue #19 item 1; one state, n = 500, the bundle's sampler):");
    println!("| threads | fused p50 ms (<= 25) | / best PyTorch (<= 0.8) | / best GEMM floor (<= 2.5) |");
    println!("|---|---|---|---|");
    for (t, f, tb, fl) in goals {
        let vs_torch = tb.map_or("not measured".into(), |b| format!("{:.2}", f / b));
        println!("| {t} | {f:.2} | {vs_torch} | {:.2} |", f / fl);
    }
}
