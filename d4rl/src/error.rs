//! [`DataError`]: the one error type of D4RL-format data, shared by this crate's reader and
//! writer and by the core crate's data pipeline (re-exported there as `diar::data::DataError`,
//! which converts into `diar::Error` with `?`; the two index variants are raised only there).
//!
//! Every variant that concerns a dataset array names its key, spelled as in a D4RL file
//! (`observations`, `actions`, `rewards`, `terminals`, `timeouts`, `infos/goal`). Errors raised
//! while reading or writing a file are wrapped once in [`DataError::InFile`], which names the
//! file; [`DataError::cause`] strips that wrapper.

use std::path::{Path, PathBuf};

/// Why a dataset could not be built, read, written or indexed.
#[derive(Debug, thiserror::Error)]
pub enum DataError {
    /// An array has no rows (a dataset needs at least one step).
    #[error("`{key}`: empty (a dataset needs at least one step)")]
    Empty {
        /// The array's key.
        key: String,
    },
    /// A per-row width (obs_dim, act_dim, goal_dim) is zero.
    #[error("`{key}`: row width is 0")]
    ZeroWidth {
        /// The array's key.
        key: String,
    },
    /// A flat row-major buffer's length is not a multiple of its row width.
    #[error("`{key}`: {len} values do not form rows of width {width}")]
    Ragged {
        /// The array's key.
        key: String,
        /// Number of values in the buffer.
        len: usize,
        /// The row width.
        width: usize,
    },
    /// An array has a different number of rows than `observations`.
    #[error("`{key}`: {found} rows, but `observations` has {expected}")]
    LengthMismatch {
        /// The array's key.
        key: String,
        /// Rows of `observations` (N).
        expected: usize,
        /// Rows of this array.
        found: usize,
    },
    /// An array holds a NaN or an infinity.
    #[error("`{key}`: non-finite value {value} at row {row}, column {col}")]
    NonFinite {
        /// The array's key.
        key: String,
        /// Row (step index) of the first non-finite value.
        row: usize,
        /// Column of that value (0 for 1-D arrays).
        col: usize,
        /// The value (as read, before any narrowing to f32).
        value: f64,
    },
    /// A required key is absent from the file.
    #[error("missing key `{key}`")]
    MissingKey {
        /// The key.
        key: String,
    },
    /// An array has the wrong number of dimensions.
    #[error("`{key}`: expected a {expected}-D array, found shape {shape:?}")]
    Rank {
        /// The key.
        key: String,
        /// Expected rank (2 for observations/actions/goals, 1 otherwise).
        expected: usize,
        /// The shape found.
        shape: Vec<usize>,
    },
    /// An array has an element type the reader does not accept.
    #[error("`{key}`: element type {found} is not accepted (expected {expected})")]
    Dtype {
        /// The key.
        key: String,
        /// The type found.
        found: String,
        /// What is accepted.
        expected: String,
    },
    /// The file is not a readable HDF5 file (bad signature, truncated, ...).
    #[error("not a readable HDF5 file: {reason}")]
    NotHdf5 {
        /// The HDF5 library's message.
        reason: String,
    },
    /// The HDF5 library failed on one key (or on the file, when `key` is empty).
    #[error("{}HDF5 error: {reason}", key_prefix(key))]
    Hdf5 {
        /// The key ("" for file-level operations).
        key: String,
        /// The HDF5 library's message.
        reason: String,
    },
    /// The file system refused an operation.
    #[error("{source}")]
    Io {
        /// The underlying error.
        #[from]
        source: std::io::Error,
    },
    /// A segment or split parameter is out of range (raised by the core crate's segment index) (horizon 0, γ outside [0, 1], ...).
    #[error("invalid parameter `{name}`: {reason}")]
    InvalidParameter {
        /// The parameter.
        name: String,
        /// What is wrong.
        reason: String,
    },
    /// A segment id passed to a gather is not below the number of segments (raised by the core
    /// crate's segment index).
    #[error("segment id {id} out of range (index holds {len} segments)")]
    SegmentOutOfRange {
        /// The id.
        id: usize,
        /// Number of segments.
        len: usize,
    },
    /// An error raised while reading or writing `path`.
    #[error("{}: {source}", path.display())]
    InFile {
        /// The file.
        path: PathBuf,
        /// What went wrong in it (never itself `InFile`).
        source: Box<DataError>,
    },
}

/// "`key`: " for a key, nothing for the file itself.
fn key_prefix(key: &str) -> String {
    if key.is_empty() { String::new() } else { format!("`{key}`: ") }
}

impl DataError {
    /// Wraps `self` as raised inside `path` (an existing file context is kept, not nested).
    pub fn in_file(self, path: impl Into<PathBuf>) -> Self {
        match self {
            e @ Self::InFile { .. } => e,
            e => Self::InFile { path: path.into(), source: Box::new(e) },
        }
    }

    /// The error without its file context.
    pub fn cause(&self) -> &DataError {
        match self {
            Self::InFile { source, .. } => source.cause(),
            e => e,
        }
    }

    /// The file the error was raised in, if any.
    pub fn path(&self) -> Option<&Path> {
        match self {
            Self::InFile { path, .. } => Some(path),
            _ => None,
        }
    }

    /// The dataset key the error concerns, if any (`None` for file-level and parameter errors).
    pub fn key(&self) -> Option<&str> {
        match self.cause() {
            Self::Empty { key }
            | Self::ZeroWidth { key }
            | Self::Ragged { key, .. }
            | Self::LengthMismatch { key, .. }
            | Self::NonFinite { key, .. }
            | Self::MissingKey { key }
            | Self::Rank { key, .. }
            | Self::Dtype { key, .. }
            | Self::Hdf5 { key, .. } => Some(key.as_str()).filter(|k| !k.is_empty()),
            _ => None,
        }
    }

    /// An HDF5 library error on `key` ("" for the file).
    #[cfg(feature = "hdf5")]
    pub(crate) fn hdf5(key: &str, e: hdf5::Error) -> Self {
        Self::Hdf5 { key: key.into(), reason: e.to_string() }
    }
}
