//! The client's error type: one variant per status code the server uses, plus client-side
//! failures.

use tonic::Code;

/// A failed call (or a client-side failure before or after one).
///
/// RPC variants carry the method (`"Act"`, `"StreamEpisode"`, ...) and the server's message.
/// [`ClientError::InvalidArgument`] also carries the field the server named: its messages start
/// with the offending field (`"observation: has 3 values, the model expects 4"`).
#[derive(Debug, thiserror::Error)]
pub enum ClientError {
    /// INVALID_ARGUMENT: a malformed request.
    #[error("{method}: INVALID_ARGUMENT: {message}")]
    InvalidArgument {
        /// The RPC.
        method: &'static str,
        /// The offending field, when the message names one (`observation`, `options.num_samples`).
        field: Option<String>,
        /// The server's message.
        message: String,
    },
    /// NOT_FOUND: unknown model, or unknown / ended / expired episode.
    #[error("{method}: NOT_FOUND: {message}")]
    NotFound {
        /// The RPC.
        method: &'static str,
        /// The server's message.
        message: String,
    },
    /// RESOURCE_EXHAUSTED: too many episodes, or the inference queue is full.
    #[error("{method}: RESOURCE_EXHAUSTED: {message}")]
    ResourceExhausted {
        /// The RPC.
        method: &'static str,
        /// The server's message.
        message: String,
    },
    /// DEADLINE_EXCEEDED: the deadline passed before the answer came.
    #[error("{method}: DEADLINE_EXCEEDED: {message}")]
    DeadlineExceeded {
        /// The RPC.
        method: &'static str,
        /// The server's (or the client's) message.
        message: String,
    },
    /// UNAVAILABLE: no connection, or the server is loading or shutting down.
    #[error("{method}: UNAVAILABLE: {message}")]
    Unavailable {
        /// The RPC.
        method: &'static str,
        /// The message.
        message: String,
    },
    /// UNAUTHENTICATED: a bearer token is required and was missing or wrong.
    #[error("{method}: UNAUTHENTICATED: {message}")]
    Unauthenticated {
        /// The RPC.
        method: &'static str,
        /// The server's message.
        message: String,
    },
    /// FAILED_PRECONDITION: e.g. a step index that is neither the next step nor a retry.
    #[error("{method}: FAILED_PRECONDITION: {message}")]
    FailedPrecondition {
        /// The RPC.
        method: &'static str,
        /// The server's message.
        message: String,
    },
    /// Any other status code.
    #[error("{method}: {}: {message}", code_name(*code))]
    Status {
        /// The RPC.
        method: &'static str,
        /// The status code.
        code: Code,
        /// The message.
        message: String,
    },
    /// The target is not a valid address.
    #[error("invalid server address {target:?}: {reason}")]
    InvalidTarget {
        /// What was given.
        target: String,
        /// Why it was refused.
        reason: String,
    },
    /// The bearer token cannot be sent as a header value.
    #[error("the bearer token is not a valid header value")]
    InvalidToken,
    /// The server answered something the protocol rules out (a short batch, a closed stream).
    #[error("{method}: protocol error: {message}")]
    Protocol {
        /// The RPC.
        method: &'static str,
        /// What went wrong.
        message: String,
    },
}

/// The canonical upper-case name of a status code (`"INVALID_ARGUMENT"`).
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

/// The field an INVALID_ARGUMENT message starts with (`"observation[1]: is NaN"` → `observation[1]`).
pub fn field_of(message: &str) -> Option<String> {
    let (head, _) = message.split_once(": ")?;
    let ok = !head.is_empty()
        && head.chars().next().is_some_and(|c| c.is_ascii_alphabetic() || c == '_')
        && head.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '.' | '[' | ']'));
    ok.then(|| head.to_string())
}

impl ClientError {
    /// The error for a status returned by `method`.
    ///
    /// tonic reports its own client-side deadline as CANCELLED "Timeout expired" (with a
    /// [`tonic::TimeoutExpired`] source); that is mapped to DEADLINE_EXCEEDED, as gRPC specifies.
    pub fn from_status(method: &'static str, status: &tonic::Status) -> Self {
        let message = status.message().to_string();
        let local_timeout = status.code() == Code::Cancelled
            && (std::error::Error::source(status).is_some_and(|e| e.is::<tonic::TimeoutExpired>())
                || message == "Timeout expired");
        if local_timeout {
            return Self::DeadlineExceeded { method, message: format!("{message} (client-side deadline)") };
        }
        match status.code() {
            Code::InvalidArgument => Self::InvalidArgument { method, field: field_of(&message), message },
            Code::NotFound => Self::NotFound { method, message },
            Code::ResourceExhausted => Self::ResourceExhausted { method, message },
            Code::DeadlineExceeded => Self::DeadlineExceeded { method, message },
            Code::Unavailable => Self::Unavailable { method, message },
            Code::Unauthenticated => Self::Unauthenticated { method, message },
            Code::FailedPrecondition => Self::FailedPrecondition { method, message },
            code => Self::Status { method, code, message },
        }
    }

    /// The status code (`None` for client-side errors; [`ClientError::Protocol`] is `INTERNAL`).
    pub fn code(&self) -> Option<Code> {
        Some(match self {
            Self::InvalidArgument { .. } => Code::InvalidArgument,
            Self::NotFound { .. } => Code::NotFound,
            Self::ResourceExhausted { .. } => Code::ResourceExhausted,
            Self::DeadlineExceeded { .. } => Code::DeadlineExceeded,
            Self::Unavailable { .. } => Code::Unavailable,
            Self::Unauthenticated { .. } => Code::Unauthenticated,
            Self::FailedPrecondition { .. } => Code::FailedPrecondition,
            Self::Status { code, .. } => *code,
            Self::Protocol { .. } => Code::Internal,
            Self::InvalidTarget { .. } | Self::InvalidToken => return None,
        })
    }

    /// [`code_name`] of [`ClientError::code`], or `"CLIENT_ERROR"`.
    pub fn code_name(&self) -> &'static str {
        self.code().map(code_name).unwrap_or("CLIENT_ERROR")
    }

    /// Whether the server is gone for this call: UNAVAILABLE (no connection, or shutting down),
    /// or CANCELLED / UNKNOWN, which the server never answers itself and tonic reports for a
    /// connection that closed or reset mid-call. A resumable episode moves to another server on
    /// these (safe even when the lost server had decided the step: it is decided again, the same).
    pub fn server_lost(&self) -> bool {
        matches!(self.code(), Some(Code::Unavailable | Code::Cancelled | Code::Unknown))
    }

    /// Whether the server reached does not hold the episode although it may continue it: NOT_FOUND
    /// for an episode that is unknown there (another replica behind the same address, a restart),
    /// freed by the idle TTL, at shutdown or with its stream; not one ended by EndEpisode.
    pub fn episode_not_here(&self) -> bool {
        const NOT_HERE: [&str; 4] = ["(unknown)", "(expired after the idle TTL)", "(ended at shutdown)", "(ended with its stream)"];
        matches!(self, Self::NotFound { message, .. } if message.starts_with("episode ") && NOT_HERE.iter().any(|w| message.ends_with(w)))
    }

    /// The field named by an INVALID_ARGUMENT, if any.
    pub fn field(&self) -> Option<&str> {
        match self {
            Self::InvalidArgument { field, .. } => field.as_deref(),
            _ => None,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fields_and_codes() {
        assert_eq!(field_of("observation: has 3 values, the model expects 4").as_deref(), Some("observation"));
        assert_eq!(field_of("observation[1]: is NaN").as_deref(), Some("observation[1]"));
        assert_eq!(field_of("options.num_samples: must be in 1..=4096").as_deref(), Some("options.num_samples"));
        assert_eq!(field_of("episode \"x\" not found"), None);
        assert_eq!(field_of("no colon here"), None);
        let e = ClientError::from_status("Act", &tonic::Status::invalid_argument("observation: bad"));
        assert_eq!((e.field(), e.code_name()), (Some("observation"), "INVALID_ARGUMENT"));
        assert_eq!(e.to_string(), "Act: INVALID_ARGUMENT: observation: bad");
        let e = ClientError::from_status("Act", &tonic::Status::aborted("x"));
        assert!(matches!(e, ClientError::Status { code: Code::Aborted, .. }));
        assert_eq!(e.to_string(), "Act: ABORTED: x");
    }

    #[test]
    fn lost_servers_and_episodes_held_elsewhere() {
        let nf = |m: &str| ClientError::from_status("Act", &tonic::Status::not_found(m));
        assert!(nf("episode \"ab\" not found (unknown)").episode_not_here());
        assert!(nf("episode \"ab\" not found (expired after the idle TTL)").episode_not_here());
        assert!(!nf("episode \"ab\" not found (ended)").episode_not_here(), "EndEpisode is final");
        assert!(!nf("model \"x\" not found").episode_not_here());
        for code in [Code::Unavailable, Code::Cancelled, Code::Unknown] {
            assert!(ClientError::from_status("Act", &tonic::Status::new(code, "x")).server_lost());
        }
        assert!(!nf("episode \"ab\" not found (unknown)").server_lost());
    }

    #[test]
    fn tonic_local_timeouts_are_deadline_exceeded() {
        let e = ClientError::from_status("Act", &tonic::Status::cancelled("Timeout expired"));
        assert!(matches!(e, ClientError::DeadlineExceeded { .. }), "{e}");
        let e = ClientError::from_status("Act", &tonic::Status::cancelled("the client went away"));
        assert_eq!(e.code(), Some(Code::Cancelled));
    }
}
