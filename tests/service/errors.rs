//! Bad input: every malformed request is answered INVALID_ARGUMENT naming the field path and
//! the reason; over-limit requests RESOURCE_EXHAUSTED naming the limit.

use crate::common::*;
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_server::ServeConfig;
use tonic::Code;

fn assert_status(result: Result<impl std::fmt::Debug, tonic::Status>, code: Code, parts: &[&str]) {
    let status = result.expect_err("the request must be refused");
    assert_eq!(status.code(), code, "{status:?}");
    for part in parts {
        assert!(
            status.message().contains(part),
            "message {:?} lacks {part:?}",
            status.message()
        );
    }
}

fn links() -> Vec<pb::LinkQuery> {
    paper_links(PAPER_CONTROLS)
}

fn mean_distance(links: Vec<pb::LinkQuery>) -> pb::PredictConnectivityRequest {
    predict_request(links, pb::PredictionMethod::MeanDistance)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predict_connectivity_rejects_malformed_links() {
    let server = TestServer::start().await;
    type Mutation = Box<dyn Fn(&mut Vec<pb::LinkQuery>)>;
    let cases: Vec<(Mutation, Vec<&str>)> = vec![
        (
            Box::new(|l| l[3].a.as_mut().unwrap().covariance = cov2(0.2, 0.0, -0.1)),
            vec!["links[3].a.covariance: not positive semi-definite (eigenvalues 0.2, -0.1)"],
        ),
        (
            Box::new(|l| l[3].range = 0.0),
            vec!["links[3].range: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|l| l[0].range = f64::INFINITY),
            vec!["links[0].range: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|l| l[1].b.as_mut().unwrap().mean = vec2(f64::NAN, 0.0)),
            vec!["links[1].b.mean.x: must be finite (got NaN)"],
        ),
        (
            Box::new(|l| l[2].b.as_mut().unwrap().covariance = cov2(0.1, f64::INFINITY, 0.1)),
            vec!["links[2].b.covariance.xy: must be finite"],
        ),
        (
            Box::new(|l| l[4].a.as_mut().unwrap().control = vec2(0.0, f64::NEG_INFINITY)),
            vec!["links[4].a.control.y: must be finite"],
        ),
        (
            Box::new(|l| l[5].b.as_mut().unwrap().motion_noise = cov2(f64::NAN, 0.0, 0.04)),
            vec!["links[5].b.motion_noise.xx: must be finite"],
        ),
        (
            Box::new(|l| l[5].b.as_mut().unwrap().motion_noise = cov2(0.04, 0.1, 0.04)),
            vec!["links[5].b.motion_noise: not positive semi-definite"],
        ),
        (Box::new(|l| l[2].a = None), vec!["links[2].a: required"]),
        (
            Box::new(|l| l[2].b.as_mut().unwrap().mean = None),
            vec!["links[2].b.mean: required"],
        ),
        (
            Box::new(|l| {
                l[4].cross_covariance = Some(pb::Mat2 {
                    xx: 1.0,
                    xy: 0.0,
                    yx: 0.0,
                    yy: 1.0,
                })
            }),
            vec![
                "links[4].cross_covariance: inconsistent with a and b",
                "not positive semi-definite",
            ],
        ),
        (
            Box::new(|l| {
                l[4].cross_covariance = Some(pb::Mat2 {
                    xx: 0.0,
                    xy: f64::NAN,
                    yx: 0.0,
                    yy: 0.0,
                })
            }),
            vec!["links[4].cross_covariance.xy: must be finite"],
        ),
    ];
    for (mutate, parts) in cases {
        let mut l = links();
        mutate(&mut l);
        assert_status(
            server.predict(mean_distance(l)).await,
            Code::InvalidArgument,
            &parts,
        );
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predict_connectivity_rejects_unknown_methods_and_limits() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_links: 6,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let mut request = mean_distance(links());
    request.method = 42;
    assert_status(
        server.predict(request).await,
        Code::InvalidArgument,
        &["method: unknown enum value 42"],
    );

    let request = mean_distance(links().into_iter().cycle().take(7).collect());
    assert_status(
        server.predict(request).await,
        Code::ResourceExhausted,
        &["links: 7 exceeds the limit max_links = 6"],
    );

    let mut request = predict_request(links(), pb::PredictionMethod::MonteCarlo);
    request.monte_carlo_samples = 2_000_000;
    assert_status(
        server.predict(request).await,
        Code::ResourceExhausted,
        &["monte_carlo_samples", "max_monte_carlo_samples = 1000000"],
    );

    let mut request = predict_request(links(), pb::PredictionMethod::Paper);
    request.series_degree = 5000;
    assert_status(
        server.predict(request).await,
        Code::ResourceExhausted,
        &["series_degree", "max_series_degree = 1000"],
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn oversized_message_is_resource_exhausted_naming_the_limit() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_message_bytes: 1024,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let request = mean_distance(links().into_iter().cycle().take(60).collect());
    assert_status(
        server.predict(request).await,
        Code::ResourceExhausted,
        &["max_message_bytes = 1024"],
    );
    // Under the limit still works on the same server.
    server
        .predict(mean_distance(links()[..1].to_vec()))
        .await
        .unwrap();
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_followers_rejects_malformed_teams() {
    let server = TestServer::start().await;
    type Mutation = Box<dyn Fn(&mut pb::PlanFollowersRequest)>;
    let cases: Vec<(Mutation, Vec<&str>)> = vec![
        (
            Box::new(|r| {
                r.covariance.pop();
            }),
            vec!["covariance: expected 36 values for 3 robots, got 35"],
        ),
        (
            Box::new(|r| r.covariance[7] = f64::NAN),
            vec!["covariance[7]: must be finite"],
        ),
        (
            Box::new(|r| r.covariance[1] = 0.05),
            vec!["covariance: not symmetric (row 0 column 1 is 0.05, row 1 column 0 is 0)"],
        ),
        (
            Box::new(|r| {
                // Symmetric but indefinite: a correlation of 2 between x0 and x1.
                r.covariance[2] = 0.2;
                r.covariance[12] = 0.2;
            }),
            vec!["covariance: not positive semi-definite (smallest eigenvalue"],
        ),
        (
            Box::new(|r| r.range = -5.0),
            vec!["range: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|r| r.range = f64::NAN),
            vec!["range: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|r| r.robots[2].id = "r2".into()),
            vec!["robots[2].id: duplicate id \"r2\""],
        ),
        (
            Box::new(|r| r.anchors[0].id = "r1".into()),
            vec!["anchors[0].id: duplicate id \"r1\""],
        ),
        (
            Box::new(|r| r.robots[1].id.clear()),
            vec!["robots[1].id: must not be empty"],
        ),
        (
            Box::new(|r| r.anchors[0].id.clear()),
            vec!["anchors[0].id: must not be empty"],
        ),
        (
            Box::new(|r| r.robots[1].role = pb::Role::Unspecified as i32),
            vec!["robots[1].role: must be ROLE_LEADER or ROLE_FOLLOWER (got ROLE_UNSPECIFIED)"],
        ),
        (
            Box::new(|r| r.robots[1].role = 9),
            vec!["robots[1].role: unknown enum value 9"],
        ),
        (
            Box::new(|r| r.robots[0].role = pb::Role::Follower as i32),
            vec!["robots: no leader"],
        ),
        (
            Box::new(|r| {
                r.robots[1].role = pb::Role::Leader as i32;
                r.robots[2].role = pb::Role::Leader as i32;
            }),
            vec!["robots: no follower"],
        ),
        (
            Box::new(|r| r.robots[0].mean = vec2(f64::INFINITY, 0.0)),
            vec!["robots[0].mean.x: must be finite"],
        ),
        (
            Box::new(|r| r.robots[0].mean = None),
            vec!["robots[0].mean: required"],
        ),
        (
            Box::new(|r| r.robots[0].control = vec2(0.0, f64::NAN)),
            vec!["robots[0].control.y: must be finite"],
        ),
        (
            Box::new(|r| r.robots[2].motion_noise = cov2(-0.04, 0.0, 0.04)),
            vec!["robots[2].motion_noise: not positive semi-definite"],
        ),
        (
            Box::new(|r| r.anchors[0].position = None),
            vec!["anchors[0].position: required"],
        ),
        (
            Box::new(|r| {
                r.follower_actions = vec![
                    pb::Vec2 { x: 1.0, y: 0.0 },
                    pb::Vec2 {
                        x: f64::NAN,
                        y: 0.0,
                    },
                ]
            }),
            vec!["follower_actions[1].x: must be finite"],
        ),
        (
            Box::new(|r| r.relative_position_noise = cov2(0.01, 0.0, 0.0)),
            vec!["relative_position_noise: must be positive definite"],
        ),
        (
            Box::new(|r| {
                r.measurement_model = pb::MeasurementModel::Range as i32;
                r.range_noise_variance = -1.0;
            }),
            vec!["range_noise_variance: must be finite, > 0 and at most 1e12"],
        ),
        (
            Box::new(|r| r.measurement_model = 3),
            vec!["measurement_model: unknown enum value 3"],
        ),
        (
            Box::new(|r| r.prediction_method = 6),
            vec!["prediction_method: unknown enum value 6"],
        ),
        (
            Box::new(|r| r.policy = 3),
            vec!["policy: unknown enum value 3"],
        ),
        (
            Box::new(|r| r.tie_break = -1),
            vec!["tie_break: unknown enum value -1"],
        ),
        (
            Box::new(|r| r.epsilon = Some(f64::NAN)),
            vec!["epsilon: must be finite and in [0, 0.5)"],
        ),
        (
            Box::new(|r| r.delta = Some(1.5)),
            vec!["delta: must be finite and in [0, 1)"],
        ),
        (
            Box::new(|r| r.interval_tolerance = Some(-0.1)),
            vec!["interval_tolerance: must be finite and in [0, 1)"],
        ),
    ];
    for (mutate, parts) in cases {
        let mut request = paper_plan_request();
        mutate(&mut request);
        assert_status(server.plan(request).await, Code::InvalidArgument, &parts);
    }
    server.stop().await;
}

/// Budgets bound a plan's work and memory (the bound tree keeps its nodes, the search its
/// joint actions): asking for more than the server allows is RESOURCE_EXHAUSTED naming the
/// limit; the limit itself, and 0 (the planner's default), are served.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_budgets_over_limits_are_resource_exhausted() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_state_budget: 100,
            max_action_budget: 30,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let mut request = paper_plan_request();
    request.state_budget = 101;
    assert_status(
        server.plan(request).await,
        Code::ResourceExhausted,
        &["state_budget: 101 exceeds the limit max_state_budget = 100"],
    );
    let mut request = paper_plan_request();
    request.action_budget = u64::MAX;
    assert_status(
        server.plan(request).await,
        Code::ResourceExhausted,
        &[
            "action_budget: ",
            "exceeds the limit max_action_budget = 30",
        ],
    );
    let mut request = paper_plan_request();
    (request.state_budget, request.action_budget) = (100, 30);
    assert!(server.plan(request).await.is_ok(), "at the limits");
    assert!(server.plan(paper_plan_request()).await.is_ok(), "defaults");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_followers_over_limits_is_resource_exhausted() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_robots: 2,
            max_anchors: 0,
            max_actions: 3,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    assert_status(
        server.plan(paper_plan_request()).await,
        Code::ResourceExhausted,
        &["robots: 3 exceeds the limit max_robots = 2"],
    );
    let mut request = paper_plan_request();
    request.robots.truncate(2);
    request.covariance = vec![0.0; 16];
    assert_status(
        server.plan(request.clone()).await,
        Code::ResourceExhausted,
        &["anchors: 1 exceeds the limit max_anchors = 0"],
    );
    request.anchors.clear();
    request.follower_actions = vec![pb::Vec2 { x: 0.0, y: 0.0 }; 4];
    assert_status(
        server.plan(request).await,
        Code::ResourceExhausted,
        &["follower_actions: 4 exceeds the limit max_actions = 3"],
    );
    server.stop().await;
}

/// A body that is not a valid `PredictConnectivityRequest` (field 1, `links`, holding the byte
/// 0x7f: a key with wire type 7, which protobuf does not have) is INTERNAL with prost's reason,
/// as with tonic's stock codec, and the connection keeps serving.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_undecodable_message_is_internal_and_the_server_keeps_serving() {
    let server = TestServer::start().await;
    let mut grpc = tonic::client::Grpc::new(server.channel().await);
    let path = "/clamp.v1.PlannerService/PredictConnectivity";
    let not_a_request = pb::FollowerCommand {
        robot_id: "\u{7f}".into(),
        control: None,
        ..Default::default()
    };
    grpc.ready().await.expect("channel ready");
    let result = grpc
        .unary::<_, pb::PredictConnectivityResponse, _>(
            tonic::Request::new(not_a_request),
            tonic::codegen::http::uri::PathAndQuery::from_static(path),
            tonic_prost::ProstCodec::default(),
        )
        .await;
    assert_status(
        result,
        Code::Internal,
        &["failed to decode Protobuf message", "invalid wire type"],
    );
    let answer = server.predict(mean_distance(links())).await;
    assert!(answer.is_ok(), "{answer:?}");
}
