//! The retry policy of unary calls: each attempt carries the deadline and the token;
//! UNAVAILABLE is retried up to [`ClientConfig::retries`] times with exponential backoff and
//! jitter, RESOURCE_EXHAUSTED at most [`ClientConfig::resource_exhausted_retries`] times with a
//! 4× longer backoff; any other status is the call's [`ClientError`].
//!
//! [`ClientConfig::retries`]: crate::ClientConfig::retries
//! [`ClientConfig::resource_exhausted_retries`]: crate::ClientConfig::resource_exhausted_retries

use std::future::Future;
use std::time::Duration;

use rand::Rng;
use tonic::{Request, Status};

use crate::{ClientError, DiarClient, Result};

impl DiarClient {
    /// `msg` as a request with the deadline (`timeout`, else the configured one) and the token.
    pub(crate) fn request<T>(&self, msg: T, timeout: Option<Duration>) -> Request<T> {
        let mut r = Request::new(msg);
        if let Some(d) = timeout.or(self.cfg.deadline) {
            r.set_timeout(d);
        }
        if let Some(a) = &self.auth {
            r.metadata_mut().insert("authorization", a.clone());
        }
        r
    }

    fn backoff(&self, attempt: u32, exhausted: bool) -> Duration {
        let base = self.cfg.backoff.mul_f64(if exhausted { 4.0 } else { 1.0 });
        let d = base.mul_f64(2f64.powi(attempt.min(30) as i32)).min(self.cfg.max_backoff);
        d.mul_f64(rand::rng().random_range(0.5..=1.0))
    }

    /// Runs `rpc` on a clone of `stub` per attempt, with the deadline, the token and the retry
    /// policy.
    pub(crate) async fn call<S, Req, Resp, F, Fut>(
        &self,
        method: &'static str,
        stub: &S,
        req: Req,
        timeout: Option<Duration>,
        rpc: F,
    ) -> Result<Resp>
    where
        S: Clone,
        Req: Clone,
        F: Fn(S, Request<Req>) -> Fut,
        Fut: Future<Output = std::result::Result<tonic::Response<Resp>, Status>>,
    {
        let (mut attempt, mut exhausted) = (0u32, 0u32);
        loop {
            let status = match rpc(stub.clone(), self.request(req.clone(), timeout)).await {
                Ok(r) => return Ok(r.into_inner()),
                Err(s) => s,
            };
            let delay = match status.code() {
                tonic::Code::Unavailable if attempt < self.cfg.retries => self.backoff(attempt, false),
                tonic::Code::ResourceExhausted
                    if attempt < self.cfg.retries && exhausted < self.cfg.resource_exhausted_retries =>
                {
                    exhausted += 1;
                    self.backoff(attempt, true)
                }
                _ => return Err(ClientError::from_status(method, &status)),
            };
            attempt += 1;
            tokio::time::sleep(delay).await;
        }
    }
}
