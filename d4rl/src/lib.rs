//! # diar-d4rl — the D4RL dataset layout and its HDF5 files
//!
//! The workspace's one reader and writer of D4RL-format HDF5 files: the core crate's
//! `diar::data::d4rl` (training data, feature `hdf5` there) and `diar-client replay` (feature
//! `hdf5` there) both read through [`read`], each asking for the [`Keys`] it needs.
//!
//! * Key names ([`KEY_OBSERVATIONS`], ...) and [`DataError`], the error type of D4RL-format data
//!   (also the core crate's `diar::data::DataError`): always available, also without the HDF5
//!   library.
//! * [`read`] and [`Writer`] (feature `hdf5`, on by default): `observations`
//!   (N, obs_dim) and `actions` (N, act_dim) are always required; `rewards` (N,), `terminals`
//!   (N,), `timeouts` (N,) and `infos/goal` (N, goal_dim) as [`Keys`] says. Other keys
//!   (`infos/qpos`, attributes, ...) are ignored.
//!
//! Accepted element types: f32 or f64 for the float arrays (f64 is narrowed to f32, and a value
//! that does not fit becomes a [`DataError::NonFinite`]); for the flags, HDF5/h5py booleans
//! (any stored byte, non-zero is true) or any signed or unsigned integer width (non-zero is
//! true). Every error of [`read`] and [`Writer`] is a [`DataError::InFile`] naming the file,
//! around a variant naming the key.
//!
//! The `hdf5` crate is re-exported as [`hdf5`] so callers can write extra keys or fixtures
//! without depending on it themselves.

#![warn(missing_docs)]

/// Key of the observations, (N, obs_dim).
pub const KEY_OBSERVATIONS: &str = "observations";
/// Key of the actions, (N, act_dim).
pub const KEY_ACTIONS: &str = "actions";
/// Key of the rewards, (N,).
pub const KEY_REWARDS: &str = "rewards";
/// Key of the terminal flags, (N,).
pub const KEY_TERMINALS: &str = "terminals";
/// Key of the time-out flags, (N,).
pub const KEY_TIMEOUTS: &str = "timeouts";
/// Key of the per-step goals, (N, goal_dim) (maze2d: the waypoint controller's navigation
/// target).
pub const KEY_GOALS: &str = "infos/goal";

mod error;
#[cfg(feature = "hdf5")]
mod read;
#[cfg(feature = "hdf5")]
mod write;

pub use error::DataError;
#[cfg(feature = "hdf5")]
pub use hdf5;
#[cfg(feature = "hdf5")]
pub use read::{D4rlData, Keys, Need, read};
#[cfg(feature = "hdf5")]
pub use write::Writer;
