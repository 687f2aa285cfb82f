//! Reading and writing D4RL-format HDF5 files (feature `hdf5`), through the `diar-d4rl` crate.
//!
//! Keys: `observations` (N, obs_dim), `actions` (N, act_dim), `rewards` (N,), `terminals` (N,),
//! `timeouts` (N,), and optionally `infos/goal` (N, goal_dim) ([`diar_d4rl::Keys::FULL`]). Other
//! keys (`infos/qpos`, `infos/qvel`, attributes, ...) are ignored.
//!
//! Accepted element types: f32 or f64 for the float arrays (f64 is narrowed to f32, and a value
//! that does not fit becomes a [`DataError::NonFinite`]); for the flags, HDF5/h5py booleans, or any
//! signed or unsigned integer width (non-zero is true). Every error is a [`DataError::InFile`]
//! naming the file, around a variant naming the key (the reader's own errors already come so).
//!
//! The `hdf5` crate is re-exported as [`hdf5`] so callers can write extra keys or fixtures
//! without depending on it themselves.

use std::path::Path;

use diar_d4rl::{Keys, Writer};
pub use diar_d4rl::hdf5;

use super::dataset::{Dataset, KEY_ACTIONS, KEY_GOALS, KEY_OBSERVATIONS, KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS};
use super::DataError;

fn read_file(path: &Path) -> Result<Dataset, DataError> {
    let d = diar_d4rl::read(path, &Keys::FULL)?;
    let required = "Keys::FULL reads rewards, terminals and timeouts or fails";
    let (rewards, terminals, timeouts) = (d.rewards.expect(required), d.terminals.expect(required), d.timeouts.expect(required));
    let data = Dataset::new(d.obs_dim, d.observations, d.act_dim, d.actions, rewards, terminals, timeouts)?;
    match d.goals {
        Some((goal_dim, goals)) => data.with_goals(goal_dim, goals),
        None => Ok(data),
    }
}

/// Reads a D4RL-format HDF5 file into memory, validating presence, rank (2-D observations,
/// actions and goals; 1-D rewards and flags), equal N, element types and finiteness of every key.
pub fn read_d4rl(path: impl AsRef<Path>) -> Result<Dataset, DataError> {
    let path = path.as_ref();
    read_file(path).map_err(|e| e.in_file(path))
}

fn write_file(path: &Path, data: &Dataset) -> Result<(), DataError> {
    let (w, n) = (Writer::create(path)?, data.len());
    w.floats(KEY_OBSERVATIONS, &[n, data.obs_dim()], data.observations())?
        .floats(KEY_ACTIONS, &[n, data.act_dim()], data.actions())?
        .floats(KEY_REWARDS, &[n], data.rewards())?
        .flags(KEY_TERMINALS, data.terminals())?
        .flags(KEY_TIMEOUTS, data.timeouts())?;
    if let (Some(goal_dim), Some(goals)) = (data.goal_dim(), data.goals()) {
        w.floats(KEY_GOALS, &[n, goal_dim], goals)?;
    }
    w.finish()
}

/// Writes `data` as a D4RL-format HDF5 file (created or truncated): f32 arrays, h5py-compatible
/// boolean flags, `infos/goal` when the dataset has goals. [`read_d4rl`] reads it back exactly.
pub fn write_d4rl(path: impl AsRef<Path>, data: &Dataset) -> Result<(), DataError> {
    let path = path.as_ref();
    write_file(path, data).map_err(|e| e.in_file(path))
}
