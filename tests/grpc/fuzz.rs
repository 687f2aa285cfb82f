//! Property tests (proptest) of what the server reads from outside: request messages and model
//! bundles.
//!
//! * `options_and_observations_validate_or_name_the_field`: arbitrary `EpisodeOptions` and
//!   observations (NaN, ±Inf, huge values, any length) through the server's validation, in
//!   process. Either accepted (and then within the documented bounds) or INVALID_ARGUMENT naming
//!   a field.
//! * `arbitrary_requests_get_clean_codes`: sequences of arbitrary StartEpisode / Act / ActBatch /
//!   Plan / GetEpisode / EndEpisode calls (random ids, strings, options, steps) against a live
//!   server. Every answer is OK, INVALID_ARGUMENT, NOT_FOUND or FAILED_PRECONDITION; the server
//!   stays up.
//! * `mutated_bundles_fail_with_a_typed_error`: arbitrary manifest bytes, JSON-level manifest
//!   mutations and byte-level safetensors mutations through `Bundle::load`. Never a panic; the
//!   largest single allocation while loading stays under [`ALLOC_LIMIT`] (a tracking global
//!   allocator, armed only on the loading thread).
//!
//! Case counts are moderate by default; `PROPTEST_CASES` sets every test's count. Each test
//! prints how many cases ran (`--nocapture` shows it). No failure files are written.

use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use candle_core::Device;
use diar::BundleError;
use diar::bundle::{Bundle, MANIFEST_FILE, sha256_hex};
use diar::planner::Planner;
use diar_server::convert::{MAX_OBSERVATION_Z, check_observation, resolve_options};
use diar_server::pb;
use diar_server::status::ServeError;
use proptest::prelude::*;
use proptest::test_runner::{Config, TestRunner};
use serde_json::{Value, json};
use tonic::Code;

use super::harness::{OBS, TestServer, write_tiny};

/// `diar::planner::options::MAX_NUM_SAMPLES` (not re-exported).
const MAX_NUM_SAMPLES: usize = 4096;

/// Largest single allocation allowed while loading a mutated tiny bundle (its files total
/// about 200 KB; the manifest reader caps a manifest at 4 MiB).
const ALLOC_LIMIT: usize = 64 << 20;

// ---- allocation tracking -------------------------------------------------------------------

/// The system allocator, recording the largest request made by a thread that armed it.
struct Tracking;

thread_local! {
    static ARMED: Cell<bool> = const { Cell::new(false) };
    static LARGEST: Cell<usize> = const { Cell::new(0) };
}

fn note(size: usize) {
    let _ = ARMED.try_with(|a| {
        if a.get() {
            let _ = LARGEST.try_with(|l| l.set(l.get().max(size)));
        }
    });
}

// SAFETY: every call is forwarded unchanged to `System`; the bookkeeping touches only
// const-initialised thread-locals (no allocation, no destructor).
unsafe impl GlobalAlloc for Tracking {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc(layout) }
    }
    unsafe fn alloc_zeroed(&self, layout: Layout) -> *mut u8 {
        note(layout.size());
        unsafe { System.alloc_zeroed(layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        note(new_size);
        unsafe { System.realloc(ptr, layout, new_size) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        unsafe { System.dealloc(ptr, layout) }
    }
}

#[global_allocator]
static ALLOCATOR: Tracking = Tracking;

/// Runs `f` with tracking armed on this thread; its result and the largest allocation.
fn tracked<T>(f: impl FnOnce() -> T) -> (T, usize) {
    LARGEST.with(|l| l.set(0));
    ARMED.with(|a| a.set(true));
    let out = f();
    ARMED.with(|a| a.set(false));
    (out, LARGEST.with(|l| l.get()))
}

// ---- runner --------------------------------------------------------------------------------

/// `PROPTEST_CASES` when set, else `default`.
fn cases(default: u32) -> u32 {
    std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(default)
}

/// Runs `test` on `cases(default)` values of `strategy`; panics with the shrunk failing input.
fn check<S: Strategy>(name: &str, default: u32, strategy: S, test: impl Fn(S::Value) -> Result<(), TestCaseError>)
where
    S::Value: std::fmt::Debug,
{
    let n = cases(default);
    let config = Config { cases: n, failure_persistence: None, max_shrink_iters: 256, ..Config::default() };
    let mut runner = TestRunner::new(config);
    let ran = AtomicU64::new(0);
    let t = Instant::now();
    let result = runner.run(&strategy, |v| {
        ran.fetch_add(1, Ordering::Relaxed);
        test(v)
    });
    println!(
        "fuzz {name}: {} cases ({n} passing required) in {:.2} s",
        ran.load(Ordering::Relaxed),
        t.elapsed().as_secs_f64()
    );
    if let Err(e) = result {
        panic!("fuzz {name}: {e}");
    }
}

// ---- strategies ----------------------------------------------------------------------------

fn any_f64() -> impl Strategy<Value = f64> {
    prop_oneof![prop::num::f64::ANY, -10.0..10.0f64, Just(f64::NAN), Just(f64::INFINITY), Just(f64::MAX)]
}

/// Mostly in-range, sometimes anything.
fn small_or_any(range: std::ops::Range<u32>) -> impl Strategy<Value = u32> {
    prop_oneof![3 => range, 1 => any::<u32>()]
}

fn text() -> impl Strategy<Value = String> {
    prop_oneof![
        Just(String::new()),
        prop::sample::select(vec!["ddim", "ddpm", "DDIM", "diar", "ldcq", "no_revaluation", "tiny"])
            .prop_map(String::from),
        ".{0,24}",
    ]
}

fn options() -> impl Strategy<Value = pb::EpisodeOptions> {
    (
        (
            prop::option::of(prop_oneof![1..32u32, any::<u32>()]),
            prop::option::of(text()),
            prop::option::of(small_or_any(0..60)),
            prop::option::of(text()),
            prop::option::of(any_f64()),
            prop::option::of(any_f64()),
        ),
        (
            prop::option::of(small_or_any(0..20)),
            prop::option::of(any_f64()),
            prop::option::of(small_or_any(0..4)),
            prop::option::of(any::<bool>()),
            prop::option::of(any::<u32>()),
            prop::option::of(small_or_any(0..40)),
        ),
    )
        .prop_map(
            |(
                (num_samples, sampler, sampler_steps, mode, guidance_weight, eta),
                (extra, margin, resamples, check, between, reuse),
            )| {
                pb::EpisodeOptions {
                    num_samples,
                    sampler,
                    sampler_steps,
                    mode,
                    guidance_weight,
                    eta,
                    extra_steps: extra,
                    revaluation_margin: margin,
                    max_resamples: resamples,
                    check_after_plan: check,
                    min_steps_between: between,
                    reuse_steps: reuse,
                    q_ascent_steps: None,
                    q_ascent_step: None,
                    ranker: None,
                    q_ascent_when: None,
                }
            },
        )
}

fn observation() -> impl Strategy<Value = Vec<f32>> {
    prop_oneof![
        2 => prop::collection::vec(-5.0..5.0f32, 4),
        2 => prop::collection::vec(prop::num::f32::ANY, 4),
        1 => prop::collection::vec(prop::num::f32::ANY, 0..12),
        1 => prop::collection::vec(prop_oneof![Just(f32::NAN), Just(f32::NEG_INFINITY), Just(f32::MAX)], 1..6),
    ]
}

// ---- validation, in process ----------------------------------------------------------------

fn tiny_planner() -> (tempfile::TempDir, Planner<Bundle>) {
    let dir = tempfile::tempdir().unwrap();
    write_tiny(&dir.path().join("tiny"), "tiny", 7);
    let bundle = Bundle::load(&dir.path().join("tiny"), &Device::Cpu).unwrap();
    (dir, Planner::from_bundle(bundle).unwrap())
}

/// An INVALID_ARGUMENT message names a field path: `options.eta: ...`, `observation[2]: ...`.
fn names_a_field(message: &str, prefix: &str) -> bool {
    message.split_once(": ").is_some_and(|(field, reason)| {
        field.starts_with(prefix)
            && !reason.is_empty()
            && field.chars().all(|c| c.is_ascii_alphanumeric() || "._[]".contains(c))
    })
}

#[test]
fn options_and_observations_validate_or_name_the_field() {
    let (_dir, planner) = tiny_planner();
    let (defaults, schedule) = (planner.defaults(), planner.schedule());
    check("options", 2000, prop::option::of(options()), |o| {
        match resolve_options(o.as_ref(), defaults, schedule, "options") {
            Ok(r) => {
                prop_assert!((1..=MAX_NUM_SAMPLES).contains(&r.num_samples));
                prop_assert!(r.guidance_weight.is_finite() && r.revaluation.margin.is_finite());
                prop_assert!(r.revaluation.max_resamples <= 64);
                prop_assert!(r.validate(schedule).is_ok());
            }
            Err(e @ ServeError::InvalidArgument { .. }) => {
                let m = e.to_string();
                prop_assert!(names_a_field(&m, "options."), "{m}");
            }
            Err(other) => prop_assert!(false, "not INVALID_ARGUMENT: {other:?}"),
        }
        Ok(())
    });
    let manifest = &diar::planner::Policy::Skills(planner.networks().clone()).card();
    check("observations", 2000, observation(), |obs| {
        match check_observation(&obs, manifest, "observation") {
            Ok(()) => {
                prop_assert!(obs.len() == manifest.obs_dim && obs.iter().all(|v| v.is_finite()));
                let n = &manifest.normalization;
                for ((&x, &m), &s) in obs.iter().zip(&n.obs_mean).zip(&n.obs_std) {
                    prop_assert!(((f64::from(x) - f64::from(m)) / f64::from(s)).abs() <= MAX_OBSERVATION_Z);
                }
            }
            Err(e) => {
                prop_assert_eq!(e.code(), Code::InvalidArgument);
                let m = e.to_string();
                prop_assert!(names_a_field(&m, "observation"), "{m}");
            }
        }
        Ok(())
    });
}

// ---- requests, against a live server -------------------------------------------------------

/// Which episode a call names: one started earlier in the case, or any string.
#[derive(Debug, Clone)]
enum Id {
    Live(prop::sample::Index),
    Any(String),
}

#[derive(Debug, Clone)]
enum Call {
    Start {
        model: String,
        seed: Option<u64>,
        options: Option<pb::EpisodeOptions>,
    },
    Act {
        id: Id,
        obs: Vec<f32>,
        step: Option<u64>,
    },
    Batch(Vec<(Id, Vec<f32>, Option<u64>)>),
    Plan {
        model: String,
        obs: Vec<f32>,
        num_samples: Option<u32>,
        top_k: Option<u32>,
        options: Option<pb::EpisodeOptions>,
    },
    Get(Id),
    End(Id),
}

fn id() -> impl Strategy<Value = Id> {
    prop_oneof![3 => any::<prop::sample::Index>().prop_map(Id::Live), 1 => text().prop_map(Id::Any), 1 => "[0-9a-f]{32}".prop_map(Id::Any)]
}

fn step() -> impl Strategy<Value = Option<u64>> {
    prop::option::of(prop_oneof![0..4u64, any::<u64>()])
}

fn call() -> impl Strategy<Value = Call> {
    let model = || prop_oneof![3 => Just(String::new()), 1 => Just("tiny".to_string()), 1 => text()];
    prop_oneof![
        3 => (model(), any::<Option<u64>>(), prop::option::of(options()))
            .prop_map(|(model, seed, options)| Call::Start { model, seed, options }),
        4 => (id(), observation(), step()).prop_map(|(id, obs, step)| Call::Act { id, obs, step }),
        2 => prop::collection::vec((id(), observation(), step()), 0..5).prop_map(Call::Batch),
        1 => (model(), observation(), prop::option::of(prop_oneof![0..32u32, any::<u32>()]), any::<Option<u32>>(), prop::option::of(options()))
            .prop_map(|(model, obs, num_samples, top_k, options)| Call::Plan { model, obs, num_samples, top_k, options }),
        1 => id().prop_map(Call::Get),
        1 => id().prop_map(Call::End),
    ]
}

fn resolve(id: &Id, live: &[String]) -> String {
    match id {
        Id::Live(i) if !live.is_empty() => live[i.index(live.len())].clone(),
        Id::Live(_) => String::new(),
        Id::Any(s) => s.clone(),
    }
}

/// One call; the status code (OK on success), after checking an error's message.
async fn run_call(
    c: &mut pb::policy_service_client::PolicyServiceClient<tonic::transport::Channel>,
    call: &Call,
    live: &mut Vec<String>,
) -> Result<Code, String> {
    let result: Result<(), tonic::Status> = match call {
        Call::Start { model, seed, options } => {
            let r = c
                .start_episode(pb::StartEpisodeRequest { model: model.clone(), seed: *seed, options: options.clone(), ..Default::default() })
                .await;
            r.map(|r| live.push(r.into_inner().episode_id))
        }
        Call::Act { id, obs, step } => {
            let req = pb::ActRequest { episode_id: resolve(id, live), observation: obs.clone(), step: *step };
            c.act(req).await.map(|_| ())
        }
        Call::Batch(items) => {
            let requests = items
                .iter()
                .map(|(id, obs, step)| pb::ActRequest {
                    episode_id: resolve(id, live),
                    observation: obs.clone(),
                    step: *step,
                })
                .collect();
            c.act_batch(pb::ActBatchRequest { requests }).await.map(|_| ())
        }
        Call::Plan { model, obs, num_samples, top_k, options } => {
            let req = pb::PlanRequest {
                model: model.clone(),
                observation: obs.clone(),
                num_samples: *num_samples,
                top_k: *top_k,
                seed: Some(1),
                options: options.clone(),
            };
            c.plan(req).await.map(|_| ())
        }
        Call::Get(id) => c.get_episode(pb::GetEpisodeRequest { episode_id: resolve(id, live) }).await.map(|_| ()),
        Call::End(id) => c.end_episode(pb::EndEpisodeRequest { episode_id: resolve(id, live) }).await.map(|_| ()),
    };
    let Err(s) = result else { return Ok(Code::Ok) };
    let m = s.message();
    match s.code() {
        Code::InvalidArgument if names_a_field(m, "") => Ok(s.code()),
        Code::NotFound if m.starts_with("model ") || m.starts_with("episode ") || m.starts_with("requests[") => {
            Ok(s.code())
        }
        Code::FailedPrecondition if m.contains("step") => Ok(s.code()),
        code => Err(format!("{call:?} -> {code:?}: {m:?}")),
    }
}

#[test]
fn arbitrary_requests_get_clean_codes() {
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    let server = rt.block_on(TestServer::start(|c| c.max_act_batch = 4));
    let client = rt.block_on(server.policy());
    let codes = std::sync::Mutex::new(BTreeMap::<String, u64>::new());
    check("requests", 256, prop::collection::vec(call(), 1..8), |calls| {
        let mut c = client.clone();
        let out = rt.block_on(async {
            let mut live = Vec::new();
            let mut seen = Vec::new();
            for call in &calls {
                let code = tokio::time::timeout(Duration::from_secs(20), run_call(&mut c, call, &mut live))
                    .await
                    .map_err(|_| format!("{call:?} took over 20 s"))??;
                seen.push(code);
            }
            for id in live {
                let _ = c.end_episode(pb::EndEpisodeRequest { episode_id: id }).await;
            }
            Ok::<_, String>(seen)
        });
        match out {
            Ok(seen) => {
                let mut codes = codes.lock().unwrap();
                for code in seen {
                    *codes.entry(format!("{code:?}")).or_default() += 1;
                }
                Ok(())
            }
            Err(e) => Err(TestCaseError::fail(e)),
        }
    });
    println!("fuzz requests: answers by code {:?}", codes.lock().unwrap());
    rt.block_on(async {
        assert!(server.health("").await.is_ok(), "the server is still up");
        let mut c = server.policy().await;
        let id = super::harness::start_episode(&mut c, 0, Default::default()).await;
        super::harness::act(&mut c, &id, &OBS).await.expect("still serving");
        let text = server.http_get("/metrics").await.1;
        assert!(!text.contains("code=\"INTERNAL\"") && !text.contains("code=\"UNKNOWN\""), "{text}");
    });
}

// ---- bundles -------------------------------------------------------------------------------

#[derive(Debug, Clone)]
enum Edit {
    /// Replace the value at a path (an index into the manifest's paths).
    Set(prop::sample::Index, Value),
    /// Remove the key at a path.
    Remove(prop::sample::Index),
}

fn json_value() -> impl Strategy<Value = Value> {
    prop_oneof![
        Just(Value::Null),
        any::<bool>().prop_map(Value::from),
        (0u64..5000).prop_map(Value::from),
        prop_oneof![Just(u64::MAX), Just(1u64 << 40), Just(1u64 << 31), Just(100_000u64), Just(0u64)]
            .prop_map(Value::from),
        any::<i64>().prop_map(Value::from),
        prop::num::f64::NORMAL.prop_map(Value::from),
        ".{0,16}".prop_map(Value::from),
        Just(json!([])),
        Just(json!({})),
        Just(json!([1.0, 2.0, 3.0, 4.0, 5.0])),
    ]
}

/// Every path in `v`: keys of objects and indices of arrays, root excluded.
fn paths(v: &Value, prefix: &mut Vec<Value>, out: &mut Vec<Vec<Value>>) {
    match v {
        Value::Object(m) => {
            for (k, x) in m {
                prefix.push(Value::from(k.as_str()));
                out.push(prefix.clone());
                paths(x, prefix, out);
                prefix.pop();
            }
        }
        Value::Array(a) => {
            for (i, x) in a.iter().enumerate() {
                prefix.push(Value::from(i));
                out.push(prefix.clone());
                paths(x, prefix, out);
                prefix.pop();
            }
        }
        _ => {}
    }
}

fn apply(root: &mut Value, path: &[Value], edit: Option<Value>) {
    let (last, parents) = path.split_last().expect("non-empty path");
    // An earlier edit may have removed or replaced part of the path: then nothing happens.
    let mut v = root;
    for p in parents {
        let next = match p {
            Value::String(k) => v.get_mut(k.as_str()),
            Value::Number(i) => v.get_mut(i.as_u64().unwrap_or(u64::MAX) as usize),
            _ => None,
        };
        let Some(next) = next else { return };
        v = next;
    }
    match (v, last, edit) {
        (Value::Object(m), Value::String(k), Some(x)) => {
            m.insert(k.clone(), x);
        }
        (Value::Object(m), Value::String(k), None) => {
            m.remove(k);
        }
        (Value::Array(a), Value::Number(i), edit) => {
            let i = i.as_u64().unwrap_or(u64::MAX) as usize;
            match edit {
                Some(x) if i < a.len() => a[i] = x,
                None if i < a.len() => {
                    a.remove(i);
                }
                _ => {}
            }
        }
        _ => {}
    }
}


/// A manifest whose network is far larger than its weight file must be refused (ShapeMismatch
/// or Invalid) without allocating for the manifest's sizes. (This once aborted the process: the
/// loader built the network on zero tensors of the manifest's sizes before reading the file.)
#[test]
fn huge_network_sizes_are_refused_without_allocating() {
    for hidden in [4999u64, 1 << 20, 1 << 40] {
        let dir = tempfile::tempdir().unwrap();
        write_tiny(dir.path(), "tiny", 7);
        super::harness::edit_manifest(dir.path(), |m| m["networks"]["skill"]["config"]["hidden"] = hidden.into());
        let (r, largest) = tracked(|| Bundle::load(dir.path(), &Device::Cpu));
        assert!(r.is_err(), "hidden {hidden} loaded");
        assert!(largest <= ALLOC_LIMIT, "hidden {hidden}: {largest} bytes at once");
    }
}

#[derive(Debug, Clone)]
enum ByteEdit {
    Truncate(prop::sample::Index),
    Flip(Vec<(prop::sample::Index, u8)>),
    HeaderLength(u64),
    Insert(prop::sample::Index, Vec<u8>),
}

fn byte_edit() -> impl Strategy<Value = ByteEdit> {
    prop_oneof![
        any::<prop::sample::Index>().prop_map(ByteEdit::Truncate),
        prop::collection::vec((any::<prop::sample::Index>(), 1..=255u8), 1..8).prop_map(ByteEdit::Flip),
        prop_oneof![any::<u64>(), 0..4096u64].prop_map(ByteEdit::HeaderLength),
        (any::<prop::sample::Index>(), prop::collection::vec(any::<u8>(), 1..64))
            .prop_map(|(i, b)| ByteEdit::Insert(i, b)),
    ]
}

fn kind(r: &Result<Bundle, BundleError>) -> &'static str {
    match r {
        Ok(_) => "Ok",
        Err(BundleError::Io { .. }) => "Io",
        Err(BundleError::Manifest { .. }) => "Manifest",
        Err(BundleError::UnsupportedFormat { .. }) => "UnsupportedFormat",
        Err(BundleError::Invalid { .. }) => "Invalid",
        Err(BundleError::HashMismatch { .. }) => "HashMismatch",
        Err(BundleError::Safetensors { .. }) => "Safetensors",
        Err(BundleError::MissingTensor { .. }) => "MissingTensor",
        Err(BundleError::UnexpectedTensor { .. }) => "UnexpectedTensor",
        Err(BundleError::ShapeMismatch { .. }) => "ShapeMismatch",
        Err(BundleError::DtypeMismatch { .. }) => "DtypeMismatch",
        Err(BundleError::NonFinite { .. }) => "NonFinite",
        Err(_) => "other",
    }
}

/// Loads `dir` with allocation tracking; fails the case on an oversized allocation.
fn load_checked(dir: &Path, tally: &std::sync::Mutex<BTreeMap<&'static str, u64>>) -> Result<(), TestCaseError> {
    let (r, largest) = tracked(|| Bundle::load(dir, &Device::Cpu));
    *tally.lock().unwrap().entry(kind(&r)).or_default() += 1;
    prop_assert!(largest <= ALLOC_LIMIT, "loading allocated {largest} bytes at once ({})", kind(&r));
    if let Err(e) = &r {
        prop_assert!(!e.to_string().is_empty());
    }
    Ok(())
}

#[test]
fn mutated_bundles_fail_with_a_typed_error() {
    let pristine_dir = tempfile::tempdir().unwrap();
    write_tiny(pristine_dir.path(), "tiny", 7);
    let files: Vec<(String, Vec<u8>)> = std::fs::read_dir(pristine_dir.path())
        .unwrap()
        .map(|e| {
            let e = e.unwrap();
            (e.file_name().to_string_lossy().into_owned(), std::fs::read(e.path()).unwrap())
        })
        .collect();
    let files = Arc::new(files);
    let work = tempfile::tempdir().unwrap();
    let reset = |dir: &Path| {
        for (name, bytes) in files.iter() {
            std::fs::write(dir.join(name), bytes).unwrap();
        }
    };
    let manifest: Value =
        serde_json::from_slice(&std::fs::read(pristine_dir.path().join(MANIFEST_FILE)).unwrap()).unwrap();
    let mut all = Vec::new();
    paths(&manifest, &mut Vec::new(), &mut all);
    let tally = std::sync::Mutex::new(BTreeMap::new());

    check("manifest bytes", 256, prop::collection::vec(any::<u8>(), 0..2048), |bytes| {
        reset(work.path());
        std::fs::write(work.path().join(MANIFEST_FILE), &bytes).unwrap();
        load_checked(work.path(), &tally)
    });

    let edit = prop_oneof![
        4 => (any::<prop::sample::Index>(), json_value()).prop_map(|(i, v)| Edit::Set(i, v)),
        1 => any::<prop::sample::Index>().prop_map(Edit::Remove),
    ];
    check("manifest fields", 384, prop::collection::vec(edit, 1..4), |edits| {
        reset(work.path());
        let mut m = manifest.clone();
        for e in &edits {
            let (i, v) = match e {
                Edit::Set(i, v) => (i, Some(v.clone())),
                Edit::Remove(i) => (i, None),
            };
            // Paths are taken from the pristine manifest; an earlier edit may have removed one.
            let path = &all[i.index(all.len())];
            apply(&mut m, path, v);
        }
        std::fs::write(work.path().join(MANIFEST_FILE), serde_json::to_vec(&m).unwrap()).unwrap();
        load_checked(work.path(), &tally)
    });

    let weights = ["skill", "denoiser", "q", "value"];
    check("weight bytes", 256, (0..weights.len(), byte_edit(), any::<bool>()), |(w, edit, fix_hash)| {
        reset(work.path());
        let name = format!("{}.safetensors", weights[w]);
        let path = work.path().join(&name);
        let mut b = std::fs::read(&path).unwrap();
        match &edit {
            ByteEdit::Truncate(i) => b.truncate(i.index(b.len())),
            ByteEdit::Flip(flips) => {
                for (i, x) in flips {
                    let k = i.index(b.len());
                    b[k] ^= x;
                }
            }
            ByteEdit::HeaderLength(n) => b[..8].copy_from_slice(&n.to_le_bytes()),
            ByteEdit::Insert(i, bytes) => {
                let k = i.index(b.len());
                b.splice(k..k, bytes.iter().copied());
            }
        }
        std::fs::write(&path, &b).unwrap();
        if fix_hash {
            // Record the new hash so that the safetensors parser and the tensor checks are reached.
            let mut m = manifest.clone();
            m["networks"][weights[w]]["sha256"] = sha256_hex(&b).into();
            std::fs::write(work.path().join(MANIFEST_FILE), serde_json::to_vec(&m).unwrap()).unwrap();
        }
        load_checked(work.path(), &tally)
    });
    println!("fuzz bundles: outcomes {:?}", tally.lock().unwrap());
    reset(work.path());
    Bundle::load(work.path(), &Device::Cpu).expect("the pristine bundle still loads");
}
