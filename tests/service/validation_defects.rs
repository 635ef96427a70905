//! Defects an adversarial test found in validation, each pinned end to end: the PSD check near
//! the largest double, limits of methods a request does not use, unused noise fields, the
//! mean distance of far-apart nodes, numbers in messages, and a malformed `grpc-timeout`.

use crate::common::*;
use clamp_api::convert::client::columnar_links;
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_server::ServeConfig;
use tonic::Code;

const METHODS: [pb::PredictionMethod; 5] = [
    pb::PredictionMethod::Exact,
    pb::PredictionMethod::Paper,
    pb::PredictionMethod::Series,
    pb::PredictionMethod::MonteCarlo,
    pb::PredictionMethod::MeanDistance,
];

/// The call was refused with `code` and a message that starts with `prefix` (the field path
/// first, then the reason); returns the message.
#[track_caller]
fn refused(
    result: Result<impl std::fmt::Debug, tonic::Status>,
    code: Code,
    prefix: &str,
) -> String {
    let status = match result {
        Ok(response) => panic!("expected {code:?} `{prefix}…`, got OK: {response:?}"),
        Err(status) => status,
    };
    assert_eq!(status.code(), code, "{status:?}");
    assert!(
        status.message().starts_with(prefix),
        "message {:?} does not start with {prefix:?}",
        status.message()
    );
    status.message().to_owned()
}

fn columnar(mut request: pb::PredictConnectivityRequest) -> pb::PredictConnectivityRequest {
    request.link_columns = Some(columnar_links(&request.links));
    request.links.clear();
    request
}

// ---------------------------------------------------------------- A: the magnitude envelope

/// A component of −1e308 (or an off-diagonal of 1e308) made the 2×2 PSD check overflow to
/// NaN and accept: every method then answered OK, and they disagreed (EXACT 0, PAPER 1,
/// SERIES a raw NaN). Every number is within ±1e12 now (`convert::MAX_MAGNITUDE`): such a
/// component is refused by every method, in both forms, naming the component; inside the
/// envelope an indefinite matrix is refused as such.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn covariances_beyond_the_envelope_are_refused_by_every_method() {
    let server = TestServer::start().await;
    let v = POSITION_VARIANCE;
    let bad = [
        ((-1e308, 0.0, v), Some(("xx", "-1e308"))),
        ((v, -1e308, v), Some(("xy", "-1e308"))),
        ((v, 0.0, -1e308), Some(("yy", "-1e308"))),
        ((v, 1e308, v), Some(("xy", "1e308"))),
        (
            (-f64::MAX, 0.0, -f64::MAX),
            Some(("xx", "-1.7976931348623157e308")),
        ),
        ((v, 1.5e12, v), Some(("xy", "1.5e12"))),
        ((-1e12, 0.0, v), None),
        ((v, 1e12, v), None),
    ];
    for ((xx, xy, yy), beyond) in bad {
        for field in ["covariance", "motion_noise"] {
            let mut links = paper_links(PAPER_CONTROLS);
            let node = links[3].a.as_mut().unwrap();
            *match field {
                "covariance" => &mut node.covariance,
                _ => &mut node.motion_noise,
            } = cov2(xx, xy, yy);
            for method in METHODS {
                let request = predict_request(links.clone(), method);
                let (nested, columns) = match beyond {
                    Some((component, shown)) => (
                        format!(
                            "links[3].a.{field}.{component}: must be at most 1e12 in magnitude \
                             (got {shown})"
                        ),
                        format!("link_columns.a_{field}_{component}[3]: must be at most 1e12"),
                    ),
                    None => (
                        format!("links[3].a.{field}: not positive semi-definite (eigenvalues "),
                        format!("link_columns.a_{field}[3]: not positive semi-definite"),
                    ),
                };
                let message = refused(
                    server.predict(request.clone()).await,
                    Code::InvalidArgument,
                    &nested,
                );
                assert!(message.len() < 120, "{message}");
                refused(
                    server.predict(columnar(request)).await,
                    Code::InvalidArgument,
                    &columns,
                );
            }
        }
    }
    server.stop().await;
}

/// Positive semi-definite covariances at the envelope's edge are answered.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn covariances_at_the_envelope_edge_are_accepted() {
    let server = TestServer::start().await;
    for (xx, xy, yy) in [(1e12, 0.0, 1e12), (1e12, 1e12, 1e12), (1e12, 0.0, 0.0)] {
        let mut links = paper_links(PAPER_CONTROLS);
        links[0].b.as_mut().unwrap().covariance = cov2(xx, xy, yy);
        links[0].b.as_mut().unwrap().motion_noise = None;
        let response = server
            .predict(predict_request(links, pb::PredictionMethod::Exact))
            .await
            .unwrap_or_else(|status| panic!("({xx}, {xy}, {yy}): {status:?}"));
        let p = response.links[0].probability;
        assert!((0.0..=1.0).contains(&p), "{p}");
    }
    server.stop().await;
}

/// PlanFollowers accepted the same overflowing matrices at conversion and the planner refused
/// them later as `request: covariance not positive definite`, without a field path. The
/// conversion refuses them now, naming the field.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_followers_refuses_matrices_beyond_the_envelope_naming_the_field() {
    let server = TestServer::start().await;
    for ((xx, xy, yy), prefix) in [
        (
            (-1e308, 0.0, 0.04),
            "robots[1].motion_noise.xx: must be at most 1e12 in magnitude (got -1e308)",
        ),
        (
            (0.04, 1e308, 0.04),
            "robots[1].motion_noise.xy: must be at most 1e12 in magnitude (got 1e308)",
        ),
        (
            (0.04, 0.0, -1e12),
            "robots[1].motion_noise: not positive semi-definite (eigenvalues ",
        ),
    ] {
        let mut request = paper_plan_request();
        request.robots[1].motion_noise = cov2(xx, xy, yy);
        refused(server.plan(request).await, Code::InvalidArgument, prefix);
    }
    // The 6×6 joint covariance: a diagonal entry of −1e308, and a symmetric off-diagonal pair
    // of 1e12 against variances of 0.1.
    let mut request = paper_plan_request();
    request.covariance[0] = -1e308;
    refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "covariance[0]: must be at most 1e12 in magnitude (got -1e308)",
    );
    let mut request = paper_plan_request();
    request.covariance[1] = 1e12;
    request.covariance[6] = 1e12;
    refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "covariance: not positive semi-definite (smallest eigenvalue ",
    );
    server.stop().await;
}

/// A belief singular to rounding against a far smaller sensor noise (asymmetry 5e-263, R =
/// 5.8e-302 I; found by the fuzzer, seed 1): the planner's Kalman update cannot be
/// factored in float64. That is refused naming `covariance` and why, not `request:`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_update_singular_in_float64_names_the_covariance() {
    let server = TestServer::start().await;
    let robot = |id: &str, role: pb::Role| pb::Robot {
        id: id.to_owned(),
        role: role as i32,
        mean: vec2(0.0, 0.0),
        ..Default::default()
    };
    let mut covariance = vec![0.0; 16];
    covariance[3] = 9.043941709366598e-302;
    covariance[4] = 2.809971379715836e-302;
    covariance[6] = 5.205291102195238e-263;
    covariance[8] = -2.7481980202399384e-302;
    covariance[12] = 9.043941709366598e-302;
    let request = pb::PlanFollowersRequest {
        robots: vec![
            robot("r2", pb::Role::Follower),
            robot("r3", pb::Role::Leader),
        ],
        covariance,
        range: 4.355292302799628e-150,
        relative_position_noise: cov2(5.78071418379779e-302, 0.0, 5.78071418379779e-302),
        ..Default::default()
    };
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "covariance: ",
    );
    assert!(message.contains("float64"), "{message}");
    server.stop().await;
}

// ---------------------------------------------------------------- B: limits

fn limits(max_series_degree: u32, max_monte_carlo_samples: u32) -> ServeConfig {
    ServeConfig {
        limits: Limits {
            max_series_degree,
            max_monte_carlo_samples,
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    }
}

/// `series_degree` and `monte_carlo_samples` were checked against their limits whatever the
/// method: a limit below a default (150, 1000) refused every request, EXACT and MEAN_DISTANCE
/// included, and a MONTE_CARLO request sending a series degree above the limit was refused for
/// a field it does not use. Each limit applies now only to the methods that use it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_limit_applies_only_to_the_methods_that_use_it() {
    // Configured in code (the flags refuse limits below the defaults, see below).
    let server = TestServer::start_with(limits(20, 100)).await;
    let request = |method: pb::PredictionMethod, degree: u32, samples: u32| {
        let mut request = predict_request(paper_links(PAPER_CONTROLS), method);
        request.series_degree = degree;
        request.monte_carlo_samples = samples;
        request
    };
    use pb::PredictionMethod::{Exact, MeanDistance, MonteCarlo, Paper, Series};
    for method in [Exact, MeanDistance] {
        server.predict(request(method, 0, 0)).await.unwrap();
        server
            .predict(request(method, 5000, 5_000_000))
            .await
            .unwrap();
    }
    for method in [Paper, Series] {
        server
            .predict(request(method, 20, 5_000_000))
            .await
            .unwrap();
        refused(
            server.predict(request(method, 21, 0)).await,
            Code::ResourceExhausted,
            "series_degree: 21 exceeds the limit max_series_degree = 20",
        );
        // The default degree is over this limit: refused, never silently lowered.
        refused(
            server.predict(request(method, 0, 0)).await,
            Code::ResourceExhausted,
            "series_degree: 150 exceeds the limit max_series_degree = 20",
        );
    }
    server
        .predict(request(MonteCarlo, 5000, 100))
        .await
        .unwrap();
    refused(
        server.predict(request(MonteCarlo, 0, 101)).await,
        Code::ResourceExhausted,
        "monte_carlo_samples: 101 exceeds the limit max_monte_carlo_samples = 100",
    );
    refused(
        server.predict(request(MonteCarlo, 0, 0)).await,
        Code::ResourceExhausted,
        "monte_carlo_samples: 1000 exceeds the limit max_monte_carlo_samples = 100",
    );

    // PlanFollowers: the same rule for its prediction method.
    let mut exact = paper_plan_request();
    exact.series_degree = 5000;
    exact.monte_carlo_samples = 5_000_000;
    server.plan(exact.clone()).await.unwrap();
    let mut paper = exact.clone();
    paper.prediction_method = Paper as i32;
    refused(
        server.plan(paper.clone()).await,
        Code::ResourceExhausted,
        "series_degree: 5000 exceeds the limit max_series_degree = 20",
    );
    paper.series_degree = 20;
    server.plan(paper).await.unwrap();
    server.stop().await;
}

#[derive(Debug, clap::Parser)]
struct Serve {
    #[command(flatten)]
    config: ServeConfig,
}

/// A limit below the default of a method (degree 150, 1000 samples: what a request sending 0
/// gets) is refused when the flags are parsed, so `serve` does not start; at the default or
/// above it starts.
#[test]
fn limits_below_a_methods_default_are_refused_at_start_up() {
    use clap::Parser;
    let refusal = |args: &[&str]| {
        Serve::try_parse_from(std::iter::once("serve").chain(args.iter().copied()))
            .expect_err("refused")
            .to_string()
    };
    let degree = refusal(&["--max-series-degree", "20"]);
    assert!(
        degree.contains("--max-series-degree") && degree.contains("at least 150"),
        "{degree}"
    );
    let samples = refusal(&["--max-monte-carlo-samples", "999"]);
    assert!(
        samples.contains("--max-monte-carlo-samples") && samples.contains("at least 1000"),
        "{samples}"
    );
    let lowest = Serve::try_parse_from([
        "serve",
        "--max-series-degree",
        "150",
        "--max-monte-carlo-samples",
        "1000",
    ])
    .unwrap()
    .config
    .limits;
    assert_eq!(
        (lowest.max_series_degree, lowest.max_monte_carlo_samples),
        (150, 1000)
    );
}

// ---------------------------------------------------------------- C: unused noise fields

/// The noise of the model a request does not choose was not validated: an infinite
/// `range_noise_variance` under RELATIVE_POSITION and a NaN `relative_position_noise.xx` under
/// RANGE were answered OK. Both are checked now whichever model is chosen, with the rules
/// that apply when they are used.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn noise_fields_are_validated_whichever_model_is_chosen() {
    let server = TestServer::start().await;
    let relative = [
        pb::MeasurementModel::Unspecified,
        pb::MeasurementModel::RelativePosition,
    ];
    for model in relative {
        for bad in [f64::INFINITY, f64::NAN, -1.0] {
            let mut request = paper_plan_request();
            request.measurement_model = model as i32;
            request.range_noise_variance = bad;
            refused(
                server.plan(request).await,
                Code::InvalidArgument,
                "range_noise_variance: must be finite, > 0 and at most 1e12 (got ",
            );
        }
        let mut request = paper_plan_request();
        request.measurement_model = model as i32;
        request.range_noise_variance = 0.5;
        server.plan(request).await.unwrap();
    }
    let cases = [
        (
            cov2(f64::NAN, 0.0, 0.01),
            "relative_position_noise.xx: must be finite (got NaN)",
        ),
        (
            cov2(0.01, f64::INFINITY, 0.01),
            "relative_position_noise.xy: must be finite (got inf)",
        ),
        (
            cov2(0.01, 0.0, -0.01),
            "relative_position_noise: not positive semi-definite",
        ),
        (
            cov2(0.01, 0.0, 0.0),
            "relative_position_noise: must be positive definite",
        ),
    ];
    for (noise, prefix) in cases {
        let mut request = paper_plan_request();
        request.measurement_model = pb::MeasurementModel::Range as i32;
        request.relative_position_noise = noise;
        refused(server.plan(request).await, Code::InvalidArgument, prefix);
    }
    let mut request = paper_plan_request();
    request.measurement_model = pb::MeasurementModel::Range as i32;
    request.relative_position_noise = cov2(0.02, 0.0, 0.02);
    server.plan(request).await.unwrap();
    server.stop().await;
}

// ---------------------------------------------------------------- D: mean distance

/// `mean_distance` was ‖μ‖ by the sum of squares, +inf once |a − b| passed ~1.34e154, and
/// means 2e308 apart have no float64 distance at all. Means beyond ±1e12 are refused now;
/// inside, the distance is exact in both forms, for every method, and in a plan's links.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mean_distances_are_finite_and_far_means_refused() {
    let server = TestServer::start().await;
    let far = |x: f64| pb::NodeState {
        mean: vec2(x, 0.0),
        ..anchor_node()
    };
    let link = pb::LinkQuery {
        a: Some(far(1e12)),
        b: Some(far(-1e12)),
        range: RANGE,
        cross_covariance: None,
    };
    let mut diagonal = link;
    diagonal.a = Some(pb::NodeState {
        mean: vec2(3e11, 4e11),
        ..anchor_node()
    });
    diagonal.b = Some(far(0.0));
    // SERIES has no float64 value for point masses (a singular Δ covariance): refused, see
    // a_series_without_a_float64_value_is_an_error_naming_the_link.
    for method in METHODS
        .into_iter()
        .filter(|m| *m != pb::PredictionMethod::Series)
    {
        let request = predict_request(vec![link, diagonal], method);
        let nested = server.predict(request.clone()).await.unwrap();
        assert_eq!(nested.links[0].mean_distance, 2e12, "{method:?}");
        assert_eq!(nested.links[1].mean_distance, 5e11, "{method:?}");
        assert_eq!(nested.links[0].probability, 0.0, "{method:?}");
        let columns = server.predict(columnar(request)).await.unwrap();
        let columns = columns.prediction_columns.unwrap();
        assert_eq!(columns.mean_distance, vec![2e12, 5e11], "{method:?}");
        let mut beyond = predict_request(vec![link], method);
        beyond.links[0].b = Some(far(-1e308));
        refused(
            server.predict(beyond).await,
            Code::InvalidArgument,
            "links[0].b.mean.x: must be at most 1e12 in magnitude (got -1e308)",
        );
    }

    let mut request = paper_plan_request();
    request.anchors[0].position = vec2(1e12, 0.0);
    let planned = server.plan(request).await.unwrap();
    let to_anchor: Vec<f64> = planned
        .links
        .iter()
        .filter(|l| l.node_a == "A" || l.node_b == "A")
        .map(|l| l.mean_distance)
        .collect();
    assert!(!to_anchor.is_empty(), "{planned:?}");
    for d in to_anchor {
        assert!(d.is_finite() && (d / 1e12 - 1.0).abs() < 1e-9, "{d}");
    }
    let mut request = paper_plan_request();
    request.anchors[0].position = vec2(1e200, 0.0);
    refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "anchors[0].position.x: must be at most 1e12 in magnitude (got 1e200)",
    );
    server.stop().await;
}

// ---------------------------------------------------------------- E: numbers in messages

/// `format!("{value}")` printed 1e300 as 301 digits. Numbers in messages are compact now:
/// scientific below 1e-4 and from 1e6 in magnitude, plain between.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn numbers_in_messages_are_compact() {
    let server = TestServer::start().await;
    let with_range = |range: f64| {
        let mut links = paper_links(PAPER_CONTROLS);
        links[2].range = range;
        predict_request(links, pb::PredictionMethod::Exact)
    };
    for (range, shown) in [
        (-1e300, "-1e300"),
        (-1e-300, "-1e-300"),
        (-1234567.0, "-1.234567e6"),
        (-5.0, "-5"),
        (-0.25, "-0.25"),
    ] {
        let message = refused(
            server.predict(with_range(range)).await,
            Code::InvalidArgument,
            "links[2].range: must be finite, > 0 and at most 1e12 (got ",
        );
        assert_eq!(
            message,
            format!("links[2].range: must be finite, > 0 and at most 1e12 (got {shown})")
        );
    }

    let mut links = paper_links(PAPER_CONTROLS);
    links[0].b.as_mut().unwrap().covariance = cov2(1e11, 0.0, -1e11);
    let message = refused(
        server
            .predict(predict_request(links, pb::PredictionMethod::Exact))
            .await,
        Code::InvalidArgument,
        "links[0].b.covariance: ",
    );
    assert_eq!(
        message,
        "links[0].b.covariance: not positive semi-definite (eigenvalues 1e11, -1e11)"
    );

    let mut request = paper_plan_request();
    request.epsilon = Some(1e300);
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "epsilon: ",
    );
    assert_eq!(
        message,
        "epsilon: must be finite and in [0, 0.5) (got 1e300)"
    );

    let mut request = paper_plan_request();
    request.measurement_model = pb::MeasurementModel::Range as i32;
    request.range_noise_variance = -1e300;
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "range_noise_variance: ",
    );
    assert_eq!(
        message,
        "range_noise_variance: must be finite, > 0 and at most 1e12 (got -1e300)"
    );

    let mut request = paper_plan_request();
    request.covariance[1] = 1e11;
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "covariance: ",
    );
    assert_eq!(
        message,
        "covariance: not symmetric (row 0 column 1 is 1e11, row 1 column 0 is 0)"
    );

    let mut request = paper_plan_request();
    request.covariance[0] = -1e11;
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "covariance: ",
    );
    assert_eq!(
        message,
        "covariance: not positive semi-definite (smallest eigenvalue -1e11)"
    );

    let mut request = paper_plan_request();
    request.relative_position_noise = cov2(1e11, 0.0, 0.0);
    let message = refused(
        server.plan(request).await,
        Code::InvalidArgument,
        "relative_position_noise: ",
    );
    assert_eq!(
        message,
        "relative_position_noise: must be positive definite (eigenvalues 1e11, 0)"
    );

    let mut links = paper_links(PAPER_CONTROLS);
    links[1].cross_covariance = Some(pb::Mat2 {
        xx: 1e11,
        xy: 0.0,
        yx: 0.0,
        yy: 0.0,
    });
    let message = refused(
        server
            .predict(predict_request(links, pb::PredictionMethod::Exact))
            .await,
        Code::InvalidArgument,
        "links[1].cross_covariance: inconsistent with a and b: the covariance of a - b is not \
         positive semi-definite (eigenvalues ",
    );
    assert!(message.ends_with("-1.9999999999986e11)"), "{message}");
    server.stop().await;
}

// ---------------------------------------------------------------- F: grpc-timeout

/// A `grpc-timeout` that does not parse was ignored (the default timeout applied); it is
/// refused now, naming the header, on both RPCs.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_malformed_grpc_timeout_is_invalid_argument() {
    let server = TestServer::start().await;
    let with_timeout = |header: &str| {
        let mut request = tonic::Request::new(small_request());
        request
            .metadata_mut()
            .insert("grpc-timeout", header.parse().unwrap());
        request
    };
    for bad in ["abc", "1.5S", "123456789S", "10x", "S", ""] {
        let result = server
            .client
            .clone()
            .predict_connectivity(with_timeout(bad))
            .await;
        let message = refused(result, Code::InvalidArgument, "grpc-timeout: ");
        assert!(message.contains(&format!("{bad:?}")), "{message}");
    }
    let mut request = tonic::Request::new(paper_plan_request());
    request
        .metadata_mut()
        .insert("grpc-timeout", "soon".parse().unwrap());
    refused(
        server.client.clone().plan_followers(request).await,
        Code::InvalidArgument,
        "grpc-timeout: ",
    );
    // Well-formed values still set the deadline.
    for good in ["5S", "2000m", "99999999u"] {
        server
            .client
            .clone()
            .predict_connectivity(with_timeout(good))
            .await
            .unwrap_or_else(|status| panic!("{good}: {status:?}"));
    }
    server.stop().await;
}

/// Item 6: SERIES on a singular Δ covariance (two point masses: the series of eq. 6–8 needs
/// Σ^{−½}) is INVALID_ARGUMENT naming the link, never a NaN raw value; PAPER on the same link
/// keeps its probability and leaves raw_series unset when the sum has no float64 value.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_series_without_a_float64_value_is_an_error_naming_the_link() {
    let server = TestServer::start().await;
    let point = |x: f64| pb::NodeState {
        mean: vec2(x, 0.0),
        ..Default::default()
    };
    let link = pb::LinkQuery {
        a: Some(point(0.0)),
        b: Some(point(1.0)),
        range: 5.0,
        cross_covariance: None,
    };
    let good = paper_links(PAPER_CONTROLS)[0];
    let series = predict_request(vec![good, link], pb::PredictionMethod::Series);
    let message = refused(
        server.predict(series.clone()).await,
        Code::InvalidArgument,
        "links[1]: ",
    );
    assert!(message.contains("SERIES"), "{message}");
    refused(
        server.predict(columnar(series)).await,
        Code::InvalidArgument,
        "link_columns.range[1]: ",
    );
    let answer = server
        .predict(predict_request(
            vec![good, link],
            pb::PredictionMethod::Paper,
        ))
        .await
        .expect("PAPER answers");
    for p in &answer.links {
        assert!((0.0..=1.0).contains(&p.probability), "{p:?}");
        assert!(p.raw_series.is_none_or(f64::is_finite), "{p:?}");
    }
    server.stop().await;
}
