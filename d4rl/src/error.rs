//! [`D4rlError`]: why a D4RL file could not be read or written. Each variant that concerns an
//! array names its key, spelled as in the file; the file itself is left to the caller.

/// Why a D4RL-format HDF5 file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum D4rlError {
    /// `observations` has no rows (a dataset needs at least one step).
    #[error("`{key}`: empty (a dataset needs at least one step)")]
    Empty {
        /// The array's key.
        key: String,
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
    /// An array holds a NaN or an infinity (or an f64 too large for f32).
    #[error("`{key}`: non-finite value {value} at row {row}, column {col}")]
    NonFinite {
        /// The array's key.
        key: String,
        /// Row (step index) of the first non-finite value.
        row: usize,
        /// Column of that value (0 for 1-D arrays).
        col: usize,
        /// The value as stored, before any narrowing to f32.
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
    #[error("{}HDF5 error: {reason}", if key.is_empty() { String::new() } else { format!("`{key}`: ") })]
    Hdf5 {
        /// The key ("" for file-level operations).
        key: String,
        /// The HDF5 library's message.
        reason: String,
    },
    /// The file system refused an operation (the file is absent, unreadable, ...).
    #[error("{source}")]
    Io {
        /// The underlying error.
        #[from]
        source: std::io::Error,
    },
}

impl D4rlError {
    /// The key the error concerns (`None` for file-level errors).
    pub fn key(&self) -> Option<&str> {
        match self {
            Self::Empty { key }
            | Self::LengthMismatch { key, .. }
            | Self::NonFinite { key, .. }
            | Self::MissingKey { key }
            | Self::Rank { key, .. }
            | Self::Dtype { key, .. }
            | Self::Hdf5 { key, .. } => Some(key.as_str()).filter(|k| !k.is_empty()),
            Self::NotHdf5 { .. } | Self::Io { .. } => None,
        }
    }

    /// A closure mapping an HDF5 library error on `key` ("" for the file) to [`D4rlError::Hdf5`].
    pub(crate) fn hdf5(key: &str) -> impl Fn(hdf5::Error) -> Self + '_ {
        move |e| Self::Hdf5 { key: key.into(), reason: e.to_string() }
    }
}
