//! `diar`: train DIAR models and inspect bundles.
//!
//! ```text
//! diar train {vae|diffusion|qv|all|iql|td3bc} --dataset FILE.hdf5 --out RUN_DIR [--preset paper|cpu|paper-antmaze|cpu-antmaze|paper-kitchen|cpu-kitchen]
//!            [--from-bundle BUNDLE_DIR] [--config train.toml] [--resume] [--seed S] [--device cpu|cuda[:N]]
//!            [--KEY VALUE]... [--set KEY=VALUE]...
//! diar config [--preset P] [--config train.toml] [--KEY VALUE]... [--set ...] [--format json|toml]
//!                                               print the resolved, checked configuration (JSON)
//!                                               (`iql` and `td3bc` train the action-level
//!                                               baselines, keys `baseline.*`, into an action bundle)
//! diar plot RUN_DIR                             redraw RUN_DIR/plots/<stage>.png from the metrics logs
//! diar inspect BUNDLE_DIR [--device ...]        verify a bundle and print its manifest summary
//! ```
//!
//! `--from-bundle` (stages `diffusion` and `qv`) starts from a bundle instead of a preset: its
//! earlier stages' networks, its training configuration and its normalisation (see
//! `diar::train::from_bundle`); `--config`, the per-key flags and `--set` apply on top.
//!
//! `--device` defaults to the environment variable `DIAR_DEVICE`, else `cpu`.

use std::path::PathBuf;
use std::time::Duration;

use anyhow::{Context, Result, bail};
use clap::{Arg, ArgMatches, CommandFactory, FromArgMatches, Parser, Subcommand, ValueEnum};
use diar::DeviceChoice;
use diar::train::config::BaselineAlgorithm;
use diar::train::{Progress, Stages, TrainConfig, TrainOptions};
use indicatif::{ProgressBar, ProgressStyle};

#[derive(Parser)]
#[command(name = "diar", version, about = "Train DIAR models and inspect bundles")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Clone, Copy, ValueEnum)]
enum StageArg {
    Vae,
    Diffusion,
    Qv,
    All,
    /// The IQL baseline (action level; `baseline.*` keys).
    Iql,
    /// The TD3+BC baseline (action level; `baseline.*` keys).
    Td3bc,
}

#[derive(clap::Args)]
struct ConfigArgs {
    /// Hyper-parameter preset [default: cpu].
    #[arg(long, value_parser = TrainConfig::PRESETS)]
    preset: Option<String>,
    /// TOML file overriding the preset (any subset of the keys `diar config` prints).
    #[arg(long)]
    config: Option<PathBuf>,
    /// Seed of every random choice.
    #[arg(long)]
    seed: Option<u64>,
    /// Bundle name (default: derived from the dataset file name).
    #[arg(long)]
    name: Option<String>,
    /// Override any hyper-parameter: `--set qv.steps=5000 --set vae.adam.lr=1e-4` (the same as
    /// `--qv.steps 5000 --vae.adam.lr 1e-4`).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// The per-key flags given (`--vae.adam.lr 1e-4` → `vae.adam.lr=1e-4`), applied before `--set`.
    #[arg(skip)]
    key_flags: Vec<String>,
}

#[derive(clap::Args)]
struct DeviceArgs {
    /// Compute device: cpu, cuda or cuda:N (CUDA needs a build with `--features cuda`).
    #[arg(long, env = "DIAR_DEVICE", default_value = "cpu", value_name = "cpu|cuda[:N]")]
    device: DeviceChoice,
}

#[derive(Clone, Copy, ValueEnum)]
enum Format {
    Json,
    Toml,
}

/// The hyper-parameter keys that get a flag of their own (`seed` and `name` have theirs above).
fn flag_keys() -> impl Iterator<Item = (String, serde_json::Value)> {
    TrainConfig::paper().leaf_keys().into_iter().filter(|(k, _)| k != "seed" && k != "name")
}

/// One flag per hyper-parameter, `--<dotted key> VALUE`, named like the TOML keys; the help
/// shows both presets' values. Listed under `--help`, not `-h`.
fn hyper_parameter_flags() -> Vec<Arg> {
    let cpu: std::collections::HashMap<String, serde_json::Value> = TrainConfig::cpu().leaf_keys().into_iter().collect();
    flag_keys()
        .map(|(key, paper)| {
            let cpu = cpu.get(&key).map(|v| v.to_string()).unwrap_or_default();
            Arg::new(key.clone())
                .long(key)
                .value_name("VALUE")
                .help(format!("paper: {paper}, cpu: {cpu}"))
                .help_heading("Hyper-parameters (JSON values; TOML keys of the same name)")
                .hide_short_help(true)
        })
        .collect()
}

/// The per-key flags present in `m`, as `key=value` overrides in the order of `leaf_keys`.
fn given_key_flags(m: &ArgMatches) -> Vec<String> {
    flag_keys()
        .filter_map(|(key, _)| m.get_one::<String>(&key).map(|v| format!("{key}={v}")))
        .collect()
}

#[derive(Subcommand)]
enum Command {
    /// Train one stage or all three.
    Train {
        /// Stage(s) to train.
        stage: StageArg,
        /// D4RL-format HDF5 dataset.
        #[arg(long)]
        dataset: PathBuf,
        /// Run directory (checkpoints, metrics, weights, bundle/).
        #[arg(long)]
        out: PathBuf,
        /// Continue from the run directory's checkpoints.
        #[arg(long)]
        resume: bool,
        /// Start stage `diffusion` or `qv` from this bundle's earlier networks, training
        /// configuration (instead of `--preset`) and normalisation.
        #[arg(long, value_name = "BUNDLE_DIR", conflicts_with = "preset")]
        from_bundle: Option<PathBuf>,
        #[command(flatten)]
        cfg: ConfigArgs,
        #[command(flatten)]
        device: DeviceArgs,
    },
    /// Print the resolved configuration: the preset, then `--config`, the per-key flags and
    /// `--set`, with the networks' derived dimensions filled in, checked as `train` checks it.
    Config {
        #[command(flatten)]
        cfg: ConfigArgs,
        /// `json` (pretty, the default) or `toml` (a file `--config` accepts).
        #[arg(long, value_enum, default_value = "json")]
        format: Format,
    },
    /// Draw a run's loss curves (`RUN_DIR/plots/STAGE.png`) from its metrics logs.
    Plot {
        /// Run directory (as given to `train --out`).
        run: PathBuf,
    },
    /// Verify a bundle and summarise its manifest.
    Inspect {
        /// Bundle directory.
        bundle: PathBuf,
        #[command(flatten)]
        device: DeviceArgs,
    },
}

fn resolve(args: &ConfigArgs) -> Result<TrainConfig> {
    resolve_on(TrainConfig::preset(args.preset.as_deref().unwrap_or("cpu")).context("unknown preset")?, args)
}

/// `args` applied on top of `cfg`, the networks' dimensions filled in, checked.
fn resolve_on(mut cfg: TrainConfig, args: &ConfigArgs) -> Result<TrainConfig> {
    if let Some(path) = &args.config {
        let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        let patch: toml::Value = toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
        let mut base = serde_json::to_value(&cfg)?;
        merge(&mut base, serde_json::to_value(patch)?);
        cfg = serde_json::from_value(base).with_context(|| format!("applying {}", path.display()))?;
    }
    if let Some(seed) = args.seed {
        cfg.seed = seed;
    }
    if let Some(name) = &args.name {
        cfg.name = name.clone();
    }
    for o in args.key_flags.iter().chain(&args.overrides) {
        cfg.apply_override(o)?;
    }
    // The networks' dimensions follow the skill model's and `data.horizon` (training fills in
    // the dataset's obs/act widths again), then the whole configuration is checked.
    let (obs, act) = (cfg.models.skill.obs_dim, cfg.models.skill.act_dim);
    cfg.set_dims(obs, act);
    cfg.validate()?;
    Ok(cfg)
}

fn merge(base: &mut serde_json::Value, patch: serde_json::Value) {
    match (base, patch) {
        (serde_json::Value::Object(b), serde_json::Value::Object(p)) => {
            for (k, v) in p {
                merge(b.entry(k).or_insert(serde_json::Value::Null), v);
            }
        }
        (b, p) => *b = p,
    }
}

/// Progress bars with ETA and live losses.
struct Bars {
    bar: Option<ProgressBar>,
}

impl Progress for Bars {
    fn stage_start(&mut self, stage: &str, total: u64, start: u64) {
        let bar = ProgressBar::new(total);
        bar.set_style(
            ProgressStyle::with_template("{prefix:>9} [{elapsed_precise}] {wide_bar} {pos}/{len} ({per_sec}, ETA {eta}) {msg}")
                .expect("valid template")
                .progress_chars("=> "),
        );
        bar.set_prefix(stage.to_string());
        bar.set_position(start);
        bar.enable_steady_tick(Duration::from_millis(500));
        self.bar = Some(bar);
    }

    fn step(&mut self, step: u64, metrics: &[(&str, f64)]) {
        if let Some(bar) = &self.bar {
            bar.set_position(step);
            if step % 10 == 0 {
                let msg: Vec<String> =
                    metrics.iter().filter(|(k, _)| *k != "elapsed_s").take(5).map(|(k, v)| format!("{k}={v:.4}")).collect();
                bar.set_message(msg.join(" "));
            }
        }
    }

    fn message(&mut self, msg: &str) {
        match &self.bar {
            Some(bar) => bar.println(msg),
            None => eprintln!("{msg}"),
        }
    }

    fn stage_end(&mut self) {
        if let Some(bar) = self.bar.take() {
            bar.finish();
        }
    }
}

fn main() -> Result<()> {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        // SAFETY: no other thread exists yet.
        unsafe { std::env::set_var("RAYON_NUM_THREADS", "2") };
    }
    let flags = hyper_parameter_flags();
    let matches = Cli::command()
        .mut_subcommand("train", |c| c.args(flags.clone()))
        .mut_subcommand("config", |c| c.args(flags))
        .get_matches();
    let mut cli = Cli::from_arg_matches(&matches).map_err(|e| e.format(&mut Cli::command())).unwrap_or_else(|e| e.exit());
    match (&mut cli.command, matches.subcommand()) {
        (Command::Train { cfg, .. } | Command::Config { cfg, .. }, Some((_, sub))) => cfg.key_flags = given_key_flags(sub),
        _ => {}
    }
    match cli.command {
        Command::Train { stage, dataset, out, resume, from_bundle, cfg, device } => {
            let seed = match &from_bundle {
                Some(bundle) => {
                    let stages = match stage {
                        StageArg::Diffusion => Stages::Diffusion,
                        StageArg::Qv => Stages::Qv,
                        _ => bail!("--from-bundle trains stage diffusion or qv only"),
                    };
                    let seed = diar::train::from_bundle::seed_run(bundle, &out, stages)
                        .with_context(|| format!("seeding {} from {}", out.display(), bundle.display()))?;
                    eprintln!("seeded {} from {} ({})", out.display(), bundle.display(), seed.record["version"]);
                    Some(seed)
                }
                None => None,
            };
            let mut config = match &seed {
                Some(s) => resolve_on(s.config.clone(), &cfg)?,
                None => resolve(&cfg)?,
            };
            let device = device.device.open()?;
            let stem = dataset.file_stem().and_then(|s| s.to_str()).unwrap_or("dataset").to_string();
            if cfg.name.is_none() && seed.is_none() {
                // maze2d-umaze-v1 → maze2d-umaze
                config.name = stem.trim_end_matches(|c: char| c.is_ascii_digit()).trim_end_matches("-v").to_string();
            }
            let t = std::time::Instant::now();
            let data = diar::data::d4rl::read_d4rl(&dataset).with_context(|| format!("reading {}", dataset.display()))?;
            eprintln!("{}: {} transitions, obs {}, act {} (read in {:.1} s)", dataset.display(), data.len(), data.obs_dim(), data.act_dim(), t.elapsed().as_secs_f64());
            let stages = match stage {
                StageArg::Vae => Stages::Vae,
                StageArg::Diffusion => Stages::Diffusion,
                StageArg::Qv => Stages::Qv,
                StageArg::All | StageArg::Iql | StageArg::Td3bc => Stages::All,
            };
            let mut opts = TrainOptions::new(&out).dataset_name(&stem).stages(stages).resume(resume).device(device);
            if let Some(seed) = &seed {
                opts = opts.seeded(seed);
            }
            let notes = match stage {
                StageArg::Iql | StageArg::Td3bc => {
                    config.baseline.algorithm = if matches!(stage, StageArg::Iql) { BaselineAlgorithm::Iql } else { BaselineAlgorithm::Td3bc };
                    diar::train::train_baseline(&config, &data, &opts, &mut Bars { bar: None })?.provenance.notes
                }
                _ => diar::train::train(&config, &data, &opts, &mut Bars { bar: None })?.provenance.notes,
            };
            eprintln!("bundle written: {} ({notes})", out.join("bundle").display());
        }
        Command::Config { cfg, format } => {
            let config = resolve(&cfg)?;
            match format {
                Format::Json => println!("{}", serde_json::to_string_pretty(&config)?),
                Format::Toml => print!("{}", toml::to_string_pretty(&config)?),
            }
        }
        Command::Plot { run } => {
            let mut drawn = 0;
            for stage in ["vae", "diffusion", "qv"] {
                let metrics = run.join("metrics").join(format!("{stage}.jsonl"));
                if metrics.exists() {
                    let out = run.join("plots").join(format!("{stage}.png"));
                    let n = diar::train::plot::loss_curves(stage, &metrics, &out)?;
                    println!("{}: {n} panels", out.display());
                    drawn += 1;
                }
            }
            if drawn == 0 {
                bail!("{} has no metrics/<stage>.jsonl", run.display());
            }
        }
        Command::Inspect { bundle, device } => {
            let policy = diar::planner::Policy::load(&bundle, &device.device.open()?)?;
            let c = policy.card();
            println!("{} {} — {} ({}), obs {}, act {}, H {}, latent {}", c.name, c.version, c.kind, c.algorithm, c.obs_dim, c.act_dim, c.horizon, c.latent_dim);
            let (transitions, notes) = match &policy {
                diar::planner::Policy::Skills(b) => (b.manifest.dataset.transitions, b.manifest.provenance.notes.clone()),
                diar::planner::Policy::Action(b) => (b.manifest.dataset.transitions, b.manifest.provenance.notes.clone()),
            };
            println!("dataset: {} ({transitions} transitions)", c.dataset);
            println!("provenance: {notes}");
            if c.name.is_empty() {
                bail!("bundle has no name");
            }
        }
    }
    Ok(())
}
