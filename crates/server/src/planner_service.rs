//! `clamp.v1.PlannerService` handlers: admit (load shedding), take the deadline, then run
//! decode-validate-compute-encode on the blocking pool, so the reactor (health checks, other
//! connections) never waits on CPU-bound work; errors map through [`super::errors`].

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use tonic::{Request, Response, Status};
use tracing::Instrument;
use tracing::field::Empty;

use clamp_api::pb;
use clamp_domain::cancel::Cancel;
use clamp_domain::link::{self, Method};
use clamp_domain::planner;
use clamp_domain::world::{self, LinkModel, Workspace};

use super::admission::Permits;
use clamp_api::limits::Limits;

use super::config::ServeConfig;
use super::deadline;
use super::errors::{self, Millis, ServiceError};
use super::metrics;
use clamp_api::convert;

/// How often (in links) PredictConnectivity checks its deadline: a check costs a clock read,
/// an exact link a few microseconds, so 64 links bound the overrun to well under a millisecond.
/// Monte Carlo links are checked one by one (each may draw up to a million samples).
const LINKS_PER_CHECK: usize = 64;

/// Where a request's computation runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Placement {
    /// On the reactor thread that decoded it: for work of a few hundred microseconds at most,
    /// where the hand-off to the blocking pool (two thread wake-ups) would cost more than it
    /// protects. Such work still stops at its deadline (the domain checks it).
    Inline,
    /// On tokio's blocking pool, so the reactor (health, other connections) never waits.
    Blocking,
}

/// The PlannerService implementation; cheap to clone.
#[derive(Debug, Clone)]
pub struct PlannerService {
    limits: Limits,
    default_timeout: Duration,
    /// Admission: the server's [`AdmissionLayer`](super::admission::AdmissionLayer) takes a
    /// permit (waiting in its bounded queue if need be) before the message is decoded and
    /// answers `RESOURCE_EXHAUSTED` past the queue; the check here covers direct calls, which
    /// are shed at once. A semaphore, not tower's `LoadShed` layer, because tonic would turn
    /// the layer's `Overloaded` error into `UNKNOWN`-ish statuses; only PlannerService is
    /// limited (health stays responsive).
    permits: Permits,
    /// The machine's cores: what one PredictConnectivity batch or one plan is split over.
    cores: usize,
}

impl PlannerService {
    pub fn new(config: &ServeConfig) -> Self {
        Self {
            limits: config.limits,
            default_timeout: config.default_timeout,
            permits: Permits::new(config),
            cores: std::thread::available_parallelism().map_or(1, |n| n.get()),
        }
    }

    /// The admission permits and queue, shared with the server's admission layer.
    pub(crate) fn permits(&self) -> Permits {
        self.permits.clone()
    }

    /// Runs `work` (on the blocking pool or inline) under admission control and the
    /// request's deadline.
    async fn run<T, F>(
        &self,
        rpc: &'static str,
        extensions: &tonic::Extensions,
        placement: Placement,
        work: F,
    ) -> Result<T, ServiceError>
    where
        T: Send + 'static,
        F: FnOnce(&Cancel) -> Result<T, ServiceError> + Send + 'static,
    {
        // A `grpc-timeout` that does not parse is refused before any work (not run under the
        // default timeout, which the client did not ask for).
        deadline::check_timeout(extensions)?;
        // The clock starts when the request's headers arrived, before the message was decoded.
        let start = deadline::arrival(extensions).unwrap_or_else(Instant::now);
        let admitted = extensions
            .get::<super::admission::Admitted>()
            .and_then(|admitted| admitted.take());
        let Some(permit) = admitted.or_else(|| self.permits.try_acquire()) else {
            metrics::record_load_shed(rpc);
            return Err(self.permits.overloaded());
        };
        let timeout = deadline::request_timeout(extensions, self.default_timeout);
        let deadline = deadline::deadline(start, timeout);
        let exceeded = || ServiceError::DeadlineExceeded {
            elapsed: Millis(start.elapsed()),
            deadline: Millis(timeout),
        };
        if placement == Placement::Inline {
            let _permit = permit;
            let _in_flight = metrics::InFlight::start(rpc);
            let cancel = Cancel::with_deadline(deadline);
            let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| work(&cancel)));
            return match result {
                Err(panic) => Err(panicked(rpc, &*panic)),
                Ok(Err(ServiceError::DeadlineExceeded { .. })) => Err(exceeded()),
                Ok(result) => result,
            };
        }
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
        match tokio::time::timeout_at(deadline.into(), task).await {
            Err(_elapsed) => Err(exceeded()),
            Ok(Err(join)) if join.is_panic() => Err(panicked(rpc, &*join.into_panic())),
            Ok(Err(join)) => Err(ServiceError::Internal(format!(
                "the computation was aborted: {join}"
            ))),
            // The domain noticed the deadline itself: report the real times.
            Ok(Ok(Err(ServiceError::DeadlineExceeded { .. }))) => Err(exceeded()),
            Ok(Ok(result)) => result,
        }
    }
}

fn panicked(rpc: &'static str, panic: &(dyn std::any::Any + Send)) -> ServiceError {
    let message = errors::panic_message(panic);
    tracing::error!(rpc, %message, "handler panicked");
    ServiceError::Internal(format!("the computation panicked: {message}"))
}

struct RaiseOnDrop(Arc<AtomicBool>);

impl Drop for RaiseOnDrop {
    fn drop(&mut self) {
        self.0.store(true, Ordering::Relaxed);
    }
}

/// Records the outcome of one request on its span (the request metrics are recorded around
/// the whole stack, [`super::request_metrics`]).
fn finish<T>(
    span: &tracing::Span,
    start: Instant,
    result: Result<T, ServiceError>,
) -> Result<Response<T>, Status> {
    let code = result
        .as_ref()
        .map_or_else(|e| e.code(), |_| tonic::Code::Ok);
    let elapsed = start.elapsed();
    span.record("code", clamp_api::status_code::canonical_name(code));
    // To the microsecond: a raw f64 logged as `duration_ms=0.12548600000000001`.
    span.record("duration_ms", (elapsed.as_secs_f64() * 1e6).round() / 1e3);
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

/// Threads for one batch when `in_use` requests (this one included) are computing: the cores
/// the others leave free. A lone request gets every core; under load each request takes one,
/// since the other cores are busy anyway and a split would only add its thread spawns and
/// joins (measured: docs/benchmarks.md, "Splitting a batch only on spare cores").
fn spare_threads(cores: usize, in_use: usize) -> usize {
    cores.saturating_sub(in_use.saturating_sub(1)).max(1)
}

/// Links per thread below which a batch is not split: starting a scoped thread costs some
/// tens of microseconds, an exact link one to ten.
const MIN_LINKS_PER_THREAD: usize = 256;

/// PredictConnectivity requests at most this small run inline (see [`Placement::Inline`]):
/// an exact or mean-distance link costs at most ~10 µs.
const INLINE_MAX_LINKS: usize = 16;

fn cheap_method(method: i32) -> bool {
    matches!(
        pb::PredictionMethod::try_from(method),
        Ok(pb::PredictionMethod::Unspecified
            | pb::PredictionMethod::Exact
            | pb::PredictionMethod::MeanDistance)
    )
}

/// Links in a request of either form.
fn link_count(request: &pb::PredictConnectivityRequest) -> usize {
    request.links.len()
        + request
            .link_columns
            .as_ref()
            .map_or(0, |columns| columns.range.len())
}

fn predict_placement(request: &pb::PredictConnectivityRequest) -> Placement {
    // A workspace (validation of its polygons, line-of-sight draws) is never "cheap".
    if link_count(request) <= INLINE_MAX_LINKS
        && cheap_method(request.method)
        && request.workspace.is_none()
    {
        Placement::Inline
    } else {
        Placement::Blocking
    }
}

/// Plans at most this small run inline: the paper's team (3 robots, an anchor, 25 joint
/// actions, 6 links) plans exactly in ~20 µs (criterion; ~50 µs when inline was measured).
const INLINE_MAX_PLAN_NODES: usize = 4;
const INLINE_MAX_JOINT_ACTIONS: usize = 25;

fn plan_placement(request: &pb::PlanFollowersRequest) -> Placement {
    // Measured (docs/benchmarks.md, "Small plans inline"): since a paper-team plan costs ≤ 50 µs,
    // inline saves 15–20 % of the server's CPU per plan at every concurrency (the pool's two
    // thread wake-ups), p99 unchanged. When plans cost ~150 µs inline lost under concurrency
    // (they stalled the reactor's other streams): bigger plans keep the pool.
    let followers = request
        .robots
        .iter()
        .filter(|r| r.role == pb::Role::Follower as i32)
        .count();
    let actions = if request.follower_actions.is_empty() {
        clamp_domain::planner::default_follower_actions().len()
    } else {
        request.follower_actions.len()
    };
    let joint_actions = u32::try_from(followers)
        .ok()
        .and_then(|f| actions.checked_pow(f));
    // Own action lists or a workspace: the plain count above does not describe the plan.
    let plain = request.workspace.is_none() && request.robots.iter().all(|r| r.actions.is_empty());
    // Looking ahead multiplies the work by (joint actions × link states) per extra step.
    let small = plain
        && request.horizon <= 1
        && request.robots.len() + request.anchors.len() <= INLINE_MAX_PLAN_NODES
        && joint_actions.is_some_and(|j| j <= INLINE_MAX_JOINT_ACTIONS)
        && cheap_method(request.prediction_method);
    if small {
        Placement::Inline
    } else {
        Placement::Blocking
    }
}

/// Links claimed at a time by a thread of a split batch: link costs vary by an order of
/// magnitude (see docs/exact-method.md), so fixed halves leave one thread idle while the other
/// finishes; small blocks from a shared counter balance them (measured: 1.25x with halves,
/// see `cargo bench --bench service_path`).
const LINKS_PER_BLOCK: usize = 32;

/// Predicts every link, split over up to `threads` threads for a big batch (scoped threads:
/// one request's links in parallel, so that a lone client gets every core). Monte Carlo link
/// `i` uses `link_seed(seed, i)` exactly like [`link::predict_batch`], so the answer does not
/// depend on the split.
pub fn predict_links(
    queries: &[link::LinkQuery],
    method: Method,
    cancel: &Cancel,
    threads: usize,
) -> Result<Vec<link::LinkPrediction>, clamp_domain::cancel::Interrupted> {
    predict_links_in(queries, method, None, cancel, threads)
}

/// [`predict_links`] with links that need line of sight in `sight` (`(workspace, seed)`:
/// link `i`'s draws use `link_seed(seed, i)`, or its Monte Carlo seed).
pub(crate) fn predict_links_in(
    queries: &[link::LinkQuery],
    method: Method,
    sight: Option<(&Workspace, u64)>,
    cancel: &Cancel,
    threads: usize,
) -> Result<Vec<link::LinkPrediction>, clamp_domain::cancel::Interrupted> {
    let threads = threads.min(queries.len() / MIN_LINKS_PER_THREAD).max(1);
    if threads == 1 {
        let mut out = Vec::with_capacity(queries.len());
        predict_chunk(queries, 0, method, sight, cancel, &mut out)?;
        return Ok(out);
    }
    let next_block = AtomicUsize::new(0);
    // Each thread returns the blocks it computed, tagged with their index.
    let claim =
        || -> Result<Vec<(usize, Vec<link::LinkPrediction>)>, clamp_domain::cancel::Interrupted> {
            let mut done = Vec::new();
            loop {
                let block = next_block.fetch_add(1, Ordering::Relaxed);
                let first = block * LINKS_PER_BLOCK;
                if first >= queries.len() {
                    return Ok(done);
                }
                let part = &queries[first..(first + LINKS_PER_BLOCK).min(queries.len())];
                let mut out = Vec::with_capacity(part.len());
                predict_chunk(part, first, method, sight, cancel, &mut out)?;
                done.push((block, out));
            }
        };
    let parts: Vec<_> = std::thread::scope(|scope| {
        let helpers: Vec<_> = (1..threads).map(|_| scope.spawn(claim)).collect();
        let own = claim();
        std::iter::once(own)
            .chain(helpers.into_iter().map(|helper| {
                // A panic in a helper is re-raised here, then caught by the handler (INTERNAL).
                helper
                    .join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic))
            }))
            .collect()
    });
    let mut blocks = Vec::with_capacity(queries.len().div_ceil(LINKS_PER_BLOCK));
    for part in parts {
        blocks.extend(part?);
    }
    blocks.sort_unstable_by_key(|(block, _)| *block);
    let mut out = Vec::with_capacity(queries.len());
    for (_, part) in blocks {
        out.extend(part);
    }
    Ok(out)
}

/// Predicts `queries` (the batch's links from index `first` on) into `out`, checking `cancel`
/// every [`LINKS_PER_CHECK`] links (every link for Monte Carlo).
fn predict_chunk(
    queries: &[link::LinkQuery],
    first: usize,
    method: Method,
    sight: Option<(&Workspace, u64)>,
    cancel: &Cancel,
    out: &mut Vec<link::LinkPrediction>,
) -> Result<(), clamp_domain::cancel::Interrupted> {
    // Line of sight near an obstacle samples 4096 draws per link: checked like Monte Carlo.
    let check_every = if matches!(method, Method::MonteCarlo { .. }) || sight.is_some() {
        1
    } else {
        LINKS_PER_CHECK
    };
    for (i, query) in queries.iter().enumerate() {
        if i % check_every == 0 {
            cancel.check()?;
        }
        let method = match method {
            Method::MonteCarlo { samples, seed } => Method::MonteCarlo {
                samples,
                seed: link::link_seed(seed, (first + i) as u64),
            },
            other => other,
        };
        out.push(match sight {
            None => link::predict(query, method),
            Some((workspace, seed)) => world::predict_in(
                query,
                workspace,
                LinkModel::LineOfSight,
                method,
                link::link_seed(seed, (first + i) as u64),
            ),
        });
    }
    Ok(())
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
            links = link_count(&message),
            code = Empty,
            duration_ms = Empty
        );
        let limits = self.limits;
        let cores = self.cores;
        let permits = self.permits.clone();
        let placement = predict_placement(&message);
        let result = self
            .run(RPC, &extensions, placement, move |cancel| {
                let threads = spare_threads(cores, permits.in_use());
                let input = convert::predict_input(&message, &limits)?;
                let sight = input.sight.as_ref().map(|w| (w, input.seed));
                let predictions =
                    predict_links_in(&input.queries, input.method, sight, cancel, threads)
                        .map_err(|i| errors::from_interrupted(i, Duration::ZERO, Duration::ZERO))?;
                metrics::record_links_predicted(predictions.len());
                convert::series_refusal(&predictions, input.method, input.columnar)?;
                Ok(convert::predict_response(
                    &predictions,
                    input.columnar,
                    input.method,
                ))
            })
            .instrument(span.clone())
            .await;
        finish(&span, start, result)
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
            horizon = message.horizon,
            code = Empty,
            duration_ms = Empty
        );
        let limits = self.limits;
        let cores = self.cores;
        let permits = self.permits.clone();
        let placement = plan_placement(&message);
        let result = self
            .run(RPC, &extensions, placement, move |cancel| {
                let mut input = convert::plan_input(&message, &limits)?;
                // The plan is the same on any number of threads; only its latency differs.
                input.options.threads = spare_threads(cores, permits.in_use());
                let failed = |e| errors::from_plan_error(e, Duration::ZERO, Duration::ZERO);
                if input.horizon > 1 {
                    let plan = planner::plan_horizon_in(
                        &input.problem,
                        &input.world,
                        &input.leader_controls,
                        input.horizon,
                        &input.options,
                        &input.horizon_options,
                        cancel,
                    )
                    .map_err(failed)?;
                    metrics::record_planner_work(
                        plan.plan.states_evaluated,
                        plan.plan.actions_evaluated,
                    );
                    return Ok(convert::horizon_response(&input.problem.team, &plan));
                }
                let plan = planner::plan_in(&input.problem, &input.world, &input.options, cancel)
                    .map_err(failed)?;
                metrics::record_planner_work(plan.states_evaluated, plan.actions_evaluated);
                Ok(convert::plan_response(&input.problem.team, &plan))
            })
            .instrument(span.clone())
            .await;
        finish(&span, start, result)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_batch_is_split_over_the_cores_the_other_requests_leave_free() {
        assert_eq!(spare_threads(2, 1), 2, "alone: every core");
        assert_eq!(spare_threads(2, 2), 1);
        assert_eq!(spare_threads(2, 4), 1, "loaded: one thread, never zero");
        assert_eq!(spare_threads(4, 2), 3);
        assert_eq!(spare_threads(2, 0), 2, "asked outside a permit");
        assert_eq!(spare_threads(1, 1), 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_panic_in_the_computation_is_internal_and_frees_the_permit() {
        let service = PlannerService::new(&ServeConfig {
            max_concurrent_requests: 1,
            ..ServeConfig::default()
        });
        let extensions = tonic::Extensions::default();
        let result: Result<(), _> = service
            .run("Test", &extensions, Placement::Blocking, |_| panic!("boom"))
            .await;
        let status = Status::from(result.unwrap_err());
        assert_eq!(status.code(), tonic::Code::Internal);
        assert!(status.message().contains("boom"), "{}", status.message());
        // The single permit came back: the next request is computed, not shed.
        let ok = service
            .run("Test", &extensions, Placement::Blocking, |_| Ok(42))
            .await;
        assert_eq!(ok, Ok(42));
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_inline_panic_is_internal_and_frees_the_permit() {
        let service = PlannerService::new(&ServeConfig {
            max_concurrent_requests: 1,
            ..ServeConfig::default()
        });
        let extensions = tonic::Extensions::default();
        let result: Result<(), _> = service
            .run("Test", &extensions, Placement::Inline, |_| {
                panic!("inline boom")
            })
            .await;
        let status = Status::from(result.unwrap_err());
        assert_eq!(status.code(), tonic::Code::Internal);
        assert!(
            status.message().contains("inline boom"),
            "{}",
            status.message()
        );
        let ok = service
            .run("Test", &extensions, Placement::Inline, |_| Ok(7))
            .await;
        assert_eq!(ok, Ok(7));
    }

    #[test]
    fn only_small_cheap_plans_may_run_inline() {
        let paper = clamp_load::workload::paper_team();
        assert_eq!(plan_placement(&paper), Placement::Inline);
        let monte_carlo = pb::PlanFollowersRequest {
            prediction_method: pb::PredictionMethod::MonteCarlo as i32,
            ..paper.clone()
        };
        assert_eq!(plan_placement(&monte_carlo), Placement::Blocking);
        // Six actions per follower: 36 joint actions.
        let six = pb::PlanFollowersRequest {
            follower_actions: (0..6)
                .map(|i| pb::Vec2 {
                    x: f64::from(i),
                    y: 0.0,
                })
                .collect(),
            ..paper.clone()
        };
        assert_eq!(plan_placement(&six), Placement::Blocking);
        let mut bigger = paper.clone();
        bigger.robots.push(bigger.robots[1].clone());
        assert_eq!(plan_placement(&bigger), Placement::Blocking);
    }

    #[test]
    fn only_tiny_cheap_link_batches_run_inline() {
        let queries = |n: usize, method: pb::PredictionMethod| {
            let clamp_load::Workload::PredictConnectivity(pool) = clamp_load::Workload::build(
                clamp_load::Rpc::PredictConnectivity,
                n,
                method,
                clamp_load::Team::Paper,
                1,
            ) else {
                unreachable!("asked for PredictConnectivity");
            };
            pool[0].clone()
        };
        let exact = pb::PredictionMethod::Exact;
        assert_eq!(predict_placement(&queries(16, exact)), Placement::Inline);
        assert_eq!(predict_placement(&queries(17, exact)), Placement::Blocking);
        let columnar =
            clamp_load::Workload::PredictConnectivity(vec![queries(16, exact)]).columnar();
        let clamp_load::Workload::PredictConnectivity(columnar) = columnar else {
            unreachable!("columnar keeps the workload kind");
        };
        assert_eq!(predict_placement(&columnar[0]), Placement::Inline);
        let monte_carlo = queries(2, pb::PredictionMethod::MonteCarlo);
        assert_eq!(predict_placement(&monte_carlo), Placement::Blocking);
    }

    fn load_mix_queries(links: usize) -> Vec<link::LinkQuery> {
        let clamp_load::Workload::PredictConnectivity(pool) = clamp_load::Workload::build(
            clamp_load::Rpc::PredictConnectivity,
            links,
            pb::PredictionMethod::Exact,
            clamp_load::Team::Paper,
            3,
        ) else {
            unreachable!("asked for PredictConnectivity");
        };
        convert::predict_input(&pool[0], &Limits::DEFAULT)
            .unwrap()
            .queries
    }

    #[test]
    fn a_split_batch_equals_the_sequential_batch_link_by_link() {
        let queries = load_mix_queries(1000);
        for method in [
            Method::MeanDistance,
            Method::MonteCarlo {
                samples: 50,
                seed: 11,
            },
        ] {
            let mut sequential = Vec::new();
            link::predict_batch(&queries, method, &mut sequential);
            for threads in [1, 2, 3] {
                let split = predict_links(&queries, method, &Cancel::never(), threads).unwrap();
                assert_eq!(split, sequential, "{method:?} over {threads} threads");
            }
        }
    }

    #[test]
    fn a_split_batch_stops_at_its_deadline() {
        let queries = load_mix_queries(1000);
        let past = Cancel::with_deadline(Instant::now() - Duration::from_millis(1));
        let method = Method::MonteCarlo {
            samples: 1000,
            seed: 1,
        };
        assert!(predict_links(&queries, method, &past, 2).is_err());
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_permit_means_resource_exhausted_at_once() {
        let service = PlannerService::new(&ServeConfig {
            max_concurrent_requests: 1,
            ..ServeConfig::default()
        });
        let _held = service.permits.try_acquire().unwrap();
        for placement in [Placement::Inline, Placement::Blocking] {
            let result: Result<(), _> = service
                .run("Test", &tonic::Extensions::default(), placement, |_| Ok(()))
                .await;
            assert_eq!(
                result,
                Err(ServiceError::Overloaded {
                    limit: 1,
                    queue: service.permits.queue_limit
                })
            );
        }
    }
}
