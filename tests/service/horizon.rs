//! PlanFollowers looking ahead (`horizon`): the service answers what the domain's H-step
//! planner answers, and refuses horizons past `--max-horizon`, teams past the action budget,
//! leader controls of the wrong length, pruning outside [0, 1) and unknown objectives, naming
//! the field.

use crate::common::*;
use clamp_api::convert::{self, client};
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_domain::cancel::Cancel;
use clamp_domain::planner;
use tonic::Code;

/// The paper team looking `horizon` steps ahead, its leader's move one per step.
fn ahead(horizon: u32) -> pb::PlanFollowersRequest {
    let mut request = paper_plan_request();
    request.horizon = horizon;
    request.robots[0].controls = (0..horizon)
        .map(|t| pb::Vec2 {
            x: 0.6 - 0.1 * f64::from(t),
            y: 0.8,
        })
        .collect();
    request
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_two_step_plan_is_the_domain_planners_answer() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let request = ahead(2);
    let response = client
        .plan_followers(request.clone())
        .await
        .expect("planned")
        .into_inner();
    let input = convert::plan_input(&request, &Limits::DEFAULT).unwrap();
    assert_eq!(input.leader_controls.len(), 2);
    let local = planner::plan_horizon_in(
        &input.problem,
        &input.world,
        &input.leader_controls,
        2,
        &input.options,
        &input.horizon_options,
        &Cancel::never(),
    )
    .unwrap();
    let remote = client::horizon_plan_from_response(&input.problem.team, &response).unwrap();
    assert_eq!(
        remote,
        planner::HorizonPlan {
            plan: client::wire_view(&local.plan),
            ..local
        }
    );
    assert_eq!(response.horizon, 2);
    assert!(response.nodes_expanded > 1 && response.actions_evaluated > 25);
    assert!(response.expected_cost_lower <= response.expected_cost);
    assert!(response.expected_cost <= response.expected_cost_upper);

    // 0 and 1 are the one-step planner, and say so.
    let one_step = client
        .plan_followers(paper_plan_request())
        .await
        .expect("planned")
        .into_inner();
    assert_eq!((one_step.horizon, one_step.nodes_expanded), (1, 1));
    let explicit = client.plan_followers(ahead(1)).await.unwrap().into_inner();
    assert_eq!(explicit.horizon, 1);
    assert_eq!(explicit.commands, one_step.commands);
    assert_ne!(response.expected_cost, one_step.expected_cost);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_spent_planning_time_cuts_the_look_ahead_short() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let mut request = ahead(3);
    request.planning_time = Some(prost_types::Duration {
        seconds: 0,
        nanos: 0,
    });
    let response = client
        .plan_followers(request)
        .await
        .expect("planned")
        .into_inner();
    assert!(response.budget_exhausted && !response.actions_exhaustive);
    assert_eq!(response.commands.len(), 2);
    assert!(response.expected_cost_lower < response.expected_cost_upper);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn horizons_and_teams_past_the_limits_are_resource_exhausted() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let status = client.plan_followers(ahead(5)).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status
            .message()
            .starts_with("horizon: 5 exceeds the limit max_horizon = 4"),
        "{}",
        status.message()
    );

    let mut request = ahead(2);
    request.action_budget = 24;
    let status = client.plan_followers(request).await.unwrap_err();
    assert_eq!(status.code(), Code::ResourceExhausted, "{status:?}");
    assert!(
        status
            .message()
            .starts_with("horizon: 25 exceeds the limit action_budget = 24"),
        "{}",
        status.message()
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_leader_controls_and_pruning_are_invalid_naming_the_field() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let mut short = ahead(3);
    short.robots[0].controls.pop();
    let mut not_finite = ahead(2);
    not_finite.robots[0].controls[1].y = f64::NAN;
    let mut pruned_whole = ahead(2);
    pruned_whole.horizon_prune_probability = Some(1.0);
    let mut no_objective = ahead(2);
    no_objective.horizon_objective = 7;
    for (request, field) in [
        (short, "robots[0].controls: has 2 entries"),
        (not_finite, "robots[0].controls[1].y"),
        (
            pruned_whole,
            "horizon_prune_probability: must be finite and in [0, 1)",
        ),
        (no_objective, "horizon_objective: unknown enum value 7"),
    ] {
        let status = client.plan_followers(request).await.unwrap_err();
        assert_eq!(status.code(), Code::InvalidArgument, "{status:?}");
        assert!(status.message().starts_with(field), "{}", status.message());
    }
    server.stop().await;
}
