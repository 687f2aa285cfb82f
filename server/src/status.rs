//! The server's error type and its one mapping to gRPC status codes.

use std::time::Duration;

use tonic::{Code, Status};

/// Why a call failed.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// An error from the core crate (invalid input, configuration, inference).
    #[error(transparent)]
    Core(#[from] diar::Error),
    /// A request field failed the server's own validation.
    #[error("{field}: {reason}")]
    InvalidArgument {
        /// Path of the field in the request (`requests[2].observation`).
        field: String,
        /// What is wrong with it.
        reason: String,
    },
    /// No model by that name.
    #[error("model {0:?} not found")]
    ModelNotFound(String),
    /// An empty model name, and no default model is loaded.
    #[error("no default model is loaded; name a model")]
    NoDefaultModel,
    /// No live episode by that id.
    #[error("episode {id:?} not found ({why})")]
    EpisodeNotFound {
        /// The id asked for.
        id: String,
        /// `unknown`, `ended`, `expired`, ...
        why: &'static str,
    },
    /// The episode table is full.
    #[error("too many episodes (limit {0}); end finished episodes or retry later")]
    TooManyEpisodes(usize),
    /// The inference queue is full.
    #[error("inference queue is full ({0} pending); retry with backoff")]
    QueueFull(usize),
    /// The call's deadline passed.
    #[error("deadline exceeded after {0:?}")]
    DeadlineExceeded(Duration),
    /// An `ActRequest.step` that is neither the next step nor a retry of the last one.
    #[error("step: {0}")]
    StepMismatch(String),
    /// A PolicyService or AdminService call without the configured bearer token.
    #[error("missing or invalid bearer token (authorization: Bearer <token>)")]
    Unauthenticated,
    /// Models are still loading.
    #[error("models are loading; retry shortly")]
    Loading,
    /// The server is shutting down.
    #[error("server is shutting down")]
    ShuttingDown,
    /// A resumable episode (or a resume) asked of a server without a resume key.
    #[error("resumable episodes need a server started with a resume key (--resume-key-file or DIAR_RESUME_KEY_FILE)")]
    ResumeDisabled,
    /// A resume token whose tag does not match this server's key.
    #[error("resume_token: not sealed with this server's resume key (altered, or issued by a deployment with another key)")]
    TokenForged,
    /// A resume token older than the configured lifetime.
    #[error("resume_token: expired ({age_s} s old, tokens are valid for {ttl_s} s); start a new episode")]
    TokenExpired {
        /// Seconds since the token was issued.
        age_s: u64,
        /// The lifetime (--resume-token-ttl), seconds.
        ttl_s: u64,
    },
    /// A resume token for a model version this server does not have loaded.
    #[error("resume_token: model {model:?} version {version:?} is not loaded on this server ({serving}); resume on a server that has it")]
    VersionNotLoaded {
        /// Model name.
        model: String,
        /// The version the episode is pinned to.
        version: String,
        /// What this server has under that name.
        serving: String,
    },
    /// ResumeEpisode of an id that is live on this server in another state.
    #[error("resume_token: {0}")]
    ResumeConflict(String),
    /// An internal failure (a worker died, a bug).
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServeError {
    /// Shorthand for [`ServeError::InvalidArgument`].
    pub fn invalid(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidArgument { field: field.into(), reason: reason.into() }
    }

    /// Prefixes the field path of an invalid-argument error (`observation` →
    /// `requests[3].observation`); other errors pass through.
    pub fn in_field(self, prefix: &str) -> Self {
        match self {
            Self::InvalidArgument { field, reason } => Self::invalid(format!("{prefix}.{field}"), reason),
            Self::Core(diar::Error::InvalidInput { field, reason }) => {
                Self::invalid(format!("{prefix}.{field}"), reason)
            }
            other => other,
        }
    }

    /// The gRPC code this error maps to.
    pub fn code(&self) -> Code {
        match self {
            Self::Core(diar::Error::InvalidInput { .. }) | Self::InvalidArgument { .. } => Code::InvalidArgument,
            Self::Core(_) | Self::Internal(_) => Code::Internal,
            Self::ModelNotFound(_) | Self::NoDefaultModel | Self::EpisodeNotFound { .. } => Code::NotFound,
            Self::TooManyEpisodes(_) | Self::QueueFull(_) => Code::ResourceExhausted,
            Self::DeadlineExceeded(_) => Code::DeadlineExceeded,
            Self::StepMismatch(_)
            | Self::ResumeDisabled
            | Self::TokenExpired { .. }
            | Self::VersionNotLoaded { .. }
            | Self::ResumeConflict(_) => Code::FailedPrecondition,
            Self::TokenForged => Code::PermissionDenied,
            Self::Loading | Self::ShuttingDown => Code::Unavailable,
            Self::Unauthenticated => Code::Unauthenticated,
        }
    }
}

impl From<ServeError> for Status {
    fn from(e: ServeError) -> Self {
        let code = e.code();
        let message = match &e {
            // The core's own format is "invalid {field}: {reason}"; on the wire every
            // INVALID_ARGUMENT message starts with the field path.
            ServeError::Core(diar::Error::InvalidInput { field, reason }) => format!("{field}: {reason}"),
            other => other.to_string(),
        };
        if code == Code::Internal {
            tracing::error!(error = %message, "internal error");
        }
        Status::new(code, message)
    }
}

/// The canonical upper-case name of a code (`INVALID_ARGUMENT`), for metric labels.
pub fn code_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}
