//! The model registry: bundles loaded from the model directory, swapped atomically on reload.
//!
//! The directory holds one subdirectory per bundle (hidden ones are skipped, so a new bundle can
//! be staged in `.name.tmp/` and renamed into place). A model is keyed by its manifest's name.
//! Each load verifies the bundle ([`Bundle::load`]) and runs warm-up passes before the new set is
//! published; a bundle that fails is refused and the version it would have replaced keeps
//! serving. Episodes hold an `Arc` of the model they started on, so a swap never changes a
//! running episode's policy. Every bundle, at startup and on each reload, loads onto the one
//! device the server opened from `--device`.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, RwLock};
use std::time::{Instant, SystemTime};

use candle_core::Device;
use diar::bundle::{MANIFEST_FILE, sha256_hex};
use diar::planner::{ModelCard, Planner, Policy};

use crate::metrics::Metrics;
use crate::status::ServeError;

/// One loaded, warmed-up bundle.
#[derive(Debug)]
pub struct LoadedModel {
    /// The manifest's name.
    pub name: String,
    /// The manifest's version.
    pub version: String,
    /// Where it was loaded from.
    pub dir: PathBuf,
    /// SHA-256 of `manifest.json` (identifies this exact bundle).
    pub manifest_sha256: String,
    /// The planner over the bundle's networks.
    pub planner: Arc<Planner>,
    /// What the bundle is: kind, algorithm, dims, normalisation, bounds.
    pub card: ModelCard,
    /// The manifest lists untrained (seeded-random) networks.
    pub random_weights: bool,
    /// Load time.
    pub loaded_at: SystemTime,
}

impl LoadedModel {
    /// The bundle's card (from its verified manifest).
    pub fn card(&self) -> &ModelCard {
        &self.card
    }
}

/// An immutable set of models; replaced whole on reload.
#[derive(Debug, Default)]
pub struct ModelSet {
    /// Models by name.
    pub models: BTreeMap<String, Arc<LoadedModel>>,
    /// The model an empty name selects.
    pub default: Option<String>,
}

/// What a reload did to one model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Outcome {
    /// A new model or version now serves.
    Loaded,
    /// Same manifest as before; nothing reloaded.
    Unchanged,
    /// Its directory is gone.
    Removed,
    /// Refused; the previous version (if any) keeps serving.
    Failed(String),
}

/// One line of a reload report.
#[derive(Debug, Clone)]
pub struct ReloadEntry {
    /// Model name (or directory name when the manifest is unreadable).
    pub name: String,
    /// What happened.
    pub outcome: Outcome,
    /// The version serving now (empty if none).
    pub version: String,
    /// The version serving before (empty if none).
    pub previous_version: String,
}

/// The report of one reload.
#[derive(Debug, Clone, Default)]
pub struct ReloadReport {
    /// One entry per model or directory seen.
    pub entries: Vec<ReloadEntry>,
    /// The default model after the reload.
    pub default: Option<String>,
}

/// The registry.
#[derive(Debug)]
pub struct Registry {
    dir: PathBuf,
    configured_default: Option<String>,
    warmup: bool,
    device: Device,
    current: RwLock<Arc<ModelSet>>,
    reload_lock: tokio::sync::Mutex<()>,
    metrics: Metrics,
}

impl Registry {
    /// An empty registry over `dir` whose bundles load onto `device` (nothing loaded until
    /// [`Registry::reload`]).
    pub fn new(
        dir: PathBuf,
        configured_default: Option<String>,
        warmup: bool,
        device: Device,
        metrics: Metrics,
    ) -> Self {
        Self {
            dir,
            configured_default,
            warmup,
            device,
            current: RwLock::new(Arc::new(ModelSet::default())),
            reload_lock: tokio::sync::Mutex::new(()),
            metrics,
        }
    }

    /// The model directory.
    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// The current set.
    pub fn snapshot(&self) -> Arc<ModelSet> {
        Arc::clone(&self.current.read().unwrap_or_else(|e| e.into_inner()))
    }

    /// The model named `name`, or the default model for an empty name.
    pub fn resolve(&self, name: &str) -> Result<Arc<LoadedModel>, ServeError> {
        let set = self.snapshot();
        let name =
            if name.is_empty() { set.default.clone().ok_or(ServeError::NoDefaultModel)? } else { name.to_string() };
        set.models.get(&name).cloned().ok_or(ServeError::ModelNotFound(name))
    }

    /// Whether `name` is the default model now.
    pub fn is_default(&self, name: &str) -> bool {
        self.snapshot().default.as_deref() == Some(name)
    }

    /// Re-reads the model directory and publishes the new set (one reload at a time).
    pub async fn reload(&self) -> ReloadReport {
        let _guard = self.reload_lock.lock().await;
        let old = self.snapshot();
        let (dir, warmup, device, old2) = (self.dir.clone(), self.warmup, self.device.clone(), Arc::clone(&old));
        let metrics = self.metrics.clone();
        let scanned = tokio::task::spawn_blocking(move || scan(&dir, &old2, warmup, &device, &metrics)).await;
        let (models, mut entries) = match scanned {
            Ok(r) => r,
            Err(e) => {
                let entry = ReloadEntry {
                    name: String::new(),
                    outcome: Outcome::Failed(format!("reload task failed: {e}")),
                    version: String::new(),
                    previous_version: String::new(),
                };
                return ReloadReport { entries: vec![entry], default: old.default.clone() };
            }
        };
        for (name, m) in &old.models {
            if !models.contains_key(name) {
                entries.push(ReloadEntry {
                    name: name.clone(),
                    outcome: Outcome::Removed,
                    version: String::new(),
                    previous_version: m.version.clone(),
                });
            }
        }
        let default = match &self.configured_default {
            Some(d) if models.contains_key(d) => Some(d.clone()),
            Some(d) => {
                tracing::warn!(model = %d, "the configured default model is not loaded");
                None
            }
            None => old.default.clone().filter(|d| models.contains_key(d)).or_else(|| models.keys().next().cloned()),
        };
        for e in &entries {
            let outcome = match &e.outcome {
                Outcome::Loaded => "loaded",
                Outcome::Unchanged => continue,
                Outcome::Removed => "removed",
                Outcome::Failed(_) => "failed",
            };
            match &e.outcome {
                Outcome::Failed(err) => {
                    tracing::error!(model = %e.name, error = %err, still_serving = %e.version, "bundle refused")
                }
                _ => {
                    tracing::info!(model = %e.name, version = %e.version, previous = %e.previous_version, outcome, "model reload")
                }
            }
            if !e.previous_version.is_empty() && e.previous_version != e.version {
                self.metrics.model_info(&e.name, &e.previous_version, false);
            }
            if !e.version.is_empty() {
                self.metrics.model_info(&e.name, &e.version, true);
            }
        }
        let set = Arc::new(ModelSet { models, default: default.clone() });
        *self.current.write().unwrap_or_else(|e| e.into_inner()) = set;
        ReloadReport { entries, default }
    }
}

/// Scans `dir`: keeps unchanged models, loads new or changed ones, keeps the old version of any
/// that fails.
fn scan(
    dir: &Path,
    old: &ModelSet,
    warmup: bool,
    device: &Device,
    metrics: &Metrics,
) -> (BTreeMap<String, Arc<LoadedModel>>, Vec<ReloadEntry>) {
    let mut models = BTreeMap::new();
    let mut entries = Vec::new();
    let mut subdirs: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .filter_map(|e| e.ok())
            .filter(|e| !e.file_name().to_string_lossy().starts_with('.'))
            .map(|e| e.path())
            .filter(|p| p.is_dir())
            .collect(),
        Err(e) => {
            entries.push(ReloadEntry {
                name: dir.display().to_string(),
                outcome: Outcome::Failed(format!("cannot read model directory {}: {e}", dir.display())),
                version: String::new(),
                previous_version: String::new(),
            });
            // Keep serving what was loaded.
            return (old.models.clone(), entries);
        }
    };
    subdirs.sort();
    for sub in subdirs {
        let dir_name = sub.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
        let manifest_bytes = std::fs::read(sub.join(MANIFEST_FILE));
        let sha = manifest_bytes.as_ref().map(|b| sha256_hex(b)).unwrap_or_default();
        let previous = old.models.values().find(|m| m.dir == sub).cloned();
        if let Some(p) = &previous
            && p.manifest_sha256 == sha
            && !models.contains_key(&p.name)
        {
            models.insert(p.name.clone(), Arc::clone(p));
            entries.push(ReloadEntry {
                name: p.name.clone(),
                outcome: Outcome::Unchanged,
                version: p.version.clone(),
                previous_version: p.version.clone(),
            });
            continue;
        }
        let started = Instant::now();
        let loaded = load_model(&sub, warmup, device);
        let name = match &loaded {
            Ok(m) => m.name.clone(),
            Err(_) => previous.as_ref().map(|p| p.name.clone()).unwrap_or(dir_name.clone()),
        };
        let prev_version = previous.as_ref().map(|p| p.version.clone()).unwrap_or_default();
        match loaded {
            Ok(_) if models.contains_key(&name) => {
                metrics.model_load("failed", None);
                entries.push(ReloadEntry {
                    name: name.clone(),
                    outcome: Outcome::Failed(format!(
                        "{}: model name {name:?} is already used by another directory",
                        sub.display()
                    )),
                    version: models.get(&name).map(|m: &Arc<LoadedModel>| m.version.clone()).unwrap_or_default(),
                    previous_version: prev_version,
                });
            }
            Ok(m) => {
                metrics.model_load("loaded", Some(started.elapsed()));
                if m.random_weights {
                    tracing::warn!(
                        model = %m.name, version = %m.version, dir = %sub.display(),
                        "!!! SERVING A BUNDLE WITH RANDOM WEIGHTS: its actions are meaningless (test/placeholder bundle, not a trained policy) !!!"
                    );
                }
                if m.name != dir_name {
                    tracing::warn!(model = %m.name, dir = %sub.display(), "manifest name differs from its directory name");
                }
                tracing::info!(model = %m.name, version = %m.version, seconds = started.elapsed().as_secs_f64(), "bundle loaded");
                entries.push(ReloadEntry {
                    name: m.name.clone(),
                    outcome: Outcome::Loaded,
                    version: m.version.clone(),
                    previous_version: prev_version,
                });
                models.insert(m.name.clone(), Arc::new(m));
            }
            Err(err) => {
                metrics.model_load("failed", None);
                let kept = previous.filter(|p| !models.contains_key(&p.name));
                let version = kept.as_ref().map(|p| p.version.clone()).unwrap_or_default();
                if let Some(p) = kept {
                    models.insert(p.name.clone(), p);
                }
                entries.push(ReloadEntry {
                    name,
                    outcome: Outcome::Failed(err),
                    version,
                    previous_version: prev_version,
                });
            }
        }
    }
    (models, entries)
}

/// Loads, verifies and warms up the bundle in `dir` on `device`.
pub fn load_model(dir: &Path, warmup: bool, device: &Device) -> Result<LoadedModel, String> {
    let manifest_bytes =
        std::fs::read(dir.join(MANIFEST_FILE)).map_err(|e| format!("{}: {e}", dir.join(MANIFEST_FILE).display()))?;
    let policy = Policy::load(dir, device).map_err(|e| e.to_string())?;
    let card = policy.card();
    let random_weights = card.random_weights;
    let planner = Arc::new(Planner::from_policy(policy).map_err(|e| format!("{}: {e}", dir.display()))?);
    if warmup {
        warm_up(&planner).map_err(|e| format!("{}: warm-up failed: {e}", dir.display()))?;
    }
    Ok(LoadedModel {
        name: card.name.clone(),
        version: card.version.clone(),
        dir: dir.to_path_buf(),
        manifest_sha256: sha256_hex(&manifest_bytes),
        random_weights,
        loaded_at: SystemTime::now(),
        planner,
        card,
    })
}

/// Two steps of an episode (one plan, one plain step) and one stateless plan from the mean
/// observation, so the first real call pays no first-use costs.
fn warm_up(planner: &Arc<Planner>) -> diar::Result<()> {
    let obs = planner.networks().card().normalization.obs_mean;
    let mut episode = planner.start_episode(planner.defaults().clone(), 0)?;
    episode.act(&obs)?;
    episode.act(&obs)?;
    planner.plan(&[&obs], planner.defaults(), &[0])?;
    Ok(())
}
