//! The bound tree over uncertain links (`bound_tree.rs`) against brute force: its interval
//! contains the exact expectation however it is cut, its root bounds (the variational lower
//! bound, the sequential fixed-gain upper bound) bracket it and are no looser than Jensen and
//! the no-link cost, and fully expanded it is exact.

use crate::support::{
    brute_force, brute_force_team, correlate, dense_links, link_jacobians, models, team,
};
use clamp_domain::belief::{Role, TeamBelief};
use clamp_domain::cancel::Cancel;
use clamp_domain::ekf::predicted_covariance;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    CostEstimate, PredictedPrior, StateOptions, expected_cost, expected_cost_below, possible_links,
};
use nalgebra::Matrix2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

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
        &link_jacobians(t, model),
        probs,
        options,
        &Cancel::never(),
    )
    .unwrap()
}

#[test]
fn root_bounds_bracket_the_exact_expectation() {
    // Budget 1: the root only, i.e. the closed-form lower and upper bounds.
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    for case in 0..40 {
        let t = random_team(&mut rng);
        let probs = random_probabilities(&mut rng, 9);
        for model in models() {
            let brute = brute_force_team(&t, &model, &probs);
            let est = estimate(
                &t,
                &model,
                &probs,
                &StateOptions {
                    epsilon: 0.0,
                    delta: 0.0,
                    state_budget: 1,
                    screen: false,
                    stop_at: None,
                    threads: 1,
                    interval_tolerance: 0.0,
                },
            );
            assert_eq!(est.states_evaluated, 1);
            assert!(!est.exact);
            let slack = 1e-12 * brute;
            assert!(
                est.lower <= brute + slack,
                "case {case} {model:?}: lower {} > exact {brute}",
                est.lower
            );
            assert!(
                brute <= est.upper + slack,
                "case {case} {model:?}: upper {} < exact {brute}",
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
            let brute = brute_force_team(&t, &model, &probs);
            let options = StateOptions {
                epsilon: [0.0, 1e-3, 0.05][case % 3],
                delta: [0.0, 1e-3, 1e-2][case % 3],
                state_budget: rng.random_range(3..60),
                screen: false,
                stop_at: None,
                threads: 1,
                interval_tolerance: 0.0,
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
            let brute = brute_force_team(&t, &model, &probs);
            let est = estimate(
                &t,
                &model,
                &probs,
                &StateOptions {
                    epsilon: 0.0,
                    delta: 1e-300,
                    state_budget: usize::MAX,
                    screen: false,
                    stop_at: None,
                    threads: 1,
                    interval_tolerance: 0.0,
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
    let brute = brute_force_team(&t, &model, &probs);
    let prior = PredictedPrior::new(predicted_covariance(&t), t.leaders());
    let options = StateOptions {
        epsilon: 0.0,
        delta: 1e-6,
        state_budget: 4096,
        screen: false,
        stop_at: None,
        threads: 1,
        interval_tolerance: 0.0,
    };
    let jac = link_jacobians(&t, &model);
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

/// A team drawn with varied scales: 4 robots (1–3 leaders), 2 anchors, prior variance
/// 0.01–2 m², correlations, so the information matrices range from well to badly conditioned.
fn varied_team(rng: &mut ChaCha8Rng) -> TeamBelief {
    let leaders = rng.random_range(1..=3);
    let robots: Vec<(f64, f64, Role)> = (0..4)
        .map(|i| {
            let role = if i < leaders {
                Role::Leader
            } else {
                Role::Follower
            };
            (
                rng.random_range(-5.0..5.0),
                rng.random_range(-5.0..5.0),
                role,
            )
        })
        .collect();
    let anchors: Vec<(f64, f64)> = (0..2)
        .map(|_| (rng.random_range(-5.0..5.0), rng.random_range(-5.0..5.0)))
        .collect();
    let variance = 10f64.powf(rng.random_range(-2.0..0.3));
    let mut t = team(&robots, &anchors, variance, 0.04);
    correlate(&mut t, 0.3 * variance.sqrt() * rng.random::<f64>());
    t
}

/// Twelve of the fourteen links uncertain (4096 states by brute force), the other two
/// certain, with noise from precise to poor: the root interval brackets the exact value, its
/// lower bound is at least the Jensen value and its upper bound at most the no-link cost
/// (both computed here from dense matrices, independently of the crate).
#[test]
fn root_bounds_bracket_brute_force_on_varied_teams_and_beat_jensen() {
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    for case in 0..24 {
        let t = varied_team(&mut rng);
        let noise = 10f64.powf(rng.random_range(-2.5..0.0));
        let model = if case % 2 == 0 {
            MeasurementModel::RelativePosition {
                noise: Matrix2::new(noise, 0.3 * noise, 0.3 * noise, 1.5 * noise),
            }
        } else {
            MeasurementModel::Range {
                noise_variance: noise,
            }
        };
        let mut probs = random_probabilities(&mut rng, 14);
        probs[case % 14] = 1.0;
        probs[(case + 5) % 14] = 0.0;
        let brute = brute_force_team(&t, &model, &probs);
        let est = estimate(
            &t,
            &model,
            &probs,
            &StateOptions {
                epsilon: 0.0,
                delta: 1e-3,
                state_budget: 1,
                screen: false,
                stop_at: None,
                threads: 1,
                interval_tolerance: 0.0,
            },
        );
        let slack = 1e-11 * brute;
        assert!(
            est.lower <= brute + slack && brute <= est.upper + slack,
            "case {case} {model:?}: {brute} ∉ [{}, {}]",
            est.lower,
            est.upper
        );
        // Independent Jensen value and no-link cost from the dense Hᵀ R⁻¹ H.
        let prior = predicted_covariance(&t);
        let mut mean_information = prior.clone().try_inverse().unwrap();
        for ((h, r), &p) in dense_links(&t, &model).iter().zip(&probs) {
            mean_information += h.transpose() * r.clone().try_inverse().unwrap() * h * p;
        }
        let leader_trace = |p: &nalgebra::DMatrix<f64>| -> f64 {
            t.leaders()
                .map(|i| p[(2 * i, 2 * i)] + p[(2 * i + 1, 2 * i + 1)])
                .sum()
        };
        let jensen = leader_trace(&mean_information.try_inverse().unwrap());
        let no_link = leader_trace(&prior);
        assert!(
            est.lower >= jensen * (1.0 - 1e-12),
            "case {case}: lower {} below Jensen {jensen}",
            est.lower
        );
        assert!(
            est.upper <= no_link * (1.0 + 1e-12),
            "case {case}: upper {} above the no-link cost {no_link}",
            est.upper
        );
    }
}

/// Two threads price each split's two children at once; the tree, its nodes and its
/// answer are the same as on one (16 robots: d = 32, where the refinement splits).
#[test]
fn a_refinement_on_two_threads_equals_one_on_one() {
    let mut rng = ChaCha8Rng::seed_from_u64(23);
    let robots: Vec<(f64, f64, Role)> = (0..16)
        .map(|i| {
            let role = if i % 5 == 0 {
                Role::Leader
            } else {
                Role::Follower
            };
            (
                2.5 * (i % 4) as f64 + rng.random_range(-0.5..0.5),
                2.5 * (i / 4) as f64 + rng.random_range(-0.5..0.5),
                role,
            )
        })
        .collect();
    let mut t = team(&robots, &[(-2.0, 0.0), (10.0, 3.0)], 0.3, 0.04);
    correlate(&mut t, 0.02);
    let links = link_jacobians(&t, &models()[0]).len();
    for model in models() {
        let probs = random_probabilities(&mut rng, links);
        let options = |threads| StateOptions {
            epsilon: 1e-9,
            delta: 1e-6,
            state_budget: 121,
            screen: false,
            stop_at: None,
            threads,
            interval_tolerance: 0.0,
        };
        let one = estimate(&t, &model, &probs, &options(1));
        assert!(one.states_evaluated > 60, "{model:?}: the tree split");
        assert_eq!(estimate(&t, &model, &probs, &options(2)), one, "{model:?}");
    }
}

/// A refinement to `delta` within `state_budget` nodes: no ε-links, no time limit, one
/// thread, no interval tolerance.
fn refinement(delta: f64, state_budget: usize) -> StateOptions {
    StateOptions {
        epsilon: 0.0,
        delta,
        state_budget,
        screen: false,
        stop_at: None,
        threads: 1,
        interval_tolerance: 0.0,
    }
}

/// `est`'s interval contains `brute` (to rounding) and its estimate lies inside it.
fn assert_brackets(est: &CostEstimate, brute: f64, what: &str) {
    let slack = 1e-11 * brute;
    assert!(
        est.lower <= brute + slack && brute <= est.upper + slack,
        "{what}: {brute} ∉ [{}, {}]",
        est.lower,
        est.upper
    );
    assert!(
        est.lower <= est.expected && est.expected <= est.upper,
        "{what}"
    );
}

/// With several leaders the refinement grows one tree per leader, each bounding its own
/// trace, the trees sharing one budget: at every budget the summed interval contains the
/// brute-force expectation (varied teams with one to three leaders, both models).
#[test]
fn per_leader_trees_contain_the_exact_expectation_at_every_budget() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    for case in 0..6 {
        let t = varied_team(&mut rng);
        let model = models()[case % 2];
        let probs = random_probabilities(&mut rng, 14);
        let brute = brute_force_team(&t, &model, &probs);
        let mut widths = Vec::new();
        for budget in [8, 64, 1024] {
            let est = estimate(&t, &model, &probs, &refinement(1e-9, budget));
            assert_brackets(&est, brute, &format!("case {case}, budget {budget}"));
            widths.push(est.upper - est.lower);
        }
        // The trees refine: 1024 nodes close most of the width (2^14 states each).
        assert!(
            widths[2] <= 1e-2 * widths[0].max(1e-12 * brute),
            "case {case}: {widths:?} at {brute}"
        );
    }
}

/// A chain of eight robots (leaders at both ends) with links only between neighbours. With a
/// loose tolerance (50 %) each leader's local tree holds the three robots within two links of
/// it, and the links beyond enter its bounds in closed form (Jensen below, the sequential
/// bound above): the summed interval contains the brute-force expectation at every budget
/// and, with links outside every local tree, is never claimed exact, even expanded
/// completely. With no tolerance the links outside cost more than the target allows,
/// so each neighbourhood grows to the whole team, and the expanded trees are exact.
#[test]
fn local_trees_bound_the_links_outside_their_neighbourhood() {
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let robots: Vec<(f64, f64, Role)> = (0..8)
        .map(|i| {
            let role = if i == 0 || i == 7 {
                Role::Leader
            } else {
                Role::Follower
            };
            (4.0 * i as f64, rng.random_range(-0.5..0.5), role)
        })
        .collect();
    let anchors = [(-3.0, 0.0), (31.0, 0.0)];
    for model in models() {
        let mut t = team(&robots, &anchors, 0.2, 0.04);
        correlate(&mut t, 0.05);
        let specs = possible_links(8, 2);
        // Neighbours and each end robot's anchor uncertain, every other link absent.
        let probs: Vec<f64> = specs
            .iter()
            .map(|s| {
                let neighbours = s.b == s.a + 1 && s.b < 8;
                let anchor = (s.a == 0 && s.b == 8) || (s.a == 7 && s.b == 9);
                if neighbours || anchor {
                    rng.random_range(0.1..0.9)
                } else {
                    0.0
                }
            })
            .collect();
        let uncertain: Vec<usize> = (0..probs.len()).filter(|&l| probs[l] > 0.0).collect();
        let dense = dense_links(&t, &model);
        let brute = brute_force(
            &predicted_covariance(&t),
            &[0, 7],
            &uncertain
                .iter()
                .map(|&l| dense[l].clone())
                .collect::<Vec<_>>(),
            &uncertain.iter().map(|&l| probs[l]).collect::<Vec<_>>(),
        );
        // δ = 1e-15 is a target below rounding: the trees expand completely (δ = 0 would
        // enumerate the 512 states instead), 4096 nodes being enough for two trees of the
        // nine links (2 × 1023 nodes).
        let delta = 1e-15;
        for budget in [8, 64, 4096] {
            let loose = StateOptions {
                interval_tolerance: 0.5,
                ..refinement(delta, budget)
            };
            let est = estimate(&t, &model, &probs, &loose);
            assert_brackets(&est, brute, &format!("{model:?}, budget {budget}"));
            assert!(!est.exact, "{model:?}: local trees bound the outside links");
        }
        let whole = estimate(&t, &model, &probs, &refinement(delta, 4096));
        assert!(
            whole.exact,
            "{model:?}: the neighbourhoods grew to the team"
        );
        assert!(
            (whole.expected - brute).abs() <= 1e-12 * brute,
            "{model:?}: {} against {brute}",
            whole.expected
        );
    }
}
