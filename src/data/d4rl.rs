//! Reading and writing D4RL-format HDF5 files (feature `hdf5`).
//!
//! Keys: `observations` (N, obs_dim), `actions` (N, act_dim), `rewards` (N,), `terminals` (N,),
//! `timeouts` (N,), and optionally `infos/goal` (N, goal_dim). Other keys (`infos/qpos`,
//! `infos/qvel`, attributes, ...) are ignored.
//!
//! Accepted element types: f32 or f64 for the float arrays (f64 is narrowed to f32, and a value
//! that does not fit becomes a [`DataError::NonFinite`]); for the flags, HDF5/h5py booleans, or any
//! signed or unsigned integer width (non-zero is true). Every error is a [`DataError::InFile`]
//! naming the file, around a variant naming the key.
//!
//! The `hdf5` crate is re-exported as [`hdf5`] so callers can write extra keys or fixtures
//! without depending on it themselves.

use std::path::Path;

pub use hdf5;
use hdf5::types::{FloatSize, TypeDescriptor};

use super::dataset::{
    Dataset, KEY_ACTIONS, KEY_GOALS, KEY_OBSERVATIONS, KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS, check_finite,
};
use super::error::DataError;

/// A flag byte read through the HDF5 boolean type without trusting its value to be 0 or 1.
#[repr(transparent)]
#[derive(Clone, Copy)]
struct FlagByte(u8);

// SAFETY: `TypeDescriptor::Boolean` is HDF5's 1-byte int8 enum {FALSE = 0, TRUE = 1} (what h5py
// writes for numpy bool). `FlagByte` is one byte of alignment 1 for which every bit pattern is
// valid, so reading any stored byte into it is sound (reading into `bool` would not be for a byte
// other than 0 or 1).
unsafe impl hdf5::H5Type for FlagByte {
    fn type_descriptor() -> TypeDescriptor {
        TypeDescriptor::Boolean
    }
}

fn hdf5_err(key: &str) -> impl Fn(hdf5::Error) -> DataError + '_ {
    move |e| DataError::Hdf5 { key: key.into(), reason: e.to_string() }
}

/// Opens `key` and checks its rank; returns the dataset and its shape.
fn open_key(file: &hdf5::File, key: &str, rank: usize) -> Result<(hdf5::Dataset, Vec<usize>), DataError> {
    if !file.link_exists(key) {
        return Err(DataError::MissingKey { key: key.into() });
    }
    let ds = file.dataset(key).map_err(hdf5_err(key))?;
    let shape = ds.shape();
    if shape.len() != rank {
        return Err(DataError::Rank { key: key.into(), expected: rank, shape });
    }
    Ok((ds, shape))
}

fn descriptor(ds: &hdf5::Dataset, key: &str) -> Result<TypeDescriptor, DataError> {
    ds.dtype().and_then(|t| t.to_descriptor()).map_err(hdf5_err(key))
}

/// Reads a float array as f32 (f64 narrowed), failing on the first non-finite value.
fn read_floats(ds: &hdf5::Dataset, key: &str, width: usize) -> Result<Vec<f32>, DataError> {
    match descriptor(ds, key)? {
        TypeDescriptor::Float(FloatSize::U4) => {
            let v = ds.read_raw::<f32>().map_err(hdf5_err(key))?;
            check_finite(key, &v, width)?;
            Ok(v)
        }
        TypeDescriptor::Float(FloatSize::U8) => {
            let wide = ds.read_raw::<f64>().map_err(hdf5_err(key))?;
            let v: Vec<f32> = wide.iter().map(|&x| x as f32).collect();
            match v.iter().position(|x| !x.is_finite()) {
                None => Ok(v),
                Some(i) => Err(DataError::NonFinite {
                    key: key.into(),
                    row: i / width.max(1),
                    col: i % width.max(1),
                    value: wide[i],
                }),
            }
        }
        other => Err(DataError::Dtype { key: key.into(), found: other.to_string(), expected: "f32 or f64".into() }),
    }
}

/// Reads a flag array (bool or any integer width; non-zero is true).
fn read_flags(ds: &hdf5::Dataset, key: &str) -> Result<Vec<bool>, DataError> {
    match descriptor(ds, key)? {
        TypeDescriptor::Boolean => {
            Ok(ds.read_raw::<FlagByte>().map_err(hdf5_err(key))?.into_iter().map(|b| b.0 != 0).collect())
        }
        TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
            Ok(ds.read_raw::<i64>().map_err(hdf5_err(key))?.into_iter().map(|x| x != 0).collect())
        }
        other => Err(DataError::Dtype {
            key: key.into(),
            found: other.to_string(),
            expected: "bool or an integer type".into(),
        }),
    }
}

fn check_rows(key: &str, n: usize, shape: &[usize]) -> Result<(), DataError> {
    match shape.first() {
        Some(&found) if found == n => Ok(()),
        found => Err(DataError::LengthMismatch { key: key.into(), expected: n, found: found.copied().unwrap_or(0) }),
    }
}

fn read_file(path: &Path) -> Result<Dataset, DataError> {
    // Distinguish "cannot open" (I/O) from "not HDF5" before the HDF5 library sees the path.
    std::fs::File::open(path)?;
    let file = hdf5::File::open(path).map_err(|e| DataError::NotHdf5 { reason: e.to_string() })?;

    let (obs_ds, obs_shape) = open_key(&file, KEY_OBSERVATIONS, 2)?;
    let (n, obs_dim) = (obs_shape[0], obs_shape[1]);
    if n == 0 {
        return Err(DataError::Empty { key: KEY_OBSERVATIONS.into() });
    }
    let (act_ds, act_shape) = open_key(&file, KEY_ACTIONS, 2)?;
    check_rows(KEY_ACTIONS, n, &act_shape)?;
    let mut flat = Vec::with_capacity(3);
    for key in [KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS] {
        let (ds, shape) = open_key(&file, key, 1)?;
        check_rows(key, n, &shape)?;
        flat.push(ds);
    }
    let goals = if file.link_exists(KEY_GOALS) {
        let (ds, shape) = open_key(&file, KEY_GOALS, 2)?;
        check_rows(KEY_GOALS, n, &shape)?;
        Some((ds, shape[1]))
    } else {
        None
    };

    let observations = read_floats(&obs_ds, KEY_OBSERVATIONS, obs_dim)?;
    let actions = read_floats(&act_ds, KEY_ACTIONS, act_shape[1])?;
    let rewards = read_floats(&flat[0], KEY_REWARDS, 1)?;
    let terminals = read_flags(&flat[1], KEY_TERMINALS)?;
    let timeouts = read_flags(&flat[2], KEY_TIMEOUTS)?;
    let data = Dataset::new(obs_dim, observations, act_shape[1], actions, rewards, terminals, timeouts)?;
    match goals {
        Some((ds, goal_dim)) => data.with_goals(goal_dim, read_floats(&ds, KEY_GOALS, goal_dim)?),
        None => Ok(data),
    }
}

/// Reads a D4RL-format HDF5 file into memory, validating presence, rank (2-D observations,
/// actions and goals; 1-D rewards and flags), equal N, element types and finiteness of every key.
pub fn read_d4rl(path: impl AsRef<Path>) -> Result<Dataset, DataError> {
    let path = path.as_ref();
    read_file(path).map_err(|e| e.in_file(path))
}

fn write_array<T: hdf5::H5Type>(
    group: &hdf5::Group,
    key: &str,
    name: &str,
    shape: &[usize],
    values: &[T],
) -> Result<(), DataError> {
    let ds = group.new_dataset::<T>().shape(shape).create(name).map_err(hdf5_err(key))?;
    ds.write_raw(values).map_err(hdf5_err(key))
}

fn write_file(path: &Path, data: &Dataset) -> Result<(), DataError> {
    let file = hdf5::File::create(path).map_err(hdf5_err(""))?;
    let n = data.len();
    write_array(&file, KEY_OBSERVATIONS, KEY_OBSERVATIONS, &[n, data.obs_dim()], data.observations())?;
    write_array(&file, KEY_ACTIONS, KEY_ACTIONS, &[n, data.act_dim()], data.actions())?;
    write_array(&file, KEY_REWARDS, KEY_REWARDS, &[n], data.rewards())?;
    write_array(&file, KEY_TERMINALS, KEY_TERMINALS, &[n], data.terminals())?;
    write_array(&file, KEY_TIMEOUTS, KEY_TIMEOUTS, &[n], data.timeouts())?;
    if let (Some(goal_dim), Some(goals)) = (data.goal_dim(), data.goals()) {
        let infos = file.create_group("infos").map_err(hdf5_err(KEY_GOALS))?;
        write_array(&infos, KEY_GOALS, "goal", &[n, goal_dim], goals)?;
    }
    file.flush().map_err(hdf5_err(""))
}

/// Writes `data` as a D4RL-format HDF5 file (created or truncated): f32 arrays, h5py-compatible
/// boolean flags, `infos/goal` when the dataset has goals. [`read_d4rl`] reads it back exactly.
pub fn write_d4rl(path: impl AsRef<Path>, data: &Dataset) -> Result<(), DataError> {
    let path = path.as_ref();
    write_file(path, data).map_err(|e| e.in_file(path))
}
