//! The bound tree over uncertain links (`bound_tree.rs`) against brute force: its interval
//! contains the exact expectation however it is cut, its root bounds (Jensen below, the
//! monotone chains above) bracket it, and fully expanded it is exact.

mod planner_support;

use clamp_planner::belief::{Role, TeamBelief};
use clamp_planner::cancel::Cancel;
use clamp_planner::ekf::predicted_covariance;
use clamp_planner::measurement::{LinkJacobian, MeasurementModel};
use clamp_planner::planner::{
    CostEstimate, PredictedPrior, StateOptions, expected_cost, expected_cost_below, possible_links,
};
use nalgebra::Matrix2;
use planner_support::{brute_force, correlate, dense_h, team};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn models() -> [MeasurementModel; 2] {
    [
        MeasurementModel::RelativePosition {
            noise: Matrix2::new(0.05, 0.01, 0.01, 0.04),
        },
        MeasurementModel::Range {
            noise_variance: 0.03,
        },
    ]
}

/// 3 robots (2 leaders) and 2 anchors at random positions: 9 links, more than the
/// enumeration limit, so a δ > 0 or a small budget goes through the tree.
fn random_team(rng: &mut ChaCha8Rng) -> TeamBelief {
    let mut point = || (rng.random_range(-4.0..4.0), rng.random_range(-4.0..4.0));
    let (r0, r1, r2, a0, a1) = (point(), point(), point(), point(), point());
    let mut t = team(
        &[
            (r0.0, r0.1, Role::Leader),
            (r1.0, r1.1, Role::Follower),
            (r2.0, r2.1, Role::Leader),
        ],
        &[a0, a1],
        0.1 + 0.3 * rng.random::<f64>(),
        0.04,
    );
    correlate(&mut t, 0.03);
    t
}

fn jacobians(t: &TeamBelief, model: &MeasurementModel) -> Vec<LinkJacobian> {
    let n = t.robot_count();
    possible_links(n, t.anchors.len())
        .iter()
        .map(|s| {
            let (b, pb) = if s.b < n {
                (Some(s.b), t.position(s.b))
            } else {
                (None, t.anchors[s.b - n].position)
            };
            model.jacobian(s.a, b, t.position(s.a), pb)
        })
        .collect()
}

fn reference(t: &TeamBelief, model: &MeasurementModel, probs: &[f64]) -> f64 {
    let n = t.robot_count();
    let dense: Vec<_> = possible_links(n, t.anchors.len())
        .iter()
        .map(|s| {
            let (b, pb) = if s.b < n {
                (Some(s.b), t.position(s.b))
            } else {
                (None, t.anchors[s.b - n].position)
            };
            dense_h(model, 2 * n, s.a, t.position(s.a), b, pb)
        })
        .collect();
    let leaders: Vec<usize> = t.leaders().collect();
    brute_force(&predicted_covariance(t), &leaders, &dense, probs)
}

/// Probabilities spread over (0, 1), some near 0 or 1 (as far and near links are).
fn random_probabilities(rng: &mut ChaCha8Rng, count: usize) -> Vec<f64> {
    (0..count)
        .map(|_| match rng.random_range(0..4) {
            0 => rng.random_range(1e-6..0.02),
            1 => rng.random_range(0.98..1.0 - 1e-6),
            _ => rng.random_range(0.02..0.98),
        })
        .collect()
}

fn estimate(
    t: &TeamBelief,
    model: &MeasurementModel,
    probs: &[f64],
    options: &StateOptions,
) -> CostEstimate {
    let prior = PredictedPrior::new(predicted_covariance(t), t.leaders());
    expected_cost(
        &prior,
        &jacobians(t, model),
        probs,
        options,
        &Cancel::never(),
    )
    .unwrap()
}

#[test]
fn root_bounds_bracket_the_exact_expectation() {
    // Budget 1: the root only, i.e. the Jensen lower bound and the chain upper bound.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for case in 0..12 {
        let t = random_team(&mut rng);
        let probs = random_probabilities(&mut rng, 9);
        for model in models() {
            let brute = reference(&t, &model, &probs);
            let est = estimate(
                &t,
                &model,
                &probs,
                &StateOptions {
                    epsilon: 0.0,
                    delta: 0.0,
                    state_budget: 1,
                    screen: false,
                },
            );
            assert_eq!(est.states_evaluated, 1);
            assert!(!est.exact);
            let slack = 1e-12 * brute;
            assert!(
                est.lower <= brute + slack,
                "case {case} {model:?}: Jensen {} > exact {brute}",
                est.lower
            );
            assert!(
                brute <= est.upper + slack,
                "case {case} {model:?}: chain {} < exact {brute}",
                est.upper
            );
        }
    }
}

#[test]
fn cut_trees_contain_the_exact_expectation() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for case in 0..12 {
        let t = random_team(&mut rng);
        let probs = random_probabilities(&mut rng, 9);
        for model in models() {
            let brute = reference(&t, &model, &probs);
            let options = StateOptions {
                epsilon: [0.0, 1e-3, 0.05][case % 3],
                delta: [0.0, 1e-3, 1e-2][case % 3],
                state_budget: rng.random_range(3..60),
                screen: false,
            };
            let est = estimate(&t, &model, &probs, &options);
            let slack = 1e-12 * brute;
            assert!(
                est.lower <= brute + slack && brute <= est.upper + slack,
                "case {case} {model:?} {options:?}: {brute} ∉ [{}, {}]",
                est.lower,
                est.upper
            );
            assert!(est.lower <= est.expected && est.expected <= est.upper);
            assert!(est.states_evaluated <= options.state_budget as u64);
        }
    }
}

#[test]
fn fully_expanded_tree_equals_brute_force() {
    // δ > 0 routes to the tree; a negligible δ and no budget expand it completely.
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..5 {
        let t = random_team(&mut rng);
        let probs = random_probabilities(&mut rng, 9);
        for model in models() {
            let brute = reference(&t, &model, &probs);
            let est = estimate(
                &t,
                &model,
                &probs,
                &StateOptions {
                    epsilon: 0.0,
                    delta: 1e-300,
                    state_budget: usize::MAX,
                    screen: false,
                },
            );
            assert!(est.exact, "{model:?}");
            assert!(est.states_evaluated > 1);
            assert!(
                (est.expected - brute).abs() <= 1e-12 * brute.max(1.0),
                "{model:?}: {} vs {brute}",
                est.expected
            );
            assert!((est.upper - est.lower).abs() <= 1e-12 * brute.max(1.0));
        }
    }
}

#[test]
fn a_pruned_estimate_is_beyond_its_bar_and_still_rigorous() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let t = random_team(&mut rng);
    let probs = random_probabilities(&mut rng, 9);
    let model = models()[0];
    let brute = reference(&t, &model, &probs);
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let options = StateOptions {
        epsilon: 0.0,
        delta: 1e-6,
        state_budget: 4096,
        screen: false,
    };
    let jac = jacobians(&t, &model);
    let bar = 0.5 * brute;
    let est =
        expected_cost_below(&prior, &jac, &probs, &options, Some(bar), &Cancel::never()).unwrap();
    assert!(est.pruned);
    assert!(est.lower > bar);
    assert!(est.lower <= brute * (1.0 + 1e-12) && brute <= est.upper * (1.0 + 1e-12));
    let full = expected_cost(&prior, &jac, &probs, &options, &Cancel::never()).unwrap();
    assert!(!full.pruned);
    assert!(full.states_evaluated > est.states_evaluated);
}
