//! Admission before decoding: a PlannerService request takes a compute permit from its
//! headers, before its message is read. When every permit is taken it waits in a bounded
//! queue (at most `max_queued_requests`, each until its deadline, first come first served);
//! past the queue it is answered `RESOURCE_EXHAUSTED` (trailers-only) at once. A waiting
//! request's body stays unread in the transport (HTTP/2 flow control holds the sender), so
//! neither waiting nor rejected requests are decoded, and memory stays flat however many
//! arrive. The permit travels with the request (an extension) to the handler, which holds it
//! until the computation really ends. Health and reflection are never limited.

use std::future::Future;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};

use super::deadline;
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

/// The compute permits and the wait queue, shared by the layer and the service's own check.
#[derive(Debug, Clone)]
pub struct Permits {
    /// Requests being computed.
    pub compute: Arc<Semaphore>,
    /// Places in the wait queue (a waiting request holds one until it gets a compute permit).
    pub queue: Arc<Semaphore>,
    /// Sizes, for the overload message.
    pub limit: usize,
    pub queue_limit: usize,
    /// Deadline of a request that sends no `grpc-timeout`.
    pub default_timeout: Duration,
}

impl Permits {
    pub fn new(limit: usize, queue_limit: usize, default_timeout: Duration) -> Self {
        Self {
            compute: Arc::new(Semaphore::new(limit)),
            queue: Arc::new(Semaphore::new(queue_limit)),
            limit,
            queue_limit,
            default_timeout,
        }
    }

    pub fn overloaded(&self) -> ServiceError {
        ServiceError::Overloaded {
            limit: self.limit,
            queue: self.queue_limit,
        }
    }
}

#[derive(Debug, Clone)]
pub struct AdmissionLayer {
    permits: Permits,
}

impl AdmissionLayer {
    pub fn new(permits: Permits) -> Self {
        Self { permits }
    }
}

impl<S> Layer<S> for AdmissionLayer {
    type Service = Admission<S>;

    fn layer(&self, inner: S) -> Self::Service {
        Admission {
            inner,
            permits: self.permits.clone(),
        }
    }
}

#[derive(Debug, Clone)]
pub struct Admission<S> {
    inner: S,
    permits: Permits,
}

fn admit<B>(request: &mut http::Request<B>, permit: OwnedSemaphorePermit) {
    request
        .extensions_mut()
        .insert(Admitted(Arc::new(Mutex::new(Some(permit)))));
}

impl<S, B> Service<http::Request<B>> for Admission<S>
where
    S: Service<http::Request<B>, Response = http::Response<Body>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, mut request: http::Request<B>) -> Self::Future {
        let path = request.uri().path();
        let Some(method) = path.strip_prefix(LIMITED_PREFIX) else {
            return Box::pin(self.inner.call(request));
        };
        let rpc = rpc_name(method);
        // Fast path: a free permit (the semaphore hands released permits to waiters first,
        // so this never overtakes a queued request).
        if let Ok(permit) = self.permits.compute.clone().try_acquire_owned() {
            admit(&mut request, permit);
            return Box::pin(self.inner.call(request));
        }
        let Ok(place) = self.permits.queue.clone().try_acquire_owned() else {
            metrics::record_load_shed(rpc);
            let status = tonic::Status::from(self.permits.overloaded());
            return Box::pin(async move { Ok(status.into_http()) });
        };
        // Wait for a permit until the request's own deadline; `inner` was polled ready, so
        // it goes with the request and a fresh clone stays here (tower's clone-and-swap).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let compute = self.permits.compute.clone();
        let start = deadline::arrival(request.extensions()).unwrap_or_else(Instant::now);
        let timeout = deadline::request_timeout(request.extensions(), self.permits.default_timeout);
        let until = deadline::deadline(start, timeout);
        Box::pin(async move {
            let waited = tokio::time::timeout_at(until.into(), compute.acquire_owned()).await;
            drop(place);
            match waited {
                Ok(Ok(permit)) => {
                    admit(&mut request, permit);
                    inner.call(request).await
                }
                // The semaphore is never closed; treat it like a deadline all the same.
                Ok(Err(_)) | Err(_) => {
                    let error = ServiceError::DeadlineExceeded {
                        elapsed_ms: start.elapsed().as_millis(),
                        deadline_ms: timeout.as_millis(),
                    };
                    metrics::record_request(rpc, error.code(), start.elapsed());
                    Ok(tonic::Status::from(error).into_http())
                }
            }
        })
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
