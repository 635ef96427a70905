//! Admission before decoding: a PlannerService request that finds no free permit is answered
//! `RESOURCE_EXHAUSTED` (trailers-only) from its headers, before its message is read, so that
//! shedding stays fast and memory flat even when the rejected requests are megabytes large.
//! The permit travels with the request (an extension) to the handler, which holds it until the
//! computation really ends. Health and reflection are never limited.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};

use super::errors::ServiceError;
use super::metrics;

/// Path prefix of the limited service's methods.
const LIMITED_PREFIX: &str = "/clamp.v1.PlannerService/";

/// The permit granted to one request (taken once by the handler).
#[derive(Debug, Clone, Default)]
pub struct Admitted(Arc<Mutex<Option<OwnedSemaphorePermit>>>);

impl Admitted {
    /// The request's permit, if the admission layer granted one and nobody took it yet.
    pub fn take(&self) -> Option<OwnedSemaphorePermit> {
        self.0.lock().ok()?.take()
    }
}

#[derive(Debug, Clone)]
pub struct AdmissionLayer {
    permits: Arc<Semaphore>,
    limit: usize,
}

impl AdmissionLayer {
    /// Shares `permits` (of which there are `limit`) with the service's own fallback check.
    pub fn new(permits: Arc<Semaphore>, limit: usize) -> Self {
        Self { permits, limit }
    }
}

impl<S> Layer<S> for AdmissionLayer {
    type Service = Admission<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Admission {
            inner,
            permits: self.permits.clone(),
            limit: self.limit,
        }
    }
}

#[derive(Debug, Clone)]
pub struct Admission<S> {
    inner: S,
    permits: Arc<Semaphore>,
    limit: usize,
}

impl<S, B> Service<http::Request<B>> for Admission<S>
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

    fn call(&mut self, mut request: http::Request<B>) -> Self::Future {
        let path = request.uri().path();
        if let Some(method) = path.strip_prefix(LIMITED_PREFIX) {
            match self.permits.clone().try_acquire_owned() {
                Ok(permit) => {
                    request
                        .extensions_mut()
                        .insert(Admitted(Arc::new(Mutex::new(Some(permit)))));
                }
                Err(_) => {
                    metrics::record_load_shed(rpc_name(method));
                    let status =
                        tonic::Status::from(ServiceError::Overloaded { limit: self.limit });
                    return Box::pin(async move { Ok(status.into_http()) });
                }
            }
        }
        Box::pin(self.inner.call(request))
    }
}

/// The metrics label of a PlannerService method path.
fn rpc_name(method: &str) -> &'static str {
    match method {
        "PredictConnectivity" => "PredictConnectivity",
        "PlanFollowers" => "PlanFollowers",
        _ => "unknown",
    }
}
