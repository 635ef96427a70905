//! PlanFollowers on a team whose chosen action is refined by the bound tree (sixteen robots,
//! fourteen of them leaders): the server, which gives a lone plan both cores, answers what the
//! domain planner answers on one thread; `interval_tolerance` stops the refinement once the
//! interval is that fraction of its lower bound, and 0 refines further.

use crate::common::*;
use clamp_api::convert::{self, client};
use clamp_api::limits::Limits;
use clamp_api::pb;
use clamp_domain::cancel::Cancel;
use clamp_domain::planner;

/// Sixteen robots on a jittered 4 × 4 grid 3 m apart (ρ = 5 m: most links uncertain), two
/// followers (25 joint actions, searched exhaustively), two anchors, correlated beliefs.
fn grid_request() -> pb::PlanFollowersRequest {
    let robots: Vec<pb::Robot> = (0..16)
        .map(|i| {
            let jitter = 0.4 * ((i * 7 % 5) as f64 - 2.0) / 2.0;
            let role = if i == 5 || i == 10 {
                pb::Role::Follower
            } else {
                pb::Role::Leader
            };
            pb::Robot {
                id: format!("r{i}"),
                role: role as i32,
                mean: vec2(3.0 * (i % 4) as f64 + jitter, 3.0 * (i / 4) as f64 - jitter),
                motion_noise: cov2(0.04, 0.0, 0.04),
                control: (role == pb::Role::Leader).then_some(pb::Vec2 { x: 0.5, y: 0.5 }),
                ..Default::default()
            }
        })
        .collect();
    let dim = 2 * robots.len();
    let covariance = (0..dim * dim)
        .map(|k| {
            let (r, c) = (k / dim, k % dim);
            if r == c {
                0.15
            } else if r % 2 == c % 2 {
                0.02
            } else {
                0.0
            }
        })
        .collect();
    pb::PlanFollowersRequest {
        robots,
        anchors: vec![
            pb::Anchor {
                id: "west".into(),
                position: vec2(-2.0, 4.0),
            },
            pb::Anchor {
                id: "east".into(),
                position: vec2(11.0, 5.0),
            },
        ],
        covariance,
        range: 5.0,
        // δ's width far below the tolerance's: the tolerance (or the budget) decides.
        delta: Some(1e-7),
        state_budget: 512,
        ..Default::default()
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_refined_plan_is_the_domain_planners_and_stops_at_its_tolerance() {
    let server = TestServer::start().await;
    let mut client = server.client.clone();
    let mut widths = Vec::new();
    // The default (1 %), a tighter one, and none at all.
    for tolerance in [None, Some(0.004), Some(0.0)] {
        let request = pb::PlanFollowersRequest {
            interval_tolerance: tolerance,
            ..grid_request()
        };
        let response = client
            .plan_followers(request.clone())
            .await
            .expect("planned")
            .into_inner();
        let input = convert::plan_input(&request, &Limits::DEFAULT).unwrap();
        assert_eq!(
            input.options.threads, 1,
            "the domain plan runs on one thread"
        );
        let local = planner::plan_in(
            &input.problem,
            &input.world,
            &input.options,
            &Cancel::never(),
        )
        .unwrap();
        let remote = client::plan_from_response(&input.problem.team, &response).unwrap();
        assert_eq!(remote, client::wire_view(&local), "tolerance {tolerance:?}");
        assert!(!response.cost_exact, "tolerance {tolerance:?}");
        widths.push((
            (response.expected_cost_upper - response.expected_cost_lower)
                / response.expected_cost_lower,
            response.states_evaluated,
        ));
    }
    let [
        (default_width, default_states),
        (tight_width, tight_states),
        (exact_width, exact_states),
    ] = widths[..]
    else {
        unreachable!("three tolerances")
    };
    assert!(default_width <= 1e-2, "{widths:?}");
    assert!(tight_width <= 4e-3, "{widths:?}");
    assert!(
        tight_width < default_width && tight_states > default_states,
        "{widths:?}"
    );
    assert!(
        exact_width < tight_width && exact_states > tight_states,
        "{widths:?}"
    );
    server.stop().await;
}
