//! Message size limits on the wire: RESOURCE_EXHAUSTED for a message over `--max-message-bytes`.
//!
//! tonic's codec refuses an oversized message (a request it decodes, or a response it encodes)
//! with OUT_OF_RANGE; gRPC's convention, and this server's contract, is RESOURCE_EXHAUSTED. The
//! server itself never answers OUT_OF_RANGE ([`crate::status::ServeError::code`] has no such
//! arm), so [`LimitLayer`] rewrites that code wherever a gRPC status travels: in the headers of a
//! trailers-only answer (a unary request refused before its handler ran) and in the trailers
//! (a response too large to send). Streams pass their inbound errors through [`remap`].

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use http::HeaderMap;
use http_body::{Body, Frame, SizeHint};
use tonic::{Code, Status};

const GRPC_STATUS: &str = "grpc-status";

/// [`Status`] with OUT_OF_RANGE (tonic's "message length too large") turned into
/// RESOURCE_EXHAUSTED; other statuses unchanged.
pub fn remap(status: Status) -> Status {
    if status.code() == Code::OutOfRange { Status::resource_exhausted(status.message().to_string()) } else { status }
}

fn rewrite(headers: &mut HeaderMap) {
    if headers.get(GRPC_STATUS).is_some_and(|v| v.as_bytes() == b"11") {
        headers.insert(GRPC_STATUS, http::HeaderValue::from_static("8"));
    }
}

/// The [`tower_layer::Layer`] that applies the rewrite to every call.
#[derive(Debug, Clone, Copy, Default)]
pub struct LimitLayer;

impl<S> tower_layer::Layer<S> for LimitLayer {
    type Service = Limit<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Limit(inner)
    }
}

/// The service [`LimitLayer`] wraps around the router.
#[derive(Debug, Clone)]
pub struct Limit<S>(S);

impl<S, B, R> tower_service::Service<http::Request<B>> for Limit<S>
where
    S: tower_service::Service<http::Request<B>, Response = http::Response<R>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Rewritten<R>>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, S::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.0.poll_ready(cx)
    }

    fn call(&mut self, req: http::Request<B>) -> Self::Future {
        let fut = self.0.call(req);
        Box::pin(async move {
            let mut resp = fut.await?;
            rewrite(resp.headers_mut());
            Ok(resp.map(Rewritten))
        })
    }
}

/// A response body whose trailers get the rewrite.
#[derive(Debug)]
pub struct Rewritten<B>(B);

impl<B: Body + Unpin> Body for Rewritten<B> {
    type Data = B::Data;
    type Error = B::Error;

    fn poll_frame(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Result<Frame<Self::Data>, Self::Error>>> {
        match Pin::new(&mut self.get_mut().0).poll_frame(cx) {
            Poll::Ready(Some(Ok(mut frame))) => {
                if let Some(t) = frame.trailers_mut() {
                    rewrite(t);
                }
                Poll::Ready(Some(Ok(frame)))
            }
            other => other,
        }
    }

    fn is_end_stream(&self) -> bool {
        self.0.is_end_stream()
    }

    fn size_hint(&self) -> SizeHint {
        self.0.size_hint()
    }
}
