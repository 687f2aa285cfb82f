//! Bundle save → load round trip and the typed error of each corruption.

use std::collections::HashMap;
use std::path::Path;

use candle_core::{DType, Device, Tensor};
use diar::bundle::random::{RandomBundleSpec, random_weights, write_random_bundle};
use diar::bundle::{Bundle, MANIFEST_FILE, Manifest, sha256_hex};
use diar::BundleError;

use crate::common::values;

fn fresh(dir: &Path) -> Manifest {
    write_random_bundle(dir, &RandomBundleSpec { with_aux_denoiser: true, ..RandomBundleSpec::tiny("maze2d-test") }, 11).unwrap()
}

fn load(dir: &Path) -> Result<Bundle, BundleError> {
    Bundle::load(dir, &Device::Cpu)
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let p = dir.join(MANIFEST_FILE);
    let mut v: serde_json::Value = serde_json::from_slice(&std::fs::read(&p).unwrap()).unwrap();
    f(&mut v);
    std::fs::write(&p, serde_json::to_vec_pretty(&v).unwrap()).unwrap();
}

/// Replaces `file`'s tensors and records the new hash in the manifest (so only the content check
/// can catch the change).
fn rewrite_weights(dir: &Path, network: &str, tensors: HashMap<String, Tensor>) {
    let file = format!("{network}.safetensors");
    candle_core::safetensors::save(&tensors, dir.join(&file)).unwrap();
    let sha = sha256_hex(&std::fs::read(dir.join(&file)).unwrap());
    edit_manifest(dir, |m| m["networks"][network]["sha256"] = sha.into());
}

fn q_tensors(dir: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(dir.join("q.safetensors"), &Device::Cpu).unwrap()
}

#[test]
fn save_then_load_round_trips_bit_exactly() {
    let tmp = tempfile::tempdir().unwrap();
    let written = fresh(tmp.path());
    let b = load(tmp.path()).unwrap();
    assert_eq!(b.manifest, written);
    assert!(b.aux_denoiser.is_some());
    let weights = random_weights(&written, 11).unwrap();
    for (file, map) in [("skill", &weights.skill), ("denoiser", &weights.denoiser), ("q", &weights.q), ("value", &weights.value)] {
        let on_disk = candle_core::safetensors::load(tmp.path().join(format!("{file}.safetensors")), &Device::Cpu).unwrap();
        assert_eq!(on_disk.len(), map.len(), "{file}");
        for (name, t) in map {
            let a: Vec<u32> = values(t).iter().map(|v| v.to_bits()).collect();
            let b: Vec<u32> = values(&on_disk[name]).iter().map(|v| v.to_bits()).collect();
            assert_eq!(a, b, "{file}/{name}");
        }
    }
    // Saving the loaded manifest again reproduces the same files (stable hashes).
    let tmp2 = tempfile::tempdir().unwrap();
    let again = diar::bundle::save_bundle(tmp2.path(), &b.manifest, &weights).unwrap();
    assert_eq!(again.networks, written.networks);
}

#[test]
fn missing_manifest_is_an_io_error() {
    let tmp = tempfile::tempdir().unwrap();
    assert!(matches!(load(tmp.path()), Err(BundleError::Io { path, .. }) if path.ends_with(MANIFEST_FILE)));
}

#[test]
fn malformed_manifest_json_is_a_manifest_error() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    std::fs::write(tmp.path().join(MANIFEST_FILE), b"{\"format_version\": 1, \"name\": ").unwrap();
    assert!(matches!(load(tmp.path()), Err(BundleError::Manifest { .. })));
    std::fs::write(tmp.path().join(MANIFEST_FILE), b"{\"format_version\": 1}").unwrap();
    assert!(matches!(load(tmp.path()), Err(BundleError::Manifest { .. })), "missing fields");
}

#[test]
fn format_1_bundles_load_and_are_upgraded() {
    let tmp = tempfile::tempdir().unwrap();
    let written = fresh(tmp.path());
    edit_manifest(tmp.path(), |m| {
        let o = m.as_object_mut().unwrap();
        o.insert("format_version".into(), 1.into());
        o.remove("untrained_networks");
        let nets = o["networks"].as_object_mut().unwrap();
        let aux = nets.remove("aux_denoiser").unwrap();
        nets.insert("prior".into(), aux);
    });
    let b = load(tmp.path()).expect("a format-1 bundle loads");
    assert_eq!(b.manifest.format_version, diar::bundle::FORMAT_VERSION);
    assert!(b.aux_denoiser.is_some(), "format 1's `prior` is the auxiliary denoiser");
    // The random-bundle tool's format-1 provenance marks every network untrained.
    assert_eq!(b.manifest.untrained_networks, written.untrained_networks);
    assert!(b.manifest.has_untrained_networks());
    // A trained format-1 bundle (any other provenance) lists none.
    edit_manifest(tmp.path(), |m| m["provenance"]["created_by"] = "diar train 0.1.0".into());
    assert!(!load(tmp.path()).unwrap().manifest.has_untrained_networks());
}

#[test]
fn unknown_untrained_network_names_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    edit_manifest(tmp.path(), |m| m["untrained_networks"] = serde_json::json!(["policy"]));
    assert!(matches!(load(tmp.path()), Err(BundleError::Invalid { field, .. }) if field == "untrained_networks"));
}

#[test]
fn unknown_format_version_is_refused() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    edit_manifest(tmp.path(), |m| m["format_version"] = 3.into());
    assert!(matches!(load(tmp.path()), Err(BundleError::UnsupportedFormat { found: 3, supported: 2, .. })));
}

#[test]
fn inconsistent_manifest_fields_name_the_field() {
    type Edit = fn(&mut serde_json::Value);
    let cases: [(&str, Edit); 8] = [
        ("networks.skill.config.obs_dim", |m| m["obs_dim"] = 5.into()),
        ("normalization.obs_std", |m| m["normalization"]["obs_std"][0] = 0.0.into()),
        ("action_low", |m| m["action_low"][0] = 2.0.into()),
        ("action_high", |m| m["action_high"] = serde_json::json!([1.0])),
        ("networks.q.file", |m| m["networks"]["q"]["file"] = "../q.safetensors".into()),
        ("networks.value.sha256", |m| m["networks"]["value"]["sha256"] = "".into()),
        ("name", |m| m["name"] = "bad name/../".into()),
        ("planner.sampler", |m| m["planner"]["sampler"] = serde_json::json!({"kind": "ddim", "steps": 10_000})),
    ];
    for (field, edit) in cases {
        let tmp = tempfile::tempdir().unwrap();
        fresh(tmp.path());
        edit_manifest(tmp.path(), edit);
        match load(tmp.path()) {
            Err(BundleError::Invalid { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: expected Invalid, got {other:?}"),
        }
    }
}

#[test]
fn missing_weight_file_is_an_io_error_naming_it() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    std::fs::remove_file(tmp.path().join("value.safetensors")).unwrap();
    assert!(matches!(load(tmp.path()), Err(BundleError::Io { path, .. }) if path.ends_with("value.safetensors")));
}

#[test]
fn modified_weight_file_fails_its_hash() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    let p = tmp.path().join("denoiser.safetensors");
    let mut bytes = std::fs::read(&p).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x40;
    std::fs::write(&p, bytes).unwrap();
    assert!(matches!(load(tmp.path()), Err(BundleError::HashMismatch { path, .. }) if path.ends_with("denoiser.safetensors")));
}

#[test]
fn truncated_weight_file_is_a_safetensors_error() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    let p = tmp.path().join("skill.safetensors");
    let bytes = std::fs::read(&p).unwrap();
    for cut in [0, 7, 100, bytes.len() / 2, bytes.len() - 1] {
        std::fs::write(&p, &bytes[..cut]).unwrap();
        let sha = sha256_hex(&bytes[..cut]);
        edit_manifest(tmp.path(), |m| m["networks"]["skill"]["sha256"] = sha.into());
        assert!(
            matches!(load(tmp.path()), Err(BundleError::Safetensors { ref path, .. }) if path.ends_with("skill.safetensors")),
            "cut at {cut}"
        );
    }
}

#[test]
fn missing_extra_misshaped_mistyped_and_non_finite_tensors_are_named() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    let original = q_tensors(tmp.path());
    let victim = "q2.head.fc0.weight".to_string();
    assert!(original.contains_key(&victim));

    let mut t = original.clone();
    t.remove(&victim);
    rewrite_weights(tmp.path(), "q", t);
    assert!(matches!(load(tmp.path()), Err(BundleError::MissingTensor { tensor, .. }) if tensor == victim));

    let mut t = original.clone();
    t.insert("q3.extra".into(), Tensor::zeros(3, DType::F32, &Device::Cpu).unwrap());
    rewrite_weights(tmp.path(), "q", t);
    assert!(matches!(load(tmp.path()), Err(BundleError::UnexpectedTensor { tensor, .. }) if tensor == "q3.extra"));

    let mut t = original.clone();
    let (o, i) = original[&victim].dims2().unwrap();
    t.insert(victim.clone(), Tensor::zeros((o, i + 1), DType::F32, &Device::Cpu).unwrap());
    rewrite_weights(tmp.path(), "q", t);
    assert!(matches!(load(tmp.path()),
        Err(BundleError::ShapeMismatch { tensor, expected, found, .. }) if tensor == victim && expected == vec![o, i] && found == vec![o, i + 1]));

    let mut t = original.clone();
    t.insert(victim.clone(), original[&victim].to_dtype(DType::F64).unwrap());
    rewrite_weights(tmp.path(), "q", t);
    assert!(matches!(load(tmp.path()), Err(BundleError::DtypeMismatch { tensor, .. }) if tensor == victim));

    let mut t = original.clone();
    let mut v = values(&original[&victim]);
    v[3] = f32::NAN;
    t.insert(victim.clone(), Tensor::from_vec(v, (o, i), &Device::Cpu).unwrap());
    rewrite_weights(tmp.path(), "q", t);
    assert!(matches!(load(tmp.path()), Err(BundleError::NonFinite { tensor, .. }) if tensor == victim));

    rewrite_weights(tmp.path(), "q", original);
    load(tmp.path()).expect("restored bundle loads");
}

#[test]
fn config_that_disagrees_with_the_weights_is_a_shape_mismatch() {
    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    edit_manifest(tmp.path(), |m| m["networks"]["skill"]["config"]["hidden"] = 32.into());
    assert!(matches!(load(tmp.path()), Err(BundleError::ShapeMismatch { path, .. }) if path.ends_with("skill.safetensors")));
}

#[test]
fn a_manifests_revaluation_margin_is_every_episodes_default() {
    use diar::planner::{Planner, Policy, RevaluationOptions};

    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    // Written without the key (the paper's rule, margin 0), so existing bundles read the same.
    let raw: serde_json::Value = serde_json::from_slice(&std::fs::read(tmp.path().join(MANIFEST_FILE)).unwrap()).unwrap();
    assert!(raw["planner"].get("revaluation_margin").is_none(), "{}", raw["planner"]);
    let p = Planner::from_bundle(load(tmp.path()).unwrap()).unwrap();
    assert_eq!(p.defaults().revaluation, RevaluationOptions::default());

    edit_manifest(tmp.path(), |m| m["planner"]["revaluation_margin"] = 0.05.into());
    let b = load(tmp.path()).unwrap();
    assert_eq!(b.manifest.planner.revaluation_margin, 0.05);
    let want = RevaluationOptions { margin: 0.05, ..RevaluationOptions::default() };
    // Both ways of building a planner read it, and every other default stays the manifest's.
    let from_bundle = Planner::from_bundle(b.clone()).unwrap();
    let from_policy = Planner::from_policy(Policy::load(tmp.path(), &Device::Cpu).unwrap()).unwrap();
    for d in [from_bundle.defaults(), from_policy.defaults()] {
        assert_eq!(d.revaluation, want);
        assert_eq!((d.num_samples, d.ranker, d.mode), (b.manifest.planner.num_samples, b.manifest.planner.ranker, diar::planner::Mode::Diar));
    }
    // Saving the manifest keeps the margin.
    assert_eq!(serde_json::to_value(&b.manifest).unwrap()["planner"]["revaluation_margin"], 0.05);
}

#[test]
fn a_manifests_q_ascent_is_every_episodes_default() {
    use diar::planner::{AscentWhen, Mode, Planner, QAscent};

    let tmp = tempfile::tempdir().unwrap();
    fresh(tmp.path());
    // Written without the key (no ascent), so existing bundles read the same.
    let raw: serde_json::Value = serde_json::from_slice(&std::fs::read(tmp.path().join(MANIFEST_FILE)).unwrap()).unwrap();
    assert!(raw["planner"].get("q_ascent").is_none(), "{}", raw["planner"]);
    assert!(Planner::from_bundle(load(tmp.path()).unwrap()).unwrap().defaults().q_ascent.is_off());

    // A manifest without `when` (written before it existed) climbs every plan, as it did.
    edit_manifest(tmp.path(), |m| m["planner"]["q_ascent"] = serde_json::json!({"steps": 10, "step_size": 0.4}));
    assert_eq!(load(tmp.path()).unwrap().manifest.planner.q_ascent.when, AscentWhen::Always);

    edit_manifest(tmp.path(), |m| m["planner"]["q_ascent"] = serde_json::json!({"steps": 10, "step_size": 1.4, "when": "stuck"}));
    let b = load(tmp.path()).unwrap();
    let d = Planner::from_bundle(b.clone()).unwrap().defaults().clone();
    assert_eq!((d.mode, d.q_ascent), (Mode::Diar, QAscent { steps: 10, step_size: 1.4, when: AscentWhen::Stuck }));
    let saved = serde_json::to_value(&b.manifest).unwrap();
    assert_eq!(saved["planner"]["q_ascent"]["when"].as_str(), Some("stuck"));
    // A value the planner does not know is refused at load.
    edit_manifest(tmp.path(), |m| m["planner"]["q_ascent"]["when"] = "sometimes".into());
    assert!(load(tmp.path()).is_err());
}
