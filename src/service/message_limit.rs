//! Over-size request messages: tonic's decoder answers `OUT_OF_RANGE`; the gRPC status-code
//! guide and this service's contract say `RESOURCE_EXHAUSTED` naming the limit, so this layer
//! rewrites exactly that status (a trailers-only response) and nothing else.

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use tonic::Status;
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};

/// Marker of tonic's decode-size error (`tonic::codec::decode`).
const TONIC_TOO_LARGE: &str = "decoded message length too large";

#[derive(Debug, Clone, Copy)]
pub struct MessageLimitLayer {
    max_bytes: usize,
}

impl MessageLimitLayer {
    pub fn new(max_bytes: usize) -> Self {
        Self { max_bytes }
    }
}

impl<S> Layer<S> for MessageLimitLayer {
    type Service = MessageLimit<S>;

    fn layer(&self, inner: S) -> Self::Service {
        MessageLimit {
            inner,
            max_bytes: self.max_bytes,
        }
    }
}

#[derive(Debug, Clone)]
pub struct MessageLimit<S> {
    inner: S,
    max_bytes: usize,
}

impl<S, B> Service<http::Request<B>> for MessageLimit<S>
where
    S: Service<http::Request<B>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<B>) -> Self::Future {
        let future = self.inner.call(request);
        let max_bytes = self.max_bytes;
        Box::pin(async move {
            let response = future.await?;
            match Status::from_header_map(response.headers()) {
                Some(status)
                    if status.code() == tonic::Code::OutOfRange
                        && status.message().contains(TONIC_TOO_LARGE) =>
                {
                    Ok(Status::resource_exhausted(format!(
                        "request message exceeds the limit max_message_bytes = {max_bytes} ({})",
                        status.message()
                    ))
                    .into_http())
                }
                _ => Ok(response),
            }
        })
    }
}
