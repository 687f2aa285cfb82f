//! Resume tokens: an episode's state, sealed so that any server with the same key (and the same
//! bundle version) can continue it ([`Resumer::seal`], [`Resumer::open`]).
//!
//! A token is `"DRT1" || ResumeState || HMAC-SHA256(key, "DRT1" || ResumeState)`, where
//! `ResumeState` is the protobuf message of `proto/diar/v1/resume_state.proto` (built from the
//! episode by [`crate::convert::resume_state`]). Authenticated, not encrypted: the state holds no
//! secret, and an operator with the key can read it. The key and the tokens never reach a log line
//! or a metric label; metrics only count resumes by outcome and token sizes.

mod key;

use std::path::Path;
use std::time::{Duration, SystemTime};

use prost::Message;

pub use key::{EnvelopeError, MAGIC, MIN_KEY_BYTES, ResumeKey, TAG_BYTES};

use crate::metrics::Metrics;
use crate::pb;
use crate::status::ServeError;

/// Seals and opens resume tokens with one key and lifetime.
#[derive(Debug)]
pub struct Resumer {
    key: ResumeKey,
    ttl: Duration,
    metrics: Metrics,
}

impl Resumer {
    /// A resumer over `key`, whose tokens live `ttl` after they are issued.
    pub fn new(key: ResumeKey, ttl: Duration, metrics: Metrics) -> Self {
        Self { key, ttl, metrics }
    }

    /// A resumer over the key in `path`.
    pub fn load(path: &Path, ttl: Duration, metrics: Metrics) -> anyhow::Result<Self> {
        Ok(Self::new(ResumeKey::load(path)?, ttl, metrics))
    }

    /// The token lifetime.
    pub fn ttl(&self) -> Duration {
        self.ttl
    }

    /// The token of `state` (its `issued_at_unix_ms` is set here).
    pub fn seal(&self, mut state: pb::ResumeState) -> Vec<u8> {
        state.issued_at_unix_ms = unix_ms(SystemTime::now());
        let token = self.key.seal(&state.encode_to_vec());
        self.metrics.resume_token(token.len());
        token
    }

    /// The state in `token`: INVALID_ARGUMENT when it is not a token, PERMISSION_DENIED when its
    /// tag does not match this key, FAILED_PRECONDITION when it is older than the lifetime.
    pub fn open(&self, token: &[u8]) -> Result<pb::ResumeState, ServeError> {
        let payload = self.key.open(token).map_err(|e| match e {
            EnvelopeError::Malformed => ServeError::invalid("resume_token", "is not a resume token"),
            EnvelopeError::Forged => ServeError::TokenForged,
        })?;
        let state = pb::ResumeState::decode(payload)
            .map_err(|_| ServeError::invalid("resume_token", "carries a state this server cannot read"))?;
        let age_ms = unix_ms(SystemTime::now()).saturating_sub(state.issued_at_unix_ms).max(0) as u64;
        if Duration::from_millis(age_ms) > self.ttl {
            return Err(ServeError::TokenExpired { age_s: age_ms / 1000, ttl_s: self.ttl.as_secs() });
        }
        Ok(state)
    }
}

/// The metric label of a ResumeEpisode attempt that ended with `result` (`true` in it: the
/// episode was live here already in the token's state).
pub fn outcome_of<T>(result: &Result<(T, bool), ServeError>) -> &'static str {
    match result {
        Ok((_, true)) => "already_live",
        Ok((_, false)) => "resumed",
        Err(e) => outcome(e),
    }
}

/// The metric label of a failed resume.
pub fn outcome(e: &ServeError) -> &'static str {
    match e {
        ServeError::ResumeDisabled => "no_key",
        ServeError::TokenForged => "forged",
        ServeError::TokenExpired { .. } => "expired",
        ServeError::VersionNotLoaded { .. } => "unknown_version",
        ServeError::ResumeConflict(_) => "live_conflict",
        ServeError::InvalidArgument { field, .. } if field == "resume_token" => "malformed",
        ServeError::InvalidArgument { .. } | ServeError::Core(_) => "invalid_state",
        _ => "other",
    }
}

/// Milliseconds since the Unix epoch.
pub fn unix_ms(t: SystemTime) -> i64 {
    t.duration_since(SystemTime::UNIX_EPOCH).map(|d| d.as_millis() as i64).unwrap_or(0)
}
