//! [`ClientConfig`]: the connection, deadline, retry and token settings a [`crate::DiarClient`]
//! is built with.

use std::time::Duration;

/// Connection, deadline and retry settings.
#[derive(Debug, Clone)]
pub struct ClientConfig {
    /// Per-attempt deadline (`None`: none).
    pub deadline: Option<Duration>,
    /// Most retries of an UNAVAILABLE call.
    pub retries: u32,
    /// Most retries of a RESOURCE_EXHAUSTED call (also bounded by `retries`).
    pub resource_exhausted_retries: u32,
    /// First retry delay; doubles per retry, with jitter in [½, 1].
    pub backoff: Duration,
    /// Longest retry delay.
    pub max_backoff: Duration,
    /// Bearer token (`authorization: Bearer <token>`).
    pub token: Option<String>,
    /// TCP connect timeout.
    pub connect_timeout: Duration,
}

impl Default for ClientConfig {
    fn default() -> Self {
        Self {
            deadline: Some(Duration::from_secs(10)),
            retries: 3,
            resource_exhausted_retries: 2,
            backoff: Duration::from_millis(50),
            max_backoff: Duration::from_secs(2),
            token: None,
            connect_timeout: Duration::from_secs(5),
        }
    }
}
