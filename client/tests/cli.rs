//! The `diar-client` binary against an in-process diar-server (loopback, bounded runs).

mod common;

use std::process::{Command, Output};

use common::TestServer;
use serde_json::Value;

async fn run(args: Vec<String>) -> Output {
    tokio::task::spawn_blocking(move || {
        Command::new(env!("CARGO_BIN_EXE_diar-client")).args(&args).output().expect("run diar-client")
    })
    .await
    .unwrap()
}

fn args(srv: &TestServer, rest: &[&str]) -> Vec<String> {
    let mut v = vec!["--server".to_string(), srv.target()];
    v.extend(rest.iter().map(|s| s.to_string()));
    v
}

fn json_of(o: &Output) -> Value {
    assert!(o.status.success(), "stdout {}\nstderr {}", String::from_utf8_lossy(&o.stdout), String::from_utf8_lossy(&o.stderr));
    serde_json::from_slice(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", String::from_utf8_lossy(&o.stdout)))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_models_act() {
    let srv = TestServer::start(|_| {}).await;
    let h = json_of(&run(args(&srv, &["health"])).await);
    assert_eq!(h["status"], "SERVING");
    let m = json_of(&run(args(&srv, &["models"])).await);
    assert_eq!(m["default_model"], "tiny");
    assert_eq!(m["models"][0]["obs_dim"], 4);
    let one = json_of(&run(args(&srv, &["models", "--name", "tiny"])).await);
    assert_eq!(one["horizon"], 30);

    let a = json_of(&run(args(&srv, &["act", "--obs", "[0.1, 0.2, 0, 0]", "--seed", "3", "--mode", "ldcq", "--num-samples", "8"])).await);
    assert_eq!(a["response"]["action"].as_array().unwrap().len(), 2);
    assert_eq!(a["response"]["replan_reason"], "start");
    assert_eq!(a["options"]["mode"], "ldcq");
    assert_eq!(a["options"]["num_samples"], 8);
    assert_eq!(a["seed"], 3);
    assert_eq!(a["summary"]["steps"], 1);

    let bad = run(args(&srv, &["act", "--obs", "[0.1, 0.2, 0]"])).await;
    assert_eq!(bad.status.code(), Some(2));
    let err = String::from_utf8_lossy(&bad.stderr);
    assert!(err.contains("INVALID_ARGUMENT") && err.contains("observation"), "{err}");
    let bad = run(args(&srv, &["act", "--obs", "not json"])).await;
    assert_eq!(bad.status.code(), Some(2));

    let down = run(vec!["--server".into(), format!("127.0.0.1:{}", common::closed_port()), "--retries".into(), "0".into(), "health".into()]).await;
    assert_eq!(down.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&down.stderr).contains("UNAVAILABLE"));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bench_is_bounded_and_reports() {
    let srv = TestServer::start(|_| {}).await;
    for mode in [&[][..], &["--batch"][..], &["--stream"][..]] {
        let mut a = vec!["bench", "--episodes", "2", "--duration", "1", "--steps-per-episode", "10", "--max-calls", "60", "--json"];
        a.extend_from_slice(mode);
        let r = json_of(&run(args(&srv, &a)).await);
        assert_eq!(r["errors"], 0, "{r}");
        assert!(r["calls"].as_u64().unwrap() <= 60 && r["calls"].as_u64().unwrap() > 0, "{r}");
        assert!(r["wall_s"].as_f64().unwrap() < 10.0);
        for k in ["p50_ms", "p90_ms", "p99_ms", "max_ms"] {
            assert!(r["latency"][k].is_number(), "{r}");
        }
    }
    let text = run(args(&srv, &["bench", "--episodes", "1", "--duration", "0.3"])).await;
    let out = String::from_utf8_lossy(&text.stdout);
    assert!(out.contains("p99") && out.contains("steps/s") && out.contains("errors 0"), "{out}");
    let refused = run(args(&srv, &["bench", "--episodes", "1", "--duration", "99999"])).await;
    assert_eq!(refused.status.code(), Some(2));
    srv.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_a_json_dataset() {
    let srv = TestServer::start(|_| {}).await;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("d.json");
    let obs: Vec<Vec<f32>> = (0..30).map(common::obs_at).collect();
    let acts: Vec<Vec<f32>> = (0..30).map(|_| vec![0.1, -0.1]).collect();
    let timeouts: Vec<bool> = (0..30).map(|t| t == 9).collect();
    std::fs::write(&p, serde_json::json!({"observations": obs, "actions": acts, "timeouts": timeouts}).to_string()).unwrap();
    let r = json_of(&run(args(&srv, &["replay", "--dataset", p.to_str().unwrap(), "--episodes", "3", "--json", "--seed", "1"])).await);
    assert_eq!(r["episodes"], 2);
    assert_eq!(r["agreement"]["steps"], 30);
    assert_eq!(r["transport"], "stream");
    let text = run(args(&srv, &["replay", "--dataset", p.to_str().unwrap(), "--unary"])).await;
    assert!(String::from_utf8_lossy(&text.stdout).contains("agreement with the dataset actions"));

    #[cfg(not(feature = "hdf5"))]
    {
        let h = dir.path().join("d.hdf5");
        std::fs::write(&h, b"x").unwrap();
        let o = run(args(&srv, &["replay", "--dataset", h.to_str().unwrap()])).await;
        assert_eq!(o.status.code(), Some(2));
        assert!(String::from_utf8_lossy(&o.stderr).contains("--features hdf5"));
    }
    srv.stop().await;
}

#[cfg(feature = "hdf5")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn replay_a_d4rl_hdf5_file() {
    let srv = TestServer::start(|_| {}).await;
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("maze2d-tiny.hdf5");
    {
        let f = diar_d4rl::hdf5::File::create(&p).unwrap();
        let obs: Vec<f32> = (0..40).flat_map(common::obs_at).collect();
        let acts: Vec<f64> = (0..40).flat_map(|_| [0.2f64, -0.2]).collect();
        let timeouts: Vec<bool> = (0..40).map(|t| t == 14).collect();
        f.new_dataset::<f32>().shape([40, 4]).create("observations").unwrap().write_raw(&obs).unwrap();
        f.new_dataset::<f64>().shape([40, 2]).create("actions").unwrap().write_raw(&acts).unwrap();
        f.new_dataset::<bool>().shape([40]).create("timeouts").unwrap().write_raw(&timeouts).unwrap();
        f.new_dataset::<bool>().shape([40]).create("terminals").unwrap().write_raw(&vec![false; 40]).unwrap();
    }
    let r = json_of(&run(args(&srv, &["replay", "--dataset", p.to_str().unwrap(), "--episodes", "2", "--max-steps", "20", "--json"])).await);
    assert_eq!(r["dataset_rows"], 40);
    assert_eq!(r["episodes"], 2);
    assert_eq!(r["per_episode"][0]["rows"], 15);
    assert_eq!(r["per_episode"][1]["rows"], 20);
    srv.stop().await;
}
