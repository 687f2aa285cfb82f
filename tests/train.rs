//! Training: losses, PER, Adam, and each stage learning on tiny data; exact resume.

use std::path::Path;

use candle_core::{DType, Device, Tensor, Var};
use candle_nn::VarMap;
use diar::data::Dataset;
use diar::train::adam::{Adam, AdamConfig};
use diar::train::per::PrioritizedReplay;
use diar::train::checkpoint::load_tensors as load_on;
use diar::train::run_dir::read_metrics;
use diar::train::{Silent, Stages, TrainConfig, TrainOptions};
use rand::SeedableRng;

use crate::common::{arr, assert_close, reference, tensor, values};

#[test]
fn expectile_loss_matches_numpy_reference() {
    let e = &reference()["losses"]["expectile"];
    let got = diar::train::losses::expectile(&tensor(&e["u"]), e["tau"].as_f64().unwrap()).unwrap();
    assert_close("expectile", &values(&got), &arr(&e["value"]).1, 1e-6, 1e-6);
}

#[test]
fn adam_matches_the_closed_form_first_steps() {
    let vm = VarMap::new();
    let w = vm.get(3, "w", candle_nn::Init::Const(1.0), DType::F32, &Device::Cpu).unwrap();
    let mut opt = Adam::new(&vm, AdamConfig { lr: 0.1, ..Default::default() }).unwrap();
    // loss = Σ c·w with c = (1, −2, 3): gradient c; Adam's first step moves each weight by −lr·sign(c).
    let c = Tensor::new(&[1f32, -2.0, 3.0], &Device::Cpu).unwrap();
    opt.backward_step(&(&w * &c).unwrap().sum_all().unwrap()).unwrap();
    assert_close("step 1", &values(&w), &[0.9, 1.1, 0.9], 1e-6, 0.0);
    opt.backward_step(&(&w * &c).unwrap().sum_all().unwrap()).unwrap();
    assert_close("step 2", &values(&w), &[0.8, 1.2, 0.8], 1e-5, 0.0);
    // State round trip.
    let (state, step) = opt.state();
    let mut opt2 = Adam::new(&vm, AdamConfig { lr: 0.1, ..Default::default() }).unwrap();
    opt2.load_state(&state, step).unwrap();
    assert_eq!(opt2.steps(), 2);
    let _ = Var::from_tensor(&w).unwrap();
}

#[test]
fn prioritized_replay_samples_in_proportion_and_weights_correct_it() {
    let mut per = PrioritizedReplay::new(4, 1.0, 1.0);
    per.update(&[0, 1, 2, 3], &[1.0, 1.0, 1.0, 7.0]);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
    let mut counts = [0usize; 4];
    for _ in 0..500 {
        let (idx, w) = per.sample(20, 0.5, &mut rng);
        for (&i, &wi) in idx.iter().zip(&w) {
            counts[i] += 1;
            // w_i = (N·P_i)^−β / max: (4·0.7)^−½ / (4·0.1)^−½ = √(1/7) for item 3, 1 for the rest
            // (every batch of 20 holds a low-priority item).
            let want = if i == 3 { (1.0f32 / 7.0).sqrt() } else { 1.0 };
            assert!((wi - want).abs() < 1e-3, "weight of {i}: {wi} vs {want}");
        }
    }
    let total: usize = counts.iter().sum();
    let p3 = counts[3] as f64 / total as f64;
    assert!((p3 - 0.7).abs() < 0.03, "item 3 drawn {p3}, expected 0.7");
    // Saved priorities restore the same distribution.
    let mut other = PrioritizedReplay::new(4, 1.0, 1.0);
    other.restore(&per.priorities(), per.max_priority());
    assert_eq!(other.priorities(), per.priorities());
}

/// A point mass on a line moving toward x = 1 with noisy actions; reward 1 within 0.1 of it.
pub(crate) fn tiny_dataset() -> Dataset {
    let n = 1500;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
    let (mut obs, mut act, mut rew) = (Vec::new(), Vec::new(), Vec::new());
    let mut timeouts = vec![false; n];
    let (mut x, mut v) = (0.0f32, 0.0f32);
    for t in 0..n {
        if t % 100 == 99 {
            timeouts[t] = true;
        }
        if t % 100 == 0 {
            x = rand::Rng::random_range(&mut rng, -1.0..1.0);
            v = 0.0;
        }
        let a = (2.0 * (1.0 - x) - v + rand::Rng::random_range(&mut rng, -0.3..0.3)).clamp(-1.0, 1.0);
        obs.extend([x, v]);
        act.push(a);
        rew.push(if (x - 1.0).abs() < 0.1 { 1.0 } else { 0.0 });
        v = 0.9 * v + 0.1 * a;
        x += 0.1 * v;
    }
    Dataset::new(2, obs, 1, act, rew, vec![false; n], timeouts).unwrap()
}

fn tiny_config() -> TrainConfig {
    let mut c = TrainConfig::cpu();
    c.name = "tiny".into();
    c.data.horizon = 8;
    let m = &mut c.models;
    m.skill.hidden = 32;
    m.skill.gru_hidden = 16;
    m.aux_denoiser.d_model = 16;
    m.aux_denoiser.heads = 2;
    m.aux_denoiser.layers = 1;
    m.aux_denoiser.ffn = 32;
    m.aux_denoiser_steps = 20;
    m.denoiser.widths = vec![32, 16];
    m.denoiser.time_embed = 32;
    m.denoiser.state_embed = 32;
    m.q.state_embed = 32;
    m.q.latent_embed = 16;
    m.q.hidden = vec![32];
    m.value.state_embed = 32;
    m.value.hidden = vec![32];
    m.schedule.steps = 50;
    c.vae.batch = 32;
    c.vae.max_steps = 60;
    c.vae.eval_every = 30;
    c.vae.checkpoint_every = 30;
    c.diffusion.batch = 64;
    c.diffusion.max_steps = 80;
    c.diffusion.encode_stride = 2;
    c.diffusion.eval_every = 40;
    c.diffusion.checkpoint_every = 40;
    c.qv.batch = 32;
    c.qv.steps = 80;
    c.qv.num_latents = 8;
    c.qv.pool_states = 64;
    c.qv.buffer_stride = 2;
    c.qv.checkpoint_every = 40;
    c.qv.eval_every = 20;
    c.planner.num_samples = 16;
    c
}

/// Trains `stages` of `cfg` on `data` into `out` on the CPU.
fn run(cfg: &TrainConfig, data: &Dataset, out: &Path, stages: Stages, resume: bool) -> diar::Result<diar::bundle::Manifest> {
    let opts = TrainOptions::new(out).dataset_name("tiny").stages(stages).resume(resume);
    diar::train::train(cfg, data, &opts, &mut Silent)
}

fn load_tensors(path: &Path) -> std::collections::HashMap<String, Tensor> {
    load_on(path, &Device::Cpu).unwrap()
}

fn first_last(path: &Path, key: &str) -> (f64, f64) {
    let rows = read_metrics(path).unwrap();
    let vals: Vec<f64> = rows.iter().filter_map(|r| r.get(key).and_then(|v| v.as_f64())).collect();
    assert!(vals.len() >= 4, "{key}: too few entries in {}", path.display());
    let k = (vals.len() / 3).max(1);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    (mean(&vals[..k]), mean(&vals[vals.len() - k..]))
}

#[test]
fn every_stage_learns_on_tiny_data_and_the_bundle_serves() {
    let tmp = tempfile::tempdir().unwrap();
    let data = tiny_dataset();
    let mut cfg = tiny_config();
    cfg.qv.select = diar::train::config::QvSelect::BestValTd;
    let m = run(&cfg, &data, tmp.path(), Stages::All, false).unwrap();
    assert!(m.provenance.notes.starts_with("trained"), "{}", m.provenance.notes);
    for (stage, key) in [("vae", "loss"), ("diffusion", "loss"), ("qv", "loss_q"), ("qv", "val_td")] {
        let (first, last) = first_last(&tmp.path().join(format!("metrics/{stage}.jsonl")), key);
        assert!(last < first, "{stage}: {key} did not fall ({first} -> {last})");
    }
    // Best-val-TD selection: the bundle serves the checkpointed best Q and V.
    let best_q = load_tensors(&tmp.path().join("checkpoints/qv/best-q.safetensors"));
    let served_q = load_tensors(&tmp.path().join("bundle/q.safetensors"));
    for (k, t) in &best_q {
        assert_eq!(values(t), values(&served_q[k]), "{k}");
    }
    // Loss curves: one PNG per stage, a grid of 460×300 panels under a 40-pixel title.
    for stage in ["vae", "diffusion", "qv"] {
        let png = std::fs::read(tmp.path().join(format!("plots/{stage}.png"))).unwrap();
        assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n", "{stage}");
        let (w, h) = (u32::from_be_bytes(png[16..20].try_into().unwrap()), u32::from_be_bytes(png[20..24].try_into().unwrap()));
        assert!(w % 460 == 0 && (h - 40) % 300 == 0 && h > 300, "{stage}: {w}x{h}");
    }
    let bundle = diar::Bundle::load(&tmp.path().join("bundle"), &Device::Cpu).unwrap();
    let planner = std::sync::Arc::new(diar::planner::Planner::from_bundle(bundle).unwrap());
    let mut ep = planner.start_episode(planner.defaults().clone(), 1).unwrap();
    for t in 0..20 {
        let d = ep.act(&[-0.5 + 0.01 * t as f32, 0.0]).unwrap();
        assert!(d.action[0].is_finite());
    }
}

#[test]
fn the_ldcq_target_learns_records_itself_and_resumes_from_its_sampled_table() {
    use diar::train::config::QTarget;
    let data = tiny_dataset();
    let mut cfg = tiny_config();
    cfg.qv.q_target = QTarget::MaxQ;
    // PER's β anneals over `qv.steps`: hold it fixed so that a shorter first run is a prefix.
    cfg.qv.per_beta_end = cfg.qv.per_beta_start;
    let straight = tempfile::tempdir().unwrap();
    run(&cfg, &data, straight.path(), Stages::All, false).unwrap();
    let (first, last) = first_last(&straight.path().join("metrics/qv.jsonl"), "loss_q");
    assert!(last < first, "loss_q did not fall ({first} -> {last})");
    let summary = summary(straight.path());
    assert_eq!(summary["qv"]["q_target"], "max_q");
    let buffer = summary["qv"]["buffer_segments"].as_u64().unwrap() as usize;
    let table = load_tensors(&straight.path().join("checkpoints/qv/next-latents-0000.safetensors"));
    assert_eq!(table["latents"].dims(), [buffer, cfg.qv.num_latents, cfg.models.q.latent_dim]);

    // Stop half-way, resume: the same weights, and the table is read back, not sampled again.
    let split = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(split.path().join("weights")).unwrap();
    for net in ["skill", "denoiser"] {
        let f = format!("weights/{net}.safetensors");
        std::fs::copy(straight.path().join(&f), split.path().join(&f)).unwrap();
    }
    let mut half = cfg.clone();
    half.qv.steps = cfg.qv.checkpoint_every;
    run(&half, &data, split.path(), Stages::Qv, false).unwrap();
    let part = split.path().join("checkpoints/qv/next-latents-0000.safetensors");
    let written = std::fs::metadata(&part).unwrap().modified().unwrap();
    run(&cfg, &data, split.path(), Stages::Qv, true).unwrap();
    assert_eq!(std::fs::metadata(&part).unwrap().modified().unwrap(), written, "the table was sampled again");
    let a = load_tensors(&straight.path().join("weights/q.safetensors"));
    let b = load_tensors(&split.path().join("weights/q.safetensors"));
    for (k, t) in &a {
        assert!(values(t) == values(&b[k]), "{k} differs after the resume");
    }
}

#[test]
fn a_run_seeded_from_a_bundle_trains_stage_3_in_the_bundles_units_and_refuses_mixing() {
    use diar::train::from_bundle::seed_run;
    let data = tiny_dataset();
    let cfg = short_config();
    let first = tempfile::tempdir().unwrap();
    let shipped = run(&cfg, &data, first.path(), Stages::All, false).unwrap();
    let bundle = first.path().join("bundle");

    // Stage 3 again from the bundle alone, on the same data: the same Q and V as the run's own.
    let again = tempfile::tempdir().unwrap();
    let seed = seed_run(&bundle, again.path(), Stages::Qv).unwrap();
    assert_eq!(serde_json::to_value(&seed.config).unwrap(), serde_json::to_value(with_dims(&cfg, &data)).unwrap());
    assert_eq!(seed.statistics.obs_mean, shipped.normalization.obs_mean);
    let opts = TrainOptions::new(again.path()).dataset_name("tiny").stages(Stages::Qv).seeded(&seed);
    let m = diar::train::train(&seed.config, &data, &opts, &mut Silent).unwrap();
    for net in ["skill", "denoiser", "q", "value"] {
        same_tensors(&bundle.join(format!("{net}.safetensors")), &again.path().join(format!("bundle/{net}.safetensors")));
    }
    assert_eq!(summary(again.path())["seeded_from"]["version"], shipped.version.as_str());
    assert!(m.provenance.notes.contains("taken from OUT/weights"), "{}", m.provenance.notes);

    // On data whose statistics differ, the bundle's normalisation is kept, not recomputed.
    let moved = data.observations().iter().enumerate().map(|(i, &v)| if i % 2 == 0 { v + 0.5 } else { v }).collect();
    let other = Dataset::new(2, moved, 1, data.actions().to_vec(), data.rewards().to_vec(), data.terminals().to_vec(), data.timeouts().to_vec()).unwrap();
    let elsewhere = tempfile::tempdir().unwrap();
    let seed = seed_run(&bundle, elsewhere.path(), Stages::Qv).unwrap();
    let opts = TrainOptions::new(elsewhere.path()).dataset_name("moved").stages(Stages::Qv).seeded(&seed);
    let m = diar::train::train(&seed.config, &other, &opts, &mut Silent).unwrap();
    assert_eq!(m.normalization, shipped.normalization);
    assert_ne!(diar::data::Statistics::compute(&other).obs_mean, shipped.normalization.obs_mean);

    // Refused: stage 1 (nothing earlier to seed), a run directory holding another skill, a
    // tampered bundle.
    assert!(seed_run(&bundle, tempfile::tempdir().unwrap().path(), Stages::Vae).is_err());
    let mixed = tempfile::tempdir().unwrap();
    std::fs::create_dir_all(mixed.path().join("weights")).unwrap();
    std::fs::copy(again.path().join("weights/q.safetensors"), mixed.path().join("weights/skill.safetensors")).unwrap();
    let e = seed_run(&bundle, mixed.path(), Stages::Qv).unwrap_err().to_string();
    assert!(e.contains("other skill weights"), "{e}");
    let mut bytes = std::fs::read(bundle.join("denoiser.safetensors")).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(bundle.join("denoiser.safetensors"), &bytes).unwrap();
    let e = seed_run(&bundle, tempfile::tempdir().unwrap().path(), Stages::Qv).unwrap_err().to_string();
    assert!(e.contains("sha256"), "{e}");
}

#[test]
fn awr_weights_match_hand_values() {
    use diar::train::advantage::awr_weights;
    // exp(β·A) capped at 100 (in log space: β·A = 1e4 must not overflow), then scaled to mean 1.
    let w = awr_weights(&[0.0, 0.1, -0.1, 1e3], 10.0, 100.0);
    let raw = [1.0, 1f64.exp(), (-1f64).exp(), 100.0];
    let mean = raw.iter().sum::<f64>() / 4.0;
    for (got, want) in w.iter().zip(raw) {
        assert!((*got as f64 - want / mean).abs() < 1e-6, "{w:?}");
    }
    // β = 0 weighs every pair alike.
    assert_eq!(awr_weights(&[-3.0, 0.5, 7.0], 0.0, 100.0), vec![1.0; 3]);
}

#[test]
fn stage_2_from_a_bundle_weights_its_pairs_by_advantage_only_when_asked() {
    use diar::train::from_bundle::seed_run;
    let data = tiny_dataset();
    let cfg = short_config();
    let first = tempfile::tempdir().unwrap();
    run(&cfg, &data, first.path(), Stages::All, false).unwrap();
    let bundle = first.path().join("bundle");

    let retrain = |out: &Path, edit: &dyn Fn(&mut TrainConfig)| {
        let seed = seed_run(&bundle, out, Stages::Diffusion).unwrap();
        let mut c = seed.config.clone();
        edit(&mut c);
        let opts = TrainOptions::new(out).dataset_name("tiny").stages(Stages::Diffusion).seeded(&seed);
        diar::train::train(&c, &data, &opts, &mut Silent).unwrap();
    };
    // Off (the paper): stage 2 again from the bundle gives the run's own denoiser, bit for bit,
    // and the bundle's Q and V come along, so the new bundle serves.
    let plain = tempfile::tempdir().unwrap();
    retrain(plain.path(), &|_| {});
    for net in ["skill", "denoiser", "q", "value"] {
        same_tensors(&bundle.join(format!("{net}.safetensors")), &plain.path().join(format!("bundle/{net}.safetensors")));
    }
    assert!(summary(plain.path())["diffusion"]["advantage_weights"].is_null());

    // On, with either estimate: another denoiser, the same skill, Q and V, and the weights'
    // statistics recorded.
    for (estimate, name) in [(diar::train::config::AdvantageEstimate::Td, "td"), (diar::train::config::AdvantageEstimate::Q, "q")] {
        let weighted = tempfile::tempdir().unwrap();
        retrain(weighted.path(), &|c| {
            c.diffusion.advantage_temperature = 3.0;
            c.diffusion.advantage = estimate;
        });
        let a = &summary(weighted.path())["diffusion"]["advantage_weights"];
        assert_eq!(a["estimate"], name);
        let ess = a["effective_sample_fraction"].as_f64().unwrap();
        assert!(ess > 0.0 && ess < 1.0, "{a}");
        assert!(a["advantage_std"].as_f64().unwrap() > 0.0, "{a}");
        for net in ["skill", "q", "value"] {
            same_tensors(&bundle.join(format!("{net}.safetensors")), &weighted.path().join(format!("bundle/{net}.safetensors")));
        }
        let (d0, d1) = (load_tensors(&plain.path().join("bundle/denoiser.safetensors")), load_tensors(&weighted.path().join("bundle/denoiser.safetensors")));
        assert!(d0.iter().any(|(k, t)| values(t) != values(&d1[k])), "{name}: the weights changed nothing");
    }

    // Without stage 3's networks the option is refused, naming what is missing.
    let bare = tempfile::tempdir().unwrap();
    run(&cfg, &data, bare.path(), Stages::Vae, false).unwrap();
    let mut c = cfg.clone();
    c.diffusion.advantage_temperature = 1.0;
    let e = run(&c, &data, bare.path(), Stages::Diffusion, false).unwrap_err().to_string();
    assert!(e.contains("q.safetensors") && e.contains("--from-bundle"), "{e}");
    // ... and in a run of every stage, before stage 1 trains.
    let fresh = tempfile::tempdir().unwrap();
    let e = run(&c, &data, fresh.path(), Stages::All, false).unwrap_err().to_string();
    assert!(e.contains("q.safetensors"), "{e}");
    assert!(!fresh.path().join("weights/skill.safetensors").exists());
}

#[test]
fn stage_3_with_a_value_on_some_columns_trains_ships_and_serves_that_value() {
    use candle_core::Module;
    use diar::train::from_bundle::seed_run;
    let data = tiny_dataset();
    let first = tempfile::tempdir().unwrap();
    run(&short_config(), &data, first.path(), Stages::All, false).unwrap();
    let bundle = first.path().join("bundle");

    let out = tempfile::tempdir().unwrap();
    let seed = seed_run(&bundle, out.path(), Stages::Qv).unwrap();
    let mut c = seed.config.clone();
    c.apply_override("models.value.inputs=[0]").unwrap();
    let opts = TrainOptions::new(out.path()).dataset_name("tiny").stages(Stages::Qv).seeded(&seed);
    let m = diar::train::train(&c, &data, &opts, &mut Silent).unwrap();
    assert_eq!(m.networks.value.config.inputs, vec![0]);
    // The bundle loads (the manifest's V config matches its training config and weights), its V
    // reads the position (column 0) only, and stage 3 learned another Q than with the paper's V.
    let b = diar::bundle::Bundle::load(&out.path().join("bundle"), &Device::Cpu).unwrap();
    let v = |rows: &[[f32; 2]]| b.value.forward(&Tensor::new(rows.concat(), &Device::Cpu).unwrap().reshape((rows.len(), 2)).unwrap()).unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(v(&[[0.3, -0.2], [1.0, 0.5]]), v(&[[0.3, 2.0], [1.0, -4.0]]));
    assert_ne!(v(&[[0.3, -0.2]]), v(&[[0.8, -0.2]]));
    assert_eq!(load_tensors(&out.path().join("bundle/value.safetensors"))["state_enc.fc0.weight"].dims()[1], 1);
    let paper = load_tensors(&bundle.join("q.safetensors"));
    let ours = load_tensors(&out.path().join("bundle/q.safetensors"));
    assert!(paper.iter().any(|(k, t)| values(t) != values(&ours[k])), "the value's inputs changed nothing in Q");
}

/// The tiny configuration at 20 steps per stage, evaluated every 10: a run to seed others from.
fn short_config() -> TrainConfig {
    let mut cfg = tiny_config();
    (cfg.vae.max_steps, cfg.diffusion.max_steps, cfg.qv.steps) = (20, 20, 20);
    (cfg.vae.eval_every, cfg.diffusion.eval_every, cfg.qv.eval_every) = (10, 10, 10);
    cfg
}

/// `cfg` with the dimensions training fills in from `data`.
fn with_dims(cfg: &TrainConfig, data: &Dataset) -> TrainConfig {
    let mut c = cfg.clone();
    c.set_dims(data.obs_dim(), data.act_dim());
    c
}

/// The metrics log of `stage` in `dir` without its wall-clock column.
fn logged(dir: &Path, stage: &str) -> Vec<serde_json::Map<String, serde_json::Value>> {
    let mut rows = read_metrics(&dir.join(format!("metrics/{stage}.jsonl"))).unwrap();
    for r in &mut rows {
        r.remove("elapsed_s");
    }
    rows
}

fn summary(dir: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(dir.join("summary.json")).unwrap()).unwrap()
}

/// The step-loop seconds `summary.json` records for `stage`.
fn seconds(dir: &Path, stage: &str) -> f64 {
    summary(dir)[stage]["seconds"].as_f64().unwrap()
}

fn same_tensors(a: &Path, b: &Path) {
    let (a_t, b_t) = (load_tensors(a), load_tensors(b));
    assert_eq!(a_t.len(), b_t.len(), "{}", a.display());
    for (k, t) in &a_t {
        assert_eq!(values(t), values(&b_t[k]), "{}: {k}", a.display());
    }
}

#[test]
fn every_stage_resumed_half_way_logs_the_same_losses_and_weights_as_a_straight_run() {
    let data = tiny_dataset();
    let mut cfg = short_config();
    (cfg.vae.checkpoint_every, cfg.diffusion.checkpoint_every, cfg.qv.checkpoint_every) = (10, 10, 10);
    // PER's β anneals over `qv.steps`: hold it fixed so that a shorter first run is a prefix.
    cfg.qv.per_beta_end = cfg.qv.per_beta_start;
    let mut half = cfg.clone();
    (half.vae.max_steps, half.diffusion.max_steps, half.qv.steps) = (10, 10, 10);
    let straight = tempfile::tempdir().unwrap();
    let split = tempfile::tempdir().unwrap();
    for (stage, name, nets) in [
        (Stages::Vae, "vae", &["skill", "prior"][..]),
        (Stages::Diffusion, "diffusion", &["denoiser"][..]),
        (Stages::Qv, "qv", &["q", "value"][..]),
    ] {
        run(&cfg, &data, straight.path(), stage, false).unwrap();
        run(&half, &data, split.path(), stage, false).unwrap();
        // The half run's checkpoint keeps the step loop's seconds so far...
        let state_path = split.path().join(format!("checkpoints/{name}/state.json"));
        let mut state: serde_json::Value = serde_json::from_slice(&std::fs::read(&state_path).unwrap()).unwrap();
        assert!(state["seconds"].as_f64().unwrap() > 0.0, "{name}: {state}");
        // ...and the resumed run's summary counts them with its own (an hour is written in, so
        // the check does not hang on how long either half took).
        state["seconds"] = 3600.0.into();
        std::fs::write(&state_path, serde_json::to_vec(&state).unwrap()).unwrap();
        run(&cfg, &data, split.path(), stage, true).unwrap();
        let resumed_seconds = seconds(split.path(), name);
        assert!(resumed_seconds > 3600.0, "{name}: {resumed_seconds} s after resuming from a checkpoint of 3600 s");
        // ...and resuming a finished stage trains nothing and keeps the summary it had.
        let before = summary(split.path())[name].clone();
        run(&cfg, &data, split.path(), stage, true).unwrap();
        assert_eq!(summary(split.path())[name], before, "{name}: a finished stage's summary was rewritten");
        let (a, b) = (logged(straight.path(), name), logged(split.path(), name));
        assert_eq!(a.last().unwrap()["step"], 20, "{name}");
        assert_eq!(a, b, "{name}: the resumed run logged other values");
        for net in nets {
            same_tensors(&straight.path().join(format!("weights/{net}.safetensors")), &split.path().join(format!("weights/{net}.safetensors")));
            let latest = format!("checkpoints/{name}/{net}.safetensors");
            same_tensors(&straight.path().join(&latest), &split.path().join(&latest));
        }
    }
}

#[test]
fn the_vae_weight_average_is_validated_kept_served_and_resumed_exactly() {
    let data = tiny_dataset();
    let mut cfg = tiny_config();
    (cfg.vae.max_steps, cfg.vae.eval_every, cfg.vae.checkpoint_every) = (20, 10, 10);
    cfg.vae.ema_decay = 0.9;
    let straight = tempfile::tempdir().unwrap();
    run(&cfg, &data, straight.path(), Stages::Vae, false).unwrap();
    let dir = straight.path();
    assert_eq!(summary(dir)["vae"]["ema_decay"], 0.9);
    // The stage keeps the average of its best evaluation, not the live weights of that step.
    let best_step = summary(dir)["vae"]["best_step"].as_u64().unwrap();
    let kept = load_tensors(&dir.join("weights/skill.safetensors"));
    let best_avg = load_tensors(&dir.join("checkpoints/vae/best-ema-skill.safetensors"));
    let best_live = load_tensors(&dir.join("checkpoints/vae/best-skill.safetensors"));
    assert_eq!(kept.len(), best_avg.len());
    let mut differs = 0;
    for (k, t) in &kept {
        assert_eq!(values(t), values(&best_avg[k]), "{k}: not the average of step {best_step}");
        differs += usize::from(values(t) != values(&best_live[k]));
    }
    assert!(differs > kept.len() / 2, "the average equals the live weights in {} of {} tensors", kept.len() - differs, kept.len());
    assert!(!dir.join("weights/ema-skill.safetensors").exists(), "the average was also saved under its checkpoint name");
    // The bundle serves it.
    let served = load_tensors(&dir.join("bundle/skill.safetensors"));
    for (k, t) in &kept {
        assert_eq!(values(t), values(&served[k]), "{k}");
    }
    // The validation loss scores the average: without it, the same seed logs other values.
    let mut live_cfg = cfg.clone();
    live_cfg.vae.ema_decay = 0.0;
    let live = tempfile::tempdir().unwrap();
    run(&live_cfg, &data, live.path(), Stages::Vae, false).unwrap();
    let val = |d: &Path| logged(d, "vae").iter().filter_map(|r| r.get("val_loss").and_then(|v| v.as_f64())).collect::<Vec<_>>();
    let (with, without) = (val(dir), val(live.path()));
    assert_eq!(with.len(), 2);
    assert!(with.iter().zip(&without).all(|(a, b)| a != b), "{with:?} vs {without:?}");
    // The training losses are the live model's, the same with or without the average.
    let loss = |d: &Path| logged(d, "vae").iter().filter_map(|r| r.get("loss").and_then(|v| v.as_f64())).collect::<Vec<_>>();
    assert_eq!(loss(dir), loss(live.path()));
    // The average follows the live weights at the rate its decay sets: with one evaluation at the
    // last step (so best = last), a faster decay ends nearer the last live weights.
    let dist = |avg: &Path, live: &Path| {
        let (a, l) = (load_tensors(avg), load_tensors(live));
        a.iter().map(|(k, t)| values(t).iter().zip(values(&l[k])).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>()).sum::<f64>()
    };
    let mut gaps = Vec::new();
    for decay in [0.9, 0.5] {
        let mut c = cfg.clone();
        (c.vae.eval_every, c.vae.ema_decay) = (20, decay);
        let d = tempfile::tempdir().unwrap();
        run(&c, &data, d.path(), Stages::Vae, false).unwrap();
        gaps.push(dist(&d.path().join("weights/skill.safetensors"), &d.path().join("checkpoints/vae/skill.safetensors")));
    }
    assert!(gaps[1] > 0.0 && gaps[1] < gaps[0], "distance to the last live weights at decay 0.9 / 0.5: {gaps:?}");
    // Stopped half-way and resumed, the average is the straight run's.
    let mut half = cfg.clone();
    half.vae.max_steps = 10;
    let split = tempfile::tempdir().unwrap();
    run(&half, &data, split.path(), Stages::Vae, false).unwrap();
    run(&cfg, &data, split.path(), Stages::Vae, true).unwrap();
    for f in ["weights/skill.safetensors", "checkpoints/vae/ema-skill.safetensors", "checkpoints/vae/skill.safetensors"] {
        same_tensors(&dir.join(f), &split.path().join(f));
    }
}

#[test]
fn policy_state_noise_reaches_only_the_policy_decoder_and_resumes_exactly() {
    let data = tiny_dataset();
    let config = |noise: f64, steps: u64, lr: f64| {
        let mut c = tiny_config();
        (c.vae.max_steps, c.vae.eval_every, c.vae.checkpoint_every) = (steps, steps.min(10), steps.min(10));
        (c.vae.adam.lr, c.vae.policy_state_noise) = (lr, noise);
        c
    };
    let train = |c: &TrainConfig| {
        let d = tempfile::tempdir().unwrap();
        run(c, &data, d.path(), Stages::Vae, false).unwrap();
        d
    };
    let column = |d: &Path, key: &str| logged(d, "vae").iter().filter_map(|r| r.get(key).and_then(|v| v.as_f64())).collect::<Vec<_>>();
    let lr = tiny_config().vae.adam.lr;
    // One step from the same weights, batch and latent (the noise is drawn after z): only the
    // action term moves.
    let (clean, noisy) = (train(&config(0.0, 1, lr)), train(&config(0.5, 1, lr)));
    for term in ["kl", "state_nll"] {
        assert_eq!(column(clean.path(), term), column(noisy.path(), term), "{term} moved with noise on the policy's states");
    }
    assert_ne!(column(clean.path(), "action_nll"), column(noisy.path(), "action_nll"), "the policy's states carried no noise");
    assert_eq!(summary(noisy.path())["vae"]["policy_state_noise"], 0.5);
    assert_eq!(summary(clean.path())["vae"]["policy_state_noise"], 0.0);
    // Validation is scored without the noise: with a step too small to move an f32 weight the two
    // runs hold the same weights throughout, so their validation losses agree exactly while
    // their training action terms do not.
    let (clean, noisy) = (train(&config(0.0, 10, 1e-30)), train(&config(0.5, 10, 1e-30)));
    assert_eq!(column(clean.path(), "val_loss").len(), 1);
    assert_eq!(column(clean.path(), "val_loss"), column(noisy.path(), "val_loss"), "validation saw the noise");
    assert_ne!(column(clean.path(), "action_nll"), column(noisy.path(), "action_nll"));
    // Trained for real, the noise changes the model; stopped half-way and resumed, the noisy run
    // is the straight one.
    let (clean, noisy) = (train(&config(0.0, 20, lr)), train(&config(0.5, 20, lr)));
    assert_ne!(column(clean.path(), "val_loss"), column(noisy.path(), "val_loss"));
    let split = train(&config(0.5, 10, lr));
    run(&config(0.5, 20, lr), &data, split.path(), Stages::Vae, true).unwrap();
    same_tensors(&noisy.path().join("weights/skill.safetensors"), &split.path().join("weights/skill.safetensors"));
    assert_eq!(logged(noisy.path(), "vae"), logged(split.path(), "vae"));
}

#[test]
fn every_impossible_setting_is_refused_before_any_work_naming_its_field() {
    // Overrides refused naming their own key...
    let own_key = [
        "name=two words", "data.horizon=0", "data.gamma=1.5", "data.val_fraction=1.0", "data.val_fraction=-0.1",
        "models.q.latent_dim=7", "models.value.obs_dim=3", "models.skill.horizon=9", "models.skill.latent_dim=0",
        "models.aux_denoiser_steps=0", "vae.batch=0", "vae.epochs=0", "vae.eval_every=0", "vae.checkpoint_every=0",
        "vae.adam.lr=0", "vae.adam.beta2=1", "vae.ema_decay=1", "vae.ema_decay=-0.1", "vae.policy_state_noise=-0.1", "diffusion.batch=0", "diffusion.eval_every=0",
        "diffusion.checkpoint_every=0", "diffusion.drop_prob=2", "diffusion.encode_stride=0", "qv.steps=0",
        "qv.batch=0", "qv.eval_every=0", "qv.checkpoint_every=0", "qv.expectile=1", "qv.num_latents=0",
        "qv.buffer_stride=0", "planner.num_samples=0",
    ];
    // ...and ones refused naming the network, schedule or sampler they break.
    let part = [
        ("models.aux_denoiser", "models.aux_denoiser.heads=3"),
        ("models.denoiser", "models.denoiser.widths=[]"),
        ("models.schedule", "models.schedule.steps=1"),
        ("models.value.inputs", "models.value.inputs=[0,99]"),
        ("models.value.inputs", "models.value.inputs=[1,1]"),
        ("qv.sampler", r#"qv.sampler={"kind":"ddim","steps":0,"eta":0.0,"extra_steps":0}"#),
    ];
    let cases = own_key.iter().map(|o| (o.split('=').next().unwrap(), *o)).chain(part);
    let data = tiny_dataset();
    let mut good = tiny_config();
    good.set_dims(data.obs_dim(), data.act_dim());
    good.validate().unwrap();
    TrainConfig::paper().validate().unwrap();
    TrainConfig::cpu().validate().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    for (field, edit) in cases {
        let mut c = good.clone();
        c.apply_override(edit).unwrap();
        let e = c.validate().unwrap_err();
        assert!(matches!(&e, diar::Error::InvalidInput { field: f, .. } if f == field), "{edit}: {e}");
        assert!(e.to_string().contains(field), "{edit}: {e}");
        // `train` refuses it before writing anything (the dimensions it fills in from the dataset
        // are the only ones it may change).
        if !field.ends_with("_dim") && !field.ends_with("horizon") || field == "data.horizon" {
            let out = tmp.path().join(edit.replace(['/', '"', '{', '}', ' '], "_"));
            let e = run(&c, &data, &out, Stages::All, false).unwrap_err();
            assert!(e.to_string().contains(field), "{edit}: {e}");
            assert!(!out.exists(), "{edit}: the run directory was created");
        }
    }
    let mut c = good.clone();
    c.data.val_fraction = f64::NAN;
    assert!(c.validate().unwrap_err().to_string().contains("data.val_fraction"));
    let mut c = good.clone();
    c.data.reward_shift = f64::NEG_INFINITY;
    assert!(c.validate().unwrap_err().to_string().contains("data.reward_shift"));
    for (temperature, max_weight, field) in [(-1.0, 100.0, "diffusion.advantage_temperature"), (f64::NAN, 100.0, "diffusion.advantage_temperature"), (1.0, 0.5, "diffusion.advantage_max_weight")] {
        let mut c = good.clone();
        (c.diffusion.advantage_temperature, c.diffusion.advantage_max_weight) = (temperature, max_weight);
        assert!(c.validate().unwrap_err().to_string().contains(field), "{temperature} {max_weight}");
    }
    // A valid horizon longer than the dataset leaves no segment to train on.
    let mut c = good.clone();
    c.data.horizon = data.len() + 1;
    let out = tmp.path().join("long-horizon");
    let e = run(&c, &data, &out, Stages::All, false).unwrap_err();
    assert!(matches!(&e, diar::Error::InvalidInput { field, .. } if field == "data.horizon"), "{e}");
    assert!(!out.exists(), "the run directory was created");
    // A network the bundle manifest would refuse is refused before stage 1, not after it.
    let mut c = good.clone();
    c.models.skill.hidden = 1 << 17;
    let out = tmp.path().join("oversized");
    let e = run(&c, &data, &out, Stages::All, false).unwrap_err();
    assert!(e.to_string().contains("networks.skill.config.hidden"), "{e}");
    assert!(!out.exists(), "the run directory was created");
}

#[test]
fn a_loss_that_overflows_is_reported_as_divergence_with_its_stage_and_step() {
    let ok = tiny_dataset();
    // Actions of 1e30: the policy's Gaussian log-likelihood overflows f32 at the first step.
    let huge: Vec<f32> = ok.actions().iter().map(|a| a * 1e30).collect();
    let (obs, rew) = (ok.observations().to_vec(), ok.rewards().to_vec());
    let data = Dataset::new(2, obs, 1, huge, rew, ok.terminals().to_vec(), ok.timeouts().to_vec()).unwrap();
    let tmp = tempfile::tempdir().unwrap();
    match run(&tiny_config(), &data, tmp.path(), Stages::Vae, false) {
        Err(diar::Error::Diverged { stage: "vae", what, value, step: 1 }) => assert!(what == "loss" && !value.is_finite()),
        other => panic!("expected divergence at step 1, got {:?}", other.map(|m| m.provenance.notes)),
    }
}

#[test]
fn overrides_and_presets_resolve() {
    let mut c = TrainConfig::paper();
    assert_eq!((c.vae.adam.lr, c.diffusion.epochs, c.qv.num_latents, c.models.schedule.steps), (5e-5, 450.0, 500, 500));
    c.apply_override("qv.steps=123").unwrap();
    c.apply_override("data.split=cut_at_timeouts").unwrap();
    assert_eq!(c.qv.steps, 123);
    assert_eq!(c.data.split, diar::train::config::Split::CutAtTimeouts);
    assert!(c.apply_override("qv.nope=1").is_err());
    assert!(c.apply_override("qv.steps=\"many\"").is_err());
    assert!(TrainConfig::preset("cpu").is_some() && TrainConfig::preset("gpu").is_none());
    // The AntMaze and Kitchen presets differ from theirs only in H = 20, the cut at time-outs and the name.
    for (name, base) in [
        ("cpu-antmaze", TrainConfig::cpu()),
        ("paper-antmaze", TrainConfig::paper()),
        ("cpu-kitchen", TrainConfig::cpu()),
        ("paper-kitchen", TrainConfig::paper()),
    ] {
        let mut a = TrainConfig::preset(name).unwrap();
        assert_eq!((a.data.horizon, a.data.split), (20, diar::train::config::Split::CutAtTimeouts));
        a.data = base.data.clone();
        a.name = base.name.clone();
        assert_eq!(serde_json::to_value(&a).unwrap(), serde_json::to_value(&base).unwrap(), "{name}");
    }
    assert!(TrainConfig::PRESETS.iter().all(|p| TrainConfig::preset(p).is_some()));
    assert_eq!(TrainConfig::preset("cpu-kitchen").unwrap().name, "diar-kitchen");
}

#[test]
fn every_leaf_key_is_an_override_that_round_trips() {
    // `diar train --<key> VALUE` is generated from `leaf_keys`: each key must be accepted by
    // `apply_override` and setting a preset's value onto the other preset must reproduce it.
    let paper = TrainConfig::paper();
    let keys = paper.leaf_keys();
    assert!(keys.len() > 60, "only {} keys", keys.len());
    assert!(keys.windows(2).all(|w| w[0].0 < w[1].0), "keys are sorted and unique");
    assert!(keys.iter().any(|(k, v)| k == "qv.sampler" && v["kind"] == "ddpm"), "a sampler is one key");
    let mut c = TrainConfig::cpu();
    for (k, v) in &keys {
        c.apply_override(&format!("{k}={v}")).unwrap_or_else(|e| panic!("{k}: {e}"));
    }
    assert_eq!(c.leaf_keys(), keys);
}
