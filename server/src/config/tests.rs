use super::*;

fn parse(file: Option<&str>, args: &[&str]) -> anyhow::Result<Config> {
    let dir = tempfile_dir();
    let path = dir.join("diar.toml");
    if let Some(text) = file {
        std::fs::write(&path, text).unwrap();
    }
    let argv: Vec<&str> = std::iter::once("diar-server").chain(args.iter().copied()).collect();
    Config::try_parse_from_file_and_args(file.map(|_| path.as_path()), argv, false)
}

fn tempfile_dir() -> PathBuf {
    let d = std::env::temp_dir().join(format!("diar-config-test-{}-{}", std::process::id(), rand::random::<u64>()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn defaults() {
    let c = Config::default();
    assert_eq!(c.addr.to_string(), "127.0.0.1:50051");
    assert_eq!(c.metrics_addr.to_string(), "127.0.0.1:9464");
    assert_eq!(c.episode_ttl, Duration::from_secs(600));
    assert_eq!((c.max_batch, c.max_episodes), (64, 1024));
    assert_eq!(c.workers, machine_cores(), "one worker per core");
    assert_eq!(c.compute_threads, None, "resolved at startup");
    assert_eq!(c.effective_replan_workers(), (machine_cores() - 1).max(1), "one worker kept for plain steps");
    assert!(c.max_queue_delay.is_zero());
    assert!(c.addr.ip().is_loopback() && c.metrics_addr.ip().is_loopback());
    assert!(c.auth_token.is_none());
    assert_eq!(c.device, DeviceChoice::Cpu);
}

#[test]
fn compute_threads_follow_the_flag_then_rayon_then_the_machine() {
    let cores = machine_cores();
    assert!(cores >= 1);
    let c = Config::default();
    assert_eq!(c.effective_compute_threads(None), cores);
    assert_eq!(c.effective_compute_threads(Some("3")), 3, "RAYON_NUM_THREADS when set");
    assert_eq!(c.effective_compute_threads(Some("0")), cores, "0 or junk: the machine's cores");
    assert_eq!(c.effective_compute_threads(Some("many")), cores);
    let c = parse(None, &["--compute-threads", "5", "--workers", "3"]).unwrap();
    assert_eq!(c.effective_compute_threads(Some("3")), 5, "the flag beats RAYON_NUM_THREADS");
    assert_eq!(c.workers, 3);
    assert_eq!(parse(Some("compute_threads = 4\n"), &[]).unwrap().effective_compute_threads(None), 4);
    for bad in [["--workers", "0"], ["--compute-threads", "0"]] {
        let err = parse(None, &bad).unwrap_err().to_string();
        assert!(err.contains("must be at least 1"), "{err}");
    }
    let lanes = |args: &[&str]| parse(None, args).unwrap().effective_replan_workers();
    assert_eq!(lanes(&["--workers", "1"]), 1);
    assert_eq!(lanes(&["--workers", "4"]), 3);
    assert_eq!(lanes(&["--workers", "4", "--replan-workers", "4"]), 4);
    let err = parse(None, &["--workers", "2", "--replan-workers", "3"]).unwrap_err().to_string();
    assert!(err.contains("must not exceed workers"), "{err}");
    let err = parse(None, &["--replan-workers", "0"]).unwrap_err().to_string();
    assert!(err.contains("replan_workers must be at least 1"), "{err}");
}

#[test]
fn device() {
    assert_eq!(parse(None, &["--device", "cuda:1"]).unwrap().device, DeviceChoice::Cuda(1));
    assert_eq!(parse(Some("device = \"cuda\"\n"), &[]).unwrap().device, DeviceChoice::Cuda(0));
    let err = parse(None, &["--device", "tpu"]).unwrap_err().to_string();
    assert!(err.contains("expected cpu, cuda or cuda:N"), "{err}");
}

#[test]
fn file_then_flags() {
    let c = parse(
        Some("max_batch = 8\nepisode-ttl = \"5m\"\nno_warmup = true\naddr = \"127.0.0.1:1\"\n"),
        &["--addr", "127.0.0.1:2"],
    )
    .unwrap();
    assert_eq!(c.max_batch, 8);
    assert_eq!(c.episode_ttl, Duration::from_secs(300));
    assert!(c.no_warmup);
    assert_eq!(c.addr.to_string(), "127.0.0.1:2", "a flag beats the file");
    let err = parse(Some("max_bacth = 8\n"), &[]).unwrap_err().to_string();
    assert!(err.contains("unknown setting `max_bacth`"), "{err}");
    let err = parse(None, &["--max-batch", "0"]).unwrap_err().to_string();
    assert!(err.contains("max_batch must be at least 1"), "{err}");
}

#[test]
fn durations() {
    assert_eq!(parse_duration("250ms").unwrap(), Duration::from_millis(250));
    assert_eq!(parse_duration("1.5s").unwrap(), Duration::from_millis(1500));
    assert_eq!(parse_duration("2h").unwrap(), Duration::from_secs(7200));
    assert_eq!(parse_duration("30").unwrap(), Duration::from_secs(30));
    assert!(parse_duration("5 parsecs").is_err());
    assert!(parse_duration("-1s").is_err());
}

#[test]
fn secrets_stay_hidden() {
    let c = parse(None, &["--auth-token", "hunter2"]).unwrap();
    assert!(!format!("{c:?}").contains("hunter2"));
    assert_eq!(c.effective_admin_token().unwrap().expose(), "hunter2");
}
