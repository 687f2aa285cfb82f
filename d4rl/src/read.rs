//! Reading: [`read`] opens a file, checks every key it is asked for (presence, rank, rows against
//! `observations`) before it reads any values, then reads them (element type, finiteness).

use std::path::Path;

use hdf5::types::{FloatSize, TypeDescriptor};

use crate::{DataError, KEY_ACTIONS, KEY_GOALS, KEY_OBSERVATIONS, KEY_REWARDS, KEY_TERMINALS, KEY_TIMEOUTS};

/// Whether [`read`] reads a key.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Need {
    /// Read it; its absence is a [`DataError::MissingKey`].
    Required,
    /// Read it when the file has it.
    Optional,
    /// Do not look at it (its element type or shape does not matter then).
    Skip,
}

/// Which keys beyond `observations` and `actions` (always required) [`read`] reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Keys {
    /// `rewards`.
    pub rewards: Need,
    /// `terminals`.
    pub terminals: Need,
    /// `timeouts`.
    pub timeouts: Need,
    /// `infos/goal`.
    pub goals: Need,
}

impl Keys {
    /// A complete D4RL file, as training needs it: rewards, terminals and timeouts required,
    /// `infos/goal` when present.
    pub const FULL: Self =
        Self { rewards: Need::Required, terminals: Need::Required, timeouts: Need::Required, goals: Need::Optional };
    /// What replaying a policy needs: the segment flags (terminals, timeouts) when present;
    /// rewards and goals are not read.
    pub const POLICY: Self =
        Self { rewards: Need::Skip, terminals: Need::Optional, timeouts: Need::Optional, goals: Need::Skip };
}

/// The arrays read from a file: N rows each, row-major. A key that was skipped or absent is
/// `None`.
#[derive(Clone, PartialEq)]
pub struct D4rlData {
    /// N (≥ 1).
    pub rows: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// (N, obs_dim).
    pub observations: Vec<f32>,
    /// Action width.
    pub act_dim: usize,
    /// (N, act_dim).
    pub actions: Vec<f32>,
    /// (N,).
    pub rewards: Option<Vec<f32>>,
    /// (N,).
    pub terminals: Option<Vec<bool>>,
    /// (N,).
    pub timeouts: Option<Vec<bool>>,
    /// Goal width and (N, goal_dim).
    pub goals: Option<(usize, Vec<f32>)>,
}

/// Shapes only: a file holds millions of values.
impl std::fmt::Debug for D4rlData {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("D4rlData")
            .field("rows", &self.rows)
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .field("rewards", &self.rewards.is_some())
            .field("terminals", &self.terminals.is_some())
            .field("timeouts", &self.timeouts.is_some())
            .field("goal_dim", &self.goals.as_ref().map(|g| g.0))
            .finish()
    }
}

impl D4rlData {
    /// Per row, whether a trajectory segment ends there: `terminals | timeouts` (an absent array
    /// counts as all false).
    pub fn ends(&self) -> Vec<bool> {
        let flag = |v: &Option<Vec<bool>>, i: usize| v.as_ref().is_some_and(|v| v[i]);
        (0..self.rows).map(|i| flag(&self.terminals, i) || flag(&self.timeouts, i)).collect()
    }
}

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

/// One key of the file, opened and of the right rank.
struct Array {
    key: &'static str,
    ds: hdf5::Dataset,
    shape: Vec<usize>,
}

impl Array {
    /// Opens `key` and checks its rank.
    fn open(file: &hdf5::File, key: &'static str, rank: usize) -> Result<Self, DataError> {
        if !file.link_exists(key) {
            return Err(DataError::MissingKey { key: key.into() });
        }
        let ds = file.dataset(key).map_err(|e| DataError::hdf5(key, e))?;
        let shape = ds.shape();
        if shape.len() != rank {
            return Err(DataError::Rank { key: key.into(), expected: rank, shape });
        }
        Ok(Self { key, ds, shape })
    }

    /// Opens `key` as `need` says, checking its rank and that it has `rows` rows.
    fn open_rows(file: &hdf5::File, key: &'static str, rank: usize, rows: usize, need: Need) -> Result<Option<Self>, DataError> {
        if need == Need::Skip || (need == Need::Optional && !file.link_exists(key)) {
            return Ok(None);
        }
        let a = Self::open(file, key, rank)?;
        if a.shape[0] != rows {
            return Err(DataError::LengthMismatch { key: key.into(), expected: rows, found: a.shape[0] });
        }
        Ok(Some(a))
    }

    /// Maps an HDF5 library error on this key.
    fn failed(&self) -> impl Fn(hdf5::Error) -> DataError + '_ {
        |e| DataError::hdf5(self.key, e)
    }

    /// Values per row.
    fn width(&self) -> usize {
        self.shape.get(1).copied().unwrap_or(1)
    }

    fn descriptor(&self) -> Result<TypeDescriptor, DataError> {
        self.ds.dtype().and_then(|t| t.to_descriptor()).map_err(self.failed())
    }

    /// The values as f32 (f64 narrowed), failing on the first non-finite one.
    fn floats(&self) -> Result<Vec<f32>, DataError> {
        let (values, stored): (Vec<f32>, Option<Vec<f64>>) = match self.descriptor()? {
            TypeDescriptor::Float(FloatSize::U4) => (self.ds.read_raw::<f32>().map_err(self.failed())?, None),
            TypeDescriptor::Float(FloatSize::U8) => {
                let wide = self.ds.read_raw::<f64>().map_err(self.failed())?;
                (wide.iter().map(|&x| x as f32).collect(), Some(wide))
            }
            other => return Err(self.dtype(other, "f32 or f64")),
        };
        let Some(i) = values.iter().position(|x| !x.is_finite()) else { return Ok(values) };
        let (w, value) = (self.width().max(1), stored.map_or(values[i] as f64, |s| s[i]));
        Err(DataError::NonFinite { key: self.key.into(), row: i / w, col: i % w, value })
    }

    /// The values as flags (bool or any integer width; non-zero is true).
    fn flags(&self) -> Result<Vec<bool>, DataError> {
        let err = self.failed();
        Ok(match self.descriptor()? {
            TypeDescriptor::Boolean => self.ds.read_raw::<FlagByte>().map_err(err)?.into_iter().map(|b| b.0 != 0).collect(),
            TypeDescriptor::Integer(_) | TypeDescriptor::Unsigned(_) => {
                self.ds.read_raw::<i64>().map_err(err)?.into_iter().map(|x| x != 0).collect()
            }
            other => return Err(self.dtype(other, "bool or an integer type")),
        })
    }

    fn dtype(&self, found: TypeDescriptor, expected: &str) -> DataError {
        DataError::Dtype { key: self.key.into(), found: found.to_string(), expected: expected.into() }
    }
}

/// Reads a D4RL-format HDF5 file into memory: `observations` and `actions` (2-D, equal N ≥ 1)
/// and the keys `keys` asks for (1-D rewards and flags, 2-D goals, N rows each). Every array's
/// presence, rank and N are checked before any values are read; then element types and
/// finiteness. Errors are [`DataError::InFile`] naming `path`.
pub fn read(path: impl AsRef<Path>, keys: &Keys) -> Result<D4rlData, DataError> {
    let path = path.as_ref();
    read_file(path, keys).map_err(|e| e.in_file(path))
}

fn read_file(path: &Path, keys: &Keys) -> Result<D4rlData, DataError> {
    // Distinguish "cannot open" (I/O) from "not HDF5" before the HDF5 library sees the path.
    std::fs::File::open(path)?;
    let file = hdf5::File::open(path).map_err(|e| DataError::NotHdf5 { reason: e.to_string() })?;

    let obs = Array::open(&file, KEY_OBSERVATIONS, 2)?;
    let n = obs.shape[0];
    if n == 0 {
        return Err(DataError::Empty { key: KEY_OBSERVATIONS.into() });
    }
    let open = |key, rank, need| Array::open_rows(&file, key, rank, n, need);
    let act = open(KEY_ACTIONS, 2, Need::Required)?.expect("a required key is opened or an error");
    let rewards = open(KEY_REWARDS, 1, keys.rewards)?;
    let terminals = open(KEY_TERMINALS, 1, keys.terminals)?;
    let timeouts = open(KEY_TIMEOUTS, 1, keys.timeouts)?;
    let goals = open(KEY_GOALS, 2, keys.goals)?;

    Ok(D4rlData {
        rows: n,
        obs_dim: obs.width(),
        observations: obs.floats()?,
        act_dim: act.width(),
        actions: act.floats()?,
        rewards: rewards.map(|a| a.floats()).transpose()?,
        terminals: terminals.map(|a| a.flags()).transpose()?,
        timeouts: timeouts.map(|a| a.flags()).transpose()?,
        goals: goals.map(|a| Ok::<_, DataError>((a.width(), a.floats()?))).transpose()?,
    })
}
