//! The action-level baselines: the action bundle kind (round trip, tampering), the planner's
//! one-step plans over it, IQL and TD3+BC learning on tiny data and resuming, and a served
//! action bundle stepped over gRPC.

use std::sync::Arc;

use candle_core::{Device, Module, Tensor};
use diar::bundle::random::{tiny_action_manifest, write_random_action_bundle};
use diar::bundle::{ActionBundle, BundleKind};
use diar::planner::{Planner, Policy, ReplanReason};
use diar::train::config::BaselineAlgorithm;
use diar::train::run_dir::read_metrics;
use diar::train::{Silent, TrainConfig, TrainOptions};
use diar_server::pb;

use crate::grpc::harness::TestServer;
use crate::train::tiny_dataset;

#[test]
fn action_bundles_round_trip_and_refuse_tampering() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path().join("b");
    let written = write_random_action_bundle(&dir, &tiny_action_manifest("act", 4, 2), 5).unwrap();
    assert_eq!(BundleKind::of(&dir).unwrap(), BundleKind::Action);
    let b = ActionBundle::load(&dir, &Device::Cpu).unwrap();
    assert_eq!(b.manifest, written);
    let card = Policy::Action(b).card();
    assert_eq!((card.kind, card.algorithm.as_str(), card.horizon, card.latent_dim), ("action", "iql", 1, 2));
    assert!(card.random_weights);

    // A flipped byte in a weight file: the hash check names it.
    let actor = dir.join("actor.safetensors");
    let mut bytes = std::fs::read(&actor).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 1;
    std::fs::write(&actor, &bytes).unwrap();
    let err = ActionBundle::load(&dir, &Device::Cpu).unwrap_err().to_string();
    assert!(err.contains("sha256 mismatch") && err.contains("actor.safetensors"), "{err}");

    // An unknown kind, and a Q that does not take the action, are refused by name.
    let other = tmp.path().join("c");
    write_random_action_bundle(&other, &tiny_action_manifest("act", 4, 2), 5).unwrap();
    crate::grpc::harness::edit_manifest(&other, |m| m["networks"]["q"]["config"]["latent_dim"] = 3.into());
    let err = ActionBundle::load(&other, &Device::Cpu).unwrap_err().to_string();
    assert!(err.contains("networks.q.config.latent_dim"), "{err}");
    crate::grpc::harness::edit_manifest(&other, |m| m["kind"] = "options".into());
    let err = BundleKind::of(&other).unwrap_err().to_string();
    assert!(err.contains("unknown bundle kind"), "{err}");
}

fn action_planner(num_samples: usize) -> (tempfile::TempDir, Arc<Planner>) {
    let tmp = tempfile::tempdir().unwrap();
    let mut m = tiny_action_manifest("act", 4, 2);
    m.policy.num_samples = num_samples;
    write_random_action_bundle(tmp.path(), &m, 9).unwrap();
    let policy = Policy::load(tmp.path(), &Device::Cpu).unwrap();
    (tmp, Arc::new(Planner::from_policy(policy).unwrap()))
}

#[test]
fn an_action_bundle_plans_every_step_and_acts_with_the_mean_action() {
    let (_tmp, planner) = action_planner(1);
    let Policy::Action(b) = planner.networks() else { panic!("an action bundle") };
    let obs = [0.3f32, -0.2, 0.1, 0.0];
    let mean = b.actor.forward(&Tensor::from_vec(obs.to_vec(), (1, 4), &Device::Cpu).unwrap()).unwrap();
    let mean = mean.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let mut ep = planner.start_episode(planner.defaults().clone(), 1).unwrap();
    for t in 0..3 {
        let d = ep.act(&obs).unwrap();
        assert_eq!(d.action, mean, "step {t}: the identity normalisation passes π's mean through");
        let want = if t == 0 { ReplanReason::Start } else { ReplanReason::Horizon };
        assert_eq!(d.replanned, Some(want), "step {t}: H = 1 plans at every step");
    }
}

#[test]
fn more_candidates_take_the_best_by_q_and_are_seeded() {
    let (_tmp, planner) = action_planner(8);
    let obs = [0.3f32, -0.2, 0.1, 0.0];
    let run = |seed| {
        let mut ep = planner.start_episode(planner.defaults().clone(), seed).unwrap();
        (0..4).map(|_| ep.act(&obs).unwrap().action).collect::<Vec<_>>()
    };
    assert_eq!(run(3), run(3), "the same seed, the same actions");
    assert_ne!(run(3), run(4), "another seed draws other candidates");
    let plan = planner.plan(&[&obs], planner.defaults(), &[3]).unwrap().pop().unwrap();
    let best = plan.q.iter().cloned().fold(f32::NEG_INFINITY, f32::max);
    assert_eq!(plan.q[plan.best], best, "the chosen candidate has the highest min(Q1, Q2)");
    assert_eq!(plan.q.len(), 8);
}

fn tiny_baseline(algorithm: BaselineAlgorithm) -> TrainConfig {
    let mut c = TrainConfig::cpu();
    c.name = "tiny-baseline".into();
    let b = &mut c.baseline;
    b.algorithm = algorithm;
    b.steps = 300;
    b.batch = 64;
    b.adam.lr = 1e-3;
    b.eval_every = 50;
    b.checkpoint_every = 100;
    b.val_transitions = 256;
    b.models.actor.hidden = vec![32, 32];
    b.models.q.state_embed = 32;
    b.models.q.latent_embed = 16;
    b.models.q.hidden = vec![32];
    b.models.value.state_embed = 32;
    b.models.value.hidden = vec![32];
    c
}

fn mean_of(path: &std::path::Path, key: &str, first: bool) -> f64 {
    let rows = read_metrics(path).unwrap();
    let vals: Vec<f64> = rows.iter().filter_map(|r| r.get(key).and_then(|v| v.as_f64())).collect();
    let k = (vals.len() / 4).max(1);
    let part = if first { &vals[..k] } else { &vals[vals.len() - k..] };
    part.iter().sum::<f64>() / part.len() as f64
}

#[test]
fn both_baselines_learn_on_tiny_data_resume_and_serve() {
    let data = tiny_dataset();
    for alg in [BaselineAlgorithm::Iql, BaselineAlgorithm::Td3bc] {
        let cfg = tiny_baseline(alg);
        let tmp = tempfile::tempdir().unwrap();
        let m = diar::train::train_baseline(&cfg, &data, &TrainOptions::new(tmp.path()).dataset_name("tiny"), &mut Silent).unwrap();
        assert_eq!(m.algorithm, alg.name());
        let log = tmp.path().join(format!("metrics/{}.jsonl", alg.name()));
        // Held-out TD error falls from the untrained networks' (the reward is 1 near x = 1).
        let (first, last) = (mean_of(&log, "val_td", true), mean_of(&log, "val_td", false));
        assert!(last < first, "{alg:?}: val_td did not fall ({first} -> {last})");
        if alg == BaselineAlgorithm::Td3bc {
            // The behaviour-cloning term pulls π toward the data's (noisy, goal-directed) actions.
            let (b0, b1) = (mean_of(&log, "bc_mse", true), mean_of(&log, "bc_mse", false));
            assert!(b1 < b0, "bc_mse did not fall ({b0} -> {b1})");
        } else {
            let (l0, l1) = (mean_of(&log, "loss_pi", true), mean_of(&log, "loss_pi", false));
            assert!(l1 < l0, "IQL's AWR loss did not fall ({l0} -> {l1})");
        }

        // Stopped at step 200 and resumed: the same weights as the straight run.
        let mut short = cfg.clone();
        short.baseline.steps = 200;
        let resumed = tempfile::tempdir().unwrap();
        let opts = TrainOptions::new(resumed.path()).dataset_name("tiny");
        diar::train::train_baseline(&short, &data, &opts, &mut Silent).unwrap();
        diar::train::train_baseline(&cfg, &data, &opts.resume(true), &mut Silent).unwrap();
        for f in ["actor", "q", "value"] {
            let a = std::fs::read(tmp.path().join(format!("bundle/{f}.safetensors"))).unwrap();
            let b = std::fs::read(resumed.path().join(format!("bundle/{f}.safetensors"))).unwrap();
            assert!(a == b, "{alg:?}: {f} differs after resuming");
        }

        // The bundle serves: actions near the goal point toward it from the left.
        let planner = Arc::new(Planner::from_policy(Policy::load(&tmp.path().join("bundle"), &Device::Cpu).unwrap()).unwrap());
        let mut ep = planner.start_episode(planner.defaults().clone(), 0).unwrap();
        let d = ep.act(&[0.0, 0.0]).unwrap();
        assert!(d.action[0] > 0.0, "{alg:?}: from x = 0 at rest the policy should push toward x = 1, got {:?}", d.action);
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_action_bundle_is_served_beside_a_skill_bundle() {
    let dir = tempfile::tempdir().unwrap();
    crate::grpc::harness::write_tiny(&dir.path().join("tiny"), "tiny", 7);
    write_random_action_bundle(&dir.path().join("act"), &tiny_action_manifest("act", 4, 2), 5).unwrap();
    let server = TestServer::spawn(dir, |_| {}).await;
    server.wait_status("", tonic_health::pb::health_check_response::ServingStatus::Serving).await;
    let mut c = server.policy().await;
    let models = c.list_models(pb::ListModelsRequest {}).await.unwrap().into_inner().models;
    let kinds: Vec<(&str, &str, &str)> = models.iter().map(|m| (m.name.as_str(), m.kind.as_str(), m.algorithm.as_str())).collect();
    assert!(kinds.contains(&("act", "action", "iql")) && kinds.contains(&("tiny", "skills", "diar")), "{kinds:?}");

    let started = c.start_episode(pb::StartEpisodeRequest { model: "act".into(), seed: Some(1), options: None, ..Default::default() }).await.unwrap().into_inner();
    let info = started.model.unwrap();
    assert_eq!((info.horizon, info.latent_dim, info.act_dim), (1, 2, 2));
    assert_eq!(started.options.unwrap().mode.as_deref(), Some("no_revaluation"));
    let obs = crate::grpc::harness::OBS;
    for step in 0..5u64 {
        let r = c
            .act(pb::ActRequest { episode_id: started.episode_id.clone(), observation: obs.to_vec(), step: Some(step), ..Default::default() })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(r.step, step);
        assert_eq!(r.action.len(), 2);
        assert!(r.replanned, "every step of an action bundle is a one-step plan");
    }
    // Bad input is refused the same way as for skill bundles.
    let bad = c
        .act(pb::ActRequest { episode_id: started.episode_id.clone(), observation: vec![0.0; 3], step: Some(5), ..Default::default() })
        .await
        .unwrap_err();
    assert_eq!(bad.code(), tonic::Code::InvalidArgument);
}

#[test]
fn a_reward_shift_trains_on_shifted_rewards_and_keeps_the_rewarded_count() {
    let data = tiny_dataset();
    let trained = |shift: f64| {
        let mut cfg = tiny_baseline(BaselineAlgorithm::Iql);
        cfg.data.reward_shift = shift;
        let tmp = tempfile::tempdir().unwrap();
        let m = diar::train::train_baseline(&cfg, &data, &TrainOptions::new(tmp.path()).dataset_name("tiny"), &mut Silent).unwrap();
        assert_eq!(m.provenance.training["data"]["reward_shift"], shift, "the manifest records the shift");
        let v_last = mean_of(&tmp.path().join("metrics/iql.jsonl"), "v_mean", false);
        (m.provenance.training["summary"]["transitions_with_reward"].as_u64().unwrap(), v_last)
    };
    let (rewarded, v) = trained(0.0);
    let (rewarded_shifted, v_shifted) = trained(-1.0);
    assert!(rewarded > 0, "the tiny data have rewarded transitions");
    assert_eq!(rewarded_shifted, rewarded, "the shift does not change which transitions were rewarded");
    // Every target is lower by at least 1 (r − 1 and a bootstrap that falls with it): V follows.
    assert!(v_shifted < v - 0.5, "V did not follow the shifted rewards ({v} -> {v_shifted})");
}
