//! PlanFollowers' planning-time budget through the API: a zero budget answers OK with
//! budget_exhausted, an absent one plans as before, and budgets past the server's
//! max_planning_time or negative are INVALID_ARGUMENT naming the field.

use std::time::Duration;

use crate::common::*;
use clamp_api::limits::Limits;
use clamp_server::ServeConfig;
use tonic::Code;

fn budget(seconds: i64, nanos: i32) -> Option<prost_types::Duration> {
    Some(prost_types::Duration { seconds, nanos })
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_zero_budget_answers_ok_with_budget_exhausted() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let unbudgeted = client
        .plan_followers(paper_plan_request())
        .await
        .expect("planned")
        .into_inner();
    assert!(!unbudgeted.budget_exhausted && unbudgeted.actions_exhaustive);
    let mut request = paper_plan_request();
    request.planning_time = budget(0, 0);
    let rushed = client
        .plan_followers(request)
        .await
        .expect("planned")
        .into_inner();
    assert!(rushed.budget_exhausted, "{rushed:?}");
    assert_eq!(rushed.commands.len(), 2);
    assert!(rushed.expected_cost_lower <= rushed.expected_cost);
    assert!(rushed.expected_cost <= rushed.expected_cost_upper);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn budgets_past_the_cap_or_negative_are_invalid_naming_the_field() {
    let server = TestServer::start_with(ServeConfig {
        limits: Limits {
            max_planning_time: Duration::from_millis(200),
            ..Limits::DEFAULT
        },
        ..ServeConfig::default()
    })
    .await;
    let mut client = server.client.clone();
    for (value, says) in [
        (budget(0, 300_000_000), "exceeds max_planning_time = 200ms"),
        (budget(-1, 0), "must be a non-negative duration"),
        (budget(0, -5), "must be a non-negative duration"),
    ] {
        let mut request = paper_plan_request();
        request.planning_time = value;
        let status = client.plan_followers(request).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(
            status.message().starts_with("planning_time: "),
            "{}",
            status.message()
        );
        assert!(status.message().contains(says), "{}", status.message());
    }
    let mut request = paper_plan_request();
    request.planning_time = budget(0, 200_000_000);
    client
        .plan_followers(request)
        .await
        .expect("the cap itself is allowed");
    server.stop().await;
}
