//! Both RPCs on the paper's team (Table I layout): the service answers exactly what the
//! domain modules answer when called directly.

use crate::common::*;
use clamp_api::convert;
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_domain::link::{self, Method};

/// The domain's own answer for the same links, via the public conversion and `predict_batch`.
fn direct(request: &pb::PredictConnectivityRequest) -> (Method, Vec<link::LinkPrediction>) {
    let input = convert::predict_input(request, &Limits::DEFAULT).expect("valid request");
    let mut out = Vec::new();
    link::predict_batch(&input.queries, input.method, &mut out);
    (input.method, out)
}

async fn assert_service_equals_domain(request: pb::PredictConnectivityRequest, expected: Method) {
    let server = TestServer::start().await;
    let answer = server
        .client
        .clone()
        .predict_connectivity(request.clone())
        .await
        .expect("valid request succeeds")
        .into_inner();
    let (method, direct) = direct(&request);
    assert_eq!(method, expected);
    assert_eq!(answer.links.len(), 6);
    for (i, (got, want)) in answer.links.iter().zip(&direct).enumerate() {
        assert_eq!(got.probability, want.probability, "link {i}");
        assert_eq!(got.mean_distance, want.mean_distance, "link {i}");
        assert_eq!(got.raw_series, want.raw_series, "link {i}");
        assert!((0.0..=1.0).contains(&got.probability));
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn mean_distance_prediction_equals_the_domain_on_the_paper_team() {
    let request = predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::MeanDistance,
    );
    assert_service_equals_domain(request, Method::MeanDistance).await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn monte_carlo_prediction_equals_the_domain_with_per_link_seeds() {
    let mut request = predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::MonteCarlo,
    );
    request.monte_carlo_samples = 2000;
    assert_service_equals_domain(
        request,
        Method::MonteCarlo {
            samples: 2000,
            seed: 7,
        },
    )
    .await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn table_one_mean_distances_are_reported() {
    // Before any move the mean distances are Table I's: 3, 5.83, 4.47, 3.61, 4.12, 3.16 m.
    let server = TestServer::start().await;
    let request = predict_request(
        paper_links([(0.0, 0.0); 3]),
        pb::PredictionMethod::MeanDistance,
    );
    let answer = server
        .client
        .clone()
        .predict_connectivity(request)
        .await
        .unwrap()
        .into_inner();
    let table = [3.0, 5.83, 4.47, 3.61, 4.12, 3.16];
    for (got, want) in answer.links.iter().zip(table) {
        assert!(
            (got.mean_distance - want).abs() < 0.005,
            "{} vs {want}",
            got.mean_distance
        );
        assert_eq!(
            got.probability,
            if got.mean_distance <= RANGE { 1.0 } else { 0.0 }
        );
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn exact_paper_and_series_predictions_equal_the_domain() {
    for (method, expected) in [
        (pb::PredictionMethod::Unspecified, Method::Exact),
        (pb::PredictionMethod::Exact, Method::Exact),
        (pb::PredictionMethod::Paper, Method::Paper { degree: 150 }),
        (pb::PredictionMethod::Series, Method::Series { degree: 150 }),
    ] {
        assert_service_equals_domain(
            predict_request(paper_links(PAPER_CONTROLS), method),
            expected,
        )
        .await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn plan_followers_equals_the_domain_on_the_paper_team() {
    use clamp_domain::cancel::Cancel;
    use clamp_domain::planner;
    let server = TestServer::start().await;
    for policy in [
        pb::PlanningPolicy::ExpectedCost,
        pb::PlanningPolicy::MeanDistance,
    ] {
        let mut request = paper_plan_request();
        request.policy = policy as i32;
        let answer = server
            .client
            .clone()
            .plan_followers(request.clone())
            .await
            .unwrap()
            .into_inner();
        let input = convert::plan_input(&request, &Limits::DEFAULT).unwrap();
        let plan = planner::plan(&input.problem, &input.options, &Cancel::never()).unwrap();
        assert_eq!(answer, convert::plan_response(&input.problem.team, &plan));
        let ids: Vec<_> = answer
            .commands
            .iter()
            .map(|c| c.robot_id.as_str())
            .collect();
        assert_eq!(ids, ["r2", "r3"]);
        assert!(answer.expected_cost_lower <= answer.expected_cost);
        assert!(answer.expected_cost <= answer.expected_cost_upper);
    }
    server.stop().await;
}
