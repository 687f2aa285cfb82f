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
    /// Reading or writing a file failed.
    #[error("{path}: {source}")]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A JSON document (run state, configuration, summary) could not be read or written.
    #[error("{what}: {source}")]
    Json {
        /// What was being read or written (usually a path).
        what: String,
        /// The serde error.
        source: serde_json::Error,
    },
    /// Training diverged: a loss became non-finite.
    #[error("{stage} training diverged: {what} became {value} at step {step}")]
    Diverged {
        /// The training stage (`vae`, `denoiser`, `qv`, ...).
        stage: &'static str,
        /// The quantity that diverged (a loss name).
        what: String,
        /// Its value (NaN or ±inf).
        value: f64,
        /// The optimisation step.
        step: u64,
    },
    /// A checkpoint or artifact lacks something it must hold, or holds something inconsistent.
    #[error("{path}: {reason}")]
    Artifact {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// The planner could not decide (an internal inconsistency or a failed network call).
    #[error("planning failed: {0}")]
    Planning(String),
    /// The requested compute device is not available in this build or on this machine.
    #[error("device {requested:?}: {reason}")]
    Device {
        /// The device as requested (`cpu`, `cuda:0`, ...).
        requested: String,
        /// Why it cannot be used.
        reason: String,
    },
}

impl Error {
    /// Shorthand for [`Error::InvalidInput`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidInput { field: field.into(), reason: reason.into() }
    }

    /// Shorthand for [`Error::Io`], for `map_err`: `.map_err(Error::io(&path))`.
    pub fn io(path: impl Into<PathBuf>) -> impl FnOnce(std::io::Error) -> Self {
        let path = path.into();
        move |source| Self::Io { path, source }
    }

    /// Shorthand for [`Error::Json`], for `map_err`: `.map_err(Error::json(path.display()))`.
    pub fn json(what: impl std::fmt::Display) -> impl FnOnce(serde_json::Error) -> Self {
        let what = what.to_string();
        move |source| Self::Json { what, source }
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
    #[error("{path}: unsupported bundle format version {found} (this build reads versions 1 to {supported}; a newer bundle needs a newer diar)")]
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
