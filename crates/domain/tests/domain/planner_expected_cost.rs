//! The expectation over link states (eq. 20): closed forms, brute force, bounds.

use crate::support::{brute_force_team, correlate, link_jacobians, models, team};
use clamp_domain::belief::Role;
use clamp_domain::cancel::Cancel;
use clamp_domain::ekf::predicted_covariance;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{PredictedPrior, StateOptions, expected_cost};
use nalgebra::{Matrix2, Vector2};

const NO_CUT: StateOptions = StateOptions {
    epsilon: 0.0,
    delta: 0.0,
    state_budget: usize::MAX,
    screen: false,
    stop_at: None,
    threads: 1,
    interval_tolerance: 0.0,
};

/// 1 leader (robot 0), 1 follower (robot 1), 1 anchor, linear model, independent isotropic
/// priors: the x and y axes decouple and each is a 2×2 information matrix over
/// (leader, follower). Worked out here with scalar algebra.
#[test]
fn one_leader_one_follower_one_anchor_matches_closed_form_linear() {
    let (s0, s1, q, r) = (0.3, 0.2, 0.04, 0.05);
    let mut t = team(
        &[(0.0, 3.0, Role::Leader), (3.0, 5.0, Role::Follower)],
        &[(0.0, 0.0)],
        0.0,
        q,
    );
    t.covariance[(0, 0)] = s0;
    t.covariance[(1, 1)] = s0;
    t.covariance[(2, 2)] = s1;
    t.covariance[(3, 3)] = s1;
    let model = MeasurementModel::RelativePosition {
        noise: Matrix2::identity() * r,
    };
    // Links in planner order: (0,1) leader–follower, (0,2) leader–anchor, (1,2) follower–anchor.
    let probs = [0.7, 0.4, 0.9];
    let (v0, v1) = (s0 + q, s1 + q);
    let mut closed = 0.0;
    for state in 0..8u32 {
        let on = |l: u32| state >> l & 1 == 1;
        let (lf, la, fa) = (on(0), on(1), on(2));
        let ind = |b: bool| if b { 1.0 / r } else { 0.0 };
        let y00 = 1.0 / v0 + ind(la) + ind(lf);
        let y11 = 1.0 / v1 + ind(fa) + ind(lf);
        let y01 = -ind(lf);
        let leader_var = y11 / (y00 * y11 - y01 * y01);
        let mass: f64 = (0..3)
            .map(|l| {
                if on(l) {
                    probs[l as usize]
                } else {
                    1.0 - probs[l as usize]
                }
            })
            .product();
        closed += mass * 2.0 * leader_var;
    }
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let est = expected_cost(
        &prior,
        &link_jacobians(&t, &model),
        &probs,
        &NO_CUT,
        &Cancel::never(),
    )
    .unwrap();
    assert!(est.exact);
    assert_eq!(est.states_evaluated, 8);
    assert!(
        (est.expected - closed).abs() < 1e-12,
        "{} vs {closed}",
        est.expected
    );
    assert!(est.lower <= closed + 1e-12 && closed <= est.upper + 1e-12);
}

/// Same team, range model: leader (0,3) sees the anchor along y, the follower (3,5) sees
/// the anchor along (3,5)/√34 and the leader along (−3,−2)/√13. Only the leader–anchor
/// link is uncertain here, the others are fixed absent, so the closed form is scalar.
#[test]
fn range_model_leader_anchor_link_matches_closed_form() {
    let (s0, q, r) = (0.3, 0.04, 0.02);
    let t = team(
        &[(0.0, 3.0, Role::Leader), (3.0, 5.0, Role::Follower)],
        &[(0.0, 0.0)],
        s0,
        q,
    );
    let model = MeasurementModel::Range { noise_variance: r };
    let p = 0.35;
    let v = s0 + q;
    // Direction (0,1): only the leader's y variance shrinks, to 1/(1/v + 1/r).
    let closed = (1.0 - p) * 2.0 * v + p * (v + 1.0 / (1.0 / v + 1.0 / r));
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let est = expected_cost(
        &prior,
        &link_jacobians(&t, &model),
        &[0.0, p, 0.0],
        &NO_CUT,
        &Cancel::never(),
    )
    .unwrap();
    assert!(
        (est.expected - closed).abs() < 1e-12,
        "{} vs {closed}",
        est.expected
    );
}

fn correlated_case(model: &MeasurementModel) -> (clamp_domain::belief::TeamBelief, Vec<f64>) {
    let mut t = team(
        &[
            (0.0, 3.0, Role::Leader),
            (3.0, 5.0, Role::Follower),
            (4.0, 2.0, Role::Leader),
        ],
        &[(0.0, 0.0), (5.0, 5.0)],
        0.1,
        0.04,
    );
    correlate(&mut t, 0.05);
    let _ = model;
    // 3 robots, 2 anchors: 3 + 6 = 9 links.
    let probs = vec![0.3, 0.55, 0.92, 0.08, 0.5, 0.71, 0.2, 0.97, 0.64];
    (t, probs)
}

#[test]
fn full_enumeration_equals_brute_force_when_nothing_is_cut() {
    for model in models() {
        let (t, probs) = correlated_case(&model);
        let brute = brute_force_team(&t, &model, &probs);
        let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
        let est = expected_cost(
            &prior,
            &link_jacobians(&t, &model),
            &probs,
            &NO_CUT,
            &Cancel::never(),
        )
        .unwrap();
        assert!(est.exact);
        assert_eq!(est.states_evaluated, 512);
        assert!(
            (est.expected - brute).abs() <= 1e-12,
            "{model:?}: {} vs {brute}",
            est.expected
        );
        assert!((est.lower - brute).abs() <= 1e-12 && (est.upper - brute).abs() <= 1e-12);
    }
}

#[test]
fn interval_contains_brute_force_when_states_are_cut() {
    for model in models() {
        let (t, probs) = correlated_case(&model);
        let brute = brute_force_team(&t, &model, &probs);
        let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
        for (epsilon, delta, budget) in [
            (0.0, 0.0, 20),
            (0.0, 0.05, 10_000),
            (0.1, 0.0, 7),
            (0.25, 0.0, 3),
        ] {
            let options = StateOptions {
                epsilon,
                delta,
                state_budget: budget,
                screen: false,
                stop_at: None,
                threads: 1,
                interval_tolerance: 0.0,
            };
            let est = expected_cost(
                &prior,
                &link_jacobians(&t, &model),
                &probs,
                &options,
                &Cancel::never(),
            )
            .unwrap();
            assert!(
                est.lower <= brute && brute <= est.upper,
                "{model:?} {options:?}: {brute} ∉ [{}, {}]",
                est.lower,
                est.upper
            );
            assert!(est.lower <= est.expected && est.expected <= est.upper);
            assert!(
                est.upper - est.lower > 0.0,
                "something was cut, the interval has width"
            );
            assert!(est.states_evaluated <= budget as u64);
        }
    }
}

#[test]
fn epsilon_fixing_keeps_the_neglected_mass_inside_the_interval() {
    let model = models()[0];
    let (t, mut probs) = correlated_case(&model);
    probs[2] = 1.0 - 1e-6;
    probs[3] = 1e-6;
    let brute = brute_force_team(&t, &model, &probs);
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let options = StateOptions {
        epsilon: 1e-3,
        delta: 0.0,
        state_budget: usize::MAX,
        screen: false,
        stop_at: None,
        threads: 1,
        interval_tolerance: 0.0,
    };
    let est = expected_cost(
        &prior,
        &link_jacobians(&t, &model),
        &probs,
        &options,
        &Cancel::never(),
    )
    .unwrap();
    assert_eq!(est.uncertain_links, 7);
    assert_eq!(est.states_evaluated, 128);
    assert!(est.unexplored_mass > 1.9e-6 && est.unexplored_mass < 2.1e-6);
    assert!(est.lower <= brute && brute <= est.upper);
}

#[test]
fn more_links_never_increase_a_states_cost() {
    for model in models() {
        let (t, _) = correlated_case(&model);
        let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
        let jac = link_jacobians(&t, &model);
        let mut previous = f64::INFINITY;
        for k in 0..=jac.len() {
            let cost = prior.cost(jac.iter().take(k)).unwrap();
            assert!(cost <= previous + 1e-15);
            previous = cost;
        }
    }
}

#[test]
fn coinciding_range_means_carry_no_information() {
    let model = MeasurementModel::Range {
        noise_variance: 0.03,
    };
    let j = model.jacobian(0, Some(1), Vector2::new(1.0, 1.0), Vector2::new(1.0, 1.0));
    assert_eq!(j.rows, 0);
}

/// The depth-first walk over all 2^k states (δ = 0 and a budget that fits them) stops at a
/// passed deadline instead of running on: 18 uncertain links, 262,144 states.
#[test]
fn full_enumeration_stops_at_a_passed_deadline() {
    let t = team(
        &[
            (0.0, 3.0, Role::Leader),
            (3.0, 5.0, Role::Follower),
            (4.0, 2.0, Role::Follower),
            (1.0, 1.0, Role::Leader),
        ],
        &[(0.0, 0.0), (5.0, 5.0), (2.0, 6.0)],
        0.1,
        0.04,
    );
    let model = MeasurementModel::RelativePosition {
        noise: Matrix2::identity() * 0.05,
    };
    let jacobians = link_jacobians(&t, &model);
    assert_eq!(jacobians.len(), 18);
    let probs = vec![0.5; 18];
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let late = Cancel::with_deadline(std::time::Instant::now());
    let stopped = expected_cost(&prior, &jacobians, &probs, &NO_CUT, &late);
    assert_eq!(
        stopped,
        Err(clamp_domain::planner::PlanError::Interrupted(
            clamp_domain::cancel::Interrupted::DeadlineExceeded
        ))
    );
}
