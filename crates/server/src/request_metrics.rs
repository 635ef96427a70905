//! `clamp_requests_total` and `clamp_request_duration_seconds` for every unary call
//! (PlannerService's and `Health/Check`), recorded around the whole stack: calls shed by
//! admission, over-size or undecodable messages and deadlines spent in the queue end before
//! the handler runs, and they are exactly the ones an operator's error rate must not miss.
//!
//! A call whose request stream failed (the client reset it, its connection closed or broke
//! the protocol) counts as `CANCELLED`, whatever the stack answered: nobody reads that answer,
//! and tonic's would be a server error. A `Health/Check` abandoned with its headers sent and
//! its connection then closed was answered `UNKNOWN` (`error reading a body from
//! connection`), one whose stream was reset `INTERNAL` (`Missing request message`).
//! (PlannerService calls were answered `CANCELLED` by the admission layer already.)

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::task::{Context, Poll};
use std::time::Instant;

use http_body_util::BodyExt;
use tonic::Status;
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};

use super::metrics;

/// The layer; `enabled` is false when no exporter is installed, and the calls then pass
/// through untouched: recording into the `metrics` facade's no-op recorder still builds each
/// call's label sets (1.4 k instructions per health Check, measured with callgrind).
#[derive(Debug, Clone, Copy)]
pub(crate) struct RequestMetricsLayer {
    enabled: bool,
}

impl RequestMetricsLayer {
    pub(crate) fn new(enabled: bool) -> Self {
        Self { enabled }
    }
}

impl<S> Layer<S> for RequestMetricsLayer {
    type Service = RequestMetrics<S>;

    fn layer(&self, inner: S) -> Self::Service {
        RequestMetrics {
            inner,
            enabled: self.enabled,
        }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct RequestMetrics<S> {
    inner: S,
    enabled: bool,
}

impl<S> Service<http::Request<Body>> for RequestMetrics<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>>,
    S::Future: Send + 'static,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Self::Error>> + Send>>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        let counted = self
            .enabled
            .then(|| metrics::counted_rpc(request.uri().path()))
            .flatten();
        let Some((service, rpc)) = counted else {
            return Box::pin(self.inner.call(request));
        };
        let mut outcome = Outcome {
            service,
            rpc,
            start: Instant::now(),
            recorded: false,
        };
        // Outermost, this sees the transport's errors only: the layers below make their own
        // (a stalled upload, a second message) on bodies wrapped around this one.
        let failed = Arc::new(AtomicBool::new(false));
        let noted = failed.clone();
        let request = request.map(|body| {
            Body::new(body.map_err(move |status| {
                noted.store(true, Ordering::Relaxed);
                status
            }))
        });
        let future = self.inner.call(request);
        Box::pin(async move {
            let response = future.await?;
            // A failed unary call is a trailers-only response: its status is in the headers.
            // A successful one carries `grpc-status: 0` in trailers after its message.
            let code = if failed.load(Ordering::Relaxed) {
                tonic::Code::Cancelled
            } else {
                Status::from_header_map(response.headers())
                    .map_or(tonic::Code::Ok, |status| status.code())
            };
            outcome.record(code);
            Ok(response)
        })
    }
}

/// One call's labels and start; a call dropped before its response (the client cancelled or
/// disconnected) counts as `Cancelled`, as the client saw it.
struct Outcome {
    service: &'static str,
    rpc: &'static str,
    start: Instant,
    recorded: bool,
}

impl Outcome {
    fn record(&mut self, code: tonic::Code) {
        metrics::record_request(self.service, self.rpc, code, self.start.elapsed());
        self.recorded = true;
    }
}

impl Drop for Outcome {
    fn drop(&mut self) {
        if !self.recorded {
            self.record(tonic::Code::Cancelled);
        }
    }
}

#[cfg(test)]
mod tests {
    use std::convert::Infallible;

    use metrics_exporter_prometheus::PrometheusBuilder;

    use super::*;

    /// What the stack below answers, by path: a message, a trailers-only error, or never.
    async fn stack(request: http::Request<Body>) -> Result<http::Response<Body>, Infallible> {
        match request.uri().path() {
            "/clamp.v1.PlannerService/PredictConnectivity" => {
                Ok(Status::resource_exhausted("server overloaded").into_http())
            }
            "/clamp.v1.PlannerService/PlanFollowers"
            | "/grpc.health.v1.Health/Check"
            | "/grpc.health.v1.Health/Watch" => Ok(http::Response::new(Body::empty())),
            _ => std::future::pending().await,
        }
    }

    fn request(path: &str) -> http::Request<Body> {
        http::Request::builder()
            .uri(path)
            .body(Body::empty())
            .unwrap()
    }

    /// The metrics text after `drive` ran on a local recorder.
    fn rendered<F: Future<Output = ()>>(drive: impl FnOnce() -> F) -> String {
        let recorder = PrometheusBuilder::new().build_recorder();
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_time()
            .build()
            .unwrap();
        ::metrics::with_local_recorder(&recorder, || runtime.block_on(drive()));
        recorder.handle().render()
    }

    #[test]
    fn every_unary_call_is_counted_with_the_code_its_client_saw() {
        let text = rendered(|| async {
            let mut service = RequestMetricsLayer::new(true).layer(tower::service_fn(stack));
            for path in [
                "/clamp.v1.PlannerService/PredictConnectivity",
                "/clamp.v1.PlannerService/PlanFollowers",
                "/clamp.v1.PlannerService/PlanFollowers",
                "/grpc.health.v1.Health/Check",
                "/grpc.health.v1.Health/Watch",
            ] {
                service.call(request(path)).await.unwrap();
            }
            // A call whose client goes away before the answer.
            let pending = service.call(request("/clamp.v1.PlannerService/Unanswered"));
            assert!(
                tokio::time::timeout(std::time::Duration::from_millis(10), pending)
                    .await
                    .is_err()
            );
        });
        for line in [
            r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="RESOURCE_EXHAUSTED"} 1"#,
            r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="PlanFollowers",code="OK"} 2"#,
            r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="unknown",code="CANCELLED"} 1"#,
            r#"clamp_request_duration_seconds_count{service="clamp.v1.PlannerService",rpc="PlanFollowers",code="OK"} 2"#,
            r#"clamp_requests_total{service="grpc.health.v1.Health",rpc="Check",code="OK"} 1"#,
        ] {
            assert!(text.lines().any(|l| l == line), "no `{line}` in\n{text}");
        }
        // A stream is not a call with one latency.
        assert!(!text.contains("Watch"), "{text}");
    }

    /// tonic-health's Check, its request stream failing as hyper's does when the client
    /// goes away: the connection closed (an error tonic answers `UNKNOWN`) or the stream
    /// reset (`CANCELLED`, which tonic takes for the end of the stream, then answers
    /// `INTERNAL`, "Missing request message").
    #[test]
    fn a_check_whose_client_went_away_is_cancelled() {
        let text = rendered(|| async {
            let (_reporter, health) = tonic_health::server::health_reporter();
            let mut service = RequestMetricsLayer::new(true).layer(health);
            for failure in [
                Status::unknown("error reading a body from connection"),
                Status::cancelled("stream reset"),
            ] {
                let frame: <http_body_util::BodyStream<Body> as tokio_stream::Stream>::Item =
                    Err(failure);
                let body = http_body_util::StreamBody::new(tokio_stream::iter([frame]));
                let check = http::Request::post("/grpc.health.v1.Health/Check")
                    .header("content-type", "application/grpc")
                    .body(Body::new(body))
                    .unwrap();
                let answer = service.call(check).await.unwrap();
                // What tonic answered, which nobody reads.
                assert_ne!(answer.headers().get("grpc-status").unwrap(), "0");
            }
        });
        let check = r#"clamp_requests_total{service="grpc.health.v1.Health",rpc="Check",code="#;
        let counted: Vec<_> = text.lines().filter(|l| l.starts_with(check)).collect();
        assert_eq!(counted, [format!(r#"{check}"CANCELLED"}} 2"#)], "{text}");
    }

    #[test]
    fn a_disabled_layer_records_nothing() {
        let text = rendered(|| async {
            let mut service = RequestMetricsLayer::new(false).layer(tower::service_fn(stack));
            service
                .call(request("/clamp.v1.PlannerService/PlanFollowers"))
                .await
                .unwrap();
        });
        assert!(!text.contains("clamp_requests_total"), "{text}");
    }
}
