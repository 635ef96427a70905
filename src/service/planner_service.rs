//! `clamp.v1.PlannerService` handlers: admit (load shedding), take the deadline, then run
//! decode-validate-compute-encode on the blocking pool, so the reactor (health checks, other
//! connections) never waits on CPU-bound work; errors map through [`super::errors`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use tokio::sync::Semaphore;
use tonic::{Request, Response, Status};
use tracing::Instrument;
use tracing::field::Empty;

use crate::cancel::Cancel;
use crate::link::{self, Method};
use crate::planner;
use crate::proto::clamp_v1 as pb;

use super::config::{Limits, ServeConfig};
use super::convert;
use super::deadline;
use super::errors::{self, ServiceError};
use super::metrics;

/// How often (in links) PredictConnectivity checks its deadline: a check costs a clock read,
/// an exact link a few microseconds, so 64 links bound the overrun to well under a millisecond.
/// Monte Carlo links are checked one by one (each may draw up to a million samples).
const LINKS_PER_CHECK: usize = 64;

/// The PlannerService implementation; cheap to clone.
#[derive(Debug, Clone)]
pub struct PlannerService {
    limits: Limits,
    default_timeout: Duration,
    max_concurrent: usize,
    /// Admission: a request that finds no permit is shed at once (no queue). A semaphore, not
    /// tower's `LoadShed` layer, because tonic would turn the layer's `Overloaded` error into
    /// `UNKNOWN`-ish statuses; we answer `RESOURCE_EXHAUSTED` ourselves, and only
    /// PlannerService is limited (health stays responsive). The server's
    /// [`AdmissionLayer`](super::admission::AdmissionLayer) takes the permit from these same
    /// permits before the message is decoded; the check here covers direct calls.
    permits: Arc<Semaphore>,
}

impl PlannerService {
    pub fn new(config: &ServeConfig) -> Self {
        let max_concurrent = config.max_concurrent_requests.max(1);
        Self {
            limits: config.limits,
            default_timeout: config.default_timeout,
            max_concurrent,
            permits: Arc::new(Semaphore::new(max_concurrent)),
        }
    }

    /// The admission permits, shared with the server's admission layer.
    pub fn permits(&self) -> (Arc<Semaphore>, usize) {
        (self.permits.clone(), self.max_concurrent)
    }

    /// Runs `work` off the reactor under admission control and the request's deadline.
    async fn run<T, F>(
        &self,
        rpc: &'static str,
        extensions: &tonic::Extensions,
        work: F,
    ) -> Result<T, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&Cancel) -> Result<T, ServiceError> + Send + 'static,
    {
        // The clock starts when the request's headers arrived, before the message was decoded.
        let start = deadline::arrival(extensions).unwrap_or_else(Instant::now);
        let admitted = extensions
            .get::<super::admission::Admitted>()
            .and_then(|admitted| admitted.take());
        let Some(permit) = admitted.or_else(|| self.permits.clone().try_acquire_owned().ok())
        else {
            metrics::record_load_shed(rpc);
            return Err(ServiceError::Overloaded {
                limit: self.max_concurrent,
            });
        };
        let timeout = deadline::request_timeout(extensions, self.default_timeout);
        let deadline = deadline::deadline(start, timeout);
        let flag = Arc::new(AtomicBool::new(false));
        // Raised when this future is dropped (client gone) or returns (deadline): the blocking
        // work then stops at its next check instead of burning a core for nobody.
        let _stop_on_exit = RaiseOnDrop(flag.clone());
        let cancel = Cancel::with_deadline(deadline).with_flag(flag);
        let in_flight = metrics::InFlight::start(rpc);
        let task = tokio::task::spawn_blocking(move || {
            // The permit is held until the computation really ends, so the limit bounds CPU
            // work, not just waiting handlers.
            let _permit = permit;
            let _in_flight = in_flight;
            work(&cancel)
        });
        let exceeded = || ServiceError::DeadlineExceeded {
            elapsed_ms: start.elapsed().as_millis(),
            deadline_ms: timeout.as_millis(),
        };
        match tokio::time::timeout_at(deadline.into(), task).await {
            Err(_elapsed) => Err(exceeded()),
            Ok(Err(join)) if join.is_panic() => {
                let message = errors::panic_message(&*join.into_panic());
                tracing::error!(rpc, %message, "handler panicked");
                Err(ServiceError::Internal(format!(
                    "the computation panicked: {message}"
                )))
            }
            Ok(Err(join)) => Err(ServiceError::Internal(format!(
                "the computation was aborted: {join}"
            ))),
            // The domain noticed the deadline itself: report the real times.
            Ok(Ok(Err(ServiceError::DeadlineExceeded { .. }))) => Err(exceeded()),
            Ok(Ok(result)) => result,
        }
    }
}

struct RaiseOnDrop(Arc<AtomicBool>);

impl Drop for RaiseOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Records the outcome of one request on its span and in metrics.
fn finish<T>(
    rpc: &'static str,
    span: &tracing::Span,
    start: Instant,
    result: Result<T, ServiceError>,
) -> Result<Response<T>, Status> {
    let code = result
        .as_ref()
        .map_or_else(|e| e.code(), |_| tonic::Code::Ok);
    let elapsed = start.elapsed();
    span.record("code", tracing::field::debug(code));
    span.record("duration_ms", elapsed.as_secs_f64() * 1e3);
    metrics::record_request(rpc, code, elapsed);
    match result {
        Ok(response) => {
            tracing::info!(parent: span, "ok");
            Ok(Response::new(response))
        }
        Err(error) => {
            tracing::info!(parent: span, %error, "failed");
            Err(error.into())
        }
    }
}

/// Predicts every link, checking `cancel` between chunks. Monte Carlo link `i` uses
/// `link_seed(seed, i)` exactly like [`link::predict_batch`], so the answer does not depend on
/// the chunking.
fn predict_links(
    queries: &[link::LinkQuery],
    method: Method,
    cancel: &Cancel,
) -> Result<Vec<link::LinkPrediction>, crate::cancel::Interrupted> {
    let check_every = if matches!(method, Method::MonteCarlo { .. }) {
        1
    } else {
        LINKS_PER_CHECK
    };
    let mut out = Vec::with_capacity(queries.len());
    for (i, query) in queries.iter().enumerate() {
        if i % check_every == 0 {
            cancel.check()?;
        }
        let method = match method {
            Method::MonteCarlo { samples, seed } => Method::MonteCarlo {
                samples,
                seed: link::link_seed(seed, i as u64),
            },
            other => other,
        };
        out.push(link::predict(query, method));
    }
    Ok(out)
}

#[tonic::async_trait]
impl pb::planner_service_server::PlannerService for PlannerService {
    async fn predict_connectivity(
        &self,
        request: Request<pb::PredictConnectivityRequest>,
    ) -> Result<Response<pb::PredictConnectivityResponse>, Status> {
        const RPC: &str = "PredictConnectivity";
        let start = Instant::now();
        let (_, extensions, message) = request.into_parts();
        let span = tracing::info_span!(
            "grpc_request",
            rpc = RPC,
            links = message.links.len(),
            code = Empty,
            duration_ms = Empty
        );
        let limits = self.limits;
        let result = self
            .run(RPC, &extensions, move |cancel| {
                let input = convert::predict_input(&message, &limits)?;
                let predictions = predict_links(&input.queries, input.method, cancel)
                    .map_err(|i| errors::from_interrupted(i, 0, 0))?;
                metrics::record_links_predicted(predictions.len());
                Ok(convert::predict_response(&predictions))
            })
            .instrument(span.clone())
            .await;
        finish(RPC, &span, start, result)
    }

    async fn plan_followers(
        &self,
        request: Request<pb::PlanFollowersRequest>,
    ) -> Result<Response<pb::PlanFollowersResponse>, Status> {
        const RPC: &str = "PlanFollowers";
        let start = Instant::now();
        let (_, extensions, message) = request.into_parts();
        let span = tracing::info_span!(
            "grpc_request",
            rpc = RPC,
            robots = message.robots.len(),
            anchors = message.anchors.len(),
            code = Empty,
            duration_ms = Empty
        );
        let limits = self.limits;
        let result = self
            .run(RPC, &extensions, move |cancel| {
                let input = convert::plan_input(&message, &limits)?;
                let plan = planner::plan(&input.problem, &input.options, cancel)
                    .map_err(|e| errors::from_plan_error(e, 0, 0))?;
                metrics::record_planner_work(plan.states_evaluated, plan.actions_evaluated);
                Ok(convert::plan_response(&input.problem.team, &plan))
            })
            .instrument(span.clone())
            .await;
        finish(RPC, &span, start, result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_panic_in_the_computation_is_internal_and_frees_the_permit() {
        let service = PlannerService::new(&ServeConfig {
            max_concurrent_requests: 1,
            ..ServeConfig::default()
        });
        let extensions = tonic::Extensions::default();
        let result: Result<(), _> = service.run("Test", &extensions, |_| panic!("boom")).await;
        let status = Status::from(result.unwrap_err());
        assert_eq!(status.code(), tonic::Code::Internal);
        assert!(status.message().contains("boom"), "{}", status.message());
        // The single permit came back: the next request is computed, not shed.
        let ok = service.run("Test", &extensions, |_| Ok(42)).await;
        assert_eq!(ok, Ok(42));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_permit_means_resource_exhausted_at_once() {
        let service = PlannerService::new(&ServeConfig {
            max_concurrent_requests: 1,
            ..ServeConfig::default()
        });
        let _held = service.permits.clone().try_acquire_owned().unwrap();
        let result: Result<(), _> = service
            .run("Test", &tonic::Extensions::default(), |_| Ok(()))
            .await;
        assert_eq!(result, Err(ServiceError::Overloaded { limit: 1 }));
    }
}
