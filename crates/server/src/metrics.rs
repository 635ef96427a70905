//! Prometheus metrics (`clamp_*`), recorded with the `metrics` facade and exported by
//! `metrics-exporter-prometheus` on `--metrics-addr`. Without an exporter the calls are no-ops.

use std::net::SocketAddr;
use std::time::Duration;

use metrics::{counter, gauge, histogram};
use metrics_exporter_prometheus::{Matcher, PrometheusBuilder};
use tonic_health::pb::health_server::SERVICE_NAME as HEALTH_SERVICE;

use clamp_api::pb::planner_service_server::SERVICE_NAME;
use clamp_api::status_code::canonical_name;

pub(crate) const REQUESTS: &str = "clamp_requests_total";
pub(crate) const REQUEST_DURATION: &str = "clamp_request_duration_seconds";
pub(crate) const IN_FLIGHT: &str = "clamp_requests_in_flight";
pub(crate) const LOAD_SHED: &str = "clamp_load_shed_total";
pub(crate) const LINKS_PREDICTED: &str = "clamp_links_predicted_total";
pub(crate) const STATES_EVALUATED: &str = "clamp_planner_states_evaluated_total";
pub(crate) const ACTIONS_EVALUATED: &str = "clamp_planner_actions_evaluated_total";
pub(crate) const TLS_HANDSHAKE_FAILURES: &str = "clamp_tls_handshake_failures_total";
pub(crate) const TLS_RELOADS: &str = "clamp_tls_reloads_total";

/// Latency buckets (s): 50 µs (an empty RPC on loopback) up to 30 s (the default timeout).
const LATENCY_BUCKETS: &[f64] = &[
    0.00005, 0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0,
    2.5, 5.0, 10.0, 30.0,
];

/// Why the exporter could not start.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    #[error("metrics exporter: {0}")]
    Build(#[from] metrics_exporter_prometheus::BuildError),
    #[error("a metrics recorder is already installed in this process")]
    AlreadyInstalled,
}

/// Installs the process-wide recorder and serves `/metrics` on `addr` (must run in a tokio
/// runtime). One per process: the `metrics` facade has a single global recorder.
pub(crate) fn install(addr: SocketAddr) -> Result<(), MetricsError> {
    let (recorder, exporter) = PrometheusBuilder::new()
        .with_http_listener(addr)
        .set_buckets_for_metric(Matcher::Full(REQUEST_DURATION.to_owned()), LATENCY_BUCKETS)?
        .build()?;
    metrics::set_global_recorder(recorder).map_err(|_| MetricsError::AlreadyInstalled)?;
    tokio::spawn(async move {
        if let Err(error) = exporter.await {
            tracing::error!(?error, "metrics exporter stopped");
        }
    });
    describe();
    zero_series();
    Ok(())
}

/// Every counter and gauge at 0 from the start, so that a rate or an alert on, say, load
/// shedding has a series to read before the first shed rather than "no data".
fn zero_series() {
    for rpc in PLANNER_RPCS {
        counter!(LOAD_SHED, "rpc" => rpc).absolute(0);
        gauge!(IN_FLIGHT, "rpc" => rpc).set(0.0);
    }
    for name in [LINKS_PREDICTED, STATES_EVALUATED, ACTIONS_EVALUATED] {
        counter!(name).absolute(0);
    }
}

/// The TLS series at 0, when the server serves TLS: an alert on refused handshakes or failed
/// reloads has a series to read from the start.
pub(crate) fn zero_tls_series() {
    for reason in crate::handshake::Refusal::ALL {
        counter!(TLS_HANDSHAKE_FAILURES, "reason" => reason.label()).absolute(0);
    }
    for result in ["ok", "error"] {
        counter!(TLS_RELOADS, "result" => result).absolute(0);
    }
}

fn describe() {
    metrics::describe_counter!(
        REQUESTS,
        "unary gRPC calls (PlannerService, Health/Check) by service, rpc and status code"
    );
    metrics::describe_histogram!(
        REQUEST_DURATION,
        metrics::Unit::Seconds,
        "latency of unary gRPC calls (PlannerService, Health/Check) by service, rpc and status \
         code"
    );
    metrics::describe_gauge!(IN_FLIGHT, "PlannerService requests being computed");
    metrics::describe_counter!(
        LOAD_SHED,
        "requests refused because max_concurrent_requests was reached and the queue was full \
         (max_queued_requests) or too slow (max_queue_wait)"
    );
    metrics::describe_counter!(LINKS_PREDICTED, "links predicted by PredictConnectivity");
    metrics::describe_counter!(STATES_EVALUATED, "link states evaluated by PlanFollowers");
    metrics::describe_counter!(
        ACTIONS_EVALUATED,
        "joint actions evaluated by PlanFollowers"
    );
    metrics::describe_counter!(
        TLS_HANDSHAKE_FAILURES,
        "TLS handshakes refused, by reason (no_client_certificate, client_certificate_expired, \
         client_certificate_untrusted, client_certificate_invalid, client_alert, not_tls, \
         protocol, timeout, closed)"
    );
    metrics::describe_counter!(
        TLS_RELOADS,
        "reloads of the TLS certificate, key and client CA (SIGHUP or a change of the files), \
         by result (ok, error: the previous material stays)"
    );
}

/// The `rpc` label of a PlannerService request path: its method, or `unknown`.
pub(crate) fn planner_rpc(path: &str) -> Option<&'static str> {
    let method = method_of(path, SERVICE_NAME)?;
    Some(known_method(method).unwrap_or("unknown"))
}

/// A PlannerService method's name, if `path` is one (what admission limits; unknown methods
/// are not admitted: tonic answers them UNIMPLEMENTED).
pub(crate) fn planner_method(path: &str) -> Option<&'static str> {
    known_method(method_of(path, SERVICE_NAME)?)
}

fn known_method(method: &str) -> Option<&'static str> {
    PLANNER_RPCS.into_iter().find(|rpc| *rpc == method)
}

/// PlannerService's methods, the values of the `rpc` label.
const PLANNER_RPCS: [&str; 2] = ["PredictConnectivity", "PlanFollowers"];

/// The `service` and `rpc` labels of a call counted in the request metrics: the unary RPCs,
/// PlannerService's and `grpc.health.v1.Health/Check` (the probes' and the empty-RPC
/// baseline's). Streams (`Health/Watch`, reflection) are not counted: their response headers
/// come when the stream opens, so a latency to them would measure nothing.
pub(crate) fn counted_rpc(path: &str) -> Option<(&'static str, &'static str)> {
    if let Some(rpc) = planner_rpc(path) {
        return Some((SERVICE_NAME, rpc));
    }
    (method_of(path, HEALTH_SERVICE)? == "Check").then_some((HEALTH_SERVICE, "Check"))
}

/// The method of `/service/method`, if the path is `service`'s.
fn method_of<'a>(path: &'a str, service: &str) -> Option<&'a str> {
    path.strip_prefix('/')?
        .strip_prefix(service)?
        .strip_prefix('/')
}

/// One finished request, its code labelled by its canonical name (`OK`, `RESOURCE_EXHAUSTED`),
/// as the load generator prints it.
pub(crate) fn record_request(
    service: &'static str,
    rpc: &'static str,
    code: tonic::Code,
    duration: Duration,
) {
    let code = canonical_name(code);
    counter!(REQUESTS, "service" => service, "rpc" => rpc, "code" => code).increment(1);
    histogram!(REQUEST_DURATION, "service" => service, "rpc" => rpc, "code" => code)
        .record(duration.as_secs_f64());
}

pub(crate) fn record_load_shed(rpc: &'static str) {
    counter!(LOAD_SHED, "rpc" => rpc).increment(1);
}

pub(crate) fn record_links_predicted(count: usize) {
    counter!(LINKS_PREDICTED).increment(count as u64);
}

pub(crate) fn record_planner_work(states: u64, actions: u64) {
    counter!(STATES_EVALUATED).increment(states);
    counter!(ACTIONS_EVALUATED).increment(actions);
}

pub(crate) fn record_tls_handshake_failure(reason: &'static str) {
    counter!(TLS_HANDSHAKE_FAILURES, "reason" => reason).increment(1);
}

pub(crate) fn record_tls_reload(ok: bool) {
    let result = if ok { "ok" } else { "error" };
    counter!(TLS_RELOADS, "result" => result).increment(1);
}

/// Counts a request in `clamp_requests_in_flight` while alive.
pub(crate) struct InFlight(&'static str);

impl InFlight {
    pub(crate) fn start(rpc: &'static str) -> Self {
        gauge!(IN_FLIGHT, "rpc" => rpc).increment(1.0);
        Self(rpc)
    }
}

impl Drop for InFlight {
    fn drop(&mut self) {
        gauge!(IN_FLIGHT, "rpc" => self.0).decrement(1.0);
    }
}
