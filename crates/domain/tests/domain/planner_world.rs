//! The planner in a world: followers with their own (and differently many) actions, moves
//! filtered by a workspace, per-robot ranges and line of sight, each against an explicit
//! restriction or brute force over single joint actions.

use clamp_domain::cancel::Cancel;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    PlanError, PlanOptions, PlanWorld, PlanningProblem, default_follower_actions, plan, plan_in,
};
use clamp_domain::table1;
use clamp_domain::world::{LinkModel, Polygon, Workspace};
use nalgebra::{Matrix2, Vector2};

fn v(x: f64, y: f64) -> Vector2<f64> {
    Vector2::new(x, y)
}

fn models() -> [MeasurementModel; 2] {
    [
        MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.05,
        },
        MeasurementModel::Range {
            noise_variance: 0.02,
        },
    ]
}

fn paper(model: MeasurementModel) -> PlanningProblem {
    let mut problem = table1::problem(0.1, model);
    problem.team.robots[0].control = v(0.7, 0.7);
    problem
}

fn own(actions: [Option<Vec<Vector2<f64>>>; 3]) -> PlanWorld {
    PlanWorld {
        robot_actions: actions.to_vec(),
        ..PlanWorld::default()
    }
}

/// r2 with 3 actions, r3 with the paper's 5: the exhaustive search over the 15 joint
/// actions picks the first cheapest of them, each priced alone (a single joint action).
#[test]
fn mixed_action_counts_choose_the_brute_force_best() {
    let r2 = vec![v(0.5, 0.5), v(-1.0, 0.0), v(0.0, 0.0)];
    let r3 = default_follower_actions();
    for model in models() {
        let problem = paper(model);
        let options = PlanOptions::default();
        let world = own([None, Some(r2.clone()), None]);
        let chosen = plan_in(&problem, &world, &options, &Cancel::never()).unwrap();
        assert!(chosen.actions_exhaustive);
        assert_eq!(chosen.actions_evaluated, 15);
        assert_eq!(chosen.feasible_actions, vec![3, 5]);
        // (cost, r2's move, r3's move) of the first cheapest joint action.
        let mut best: Option<(f64, Vector2<f64>, Vector2<f64>)> = None;
        for &a in &r2 {
            for &b in &r3 {
                let single = own([None, Some(vec![a]), Some(vec![b])]);
                let cost = plan_in(&problem, &single, &options, &Cancel::never())
                    .unwrap()
                    .expected_cost;
                // Strictly cheaper beyond rounding: the first in order wins ties.
                if best.is_none_or(|(c, _, _)| cost < c * (1.0 - 1e-12)) {
                    best = Some((cost, a, b));
                }
            }
        }
        let (cost, a, b) = best.unwrap();
        assert_eq!(chosen.follower_controls, vec![(1, a), (2, b)], "{model:?}");
        assert!(
            (chosen.expected_cost - cost).abs() <= 1e-12 * cost,
            "{model:?}"
        );
    }
}

/// A wall north of r2 removes its North move: the plan is exactly the plan without the wall
/// whose r2 lacks North.
#[test]
fn infeasible_moves_are_left_out_of_the_search() {
    let wall = Polygon::rectangle(v(2.0, 5.5), v(4.0, 5.7)).unwrap();
    for model in models() {
        let problem = paper(model);
        let walled = PlanWorld {
            workspace: Workspace {
                boundary: None,
                obstacles: vec![wall.clone()],
            },
            ..PlanWorld::default()
        };
        let with_wall =
            plan_in(&problem, &walled, &PlanOptions::default(), &Cancel::never()).unwrap();
        assert_eq!(with_wall.feasible_actions, vec![4, 5]);
        let without_north: Vec<_> = default_follower_actions()[1..].to_vec();
        let restricted = own([None, Some(without_north), None]);
        let by_hand = plan_in(
            &problem,
            &restricted,
            &PlanOptions::default(),
            &Cancel::never(),
        )
        .unwrap();
        assert_eq!(with_wall, by_hand, "{model:?}");
        assert_ne!(with_wall.follower_controls[0].1, v(0.0, 1.0));
    }
}

#[test]
fn a_follower_without_a_feasible_move_is_named() {
    let problem = paper(models()[0]);
    // r3 at (4, 2) inside a ring of walls 0.5 m away, and no Stay among its actions.
    let ring = [
        Polygon::rectangle(v(3.0, 2.5), v(5.0, 2.6)).unwrap(),
        Polygon::rectangle(v(3.0, 1.4), v(5.0, 1.5)).unwrap(),
        Polygon::rectangle(v(4.5, 1.5), v(4.6, 2.5)).unwrap(),
        Polygon::rectangle(v(3.4, 1.5), v(3.5, 2.5)).unwrap(),
    ];
    let world = PlanWorld {
        workspace: Workspace {
            boundary: None,
            obstacles: ring.to_vec(),
        },
        robot_actions: vec![None, None, Some(default_follower_actions()[..4].to_vec())],
        ..PlanWorld::default()
    };
    assert_eq!(
        plan_in(&problem, &world, &PlanOptions::default(), &Cancel::never()),
        Err(PlanError::NoFeasibleAction { robot: 2 })
    );
}

/// The default world, line of sight without obstacles and per-robot ranges equal to the
/// shared one all plan exactly as `plan`.
#[test]
fn an_empty_world_plans_exactly_as_before() {
    for model in models() {
        let problem = paper(model);
        let options = PlanOptions::default();
        let reference = plan(&problem, &options, &Cancel::never()).unwrap();
        let empty_sight = PlanWorld {
            link_model: LinkModel::LineOfSight,
            robot_ranges: vec![Some(problem.range); 3],
            ..PlanWorld::default()
        };
        for world in [PlanWorld::default(), empty_sight] {
            assert_eq!(
                plan_in(&problem, &world, &options, &Cancel::never()).unwrap(),
                reference
            );
        }
    }
}

/// A robot's own range: its links take the smaller of the two ends' ranges.
#[test]
fn a_links_range_is_the_smaller_of_its_ends() {
    let problem = paper(models()[0]);
    let options = PlanOptions::default();
    let world = PlanWorld {
        robot_ranges: vec![Some(2.0), Some(9.0), None],
        ..PlanWorld::default()
    };
    let planned = plan_in(&problem, &world, &options, &Cancel::never()).unwrap();
    let link = |plan: &clamp_domain::planner::Plan, a: usize, b: usize| {
        plan.links
            .iter()
            .find(|l| (l.a, l.b) == (a, b))
            .unwrap()
            .probability
    };
    // Plans with one shared range and the chosen moves fixed give each link's reference.
    let fixed = own([
        None,
        Some(vec![planned.follower_controls[0].1]),
        Some(vec![planned.follower_controls[1].1]),
    ]);
    for (range, a, b) in [
        (2.0, 0, 1),
        (2.0, 0, 3),
        (5.0, 1, 2),
        (5.0, 1, 3),
        (5.0, 2, 3),
    ] {
        let mut shared = problem.clone();
        shared.range = range;
        let reference = plan_in(&shared, &fixed, &options, &Cancel::never()).unwrap();
        assert_eq!(
            link(&planned, a, b),
            link(&reference, a, b),
            "link ({a}, {b})"
        );
    }
}
