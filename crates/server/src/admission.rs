//! Admission before decoding: a PlannerService request takes a compute permit from its
//! headers, before its message is read. When every permit is taken it waits in a queue,
//! first come first served, until its deadline and for at most `max_queue_wait`; it is
//! answered `RESOURCE_EXHAUSTED` (trailers-only) at once instead when the queue is full
//! (`max_queued_requests`) or when its expected wait exceeds `max_queue_wait`, and once it
//! has waited `max_queue_wait` without a permit. A waiting request's body stays unread in the
//! transport (HTTP/2 flow control holds the sender), so neither waiting nor rejected requests
//! are decoded, and memory stays flat however many arrive. The permit travels with the
//! request (an extension) to the handler, which holds it until the computation really ends.
//! An admitted request's message arrives under its permit, so that upload is bounded too: by
//! the request's deadline, which covers the whole call from arrival to answer, by
//! `body_idle_timeout` between two of its frames (a robot whose radio link dropped mid-upload
//! frees its permit within that, not at its deadline), and by `min_upload_rate` once
//! `upload_grace` has passed (a client dripping its message). Health and reflection are never
//! limited.
//!
//! Two bounds because a count alone bounds the wrong thing for latency: 32 queued paper-team
//! plans wait ~1 ms, 32 queued 10,000-link batches ~250 ms. The count bounds the unread bytes
//! (memory, see `server::flow_control_windows`); `max_queue_wait` bounds how long a request
//! queues: refused at arrival when the wait expected from the mean time a permit is held is
//! longer, shed when it has waited that long (the estimate lags a change to heavier requests).

use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, OnceLock};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use http_body_util::BodyExt;
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};
use tower_http::timeout::{TimeoutBody, TimeoutError};

use super::config::{ConnectionOptions, MAX_SETTING, ServeConfig};
use super::deadline;
use super::errors::{Millis, ServiceError};
use super::metrics;

/// A compute permit. Its release records how long it was held, for the expected wait.
#[derive(Debug)]
pub(crate) struct Permit {
    _permit: OwnedSemaphorePermit,
    granted: Instant,
    hold: Arc<HoldTime>,
}

impl Drop for Permit {
    fn drop(&mut self) {
        self.hold.record(self.granted.elapsed());
    }
}

/// Mean time a compute permit is held: an exponentially weighted mean (weight 1/8 per
/// release) in nanoseconds, so that it follows a change of workload within tens of requests;
/// zero until the first release.
#[derive(Debug, Default)]
struct HoldTime(AtomicU64);

impl HoldTime {
    fn record(&self, held: Duration) {
        let sample = u64::try_from(held.as_nanos()).unwrap_or(u64::MAX).max(1);
        // A compare-and-swap loop, so that concurrent releases all count.
        let _ = self
            .0
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |mean| {
                Some(if mean == 0 {
                    sample
                } else {
                    mean - mean / 8 + sample / 8
                })
            });
    }

    fn mean(&self) -> Duration {
        Duration::from_nanos(self.0.load(Ordering::Relaxed))
    }
}

/// The permit granted to one request (taken once by the handler).
#[derive(Debug, Clone, Default)]
pub(crate) struct Admitted(Arc<Mutex<Option<Permit>>>);

impl Admitted {
    /// The request's permit, if the admission layer granted one and nobody took it yet.
    pub(crate) fn take(&self) -> Option<Permit> {
        self.0.lock().ok()?.take()
    }

    /// Whether the handler took the permit: it runs once the message has arrived and been
    /// decoded, so this marks the end of the upload.
    fn taken(&self) -> bool {
        self.0.lock().map_or(true, |permit| permit.is_none())
    }
}

/// The compute permits and the wait queue, shared by the layer and the service's own check.
#[derive(Debug, Clone)]
pub(crate) struct Permits {
    /// Requests being computed.
    compute: Arc<Semaphore>,
    /// Places in the wait queue (a waiting request holds one until it gets a compute permit).
    queue: Arc<Semaphore>,
    hold: Arc<HoldTime>,
    /// The bounds, also for the overload messages.
    pub limit: usize,
    pub queue_limit: usize,
    pub max_queue_wait: Duration,
    /// Deadline of a request that sends no `grpc-timeout`.
    pub default_timeout: Duration,
    /// The bounds of an admitted request's upload.
    pub connections: ConnectionOptions,
}

/// What the admission layer is doing right now, read without disturbing it: for operators'
/// checks and for tests, which wait on it instead of guessing with sleeps.
#[derive(Debug, Clone)]
pub struct AdmissionState(Permits);

impl AdmissionState {
    pub(crate) fn new(permits: Permits) -> Self {
        Self(permits)
    }

    /// PlannerService requests holding a compute permit (being uploaded or computed).
    pub fn computing(&self) -> usize {
        self.0.in_use()
    }

    /// PlannerService requests waiting in the queue for a permit.
    pub fn queued(&self) -> usize {
        self.0.queued()
    }
}

/// `ahead + 1` requests served `limit` at a time, each holding a permit for `hold`;
/// saturating (`Duration::mul_f64` would panic past `Duration::MAX`).
fn expected_wait(hold: Duration, ahead: usize, limit: usize) -> Duration {
    let rounds = (ahead as f64 + 1.0) / limit.max(1) as f64;
    Duration::try_from_secs_f64(hold.as_secs_f64() * rounds).unwrap_or(Duration::MAX)
}

/// Why a request was shed.
enum Refusal {
    QueueFull,
    WaitTooLong,
    /// Queued, but no permit came within `max_queue_wait`.
    QueueTimeout,
}

impl Permits {
    pub(crate) fn new(config: &ServeConfig) -> Self {
        let limit = config.max_concurrent_requests.max(1);
        Self {
            compute: Arc::new(Semaphore::new(limit)),
            queue: Arc::new(Semaphore::new(config.max_queued_requests)),
            hold: Arc::default(),
            limit,
            queue_limit: config.max_queued_requests,
            max_queue_wait: config.max_queue_wait,
            default_timeout: config.default_timeout,
            connections: config.connections,
        }
    }

    /// A free compute permit, if there is one (the semaphore hands released permits to
    /// waiters first, so this never overtakes a queued request).
    pub(crate) fn try_acquire(&self) -> Option<Permit> {
        let permit = self.compute.clone().try_acquire_owned().ok()?;
        Some(self.timed(permit))
    }

    /// Compute permits held right now (requests computing, this one included when asked
    /// from inside a computation).
    pub(crate) fn in_use(&self) -> usize {
        self.limit - self.compute.available_permits()
    }

    /// Requests waiting in the queue for a compute permit right now.
    pub(crate) fn queued(&self) -> usize {
        self.queue_limit - self.queue.available_permits()
    }

    fn timed(&self, permit: OwnedSemaphorePermit) -> Permit {
        Permit {
            _permit: permit,
            granted: Instant::now(),
            hold: self.hold.clone(),
        }
    }

    /// How long a request joining the queue now should wait for a permit: the requests
    /// ahead of it and itself, served `limit` at a time, each holding a permit for the mean
    /// hold time.
    pub(crate) fn expected_wait(&self) -> Duration {
        let ahead = self.queue_limit - self.queue.available_permits();
        expected_wait(self.hold.mean(), ahead, self.limit)
    }

    /// A place in the queue, or why there is none.
    fn queue_place(&self) -> Result<OwnedSemaphorePermit, Refusal> {
        if self.expected_wait() > self.max_queue_wait {
            return Err(Refusal::WaitTooLong);
        }
        self.queue
            .clone()
            .try_acquire_owned()
            .map_err(|_| Refusal::QueueFull)
    }

    pub(crate) fn overloaded(&self) -> ServiceError {
        ServiceError::Overloaded {
            limit: self.limit,
            queue: self.queue_limit,
        }
    }

    fn refused(&self, refusal: Refusal) -> ServiceError {
        match refusal {
            Refusal::QueueFull => self.overloaded(),
            Refusal::WaitTooLong => ServiceError::QueueWaitTooLong {
                limit: self.limit,
                max: Millis(self.max_queue_wait),
            },
            Refusal::QueueTimeout => ServiceError::QueueTimeout {
                limit: self.limit,
                max: Millis(self.max_queue_wait),
            },
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct AdmissionLayer {
    permits: Permits,
}

impl AdmissionLayer {
    pub(crate) fn new(permits: Permits) -> Self {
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
pub(crate) struct Admission<S> {
    inner: S,
    permits: Permits,
}

/// How long an admitted call may take: its deadline, and its upload's bounds.
#[derive(Debug, Clone, Copy)]
struct CallBounds {
    /// The request's deadline (arrival + timeout − margin).
    until: Instant,
    /// The longest silence between two frames of its message (zero: none).
    body_idle: Duration,
    /// The time its message gets before the rate bound applies.
    upload_grace: Duration,
    /// The average bytes per second its message must arrive at after the grace (0: none).
    min_upload_rate: u64,
}

/// An admitted request's upload as the body wrapper sees it: the bytes received so far, and
/// why its stream failed, once it has.
#[derive(Debug, Default)]
struct Upload {
    received: AtomicU64,
    failed: OnceLock<String>,
}

/// Hands `permit` to the handler with the request, and watches the upload it now waits for:
/// the permit is held while the message arrives, so a body that goes silent for
/// `body_idle_timeout` ends the call (DEADLINE_EXCEEDED) instead of holding the permit until
/// the deadline. The timer runs only while the body is read, so it never fires in the queue.
/// The bytes received are counted for the rate bound ([`bounded_call`]). A body that fails
/// otherwise failed in its stream (the client reset it, its connection closed or stopped
/// answering PINGs, or it broke the protocol): that is noted, because tonic turns a
/// cancelled request body into an ended one and then answers INTERNAL ("Missing request
/// message"), which would count a client's disconnect as a server error.
fn admit(
    request: http::Request<Body>,
    permit: Permit,
    bounds: CallBounds,
) -> (http::Request<Body>, Admitted, Arc<Upload>) {
    let upload = Arc::new(Upload::default());
    let (counted, noted) = (upload.clone(), upload.clone());
    let idle = bounds.body_idle;
    // No idle bound: a timer that never fires in practice (the deadline ends the call).
    let timer = if idle.is_zero() { MAX_SETTING } else { idle };
    let mut request = request.map(|body| {
        let body = TimeoutBody::new(timer, body)
            .map_frame(move |frame| {
                if let Some(data) = frame.data_ref() {
                    counted
                        .received
                        .fetch_add(data.len() as u64, Ordering::Relaxed);
                }
                frame
            })
            .map_err(move |error| {
                if !idle.is_zero() && error.is::<TimeoutError>() {
                    return tonic::Status::from(ServiceError::BodyStalled { idle: Millis(idle) });
                }
                let _ = noted.failed.set(error.to_string());
                tonic::Status::from_error(error)
            });
        Body::new(body)
    });
    let admitted = Admitted(Arc::new(Mutex::new(Some(permit))));
    request.extensions_mut().insert(admitted.clone());
    (request, admitted, upload)
}

/// An admitted call, bounded by its deadline from arrival to answer: the handler enforces
/// the deadline on the computation, this covers the upload and decoding before it (a client
/// that stalls mid-message would otherwise keep its permit past its own deadline).
async fn admitted_call<F, E>(
    call: F,
    admitted: Admitted,
    upload: Arc<Upload>,
    bounds: CallBounds,
    exceeded: impl FnOnce() -> ServiceError,
) -> Result<http::Response<Body>, E>
where
    F: Future<Output = Result<http::Response<Body>, E>>,
{
    let response = bounded_call(call, &admitted, &upload, bounds, exceeded).await?;
    // Nobody reads this answer any more; it is what the metrics and the log record.
    Ok(match upload.failed.get() {
        Some(reason) => tonic::Status::from(ServiceError::StreamFailed {
            reason: reason.clone(),
        })
        .into_http(),
        None => response,
    })
}

/// The call within its deadline, and its upload at `min_upload_rate` once `upload_grace` has
/// passed: the idle bound resets on every frame, so a client dripping a byte at a time, with
/// a long deadline of its own, would hold the permit for all of it. A rate rather than a total
/// time: a review found a fixed 10 s cutting 15 MB messages that shared one connection four
/// ways at 40 Mbit/s, or crossed a 200 ms round trip (one stream moves its 256 kB window per
/// round trip), messages that arrived in 13–17 s without the bound. The upload ends when the
/// handler takes the permit, after the message was decoded.
async fn bounded_call<F, E>(
    call: F,
    admitted: &Admitted,
    upload: &Upload,
    bounds: CallBounds,
    exceeded: impl FnOnce() -> ServiceError,
) -> Result<http::Response<Body>, E>
where
    F: Future<Output = Result<http::Response<Body>, E>>,
{
    tokio::pin!(call);
    let admitted_at = Instant::now();
    while bounds.min_upload_rate > 0 && !admitted.taken() {
        let received = upload.received.load(Ordering::Relaxed);
        let allowed = Duration::try_from_secs_f64(received as f64 / bounds.min_upload_rate as f64)
            .ok()
            .and_then(|earned| {
                admitted_at
                    .checked_add(bounds.upload_grace)?
                    .checked_add(earned)
            });
        // The deadline comes first (or the bound is out of reach): it alone bounds the call.
        let Some(allowed) = allowed.filter(|allowed| *allowed < bounds.until) else {
            break;
        };
        if Instant::now() >= allowed {
            let error = ServiceError::UploadTooSlow {
                received,
                elapsed: Millis(admitted_at.elapsed()),
                rate: bounds.min_upload_rate,
                grace: Millis(bounds.upload_grace),
            };
            return Ok(tonic::Status::from(error).into_http());
        }
        tokio::select! {
            response = &mut call => return response,
            () = tokio::time::sleep_until(allowed.into()) => {}
        }
    }
    match tokio::time::timeout_at(bounds.until.into(), call).await {
        Ok(response) => response,
        Err(_elapsed) => Ok(tonic::Status::from(exceeded()).into_http()),
    }
}

impl<S> Service<http::Request<Body>> for Admission<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>> + Clone + Send + 'static,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        // PlannerService's methods only: an unknown one is UNIMPLEMENTED, never shed.
        let Some(rpc) = metrics::planner_method(request.uri().path()) else {
            return Box::pin(self.inner.call(request));
        };
        let start = deadline::arrival(request.extensions()).unwrap_or_else(Instant::now);
        let timeout = deadline::request_timeout(request.extensions(), self.permits.default_timeout);
        let until = deadline::deadline(start, timeout);
        let exceeded = move || ServiceError::DeadlineExceeded {
            elapsed: Millis(start.elapsed()),
            deadline: Millis(timeout),
        };
        let connections = &self.permits.connections;
        let bounds = CallBounds {
            until,
            body_idle: connections.body_idle_timeout,
            upload_grace: connections.upload_grace,
            min_upload_rate: connections.min_upload_rate,
        };
        if let Some(permit) = self.permits.try_acquire() {
            let (request, admitted, upload) = admit(request, permit, bounds);
            let call = self.inner.call(request);
            return Box::pin(admitted_call(call, admitted, upload, bounds, exceeded));
        }
        let place = match self.permits.queue_place() {
            Ok(place) => place,
            Err(refusal) => {
                metrics::record_load_shed(rpc);
                let status = tonic::Status::from(self.permits.refused(refusal));
                return Box::pin(async move { Ok(status.into_http()) });
            }
        };
        // Wait for a permit until the request's own deadline or `max_queue_wait`, whichever
        // comes first; `inner` was polled ready, so it goes with the request and a fresh
        // clone stays here (tower's clone-and-swap).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        let permits = self.permits.clone();
        let queue_until = Instant::now().checked_add(self.permits.max_queue_wait);
        let wait_until = queue_until.map_or(until, |q| q.min(until));
        Box::pin(async move {
            let waited =
                tokio::time::timeout_at(wait_until.into(), permits.compute.clone().acquire_owned())
                    .await;
            drop(place);
            let error = match waited {
                Ok(Ok(permit)) => {
                    let (request, admitted, upload) = admit(request, permits.timed(permit), bounds);
                    let call = inner.call(request);
                    return admitted_call(call, admitted, upload, bounds, exceeded).await;
                }
                // The expected wait was wrong (the first requests of a heavier workload): a
                // request waits at most `max_queue_wait`, then it is shed like one refused at
                // arrival (and counted as shed).
                Err(_) if wait_until < until => {
                    metrics::record_load_shed(rpc);
                    permits.refused(Refusal::QueueTimeout)
                }
                // The deadline; the semaphore is never closed, but treat that alike.
                Ok(Err(_)) | Err(_) => exceeded(),
            };
            Ok(tonic::Status::from(error).into_http())
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hold_time_starts_at_the_first_release_then_weighs_each_by_an_eighth() {
        let hold = HoldTime::default();
        assert_eq!(hold.mean(), Duration::ZERO);
        hold.record(Duration::from_millis(80));
        assert_eq!(hold.mean(), Duration::from_millis(80));
        hold.record(Duration::from_millis(0));
        assert_eq!(hold.mean(), Duration::from_millis(70));
        hold.record(Duration::from_millis(150));
        assert_eq!(hold.mean(), Duration::from_millis(80));
    }

    fn permits(limit: usize, queue: usize, max_queue_wait: Duration) -> Permits {
        Permits::new(&ServeConfig {
            max_concurrent_requests: limit,
            max_queued_requests: queue,
            max_queue_wait,
            ..ServeConfig::default()
        })
    }

    #[test]
    fn the_expected_wait_counts_the_requests_ahead_served_limit_at_a_time() {
        let p = permits(2, 8, Duration::from_millis(25));
        // Nothing measured yet: no wait is expected, the count alone bounds the queue.
        assert_eq!(p.expected_wait(), Duration::ZERO);
        p.hold.record(Duration::from_millis(10));
        // Itself alone: half a round of 10 ms.
        assert_eq!(p.expected_wait(), Duration::from_millis(5));
        let places: Vec<_> = (0..4).map(|_| p.queue_place().ok().unwrap()).collect();
        // Four ahead and itself: 2.5 rounds.
        assert_eq!(p.expected_wait(), Duration::from_millis(25));
        let fifth = p.queue_place().ok().unwrap();
        // Now 30 ms > 25 ms: refused although three places are free.
        assert!(matches!(p.queue_place(), Err(Refusal::WaitTooLong)));
        drop((places, fifth));
        assert!(p.queue_place().is_ok());
    }

    #[test]
    fn a_full_queue_refuses_whatever_the_wait() {
        let p = permits(1, 1, Duration::MAX);
        let _place = p.queue_place().ok().unwrap();
        assert!(matches!(p.queue_place(), Err(Refusal::QueueFull)));
    }

    #[test]
    fn an_absurd_expected_wait_saturates_instead_of_panicking() {
        let hold = Duration::from_nanos(u64::MAX);
        assert_eq!(expected_wait(hold, usize::MAX, 1), Duration::MAX);
        // A limit of zero is read as one, not divided by.
        let ten = Duration::from_millis(10);
        assert_eq!(expected_wait(ten, 0, 0), ten);
    }

    #[test]
    fn a_released_permit_records_its_hold_time() {
        let p = permits(1, 0, Duration::MAX);
        let permit = p.try_acquire().unwrap();
        assert!(p.try_acquire().is_none());
        std::thread::sleep(Duration::from_millis(5));
        drop(permit);
        assert!(p.hold.mean() >= Duration::from_millis(5));
        assert!(p.try_acquire().is_some());
    }
}
