//! The action-level baselines, IQL and TD3+BC, trained on the same datasets as DIAR and served
//! by the same server as their own bundle kind ([`crate::bundle::ActionBundle`]).
//!
//! They reuse DIAR's stage-3 pieces rather than fork them: the replay [`Buffer`] (one-step
//! transitions, the action in the latent's place), its Bellman target `r + γ·(1 − done)·V(s')`,
//! [`TwinQ`] and [`ValueNet`], the expectile loss, Polyak averaging, Adam, and the one stage loop
//! ([`super::stage::run_stage`]: resume, evaluation, metrics, checkpoints). Batches are uniform
//! (CORL's), not prioritised. The bundle takes the last step's weights, as CORL's tables do.

mod iql;
mod nets;
mod td3bc;

use candle_core::Device;

use self::nets::Nets;
use super::checkpoint::load_tensors;
use super::export::action_bounds;
use super::progress::Progress;
use super::qv::buffer::Buffer;
use super::random::stage_rng;
use super::run_dir::{RunDir, write_json};
use super::split::DataSplit;
use super::stage::{StageContext, run_stage};
use super::{TrainConfig, TrainOptions};
use crate::bundle::{
    ACTION_FORMAT_VERSION, ACTION_KIND, ActionDefaults, ActionManifest, ActionNetworks, ActionWeights, DatasetInfo,
    MANIFEST_FILE, NetworkEntry, Normalization, Provenance, save_action_bundle,
};
use crate::data::{Dataset, SegmentIndex, Statistics};
use crate::error::{Error, Result};
use crate::train::config::BaselineAlgorithm;

/// The bundle manifest of a baseline run (hashes left to the writer).
fn manifest(cfg: &TrainConfig, stats: &Statistics, data: &Dataset, dataset_name: &str) -> ActionManifest {
    let b = &cfg.baseline;
    let (lo, hi) = action_bounds(data);
    let entry = |file: &str| file.to_string();
    ActionManifest {
        format_version: ACTION_FORMAT_VERSION,
        kind: ACTION_KIND.into(),
        algorithm: b.algorithm.name().into(),
        name: cfg.name.clone(),
        version: format!("{}-{}-seed{}", env!("CARGO_PKG_VERSION"), b.algorithm.name(), cfg.seed),
        obs_dim: data.obs_dim(),
        act_dim: data.act_dim(),
        networks: ActionNetworks {
            actor: NetworkEntry { file: entry("actor.safetensors"), sha256: String::new(), config: b.models.actor.clone() },
            q: NetworkEntry { file: entry("q.safetensors"), sha256: String::new(), config: b.models.q.clone() },
            value: NetworkEntry { file: entry("value.safetensors"), sha256: String::new(), config: b.models.value.clone() },
        },
        policy: ActionDefaults::default(),
        normalization: Normalization { act_mean: vec![0.0; data.act_dim()], act_std: vec![1.0; data.act_dim()], ..stats.to_normalization() },
        action_low: lo,
        action_high: hi,
        dataset: DatasetInfo { name: dataset_name.to_string(), transitions: data.len() as u64, sha256: None },
        provenance: Provenance::default(),
        untrained_networks: Vec::new(),
    }
}

/// Trains `cfg.baseline.algorithm` on `data` into `opts.out` (checkpoints, metrics, weights) and
/// writes `OUT/bundle`; returns its manifest. `opts.stages` is ignored.
pub fn train_baseline(cfg: &TrainConfig, data: &Dataset, opts: &TrainOptions, progress: &mut dyn Progress) -> Result<ActionManifest> {
    let mut cfg = cfg.clone();
    // One-step transitions: every "segment" is one step, its return the step's reward.
    cfg.data.horizon = 1;
    cfg.set_dims(data.obs_dim(), data.act_dim());
    cfg.validate()?;
    let b = &cfg.baseline;
    let seg = SegmentIndex::build(data, 1, 1.0, cfg.data.split.into())?.with_reward_shift(cfg.data.reward_shift)?;
    if seg.is_empty() {
        return Err(Error::invalid("dataset", "holds no transition with a successor"));
    }
    let split = DataSplit::new(seg.len(), cfg.data.val_fraction, &mut stage_rng(cfg.seed, "split"));
    let stats = Statistics::compute(data);
    let out = opts.out.as_path();
    manifest(&cfg, &stats, data, &opts.dataset_name).validate_structure(&out.join("bundle").join(MANIFEST_FILE))?;
    let run = RunDir::create(out)?;
    write_json(&out.join("train_config.json"), &cfg)?;

    let t0 = std::time::Instant::now();
    let buf = Buffer::transitions(&seg, &stats, &split.train)?;
    let val_ids: Vec<usize> = split.val.iter().copied().take(b.val_transitions).collect();
    let val = Buffer::transitions(&seg, &stats, &val_ids)?;
    let rewarded = buf.returns.iter().filter(|&&r| r > seg.shift_return()).count();
    progress.message(&format!(
        "{} transitions ({rewarded} with reward), {} held out, in {:.1} s",
        buf.len,
        val.len,
        t0.elapsed().as_secs_f64()
    ));
    let nets = Nets::new(&cfg, &opts.device)?;
    let mut ctx = StageContext { cfg: &cfg, seg: &seg, stats: &stats, split: &split, run: &run, device: &opts.device, resume: opts.resume, progress };
    let (run_out, last) = match b.algorithm {
        BaselineAlgorithm::Iql => {
            let mut stage = iql::Iql::new(&cfg, nets, buf, val);
            let r = run_stage(&mut ctx, &mut stage)?;
            (r, stage.summary())
        }
        BaselineAlgorithm::Td3bc => {
            let mut stage = td3bc::Td3bc::new(&cfg, nets, buf, val);
            let r = run_stage(&mut ctx, &mut stage)?;
            (r, stage.summary())
        }
    };
    let mut summary = last;
    summary["transitions"] = (seg.len() - split.val.len()).into();
    summary["transitions_with_reward"] = rewarded.into();
    let outcome = run_out.outcome("best_val_td", summary, &opts.device);
    for (name, w) in &outcome.weights {
        super::checkpoint::save_tensors(&run.weights(name), w)?;
    }
    write_json(&out.join("summary.json"), &serde_json::json!({ b.algorithm.name(): &outcome.summary }))?;
    let weight = |name: &str| load_tensors(&run.weights(name), &Device::Cpu);
    let weights = ActionWeights { actor: weight("actor")?, q: weight("q")?, value: weight("value")? };
    let mut m = manifest(&cfg, &stats, data, &opts.dataset_name);
    m.provenance = Provenance {
        created_by: format!("diar train {} {}", b.algorithm.name(), env!("CARGO_PKG_VERSION")),
        created_at: None,
        git_commit: std::env::var("DIAR_GIT_COMMIT").ok(),
        notes: format!("trained: {} for {} steps of {}", b.algorithm.name(), b.steps, b.batch),
        training: serde_json::json!({ "config": cfg.baseline, "data": cfg.data, "seed": cfg.seed, "summary": outcome.summary }),
    };
    Ok(save_action_bundle(&run.bundle(), &m, &weights)?)
}
