//! The output directory of a training run and its metric logs.
//!
//! ```text
//! OUT/
//!   bundle/                the servable bundle (updated after each stage)
//!   checkpoints/<stage>/   latest and best weights, optimiser states, state.json (see checkpoint)
//!   metrics/<stage>.jsonl  one JSON object per logged step
//!   plots/<stage>.png      loss curves, drawn when the stage ends (feature `plot`)
//!   weights/<network>.safetensors  each finished stage's kept weights
//!   summary.json           per-stage summaries
//!   train_config.json      the resolved configuration
//! ```

use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, BufWriter, Write};
use std::path::{Path, PathBuf};

use crate::error::{Error, Result};

/// The output directory of a run.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Creates (or reopens) `root`.
    pub fn create(root: &Path) -> Result<Self> {
        for sub in ["checkpoints", "metrics", "bundle", "weights"] {
            let p = root.join(sub);
            std::fs::create_dir_all(&p).map_err(Error::io(p))?;
        }
        Ok(Self { root: root.to_path_buf() })
    }

    /// The run directory.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The bundle directory.
    pub fn bundle(&self) -> PathBuf {
        self.root.join("bundle")
    }

    /// A stage's checkpoint directory (created).
    pub fn checkpoints(&self, stage: &str) -> Result<PathBuf> {
        let p = self.root.join("checkpoints").join(stage);
        std::fs::create_dir_all(&p).map_err(Error::io(&p))?;
        Ok(p)
    }

    /// A stage's metric log.
    pub fn metrics(&self, stage: &str) -> PathBuf {
        self.root.join("metrics").join(format!("{stage}.jsonl"))
    }

    /// The kept weights of a network (`weights/NAME.safetensors`).
    pub fn weights(&self, network: &str) -> PathBuf {
        self.root.join("weights").join(format!("{network}.safetensors"))
    }
}

/// Append-only JSONL metric log; on resume, entries past the checkpoint are dropped.
pub struct MetricsLog {
    path: PathBuf,
    out: BufWriter<File>,
}

impl MetricsLog {
    /// Opens `path`, keeping only entries with `step ≤ keep_until` (all when starting fresh,
    /// `keep_until = 0` truncates).
    pub fn open(path: &Path, keep_until: u64) -> Result<Self> {
        let mut kept = Vec::new();
        if keep_until > 0 && path.exists() {
            let f = File::open(path).map_err(Error::io(path))?;
            for line in BufReader::new(f).lines() {
                let line = line.map_err(Error::io(path))?;
                let step = serde_json::from_str::<serde_json::Value>(&line)
                    .ok()
                    .and_then(|v| v.get("step").and_then(|s| s.as_u64()));
                if step.is_some_and(|s| s <= keep_until) {
                    kept.push(line);
                }
            }
        }
        let f = OpenOptions::new().create(true).write(true).truncate(true).open(path).map_err(Error::io(path))?;
        let mut out = BufWriter::new(f);
        for line in kept {
            writeln!(out, "{line}").map_err(Error::io(path))?;
        }
        Ok(Self { path: path.to_path_buf(), out })
    }

    /// Writes one entry.
    pub fn log(&mut self, step: u64, metrics: &[(&str, f64)]) -> Result<()> {
        let mut obj = serde_json::Map::new();
        obj.insert("step".into(), step.into());
        for (k, v) in metrics {
            obj.insert((*k).into(), serde_json::Value::from(*v));
        }
        writeln!(self.out, "{}", serde_json::Value::Object(obj)).map_err(Error::io(&self.path))?;
        self.out.flush().map_err(Error::io(&self.path))
    }
}

/// Reads a metric log back (for plots and summaries).
pub fn read_metrics(path: &Path) -> Result<Vec<serde_json::Map<String, serde_json::Value>>> {
    let f = File::open(path).map_err(Error::io(path))?;
    let mut out = Vec::new();
    for line in BufReader::new(f).lines() {
        let line = line.map_err(Error::io(path))?;
        if let Ok(serde_json::Value::Object(m)) = serde_json::from_str(&line) {
            out.push(m);
        }
    }
    Ok(out)
}

/// Writes `value` as pretty JSON to `path`.
pub fn write_json(path: &Path, value: &impl serde::Serialize) -> Result<()> {
    let bytes = serde_json::to_vec_pretty(value).map_err(Error::json(path.display()))?;
    std::fs::write(path, bytes).map_err(Error::io(path))
}
