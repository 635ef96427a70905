//! The load generator against real tonic servers on 127.0.0.1:0 (a stand-in planner with
//! exact shedding, and the real clamp-planner server), and its summary on synthetic recordings.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use clamp_api::pb::planner_service_server::{PlannerService, PlannerServiceServer};
use clamp_api::pb::{
    LinkPrediction, PlanFollowersRequest, PlanFollowersResponse, PredictConnectivityRequest,
    PredictConnectivityResponse, PredictionMethod,
};
use clamp_load::{Bound, LoadConfig, Recording, Rpc, RunInfo, Summary, Team, Workload, run};
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::{Request, Response, Status};

/// A stand-in planner that answers one prediction per link and sheds every fourth call, so
/// that the generator's counting of statuses and items can be checked exactly.
#[derive(Default)]
struct SheddingPlanner {
    calls: AtomicU64,
}

#[tonic::async_trait]
impl PlannerService for SheddingPlanner {
    async fn predict_connectivity(
        &self,
        request: Request<PredictConnectivityRequest>,
    ) -> Result<Response<PredictConnectivityResponse>, Status> {
        if self.calls.fetch_add(1, Ordering::Relaxed) % 4 == 3 {
            return Err(Status::resource_exhausted("overloaded"));
        }
        let links = request
            .into_inner()
            .links
            .iter()
            .map(|_| LinkPrediction {
                probability: 0.5,
                ..Default::default()
            })
            .collect();
        Ok(Response::new(PredictConnectivityResponse {
            links,
            prediction_columns: None,
        }))
    }

    async fn plan_followers(
        &self,
        request: Request<PlanFollowersRequest>,
    ) -> Result<Response<PlanFollowersResponse>, Status> {
        // Only the paper's team is expected: 3 robots, a 6 x 6 covariance.
        let request = request.into_inner();
        if request.robots.len() != 3 || request.covariance.len() != 36 {
            return Err(Status::invalid_argument("not the paper's team"));
        }
        Ok(Response::new(PlanFollowersResponse::default()))
    }
}

/// Serves the health service (whole server SERVING) and `planner` on 127.0.0.1:0.
async fn spawn_server(planner: SheddingPlanner) -> String {
    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let address = listener.local_addr().unwrap();
    let (reporter, health) = tonic_health::server::health_reporter();
    reporter
        .set_service_status("", tonic_health::ServingStatus::Serving)
        .await;
    tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(health)
            .add_service(PlannerServiceServer::new(planner))
            .serve_with_incoming(TcpListenerStream::new(listener)),
    );
    format!("http://{address}")
}

fn config(target: String, workload: Workload, concurrency: usize, bound: Bound) -> LoadConfig {
    LoadConfig {
        target,
        tls: Default::default(),
        workload,
        concurrency,
        connections: 2,
        bound,
        rate: None,
        timeout: Duration::from_secs(10),
    }
}

fn workload(rpc: Rpc, links: usize) -> Workload {
    Workload::build(rpc, links, PredictionMethod::Exact, Team::Paper, 3)
}

#[tokio::test]
async fn request_bound_sends_exactly_that_many_calls() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let summary = run(config(
        target,
        workload(Rpc::Health, 0),
        8,
        Bound::Requests(100),
    ))
    .await
    .unwrap();
    assert_eq!(summary.count, 100);
    assert_eq!(summary.status_codes.get("OK"), Some(&100));
    assert!(summary.errors.is_empty());
    assert!(summary.fastest_ms <= summary.latency_ms.p50);
    assert!(summary.latency_ms.p50 <= summary.latency_ms.p99_9);
    assert!(summary.latency_ms.p99_9 <= summary.slowest_ms * 1.001);
    assert_eq!(summary.histogram.iter().map(|b| b.count).sum::<u64>(), 100);
}

#[tokio::test]
async fn statuses_and_links_are_counted_per_call() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let summary = run(config(
        target,
        workload(Rpc::PredictConnectivity, 50),
        4,
        Bound::Requests(40),
    ))
    .await
    .unwrap();
    assert_eq!(summary.count, 40);
    assert_eq!(summary.status_codes.get("OK"), Some(&30));
    assert_eq!(summary.status_codes.get("RESOURCE_EXHAUSTED"), Some(&10));
    assert_eq!(
        summary.errors.get("RESOURCE_EXHAUSTED: overloaded"),
        Some(&10)
    );
    let items = summary.items.as_ref().unwrap();
    assert_eq!((items.item.as_str(), items.per_request), ("links", 50));
    // Links/s counts only the 30 successful calls.
    let expected = 30.0 * 50.0 / (summary.total_ms / 1e3);
    assert!((items.per_second - expected).abs() <= 1e-9 * expected);
    // Latency percentiles for each code seen, and only those.
    let codes: Vec<_> = summary.latency_ms_by_code.keys().collect();
    assert_eq!(codes, ["OK", "RESOURCE_EXHAUSTED"]);
    assert!(summary.to_text().contains("Latency by status code:"));
}

/// Per-code latencies are their own: 100 fast refusals and 100 slow successes, recorded by
/// two workers and merged, keep their own percentiles beside the mixed ones.
#[test]
fn latency_by_status_code_separates_fast_refusals_from_slow_answers() {
    let mut first = Recording::new();
    let mut second = Recording::new();
    for i in 1..=100u64 {
        first.record("RESOURCE_EXHAUSTED", i * 1_000); // 1–100 µs
        second.record("OK", 10_000_000 + i * 10_000); // 10.01–11 ms
    }
    first.merge(&second);
    first.elapsed = Duration::from_secs(1);
    let run = RunInfo {
        rpc: "health".to_owned(),
        target: "http://127.0.0.1:9".to_owned(),
        concurrency: 2,
        connections: 1,
        rate: None,
        items: None,
    };
    let s = Summary::new(run, &first);
    assert_eq!(s.count, 200);
    assert_eq!(s.status_codes["OK"], 100);
    assert_eq!(s.status_codes["RESOURCE_EXHAUSTED"], 100);
    let shed = &s.latency_ms_by_code["RESOURCE_EXHAUSTED"];
    let ok = &s.latency_ms_by_code["OK"];
    let close = |got: f64, want: f64| (got - want).abs() <= 1e-3 * want;
    assert!(close(shed.p50, 0.050) && close(shed.p99, 0.099), "{shed:?}");
    assert!(close(ok.p50, 10.5) && close(ok.p99, 10.99), "{ok:?}");
    // Mixed, the median is at the boundary between the two groups.
    assert!(
        s.latency_ms.p50 < 0.101 && s.latency_ms.p90 > 10.0,
        "{:?}",
        s.latency_ms
    );
}

#[tokio::test]
async fn plan_followers_sends_the_paper_team() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let summary = run(config(
        target,
        workload(Rpc::PlanFollowers, 0),
        2,
        Bound::Requests(10),
    ))
    .await
    .unwrap();
    assert_eq!(
        summary.status_codes.get("OK"),
        Some(&10),
        "{:?}",
        summary.errors
    );
}

#[tokio::test]
async fn duration_bound_stops_the_run() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let summary = run(config(
        target,
        workload(Rpc::Health, 0),
        4,
        Bound::Duration(Duration::from_millis(300)),
    ))
    .await
    .unwrap();
    assert!(summary.count > 0);
    assert!(summary.total_ms >= 300.0);
}

#[tokio::test]
async fn rate_limit_caps_the_number_of_calls() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let mut paced = config(
        target,
        workload(Rpc::Health, 0),
        4,
        Bound::Duration(Duration::from_millis(400)),
    );
    paced.rate = Some(50.0);
    let summary = run(paced).await.unwrap();
    // Call i may start at i / 50 s, and none starts at or after 400 ms: at most 20 calls.
    assert!(summary.count <= 20, "{} calls", summary.count);
    assert!(summary.count >= 1);
}

#[tokio::test]
async fn unreachable_target_is_an_error() {
    // Bind then drop a listener to get a port nobody listens on.
    let port = TcpListener::bind("127.0.0.1:0")
        .await
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let result = run(config(
        format!("http://127.0.0.1:{port}"),
        workload(Rpc::Health, 0),
        1,
        Bound::Requests(1),
    ))
    .await;
    assert!(result.is_err());
}

#[tokio::test]
async fn zero_concurrency_is_rejected() {
    let result = run(config(
        "http://127.0.0.1:9".to_owned(),
        workload(Rpc::Health, 0),
        0,
        Bound::Requests(1),
    ))
    .await;
    assert!(result.is_err());
}

/// Configurations that could not end, could overflow the clock or mean nothing are refused
/// before connecting (nothing listens on port 9), each naming its reason.
#[tokio::test]
async fn unbounded_or_meaningless_runs_are_rejected_with_their_reason() {
    let base = || {
        config(
            "http://127.0.0.1:9".to_owned(),
            workload(Rpc::Health, 0),
            1,
            Bound::Requests(2),
        )
    };
    let day = Duration::from_secs(24 * 3600);
    let cases: Vec<(LoadConfig, &str)> = vec![
        (
            LoadConfig {
                rate: Some(1e-9),
                ..base()
            },
            "would take more than 24 h",
        ),
        (
            LoadConfig {
                bound: Bound::Duration(day + Duration::from_secs(1)),
                ..base()
            },
            "duration must be positive and at most 24 h",
        ),
        (
            LoadConfig {
                timeout: Duration::ZERO,
                ..base()
            },
            "timeout must be positive",
        ),
        (
            LoadConfig {
                timeout: Duration::from_secs(3601),
                ..base()
            },
            "at most 3600 s",
        ),
        (
            LoadConfig {
                target: "ftp://127.0.0.1:9".to_owned(),
                ..base()
            },
            "must be http://HOST:PORT or https://HOST:PORT",
        ),
        (
            LoadConfig {
                rate: Some(f64::NAN),
                ..base()
            },
            "rate must be a positive number",
        ),
        (
            LoadConfig {
                concurrency: 1_000_000,
                ..base()
            },
            "concurrency must be from 1 to 4096",
        ),
    ];
    for (config, reason) in cases {
        let error = run(config).await.unwrap_err().to_string();
        assert!(error.contains(reason), "{error:?} lacks {reason:?}");
    }
}

/// A paced run whose next slot falls after its end still lasted its whole duration: 1 call
/// per 200 ms over 500 ms starts calls at 0, 200 and 400 ms, three calls in 500 ms. An absurdly
/// slow pace (one call per ~30,000 years) is no error with a duration: one call, then nothing.
#[tokio::test]
async fn a_paced_run_lasts_its_duration() {
    let target = spawn_server(SheddingPlanner::default()).await;
    let mut paced = config(
        target,
        workload(Rpc::Health, 0),
        1,
        Bound::Duration(Duration::from_millis(500)),
    );
    paced.rate = Some(5.0);
    let summary = run(paced.clone()).await.unwrap();
    assert_eq!(summary.count, 3);
    assert!(summary.total_ms >= 500.0, "{}", summary.total_ms);
    assert!(
        summary.requests_per_second <= 6.0,
        "{}",
        summary.requests_per_second
    );

    paced.rate = Some(1e-12);
    let summary = run(paced).await.unwrap();
    assert_eq!(summary.count, 1);
    assert!(summary.total_ms >= 500.0, "{}", summary.total_ms);
}

/// Every RPC of the load generator against the real server (`service::start` on 127.0.0.1:0,
/// as the service tests run it), below its concurrency limit: every call answered OK, and
/// the links of every call counted.
#[tokio::test]
async fn every_rpc_against_the_real_server() {
    let concurrency = 3;
    let server = crate::common::TestServer::start_with(clamp_server::ServeConfig {
        max_concurrent_requests: concurrency,
        ..Default::default()
    })
    .await;
    let target = format!("http://{}", server.addr);
    let cases = [
        (Rpc::Health, 0, Team::Paper, 40),
        (Rpc::PredictConnectivity, 200, Team::Paper, 12),
        (Rpc::PlanFollowers, 0, Team::Paper, 12),
        (Rpc::PlanFollowers, 0, Team::Generated(4), 3),
        // --horizon 2: looking ahead, still answered OK.
        (Rpc::PlanFollowers, 2, Team::Paper, 4),
    ];
    for (rpc, horizon, team, requests) in cases {
        let links = if rpc == Rpc::PredictConnectivity {
            horizon
        } else {
            0
        };
        let mut workload = Workload::build(rpc, links, PredictionMethod::Exact, team, 11);
        if rpc == Rpc::PlanFollowers && horizon > 1 {
            workload = workload.with_horizon(horizon as u32);
        }
        let summary = run(config(
            target.clone(),
            workload,
            concurrency,
            Bound::Requests(requests),
        ))
        .await
        .unwrap();
        let case = format!("{rpc:?} {team:?}: {:?}", summary.errors);
        assert_eq!(summary.count, requests, "{case}");
        assert_eq!(summary.status_codes.get("OK"), Some(&requests), "{case}");
        assert_eq!(summary.status_codes.len(), 1, "{case}");
        assert!(summary.errors.is_empty(), "{case}");
        assert_eq!(
            summary.histogram.iter().map(|b| b.count).sum::<u64>(),
            requests,
            "{case}"
        );
        if rpc == Rpc::PredictConnectivity {
            let items = summary.items.as_ref().expect("links are counted");
            assert_eq!((items.item.as_str(), items.per_request), ("links", links));
            let expected = (requests * links as u64) as f64 / (summary.total_ms / 1e3);
            assert!((items.per_second - expected).abs() <= 1e-9 * expected);
        }
    }
    server.stop().await;
}

fn synthetic_summary() -> Summary {
    // 1000 calls of 1 µs, 2 µs, …, 1000 µs over 2 s; every hundredth one UNAVAILABLE.
    let mut recording = Recording::new();
    for micros in 1..=1000u64 {
        let code = if micros % 100 == 0 {
            "UNAVAILABLE"
        } else {
            "OK"
        };
        recording.record(code, micros * 1000);
    }
    recording
        .errors
        .insert("UNAVAILABLE: draining".to_owned(), 10);
    recording.elapsed = Duration::from_secs(2);
    let run = RunInfo {
        rpc: "predict-connectivity".to_owned(),
        target: "http://127.0.0.1:50051".to_owned(),
        concurrency: 4,
        connections: 1,
        rate: None,
        items: Some(("links".to_owned(), 1000)),
    };
    Summary::new(run, &recording)
}

#[test]
fn summary_of_uniform_latencies_has_uniform_percentiles() {
    let s = synthetic_summary();
    assert_eq!(s.count, 1000);
    assert_eq!(s.requests_per_second, 500.0);
    // HDR at 3 significant digits: every value within 0.1 %.
    let close = |got: f64, want: f64| (got - want).abs() <= 1e-3 * want;
    assert!(close(s.fastest_ms, 0.001), "{}", s.fastest_ms);
    assert!(close(s.slowest_ms, 1.0), "{}", s.slowest_ms);
    assert!(close(s.average_ms, 0.5005), "{}", s.average_ms);
    assert!(close(s.latency_ms.p50, 0.5), "{}", s.latency_ms.p50);
    assert!(close(s.latency_ms.p90, 0.9), "{}", s.latency_ms.p90);
    assert!(close(s.latency_ms.p95, 0.95), "{}", s.latency_ms.p95);
    assert!(close(s.latency_ms.p99, 0.99), "{}", s.latency_ms.p99);
    assert!(close(s.latency_ms.p99_9, 0.999), "{}", s.latency_ms.p99_9);
    // 990 OK calls of 1000 links over 2 s.
    assert_eq!(s.items.as_ref().unwrap().per_second, 495_000.0);
}

#[test]
fn histogram_buckets_split_the_range_evenly() {
    let s = synthetic_summary();
    assert_eq!(s.histogram.len(), 10);
    assert_eq!(s.histogram.iter().map(|b| b.count).sum::<u64>(), 1000);
    for (i, bucket) in s.histogram.iter().enumerate() {
        // Marks step by (1 ms - 1 µs) / 10 and each holds about a tenth of the calls.
        let mark = 0.001 + 0.0999 * (i + 1) as f64;
        assert!(
            (bucket.mark_ms - mark).abs() < 2e-3,
            "{i}: {}",
            bucket.mark_ms
        );
        assert!((95..=105).contains(&bucket.count), "{i}: {}", bucket.count);
        assert!((bucket.frequency - bucket.count as f64 / 1000.0).abs() < 1e-12);
    }
}

#[test]
fn text_summary_reads_like_ghz() {
    let text = synthetic_summary().to_text();
    for line in [
        "Summary:",
        "  Count:\t1000",
        "  Total:\t2000.00 ms",
        "  Requests/sec:\t500.00",
        "  Links/sec:\t495000",
        "Response time histogram:",
        "Latency distribution:",
        "  99.9 % in ",
        "Status code distribution:",
        "  [OK]\t990 responses",
        "  [UNAVAILABLE]\t10 responses",
        "Error distribution:",
        "  [10]\tUNAVAILABLE: draining",
    ] {
        assert!(text.contains(line), "missing {line:?} in\n{text}");
    }
    // The fullest bucket has the full-width bar.
    assert!(text.contains(&"∎".repeat(40)));
}

/// The keys of a JSON object, in order and with repeats (serde_json's `Value` keeps only the
/// last of two equal keys, and strict parsers refuse them).
struct Keys(Vec<String>);

impl<'de> serde::Deserialize<'de> for Keys {
    fn deserialize<D: serde::Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Keys;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(self, mut map: A) -> Result<Keys, A::Error> {
                let mut keys = Vec::new();
                while let Some((key, _)) = map.next_entry::<String, serde::de::IgnoredAny>()? {
                    keys.push(key);
                }
                Ok(Keys(keys))
            }
        }
        deserializer.deserialize_map(Visitor)
    }
}

#[test]
fn json_summary_names_each_key_once() {
    let Keys(keys) = serde_json::from_str(&synthetic_summary().to_json()).unwrap();
    let mut unique = keys.clone();
    unique.sort();
    unique.dedup();
    assert_eq!(unique.len(), keys.len(), "{keys:?}");
}

#[test]
fn json_summary_has_every_figure() {
    let json: serde_json::Value = serde_json::from_str(&synthetic_summary().to_json()).unwrap();
    assert_eq!(json["rpc"], "predict-connectivity");
    assert_eq!(json["count"], 1000);
    assert_eq!(json["requests_per_second"], 500.0);
    assert_eq!(json["status_codes"]["OK"], 990);
    assert_eq!(json["histogram"].as_array().unwrap().len(), 10);
    assert_eq!(json["items"]["per_second"], 495_000.0);
    for p in ["p50", "p90", "p95", "p99", "p99_9"] {
        assert!(json["latency_ms"][p].as_f64().unwrap() > 0.0, "{p}");
    }
}

#[test]
fn empty_recording_summarizes_to_zeros() {
    let run = RunInfo {
        rpc: "health".to_owned(),
        target: "http://127.0.0.1:1".to_owned(),
        concurrency: 1,
        connections: 1,
        rate: None,
        items: None,
    };
    let s = Summary::new(run, &Recording::new());
    assert_eq!(s.count, 0);
    assert_eq!(s.requests_per_second, 0.0);
    assert!(s.histogram.is_empty());
    assert!(s.to_text().contains("Count:\t0"));
}

/// The load generator's own flood against the real server with one permit and a queue of
/// eight, all workers on one connection: shed requests and queued ones (bodies unread) share
/// the connection with the admitted one, which must keep arriving (see
/// `service::server::flow_control_windows`); every call is OK or shed, none runs into its
/// deadline. With hyper's default windows the release build stalled exactly like this
/// (docs/benchmarks.md); this debug-build test did not reproduce that stall, so it guards the
/// behaviour rather than proving the fix.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_flood_on_one_connection_is_served_or_shed_never_stalled() {
    let server = crate::common::TestServer::start_with(clamp_server::ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: 8,
        ..Default::default()
    })
    .await;
    let workload = Workload::build(
        Rpc::PredictConnectivity,
        1000,
        PredictionMethod::MeanDistance,
        Team::Paper,
        3,
    );
    let summary = run(LoadConfig {
        connections: 1,
        timeout: Duration::from_secs(5),
        ..config(
            format!("http://{}", server.addr),
            workload,
            12,
            Bound::Duration(Duration::from_secs(2)),
        )
    })
    .await
    .unwrap();
    let codes = &summary.status_codes;
    assert!(
        codes
            .keys()
            .all(|code| code == "OK" || code == "RESOURCE_EXHAUSTED"),
        "{codes:?}"
    );
    // Served: how many in the two seconds is the machine's speed (a benchmark's business;
    // a loaded machine served 8 here), a stall shows in the codes above.
    assert!(codes.get("OK").copied().unwrap_or(0) > 0, "{codes:?}");
    server.stop().await;
}
