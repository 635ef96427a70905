//! The Prometheus endpoint, alone in its process: the recorder is process-global, so another
//! test's server running alongside would add its links and states to these totals (the
//! request metrics are recorded per server, the work counters per process).

// The same helpers as the end-to-end binary; this one runs alone because metrics are
// recorded process-wide.
#[path = "../service/common.rs"]
mod common;

use std::time::Duration;

use clamp_api::pb;
use clamp_server::ServeConfig;
use common::*;
use tonic::Code;
use tonic_health::pb::health_check_response::ServingStatus;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_endpoint_serves_clamp_metrics_after_a_request() {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let metrics_addr: std::net::SocketAddr = ([127, 0, 0, 1], port).into();
    let server = TestServer::start_with(ServeConfig {
        metrics_addr: Some(metrics_addr),
        connections: holder_connections(),
        ..single_permit()
    })
    .await;
    let mut client = server.client.clone();
    client
        .predict_connectivity(predict_request(
            paper_links(PAPER_CONTROLS),
            pb::PredictionMethod::MeanDistance,
        ))
        .await
        .unwrap();
    let bad = client
        .predict_connectivity(predict_request(
            vec![pb::LinkQuery::default()],
            pb::PredictionMethod::MeanDistance,
        ))
        .await
        .unwrap_err();
    assert_eq!(bad.code(), Code::InvalidArgument);
    // Shed by the admission layer before any handler runs: still a request with its code.
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    let shed = client
        .predict_connectivity(small_request())
        .await
        .expect_err("the only permit is taken and there is no queue");
    assert_eq!(shed.code(), Code::ResourceExhausted, "{shed:?}");
    holder.release().await.expect("the holder completes");
    // Health/Check is counted too (never limited: it answers while the permit is taken).
    for _ in 0..2 {
        assert_eq!(health_status(&server, "").await, ServingStatus::Serving);
    }

    let mut body = String::new();
    let started = std::time::Instant::now();
    loop {
        if let Ok(mut stream) = tokio::net::TcpStream::connect(metrics_addr).await {
            stream
                .write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
                .await
                .unwrap();
            stream.read_to_string(&mut body).await.unwrap();
            break;
        }
        // The exporter listens from the server's start; the bound is for a hang.
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the metrics endpoint never accepted a connection"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    assert!(body.starts_with("HTTP/1.1 200"), "{body}");
    assert!(
        body.contains(
            r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="INVALID_ARGUMENT"} 1"#
        ),
        "{body}"
    );
    let sample = |name: &str| {
        body.lines()
            .find_map(|line| line.strip_prefix(name)?.trim().parse::<u64>().ok())
            .unwrap_or_else(|| panic!("no {name} in {body}"))
    };
    // The first call and the holder: six links each.
    let ok = sample(
        r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="OK"}"#,
    );
    assert_eq!(ok, 2, "{body}");
    assert_eq!(sample("clamp_links_predicted_total"), 6 * ok);
    // The one probe sent while the holder held the permit.
    let shed = sample(r#"clamp_load_shed_total{rpc="PredictConnectivity"}"#);
    assert_eq!(shed, 1, "{body}");
    // Series exist before their first event (no PlanFollowers call was made).
    assert_eq!(sample(r#"clamp_load_shed_total{rpc="PlanFollowers"}"#), 0);
    assert_eq!(sample("clamp_planner_states_evaluated_total"), 0);
    assert_eq!(
        sample(
            r#"clamp_requests_total{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="RESOURCE_EXHAUSTED"}"#
        ),
        shed
    );
    assert_eq!(
        sample(
            r#"clamp_request_duration_seconds_count{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="RESOURCE_EXHAUSTED"}"#
        ),
        shed
    );
    assert!(
        body.contains("clamp_request_duration_seconds_bucket"),
        "{body}"
    );
    assert!(body.contains("clamp_requests_in_flight"), "{body}");
    assert_eq!(
        sample(r#"clamp_requests_total{service="grpc.health.v1.Health",rpc="Check",code="OK"}"#),
        2
    );
    server.stop().await;
}
