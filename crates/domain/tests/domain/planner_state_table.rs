//! The shared state-cost table (linear model): every expectation equals brute force, and
//! plans that use it choose and cost like the per-action evaluation it replaces.

use crate::support::{brute_force_team, correlate, dense_links, link_jacobians};
use clamp_domain::belief::{Role, TeamBelief};
use clamp_domain::cancel::Cancel;
use clamp_domain::ekf::predicted_covariance;
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    PlanOptions, PlanningProblem, PredictedPrior, StateCostTable, StateOptions,
    default_follower_actions, expected_cost, plan,
};
use clamp_domain::table1;
use nalgebra::{Matrix2, Vector2};

/// Leader (0, 3), follower (3, 5), `third` at (4, 2), anchor at the origin; prior 0.1 I plus
/// a deterministic correlation of `correlation`, motion noise 0.04 I.
/// The paper's Table I team, its third robot in role `third`, robots correlated.
fn three_robots(third: Role, correlation: f64) -> TeamBelief {
    let mut t = table1::team(0.1);
    t.robots[2].role = third;
    correlate(&mut t, correlation);
    t
}

fn linear() -> MeasurementModel {
    MeasurementModel::RelativePosition {
        noise: Matrix2::new(0.05, 0.01, 0.01, 0.04),
    }
}

const NO_EPSILON: StateOptions = StateOptions {
    epsilon: 0.0,
    delta: 0.0,
    state_budget: usize::MAX,
    screen: false,
    stop_at: None,
    threads: 1,
    interval_tolerance: 0.0,
};

/// Two leaders, one follower, one anchor, correlated prior: 6 links, 64 states. Against
/// the dense brute force (a full inverse per state), for probabilities inside (0, 1), at
/// the ends and within 1e-12 of them.
#[test]
fn table_expectation_equals_brute_force() {
    let t = three_robots(Role::Leader, 0.05);
    let model = linear();
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let mut table = StateCostTable::build(&prior, &link_jacobians(&t, &model)).expect("6 links");
    assert_eq!(table.states(), 64);
    for probs in [
        vec![0.3, 0.55, 0.92, 0.08, 0.5, 0.71],
        vec![0.0, 1.0, 0.5, 1.0, 0.0, 0.25],
        vec![1e-12, 1.0 - 1e-12, 0.6, 0.4, 1e-300, 0.999],
        vec![1.0; 6],
        vec![0.0; 6],
    ] {
        let brute = brute_force_team(&t, &model, &probs);
        let est = table.expected(&probs, &NO_EPSILON);
        assert!(est.exact && !est.pruned && est.unexplored_mass == 0.0);
        assert_eq!((est.lower, est.upper), (est.expected, est.expected));
        assert!(
            (est.expected - brute).abs() <= 1e-12 * brute,
            "{probs:?}: {} vs {brute}",
            est.expected
        );
        let uncertain = probs.iter().filter(|p| **p > 0.0 && **p < 1.0).count();
        assert_eq!(est.uncertain_links, uncertain, "{probs:?}");
    }
}

/// With ε-links (min(p, 1 − p) < ε) the table answers like the per-action enumeration:
/// those links fixed at their likelier state, their deviation mass in the interval.
#[test]
fn table_fixes_epsilon_links_like_the_per_action_enumeration() {
    let t = three_robots(Role::Follower, 0.03);
    let model = linear();
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let jacobians = link_jacobians(&t, &model);
    let mut table = StateCostTable::build(&prior, &jacobians).expect("6 links");
    let options = StateOptions {
        epsilon: 1e-3,
        ..NO_EPSILON
    };
    for probs in [
        vec![0.3, 1.0 - 1e-4, 0.92, 2e-4, 0.5, 0.71],
        vec![1e-5, 1e-6, 0.4, 1.0 - 1e-7, 0.0, 1.0],
        vec![0.2, 0.4, 0.6, 0.8, 0.5, 0.9],
    ] {
        let ours = table.expected(&probs, &options);
        let theirs = expected_cost(&prior, &jacobians, &probs, &options, &Cancel::never()).unwrap();
        assert_eq!(ours.uncertain_links, theirs.uncertain_links, "{probs:?}");
        for (x, y) in [
            (ours.expected, theirs.expected),
            (ours.lower, theirs.lower),
            (ours.upper, theirs.upper),
            (ours.unexplored_mass, theirs.unexplored_mass),
        ] {
            assert!(
                (x - y).abs() <= 1e-12 * y.abs().max(1.0),
                "{probs:?}: {x} vs {y}"
            );
        }
        assert!(ours.lower <= ours.expected && ours.expected <= ours.upper);
        if probs.iter().all(|p| p.min(1.0 - p) >= 1e-3) {
            assert_eq!(ours.unexplored_mass, 0.0);
            assert_eq!(ours.lower, ours.upper);
        }
    }
}

/// With every probability 0 or 1 the contraction must return that one state's cost, the
/// same bits whichever other states surround it: the A-optimality baseline's ties rely on it.
#[test]
fn certain_links_pick_one_state_bit_for_bit() {
    let t = three_robots(Role::Follower, 0.0);
    let model = linear();
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let mut table = StateCostTable::build(&prior, &link_jacobians(&t, &model)).expect("6 links");
    let links = dense_links(&t, &model).len();
    let mut costs = Vec::new();
    for state in 0..1u32 << links {
        let probs: Vec<f64> = (0..links).map(|l| f64::from(state >> l & 1)).collect();
        let cost = table.expected(&probs, &NO_EPSILON).expected;
        let brute = brute_force_team(&t, &model, &probs);
        assert!((cost - brute).abs() <= 1e-12 * brute, "state {state:b}");
        costs.push(cost);
    }
    // Same link set, same cost bits, also after other expectations ran in between.
    for state in (0..1u32 << links).rev() {
        let probs: Vec<f64> = (0..links).map(|l| f64::from(state >> l & 1)).collect();
        let again = table.expected(&probs, &NO_EPSILON).expected;
        assert_eq!(again.to_bits(), costs[state as usize].to_bits());
    }
    // Monotone: a present link never costs more (up to rounding, where a link tells the
    // leaders nothing new).
    for state in 0..1usize << links {
        for l in 0..links {
            assert!(costs[state | 1 << l] <= costs[state] * (1.0 + 1e-15));
        }
    }
}

fn paper_problem() -> PlanningProblem {
    let mut t = three_robots(Role::Follower, 0.02);
    t.robots[0].control = Vector2::new(0.7, 0.7);
    PlanningProblem {
        team: t,
        range: 5.0,
        model: linear(),
        follower_actions: default_follower_actions(),
    }
}

/// The paper team's 25 joint actions go through the table (64 states in all). Each one is
/// also planned alone — a single action, where the table does not pay (2^6 > 8 × 2) and
/// the per-action enumeration runs — and costed by brute force from that plan's link
/// probabilities: the table's plan costs what the per-action path and brute force say, and
/// picks the least of the 25 brute-force costs.
#[test]
fn table_plan_agrees_with_per_action_plans_and_brute_force() {
    let problem = paper_problem();
    let options = PlanOptions {
        epsilon: 0.0,
        ..PlanOptions::default()
    };
    let chosen = plan(&problem, &options, &Cancel::never()).unwrap();
    assert_eq!(
        chosen.states_evaluated, 64,
        "one table, shared by all actions"
    );
    assert!(chosen.cost_exact && chosen.actions_exhaustive);
    assert_eq!(chosen.actions_evaluated, 25);
    // Its cost is the brute force over the chosen action's link probabilities.
    let probs: Vec<f64> = chosen.links.iter().map(|l| l.probability).collect();
    let brute = brute_force_team(&problem.team, &problem.model, &probs);
    assert!((chosen.expected_cost - brute).abs() <= 1e-12 * brute);

    let actions = default_follower_actions();
    let mut least = f64::INFINITY;
    for i in 0..actions.len() {
        for j in 0..actions.len() {
            let mut alone = problem.clone();
            for (robot, action) in [(1, actions[i]), (2, actions[j])] {
                alone.team.mean[2 * robot] += action.x;
                alone.team.mean[2 * robot + 1] += action.y;
            }
            alone.follower_actions = vec![Vector2::zeros()];
            let single = plan(&alone, &options, &Cancel::never()).unwrap();
            let probs: Vec<f64> = single.links.iter().map(|l| l.probability).collect();
            let brute = brute_force_team(&alone.team, &alone.model, &probs);
            assert!((single.expected_cost - brute).abs() <= 1e-12 * brute);
            let moved = [problem.team.robots[0].control, actions[i], actions[j]];
            if chosen
                .follower_controls
                .iter()
                .all(|&(robot, control)| control == moved[robot])
            {
                assert!(
                    (single.expected_cost - chosen.expected_cost).abs()
                        <= 1e-12 * chosen.expected_cost
                );
            }
            least = least.min(brute);
        }
    }
    assert!((chosen.expected_cost - least).abs() <= 1e-12 * least);
}

/// A state budget below the table's 2^L states is honoured: the per-action path runs and
/// cuts the chosen action's enumeration (no exact cost) where the table would have
/// evaluated all 64 states.
#[test]
fn a_state_budget_below_the_table_keeps_the_per_action_path() {
    let problem = paper_problem();
    let options = PlanOptions {
        epsilon: 0.0,
        ..PlanOptions::default()
    };
    let full = plan(&problem, &options, &Cancel::never()).unwrap();
    assert!(full.cost_exact && full.states_evaluated == 64);
    let uncertain = full.uncertain_links;
    assert!(uncertain >= 2, "the paper team has uncertain links");
    // Half the chosen action's 2^k states: below the table's 64 as well.
    let tight = PlanOptions {
        state_budget: 1 << (uncertain - 1),
        ..options
    };
    let cut = plan(&problem, &tight, &Cancel::never()).unwrap();
    assert!(
        !cut.cost_exact,
        "{} of {} states",
        tight.state_budget,
        1 << uncertain
    );
    assert!(cut.cost_lower < cut.cost_upper);
    assert!(cut.cost_lower <= full.expected_cost && full.expected_cost <= cut.cost_upper);
}

/// The range model's Jacobians follow the predicted means, so each action is evaluated on
/// its own (no table): the state count is not the table's single 2^L.
#[test]
fn range_model_plans_without_the_table() {
    let mut problem = paper_problem();
    problem.model = MeasurementModel::Range {
        noise_variance: 0.03,
    };
    let options = PlanOptions {
        method: Method::Exact,
        ..PlanOptions::default()
    };
    let p = plan(&problem, &options, &Cancel::never()).unwrap();
    assert_ne!(p.states_evaluated, 64);
}
