//! Error types of the core crate.
//!
//! Model code returns `candle_core::Result` (the candle convention); everything that crosses the
//! crate boundary returns [`Error`], whose variants a server can map to status codes in one place.

use std::path::PathBuf;

/// Errors raised by the core crate.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// A tensor operation failed (shape mismatch inside a network, device error, ...).
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
    /// A model bundle could not be loaded or saved.
    #[error(transparent)]
    Bundle(#[from] BundleError),
    /// A dataset could not be read or indexed.
    #[error(transparent)]
    Data(#[from] crate::data::DataError),
    /// A caller-supplied value is invalid (wrong length, NaN, out of range, ...).
    #[error("invalid {field}: {reason}")]
    InvalidInput {
        /// The offending field, as the caller named it.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// A configuration is inconsistent.
    #[error("invalid configuration: {0}")]
    Config(String),
}

impl Error {
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidInput { field: field.into(), reason: reason.into() }
    }
}

/// Why a model bundle could not be loaded or saved. Every variant names the file (and the tensor,
/// where there is one) so an operator can tell which artifact is broken.
#[derive(Debug, thiserror::Error)]
pub enum BundleError {
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// `manifest.json` is not valid JSON or does not match the schema.
    #[error("{path}: invalid manifest: {source}")]
    Manifest {
        /// The manifest file.
        path: PathBuf,
        /// The parse error.
        source: serde_json::Error,
    },
    /// The manifest's `format_version` is not one this build understands.
    #[error("{path}: unsupported bundle format version {found} (this build reads {supported})")]
    UnsupportedFormat {
        /// The manifest file.
        path: PathBuf,
        /// The version found.
        found: u32,
        /// The version supported.
        supported: u32,
    },
    /// A manifest field holds an inconsistent value.
    #[error("{path}: manifest field `{field}`: {reason}")]
    Invalid {
        /// The manifest file.
        path: PathBuf,
        /// The field.
        field: String,
        /// What is wrong.
        reason: String,
    },
    /// A weight file's SHA-256 differs from the manifest's.
    #[error("{path}: sha256 mismatch (manifest {expected}, file {actual})")]
    HashMismatch {
        /// The weight file.
        path: PathBuf,
        /// Hash recorded in the manifest.
        expected: String,
        /// Hash of the file on disk.
        actual: String,
    },
    /// A weight file is not a readable safetensors file (truncated, bad header, ...).
    #[error("{path}: not a valid safetensors file: {reason}")]
    Safetensors {
        /// The weight file.
        path: PathBuf,
        /// The parser's message.
        reason: String,
    },
    /// A tensor the network needs is absent.
    #[error("{path}: missing tensor `{tensor}`")]
    MissingTensor {
        /// The weight file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// A tensor the network does not use is present (a sign of a mismatched config).
    #[error("{path}: unexpected tensor `{tensor}`")]
    UnexpectedTensor {
        /// The weight file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// A tensor has the wrong shape for the configured network.
    #[error("{path}: tensor `{tensor}` has shape {found:?}, the config needs {expected:?}")]
    ShapeMismatch {
        /// The weight file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// Shape the config implies.
        expected: Vec<usize>,
        /// Shape in the file.
        found: Vec<usize>,
    },
    /// A tensor has the wrong dtype.
    #[error("{path}: tensor `{tensor}` has dtype {found}, expected {expected}")]
    DtypeMismatch {
        /// The weight file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
        /// Expected dtype.
        expected: String,
        /// Dtype in the file.
        found: String,
    },
    /// A tensor holds NaN or infinite values.
    #[error("{path}: tensor `{tensor}` holds non-finite values")]
    NonFinite {
        /// The weight file.
        path: PathBuf,
        /// The tensor name.
        tensor: String,
    },
    /// Building the network from verified weights failed.
    #[error("{path}: {source}")]
    Candle {
        /// The weight file.
        path: PathBuf,
        /// The candle error.
        source: candle_core::Error,
    },
}

/// Result alias of the core crate.
pub type Result<T> = std::result::Result<T, Error>;
