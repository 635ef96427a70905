//! Operations: health, reflection, deadlines, load shedding, graceful shutdown (metrics:
//! `service_metrics.rs`, alone in its process).
//!
//! Server and client run on a multi-threaded runtime, as in production: on a current-thread
//! runtime the deadline answer was seen to arrive after the client had already given up.

use std::time::Duration;

use crate::common::*;
use clamp_api::pb;
use clamp_server::ServeConfig;
use tonic::{Code, Request};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn health_is_serving_for_the_server_and_the_planner_service() {
    let server = TestServer::start().await;
    assert_eq!(health_status(&server, "").await, ServingStatus::Serving);
    assert_eq!(
        health_status(&server, "clamp.v1.PlannerService").await,
        ServingStatus::Serving
    );
    let unknown = server
        .health()
        .await
        .check(HealthCheckRequest {
            service: "no.such.Service".into(),
        })
        .await
        .unwrap_err();
    assert_eq!(unknown.code(), Code::NotFound);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_v1_and_v1alpha_list_the_planner_service() {
    let server = TestServer::start().await;
    {
        use tonic_reflection::pb::v1::ServerReflectionRequest;
        use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
        let mut client = ServerReflectionClient::new(server.channel().await);
        let request = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut stream = client
            .server_reflection_info(tokio_stream::iter([request]))
            .await
            .unwrap()
            .into_inner();
        let response = stream.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = response.message_response else {
            panic!("unexpected reflection answer {response:?}");
        };
        let names: Vec<_> = list.service.into_iter().map(|s| s.name).collect();
        assert!(
            names.contains(&"clamp.v1.PlannerService".to_owned()),
            "{names:?}"
        );
        assert!(
            names.contains(&"grpc.health.v1.Health".to_owned()),
            "{names:?}"
        );
    }
    {
        use tonic_reflection::pb::v1alpha::ServerReflectionRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_client::ServerReflectionClient;
        use tonic_reflection::pb::v1alpha::server_reflection_request::MessageRequest;
        use tonic_reflection::pb::v1alpha::server_reflection_response::MessageResponse;
        let mut client = ServerReflectionClient::new(server.channel().await);
        let request = ServerReflectionRequest {
            host: String::new(),
            message_request: Some(MessageRequest::ListServices(String::new())),
        };
        let mut stream = client
            .server_reflection_info(tokio_stream::iter([request]))
            .await
            .unwrap()
            .into_inner();
        let response = stream.message().await.unwrap().unwrap();
        let Some(MessageResponse::ListServicesResponse(list)) = response.message_response else {
            panic!("unexpected reflection answer {response:?}");
        };
        assert!(
            list.service
                .iter()
                .any(|s| s.name == "clamp.v1.PlannerService")
        );
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn client_deadline_gives_deadline_exceeded_and_stops_the_work() {
    let server = TestServer::start_with(single_permit()).await;
    let mut client = server.client.clone();
    // Minutes of work, far beyond the 3 s deadline (the server answers 100 ms early).
    let mut request = Request::new(heavy_request());
    request.set_timeout(Duration::from_secs(3));
    let status = client.predict_connectivity(request).await.unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(
        status.message().contains("deadline exceeded"),
        "{}",
        status.message()
    );

    // The computation really stopped: the single permit comes back (it is held until the
    // blocking work returns), and then a small request is computed instead of being shed.
    assert_permit_returns(&server).await;
    server.stop().await;
}

/// Waits for the single permit to be free again (minutes of work would keep it far past the
/// wait's bound), then checks that a small request is computed with it.
async fn assert_permit_returns(server: &TestServer) {
    server.wait_for_admission(0, 0).await;
    server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect("the abandoned computation gave its permit back");
}

/// A leader, seven followers and an anchor (36 possible links), planned with Monte Carlo
/// links of 10⁶ samples (the limit): the first joint action alone predicts all 36 links
/// (minutes in a debug build), and the search's hundreds of distinct links take seconds
/// even in release (2·10⁵ samples finished inside the 1 s deadline there once the planner
/// got faster).
fn heavy_plan_request() -> pb::PlanFollowersRequest {
    let robots: Vec<pb::Robot> = (0..8)
        .map(|i| pb::Robot {
            id: format!("r{i}"),
            role: if i == 0 {
                pb::Role::Leader
            } else {
                pb::Role::Follower
            } as i32,
            mean: vec2(f64::from(i % 4) * 2.0, f64::from(i / 4) * 2.0),
            motion_noise: cov2(MOTION_NOISE, 0.0, MOTION_NOISE),
            control: vec2(0.6, 0.8),
            ..Default::default()
        })
        .collect();
    let n = robots.len();
    let mut covariance = vec![0.0; 4 * n * n];
    for k in 0..2 * n {
        covariance[k * 2 * n + k] = POSITION_VARIANCE;
    }
    pb::PlanFollowersRequest {
        robots,
        anchors: vec![pb::Anchor {
            id: "A".to_owned(),
            position: vec2(ANCHOR[0], ANCHOR[1]),
        }],
        covariance,
        range: RANGE,
        prediction_method: pb::PredictionMethod::MonteCarlo as i32,
        monte_carlo_samples: 1_000_000,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_followers_deadline_gives_deadline_exceeded_and_stops_the_work() {
    let server = TestServer::start_with(single_permit()).await;
    let mut client = server.client.clone();
    let mut request = Request::new(heavy_plan_request());
    request.set_timeout(Duration::from_secs(1));
    let status = client.plan_followers(request).await.unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(
        status.message().contains("deadline exceeded"),
        "{}",
        status.message()
    );
    // Stopped within one link prediction, not after the joint action's 36 links.
    assert_permit_returns(&server).await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn default_timeout_applies_when_the_client_sends_no_deadline() {
    let server = TestServer::start_with(ServeConfig {
        default_timeout: Duration::from_millis(200),
        ..ServeConfig::default()
    })
    .await;
    let mut client = server.client.clone();
    let status = client
        .predict_connectivity(heavy_request())
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_shed_with_resource_exhausted_while_health_answers() {
    let server = TestServer::start_with(single_permit()).await;
    let mut heavy_client = server.client.clone();
    let mut heavy = Request::new(heavy_request());
    heavy.set_timeout(Duration::from_secs(30));
    let heavy = tokio::spawn(async move { heavy_client.predict_connectivity(heavy).await });
    // It computes now, on the blocking pool, with the only permit.
    server.wait_for_admission(1, 0).await;

    let shed = server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect_err("the only permit is taken and there is no queue");
    assert_shed_naming(&shed, &["max_concurrent_requests = 1"]);
    // Health is not behind the limit and its handler does not wait on the busy pool.
    assert_eq!(health_status(&server, "").await, ServingStatus::Serving);
    assert_eq!(
        health_status(&server, "clamp.v1.PlannerService").await,
        ServingStatus::Serving
    );
    heavy.abort();
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn shutdown_drains_in_flight_requests_and_refuses_new_connections() {
    let mut server = TestServer::start_with(ServeConfig {
        // Longer than the test: the drain must wait for the in-flight request, however long
        // a loaded machine takes to get to its release.
        drain_grace: Duration::from_secs(600),
        connections: holder_connections(),
        ..single_permit()
    })
    .await;
    // A request in flight (holding the permit) until the test releases it, mid-drain.
    let in_flight = Holder::start(&server);
    server.wait_for_admission(1, 0).await;

    let mut health = server.health().await; // an existing connection
    server.begin_shutdown();
    let running = server.take_running();

    // New connections are refused once the listener is closed (the drain closes it soon;
    // the bound is for a hang).
    let started = std::time::Instant::now();
    while tokio::net::TcpStream::connect(server.addr).await.is_ok() {
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "the listener still accepts connections while draining"
        );
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    // Health on an existing connection says NOT_SERVING (or the connection is already told
    // to go away) - it never says SERVING while draining.
    if let Ok(response) = health
        .check(HealthCheckRequest {
            service: String::new(),
        })
        .await
    {
        assert_eq!(
            response.into_inner().status,
            ServingStatus::NotServing as i32
        );
    }

    assert!(
        !in_flight.is_finished(),
        "the drain ended the request in flight"
    );
    let response = in_flight
        .release()
        .await
        .expect("the in-flight request completes");
    assert_eq!(response.links.len(), small_request().links.len());
    tokio::time::timeout(Duration::from_secs(60), running.wait())
        .await
        .expect("server stops after draining")
        .expect("clean stop");
}

/// A client watching health (gRPC client-side health checking, a balanced client) sees the
/// drain's NOT_SERVING, then its watch ends with OK; it does not hold the drain. The grace
/// here is 60 s and `stop` allows 20: a watch left open, as tonic-health's own are, would
/// keep the server up for the whole grace and fail this.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_health_watch_sees_not_serving_then_ends_without_holding_the_drain() {
    let mut server = TestServer::start_with(ServeConfig {
        drain_grace: Duration::from_secs(60),
        ..ServeConfig::default()
    })
    .await;
    let mut health = server.health().await;
    let mut statuses = health
        .watch(HealthCheckRequest {
            service: pb::planner_service_server::SERVICE_NAME.into(),
        })
        .await
        .expect("watch opens")
        .into_inner();
    let status = |update: Option<tonic_health::pb::HealthCheckResponse>| {
        ServingStatus::try_from(update.expect("an update").status).unwrap()
    };
    assert_eq!(
        status(statuses.message().await.unwrap()),
        ServingStatus::Serving
    );
    server.begin_shutdown();
    assert_eq!(
        status(statuses.message().await.unwrap()),
        ServingStatus::NotServing
    );
    let end = tokio::time::timeout(Duration::from_secs(20), statuses.message())
        .await
        .expect("the watch goes on after NOT_SERVING");
    assert!(
        end.expect("ends with OK").is_none(),
        "another update after NOT_SERVING"
    );
    server.stop().await;
}

/// Admission happens from the headers, before the message is read: with the only permit
/// taken, an over-size request is shed as overloaded — had the server decoded it first, the
/// answer would name `max_message_bytes` instead.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn overload_is_decided_before_the_message_is_decoded() {
    let server = TestServer::start_with(ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: 0,
        limits: clamp_api::limits::Limits {
            max_message_bytes: 1024,
            ..clamp_api::limits::Limits::DEFAULT
        },
        connections: holder_connections(),
        ..ServeConfig::default()
    })
    .await;
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;

    let oversized = mean_distance_request(60);
    let status = server
        .client
        .clone()
        .predict_connectivity(oversized)
        .await
        .expect_err("shed");
    assert_shed_naming(&status, &["max_concurrent_requests = 1"]);
    // A holder that goes away (its stream reset) gives its permit back.
    drop(holder);
    server.wait_for_admission(0, 0).await;
    server.stop().await;
}

/// One compute permit, a queue of `queue` places and the wait bound `max_queue_wait`.
async fn one_permit_server(queue: usize, max_queue_wait: Duration) -> TestServer {
    TestServer::start_with(ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: queue,
        max_queue_wait,
        connections: holder_connections(),
        ..ServeConfig::default()
    })
    .await
}

/// `status` is RESOURCE_EXHAUSTED and its message names every one of `parts`.
fn assert_shed_naming(status: &tonic::Status, parts: &[&str]) {
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    for part in parts {
        assert!(status.message().contains(part), "{}", status.message());
    }
}

/// The queue's wait bound: once a finished request has shown that a permit is held for a
/// second or more, a request arriving while the only permit is taken would wait that long,
/// beyond max_queue_wait = 100 ms: it is shed at once, naming the bound, although the queue
/// has room (the test below, without a mean hold time yet, shows the same request queued).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_request_whose_expected_wait_is_too_long_is_shed_at_once() {
    let server = one_permit_server(8, Duration::from_millis(100)).await;
    // The teaching request: it holds the permit for at least a second (a loaded machine can
    // only make that longer), so the mean hold time is at least that.
    let teacher = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    tokio::time::sleep(Duration::from_secs(1)).await;
    teacher
        .release()
        .await
        .expect("the teaching request completes");
    // Its hold time is recorded when its permit is released.
    server.wait_for_admission(0, 0).await;

    // Arriving at a free permit, the holder is admitted whatever the expected wait.
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    let shed = server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect_err("its expected wait exceeds the bound");
    assert_shed_naming(
        &shed,
        &[
            "the expected wait for a permit exceeds max_queue_wait = 100 ms",
            "max_concurrent_requests = 1",
        ],
    );
    assert!(
        !holder.is_finished(),
        "shed while the holder still holds the permit, not after waiting for it"
    );
    assert_eq!(server.admission().queued(), 0, "it was never queued");
    assert_eq!(health_status(&server, "").await, ServingStatus::Serving);
    holder.release().await.expect("the holder completes");
    server.stop().await;
}

/// The queue's wait bound as a timeout: on a fresh server (no permit released yet, so no
/// wait is expected) a request queued behind a holder is shed once it has waited
/// max_queue_wait = 200 ms, naming the bound, while the holder still holds the permit.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_queued_request_is_shed_once_it_has_waited_max_queue_wait() {
    let server = one_permit_server(8, Duration::from_millis(200)).await;
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    let started = std::time::Instant::now();
    let shed = server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect_err("no permit within the bound");
    let waited = started.elapsed();
    assert_shed_naming(&shed, &["no permit freed within max_queue_wait = 200 ms"]);
    // The bound the server enforces: never shed before it (later is only load).
    assert!(
        waited >= Duration::from_millis(200),
        "queued for the bound: {waited:?}"
    );
    assert!(
        !holder.is_finished(),
        "shed while the holder still holds the permit"
    );
    holder.release().await.expect("the holder completes");
    server.stop().await;
}

/// With one permit and a queue of one: a request arriving while the permit is taken waits
/// and is answered once the permit comes back; one more is shed at once (RESOURCE_EXHAUSTED,
/// naming both bounds) while health answers; a queued request whose deadline passes before
/// a permit frees is DEADLINE_EXCEEDED. (No wait bound here: it is the count that is full.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_bounded_queue_waits_for_a_permit_and_sheds_past_it() {
    let server = one_permit_server(1, Duration::from_secs(3600)).await;
    let first = Holder::start(&server);
    server.wait_for_admission(1, 0).await;

    // The queued request: sent while the permit is taken, answered OK after the release.
    let mut queued_client = server.client.clone();
    let queued =
        tokio::spawn(async move { queued_client.predict_connectivity(small_request()).await });
    server.wait_for_admission(1, 1).await;

    // Permit and queue taken: shed at once, naming both bounds.
    let shed = server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect_err("permit and queue are taken");
    assert_shed_naming(
        &shed,
        &["max_concurrent_requests = 1", "max_queued_requests = 1"],
    );
    assert_eq!(health_status(&server, "").await, ServingStatus::Serving);
    assert!(
        !queued.is_finished(),
        "the queued request waits for the permit"
    );

    let first = first.release().await.expect("the first request completes");
    assert_eq!(first.links.len(), 6);
    let queued = queued.await.unwrap().expect("the queued request is served");
    assert_eq!(queued.into_inner().links.len(), 6);

    // A queued request whose deadline passes while waiting.
    server.wait_for_admission(0, 0).await;
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    let mut request = Request::new(small_request());
    request.set_timeout(Duration::from_secs(2));
    let status = server
        .client
        .clone()
        .predict_connectivity(request)
        .await
        .expect_err("the permit stays taken past the deadline");
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(!holder.is_finished(), "the holder still holds the permit");
    holder.release().await.expect("the holder completes");
    server.stop().await;
}
