//! Offline datasets for `diar-client replay`: D4RL HDF5 files (cargo feature `hdf5`) or a
//! small JSON format.
//!
//! * **HDF5** (`.hdf5`, `.h5`): D4RL's keys `observations` (N, obs_dim), `actions` (N, act_dim),
//!   and optionally `timeouts` / `terminals` (N,), read and checked by the `diar-d4rl` crate (the
//!   same reader as training's). Floats may be f32 or f64; flags bool or any integer type. Needs
//!   the `hdf5` feature (the HDF5 C library).
//! * **JSON** (any other extension): `{"observations": [[...], ...], "actions": [[...], ...],
//!   "timeouts": [false, ...], "terminals": [...]}` (the flag arrays optional).
//!
//! A row with a timeout or terminal ends a trajectory segment.

use std::path::Path;

use anyhow::{Context, bail, ensure};

/// Observations, actions and segment ends, row-major.
#[derive(Debug, Clone)]
pub struct Dataset {
    /// Values per observation.
    pub obs_dim: usize,
    /// Values per action.
    pub act_dim: usize,
    /// (N, obs_dim) row-major.
    pub observations: Vec<f32>,
    /// (N, act_dim) row-major.
    pub actions: Vec<f32>,
    /// `timeouts | terminals` per row (all false when absent).
    pub ends: Vec<bool>,
}

impl Dataset {
    /// Rows.
    pub fn len(&self) -> usize {
        self.ends.len()
    }

    /// No rows.
    pub fn is_empty(&self) -> bool {
        self.ends.is_empty()
    }

    /// Row `i`'s observation.
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.observations[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Row `i`'s action.
    pub fn action(&self, i: usize) -> &[f32] {
        &self.actions[i * self.act_dim..(i + 1) * self.act_dim]
    }

    /// Up to `count` segments `(first_row, len)` from row `offset` on: each runs to the next
    /// row with an end flag (inclusive), capped at `max_len` rows.
    pub fn segments(&self, offset: usize, count: usize, max_len: usize) -> Vec<(usize, usize)> {
        let mut out = Vec::new();
        let mut i = offset;
        while out.len() < count && i < self.len() {
            let mut j = i;
            while j < self.len() && j - i < max_len {
                j += 1;
                if self.ends[j - 1] {
                    break;
                }
            }
            out.push((i, j - i));
            // After a cap, skip to the end of that segment so each segment starts fresh.
            while j < self.len() && j > 0 && !self.ends[j - 1] {
                j += 1;
            }
            i = j;
        }
        out
    }

    fn check(self) -> anyhow::Result<Self> {
        let n = self.ends.len();
        ensure!(n > 0, "the dataset has no rows");
        ensure!(self.obs_dim > 0 && self.act_dim > 0, "empty observation or action rows");
        ensure!(self.observations.len() == n * self.obs_dim, "observations: expected {n} rows of {}", self.obs_dim);
        ensure!(self.actions.len() == n * self.act_dim, "actions: expected {n} rows of {}", self.act_dim);
        if let Some(i) = self.observations.iter().position(|x| !x.is_finite()) {
            bail!("observations: row {} has a non-finite value", i / self.obs_dim);
        }
        Ok(self)
    }
}

/// Loads `path` (HDF5 by extension `.hdf5`/`.h5`, else JSON).
pub fn load(path: &Path) -> anyhow::Result<Dataset> {
    let ext = path.extension().and_then(|e| e.to_str()).unwrap_or("").to_ascii_lowercase();
    let ds = if ext == "hdf5" || ext == "h5" { load_hdf5(path)? } else { load_json(path)? };
    ds.check().with_context(|| format!("reading {}", path.display()))
}

fn rows(v: &serde_json::Value, key: &str) -> anyhow::Result<(usize, Vec<f32>)> {
    let arr = v.get(key).and_then(|a| a.as_array()).with_context(|| format!("missing array {key:?}"))?;
    let mut width = None;
    let mut flat = Vec::new();
    for (i, row) in arr.iter().enumerate() {
        let row = row.as_array().with_context(|| format!("{key}[{i}] is not an array"))?;
        if *width.get_or_insert(row.len()) != row.len() {
            bail!("{key}[{i}] has {} values, row 0 has {}", row.len(), width.unwrap());
        }
        for x in row {
            flat.push(x.as_f64().with_context(|| format!("{key}[{i}] holds a non-number"))? as f32);
        }
    }
    Ok((width.unwrap_or(0), flat))
}

fn flags(v: &serde_json::Value, key: &str, n: usize) -> anyhow::Result<Vec<bool>> {
    match v.get(key) {
        None => Ok(vec![false; n]),
        Some(a) => {
            let a = a.as_array().with_context(|| format!("{key} is not an array"))?;
            ensure!(a.len() == n, "{key} has {} rows, observations {n}", a.len());
            a.iter()
                .map(|x| x.as_bool().or_else(|| x.as_f64().map(|f| f != 0.0)).with_context(|| format!("{key}: not a flag")))
                .collect()
        }
    }
}

/// Reads the JSON format.
pub fn load_json(path: &Path) -> anyhow::Result<Dataset> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let v: serde_json::Value = serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let (obs_dim, observations) = rows(&v, "observations")?;
    let (act_dim, actions) = rows(&v, "actions")?;
    let n = observations.len().checked_div(obs_dim).unwrap_or(0);
    let t = flags(&v, "timeouts", n)?;
    let d = flags(&v, "terminals", n)?;
    Ok(Dataset { obs_dim, act_dim, observations, actions, ends: t.iter().zip(&d).map(|(a, b)| *a || *b).collect() })
}

#[cfg(not(feature = "hdf5"))]
fn load_hdf5(path: &Path) -> anyhow::Result<Dataset> {
    bail!(
        "{}: this diar-client was built without HDF5 support; rebuild with \
         `cargo build --release -p diar-client --features hdf5` (needs libhdf5-dev), or use the JSON format",
        path.display()
    )
}

/// D4RL's observations and actions, and the segment flags when present, through `diar-d4rl`
/// (its errors name the file and the key).
#[cfg(feature = "hdf5")]
fn load_hdf5(path: &Path) -> anyhow::Result<Dataset> {
    let d = diar_d4rl::read(path, &diar_d4rl::Keys::POLICY)?;
    let ends = d.ends();
    Ok(Dataset { obs_dim: d.obs_dim, act_dim: d.act_dim, observations: d.observations, actions: d.actions, ends })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ds(ends: &[bool]) -> Dataset {
        let n = ends.len();
        Dataset { obs_dim: 1, act_dim: 1, observations: vec![0.0; n], actions: vec![0.0; n], ends: ends.to_vec() }
    }

    #[test]
    fn segments_split_at_ends_and_cap() {
        let d = ds(&[false, false, true, false, true, false, false, false, false]);
        assert_eq!(d.segments(0, 10, 100), vec![(0, 3), (3, 2), (5, 4)]);
        assert_eq!(d.segments(0, 2, 2), vec![(0, 2), (3, 2)]);
        assert_eq!(d.segments(1, 1, 100), vec![(1, 2)]);
        assert_eq!(d.segments(9, 1, 100), vec![]);
    }

    #[test]
    fn json_round_trip() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.json");
        std::fs::write(&p, r#"{"observations": [[1,2],[3,4]], "actions": [[0.5],[-0.5]], "timeouts": [false, true]}"#).unwrap();
        let d = load(&p).unwrap();
        assert_eq!((d.obs_dim, d.act_dim, d.len()), (2, 1, 2));
        assert_eq!(d.observation(1), &[3.0, 4.0]);
        assert_eq!(d.action(1), &[-0.5]);
        assert_eq!(d.ends, vec![false, true]);
        std::fs::write(&p, r#"{"observations": [[1,2],[3]], "actions": [[0],[0]]}"#).unwrap();
        assert!(load(&p).unwrap_err().to_string().contains("observations[1]"));
    }

    /// The HDF5 reader's checks (diar-d4rl) reach the CLI naming the file and the key.
    #[cfg(feature = "hdf5")]
    #[test]
    fn hdf5_errors_name_the_file_and_the_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.hdf5");
        let w = diar_d4rl::Writer::create(&p).unwrap();
        w.floats("observations", &[3, 2], &[0.0; 6]).unwrap().floats("actions", &[2, 1], &[0.0; 2]).unwrap();
        w.finish().unwrap();
        let msg = format!("{:#}", load(&p).unwrap_err());
        assert!(msg.contains("d.hdf5") && msg.contains("`actions`: 2 rows"), "{msg}");
        std::fs::write(&p, b"not hdf5").unwrap();
        assert!(format!("{:#}", load(&p).unwrap_err()).contains("not a readable HDF5 file"));
    }
}
