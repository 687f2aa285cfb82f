//! What resumable episodes cost, on a shipped bundle (default `models/maze2d-umaze`, its default
//! options): one episode per setting is stepped through the server's own code path (the planner's
//! step, then [`EpisodeEntry::record`], which seals the token of a resumable episode), and per step
//! the bench times
//! - the step itself (`Episode::act`), for scale;
//! - `record` of a plain episode (what every step paid before resume tokens existed; the token
//!   code is one `Option` check) and of a resumable one (snapshot + protobuf + HMAC-SHA256);
//! - opening and restoring a token (`Resumer::open` + `convert::restore`: what ResumeEpisode
//!   costs, without the table);
//!
//! and reports the token sizes. Settings: the default options, and `reuse_steps = 5` (whose
//! tokens carry the kept latents). Medians and p99 over the steps, with ratios.
//!
//! `cargo bench -p diar-server --bench resume [-- --bundle DIR] [-- --steps N]`

use std::path::PathBuf;
use std::sync::Arc;
use std::time::{Duration, Instant};

use diar_server::convert;
use diar_server::episodes::{EpisodeEntry, EpisodeStore, StepOutcome, lock};
use diar_server::metrics::Metrics;
use diar_server::registry::{LoadedModel, load_model};
use diar_server::resume::{ResumeKey, Resumer};

fn arg(name: &str) -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter().position(|a| a == name).and_then(|i| args.get(i + 1).cloned())
}

/// (p50, p99) in microseconds.
fn pct(mut v: Vec<Duration>) -> (f64, f64) {
    v.sort();
    let us = |d: Duration| d.as_secs_f64() * 1e6;
    let p = |q: f64| us(v[((v.len() as f64 - 1.0) * q).round() as usize]);
    (p(0.5), p(0.99))
}

/// Observation of step `t` inside the umaze's free space (a slow walk).
fn obs(t: usize, dim: usize) -> Vec<f32> {
    let x = t as f32 * 0.05;
    let base = [1.0 + 0.5 * x.sin(), 1.0 + 0.8 * (0.7 * x).cos(), 0.3 * x.cos(), -0.3 * x.sin()];
    (0..dim).map(|i| base[i % 4]).collect()
}

struct Row {
    setting: &'static str,
    act: (f64, f64),
    record_plain: (f64, f64),
    record_resumable: (f64, f64),
    restore: (f64, f64),
    bytes: (usize, usize, usize),
}

/// Steps one plain and one resumable episode (same seed, same observations) for `steps` steps.
fn measure(model: &Arc<LoadedModel>, resumer: &Arc<Resumer>, setting: &'static str, reuse: u32, steps: usize) -> Row {
    let store = EpisodeStore::new(8, Duration::from_secs(600), Metrics::new().unwrap());
    let mut options = model.planner.defaults().clone();
    options.revaluation.reuse_steps = reuse;
    let plain = store.start(Arc::clone(model), options.clone(), 1, None).unwrap();
    let resumable = store.start(Arc::clone(model), options, 1, Some(Arc::clone(resumer))).unwrap();
    let dim = model.card().obs_dim;
    let (mut act, mut rec_plain, mut rec_res, mut restore, mut sizes) = (vec![], vec![], vec![], vec![], vec![]);
    for t in 0..steps {
        let o = obs(t, dim);
        for (entry, times) in [(&plain, &mut rec_plain), (&resumable, &mut rec_res)] {
            let out = step(entry, &o, &mut act);
            let mut core = lock(&entry.core);
            let t0 = Instant::now();
            let out = entry.record(&mut core, &o, out);
            times.push(t0.elapsed());
            if let Some(token) = out.resume_token {
                sizes.push(token.len());
                let t0 = Instant::now();
                let state = resumer.open(&token).unwrap();
                let restored = convert::restore(model, state, &token).unwrap();
                restore.push(t0.elapsed());
                assert_eq!(restored.episode.snapshot(), core.episode.snapshot(), "a token restores its state");
            }
        }
    }
    sizes.sort();
    let bytes = (sizes[0], sizes[sizes.len() / 2], sizes[sizes.len() - 1]);
    Row {
        setting,
        act: pct(act),
        record_plain: pct(rec_plain),
        record_resumable: pct(rec_res),
        restore: pct(restore),
        bytes,
    }
}

/// The planner's step, timed into `times`; the outcome `record` takes.
fn step(entry: &EpisodeEntry, o: &[f32], times: &mut Vec<Duration>) -> StepOutcome {
    let mut core = lock(&entry.core);
    let t0 = Instant::now();
    let decision = core.episode.act(o).unwrap();
    times.push(t0.elapsed());
    StepOutcome {
        step: core.next_step() - 1,
        decision,
        server_time: Duration::ZERO,
        queue_time: Duration::ZERO,
        batch_size: 1,
        replayed: false,
        resume_token: None,
    }
}

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    let dir = arg("--bundle").map(PathBuf::from).unwrap_or_else(|| root.join("models/maze2d-umaze"));
    let steps: usize = arg("--steps").and_then(|s| s.parse().ok()).unwrap_or(300);
    let model = Arc::new(load_model(&dir, true, &candle_core::Device::Cpu).expect("load the bundle"));
    let resumer = Arc::new(Resumer::new(ResumeKey::new(&[42; 32]).unwrap(), Duration::from_secs(3600), Metrics::new().unwrap()));
    println!(
        "resume tokens on {} ({}), {steps} steps per setting, {} rayon threads",
        model.name,
        model.version,
        rayon::current_num_threads()
    );
    println!();
    println!("| setting | step p50 / p99 µs | record, plain p50 / p99 µs | record, resumable p50 / p99 µs | token cost / step p50 | open + restore p50 / p99 µs | token bytes min / median / max |");
    println!("|---|---|---|---|---|---|---|");
    for (setting, reuse) in [("defaults", 0), ("reuse_steps = 5", 5)] {
        let r = measure(&model, &resumer, setting, reuse, steps);
        let cost = r.record_resumable.0 - r.record_plain.0;
        println!(
            "| {} | {:.1} / {:.1} | {:.2} / {:.2} | {:.2} / {:.2} | {:.2} µs ({:.2} % of the step) | {:.1} / {:.1} | {} / {} / {} |",
            r.setting,
            r.act.0,
            r.act.1,
            r.record_plain.0,
            r.record_plain.1,
            r.record_resumable.0,
            r.record_resumable.1,
            cost,
            100.0 * cost / r.act.0,
            r.restore.0,
            r.restore.1,
            r.bytes.0,
            r.bytes.1,
            r.bytes.2,
        );
    }
}
