//! plan(): policies, ties, search, cancellation; and the EKF against a textbook KF.

use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::time::{Duration, Instant};

use crate::support::{correlate, team};
use clamp_domain::belief::Role;
use clamp_domain::cancel::{Cancel, Interrupted};
use clamp_domain::ekf::{self, Measurement};
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    PlanError, PlanOptions, PlanningProblem, Policy, TieBreak, default_follower_actions, plan,
};
use clamp_domain::table1;
use nalgebra::{DMatrix, DVector, Matrix2, Vector2};

fn paper_problem(variance: f64, model: MeasurementModel) -> PlanningProblem {
    let mut problem = table1::problem(variance, model);
    problem.team.robots[0].control = Vector2::new(0.7, 0.7);
    problem
}

fn linear() -> MeasurementModel {
    MeasurementModel::RelativePosition {
        noise: Matrix2::identity() * 0.05,
    }
}

fn monte_carlo() -> PlanOptions {
    PlanOptions {
        method: Method::MonteCarlo {
            samples: 200,
            seed: 7,
        },
        ..PlanOptions::default()
    }
}

#[test]
fn a_optimality_equals_os_mdp_when_every_link_is_certain() {
    // Tiny uncertainty: every Monte Carlo link probability is exactly 0 or 1.
    for model in [
        linear(),
        MeasurementModel::Range {
            noise_variance: 0.02,
        },
    ] {
        let mut problem = paper_problem(1e-8, model);
        // Off the lattice of distances the 1 m moves reach (e.g. exactly 5 m), so that
        // every link under every joint action is certain.
        problem.range = 5.05;
        for r in &mut problem.team.robots {
            r.motion_noise = Matrix2::identity() * 1e-8;
        }
        let os = plan(&problem, &monte_carlo(), &Cancel::never()).unwrap();
        assert!(
            os.links
                .iter()
                .all(|l| l.probability == 0.0 || l.probability == 1.0)
        );
        let baseline = PlanOptions {
            policy: Policy::MeanDistance,
            ..PlanOptions::default()
        };
        let ao = plan(&problem, &baseline, &Cancel::never()).unwrap();
        assert_eq!(os.follower_controls, ao.follower_controls);
        assert_eq!(os.expected_cost, ao.expected_cost);
        assert_eq!(os.tied_actions, ao.tied_actions);
    }
}

#[test]
fn paper_team_is_planned_exhaustively_and_exactly_with_both_models() {
    for model in [
        linear(),
        MeasurementModel::Range {
            noise_variance: 0.02,
        },
    ] {
        let problem = paper_problem(0.1, model);
        let options = PlanOptions {
            delta: 0.0,
            ..monte_carlo()
        };
        let p = plan(&problem, &options, &Cancel::never()).unwrap();
        assert!(p.actions_exhaustive);
        assert_eq!(p.actions_evaluated, 25);
        assert!(p.cost_exact);
        assert_eq!(p.links.len(), 6);
        assert_eq!(
            p.follower_controls.iter().map(|c| c.0).collect::<Vec<_>>(),
            vec![1, 2]
        );
        assert!(p.cost_lower <= p.expected_cost && p.expected_cost <= p.cost_upper);
        // The leader's predicted variance trace with no link at all bounds every cost.
        assert!(p.expected_cost > 0.0 && p.expected_cost < 2.0 * (0.1 + 0.04));
    }
}

#[test]
fn first_tie_break_picks_the_first_tied_action_in_enumeration_order() {
    let problem = paper_problem(0.1, linear());
    let options = PlanOptions {
        policy: Policy::MeanDistance,
        ..PlanOptions::default()
    };
    let first = plan(&problem, &options, &Cancel::never()).unwrap();
    assert!(first.tied_actions > 1, "A-optimality ties here");
    // Independent check: with every follower action fixed one at a time, the joint actions
    // before the chosen one in lexicographic order cost strictly more.
    let actions = default_follower_actions();
    let index = |v: Vector2<f64>| actions.iter().position(|a| *a == v).unwrap();
    let chosen = (
        index(first.follower_controls[0].1),
        index(first.follower_controls[1].1),
    );
    for i in 0..5 {
        for j in 0..5 {
            if (i, j) >= chosen {
                continue;
            }
            let mut fixed = problem.clone();
            fixed.follower_actions = vec![actions[i]];
            // Move followers by hand: a single-action set forces the joint (i, j) only when
            // i == j, so use two single-action problems with controls folded into the mean.
            fixed.team.mean[2] += actions[i].x;
            fixed.team.mean[3] += actions[i].y;
            fixed.team.mean[4] += actions[j].x;
            fixed.team.mean[5] += actions[j].y;
            fixed.follower_actions = vec![Vector2::zeros()];
            let c = plan(&fixed, &options, &Cancel::never())
                .unwrap()
                .expected_cost;
            assert!(
                c > first.expected_cost,
                "({i},{j}) costs {c}, not more than the choice"
            );
        }
    }
    let random = |seed| {
        let o = PlanOptions {
            tie_break: TieBreak::Random { seed },
            ..options
        };
        plan(&problem, &o, &Cancel::never()).unwrap()
    };
    let (a, b) = (random(3), random(3));
    assert_eq!(a.follower_controls, b.follower_controls, "seeded");
    assert_eq!(a.expected_cost, first.expected_cost, "a tied action");
}

#[test]
fn search_beyond_the_action_budget_is_reported_and_no_worse_than_all_stay() {
    let mut t = team(
        &[
            (0.0, 3.0, Role::Leader),
            (3.0, 5.0, Role::Follower),
            (4.0, 2.0, Role::Follower),
            (6.0, 6.0, Role::Follower),
            (1.0, 7.0, Role::Follower),
        ],
        &[(0.0, 0.0), (8.0, 0.0)],
        0.1,
        0.04,
    );
    correlate(&mut t, 0.02);
    let problem = PlanningProblem {
        team: t,
        range: 5.0,
        model: linear(),
        follower_actions: default_follower_actions(),
    };
    let exhaustive = plan(&problem, &monte_carlo(), &Cancel::never()).unwrap();
    assert!(exhaustive.actions_exhaustive);
    assert_eq!(exhaustive.actions_evaluated, 625);
    let searched_options = PlanOptions {
        action_budget: 100,
        ..monte_carlo()
    };
    let searched = plan(&problem, &searched_options, &Cancel::never()).unwrap();
    assert!(!searched.actions_exhaustive);
    assert!(searched.actions_evaluated < 625);
    assert!(searched.expected_cost >= exhaustive.expected_cost - 1e-12);
    let mut stay = problem.clone();
    stay.follower_actions = vec![Vector2::zeros()];
    let stay_cost = plan(&stay, &monte_carlo(), &Cancel::never())
        .unwrap()
        .expected_cost;
    assert!(searched.expected_cost <= stay_cost + 1e-12);
}

#[test]
fn cancellation_returns_interrupted() {
    let problem = paper_problem(0.1, linear());
    let flag = Arc::new(AtomicBool::new(true));
    let cancelled = plan(&problem, &monte_carlo(), &Cancel::never().with_flag(flag));
    assert_eq!(
        cancelled,
        Err(PlanError::Interrupted(Interrupted::Cancelled))
    );
    let late = plan(
        &problem,
        &monte_carlo(),
        &Cancel::with_deadline(Instant::now()),
    );
    assert_eq!(
        late,
        Err(PlanError::Interrupted(Interrupted::DeadlineExceeded))
    );
}

#[test]
fn team_without_leader_or_follower_is_rejected() {
    let mut problem = paper_problem(0.1, linear());
    problem.team.robots[0].role = Role::Follower;
    assert_eq!(
        plan(&problem, &monte_carlo(), &Cancel::never()),
        Err(PlanError::NoLeader)
    );
    let mut problem = paper_problem(0.1, linear());
    problem.follower_actions.clear();
    assert_eq!(
        plan(&problem, &monte_carlo(), &Cancel::never()),
        Err(PlanError::NoActions)
    );
}

#[test]
fn ekf_update_matches_textbook_kalman_filter_and_is_symmetric_pd() {
    let mut t = team(
        &[
            (0.0, 3.0, Role::Leader),
            (3.0, 5.0, Role::Follower),
            (4.0, 2.0, Role::Follower),
        ],
        &[(0.0, 0.0)],
        0.1,
        0.04,
    );
    correlate(&mut t, 0.03);
    let controls = [
        Vector2::new(0.5, 0.0),
        Vector2::new(0.0, -1.0),
        Vector2::zeros(),
    ];
    let model = linear();
    let measurements = [
        Measurement {
            a: 0,
            b: 1,
            value: Vector2::new(-2.4, -1.1),
        },
        Measurement {
            a: 0,
            b: 3,
            value: Vector2::new(0.6, 3.1),
        },
        Measurement {
            a: 2,
            b: 3,
            value: Vector2::new(3.9, 2.2),
        },
    ];
    // Textbook KF, written out densely.
    let mut x = t.mean.clone();
    let mut p = t.covariance.clone();
    for (i, u) in controls.iter().enumerate() {
        x[2 * i] += u.x;
        x[2 * i + 1] += u.y;
        p[(2 * i, 2 * i)] += 0.04;
        p[(2 * i + 1, 2 * i + 1)] += 0.04;
    }
    let mut h = DMatrix::zeros(6, 6);
    let mut z = DVector::zeros(6);
    let anchor = Vector2::new(0.0, 0.0);
    for (k, m) in measurements.iter().enumerate() {
        for c in 0..2 {
            h[(2 * k + c, 2 * m.a + c)] = 1.0;
            if m.b < 3 {
                h[(2 * k + c, 2 * m.b + c)] = -1.0;
            }
            z[2 * k + c] = m.value[c] + if m.b < 3 { 0.0 } else { anchor[c] };
        }
    }
    let r = DMatrix::identity(6, 6) * 0.05;
    let s = &h * &p * h.transpose() + &r;
    let k = &p * h.transpose() * s.try_inverse().unwrap();
    let x_ref = &x + &k * (&z - &h * &x);
    let p_ref = (DMatrix::identity(6, 6) - &k * &h) * &p;

    ekf::predict(&mut t, &controls).unwrap();
    ekf::update(&mut t, &model, &measurements).unwrap();
    assert!((&t.mean - &x_ref).amax() < 1e-12);
    assert!((&t.covariance - &p_ref).amax() < 1e-12);
    assert_eq!(t.covariance, t.covariance.transpose());
    assert!(t.covariance.clone().cholesky().is_some());
}

#[test]
fn ekf_range_update_is_symmetric_pd_and_shrinks_uncertainty() {
    let mut t = team(
        &[(0.0, 3.0, Role::Leader), (3.0, 5.0, Role::Follower)],
        &[(0.0, 0.0)],
        0.1,
        0.04,
    );
    let model = MeasurementModel::Range {
        noise_variance: 0.01,
    };
    let before = t.covariance.trace();
    let m = [
        Measurement {
            a: 0,
            b: 2,
            value: Vector2::new(3.1, 0.0),
        },
        Measurement {
            a: 0,
            b: 1,
            value: Vector2::new(3.5, 0.0),
        },
    ];
    ekf::update(&mut t, &model, &m).unwrap();
    assert_eq!(t.covariance, t.covariance.transpose());
    assert!(t.covariance.clone().cholesky().is_some());
    assert!(t.covariance.trace() < before);
    assert!(
        t.mean[1] > 3.0,
        "the range 3.1 pulls the leader away from the anchor"
    );
}

/// `cost_exact` means nothing was bounded instead of summed. An ε just under ½ fixes every
/// link at its likelier state; the mass of the other states is only bounded, so the interval
/// is wide and the cost is not exact (it used to say exact with a 9× wide interval).
#[test]
fn a_plan_with_epsilon_fixed_links_is_not_called_exact() {
    let problem = paper_problem(0.1, linear());
    let fixed = PlanOptions {
        epsilon: 0.499_999_9,
        ..PlanOptions::default()
    };
    let p = plan(&problem, &fixed, &Cancel::never()).unwrap();
    assert!(p.cost_upper > p.cost_lower * 1.01, "{p:?}");
    assert!(!p.cost_exact, "{p:?}");
    assert!(p.unexplored_mass > 0.0);
    // With nothing fixed the same team is summed exactly.
    let summed = PlanOptions {
        epsilon: 0.0,
        ..PlanOptions::default()
    };
    let p = plan(&problem, &summed, &Cancel::never()).unwrap();
    assert!(p.cost_exact && p.unexplored_mass == 0.0, "{p:?}");
    assert!((p.cost_upper - p.cost_lower).abs() <= 1e-12 * p.cost_upper);
}

/// Two leaders, four followers (625 joint actions, exhaustive) and three anchors on a 3 m grid.
fn grid_problem() -> PlanningProblem {
    let t = team(
        &[
            (0.0, 0.0, Role::Leader),
            (3.0, 0.0, Role::Follower),
            (6.0, 0.0, Role::Follower),
            (0.0, 3.0, Role::Follower),
            (3.0, 3.0, Role::Leader),
            (6.0, 3.0, Role::Follower),
        ],
        &[(0.0, 6.0), (3.0, 6.0), (6.0, 6.0)],
        0.2,
        0.04,
    );
    PlanningProblem {
        team: t,
        range: 5.0,
        model: linear(),
        follower_actions: default_follower_actions(),
    }
}

/// A zero planning-time budget stops the search after its first joint action and the
/// refinement at once: the plan says so, its interval is still an interval around its
/// estimate, and it is no narrower than the unbudgeted plan's.
#[test]
fn an_exhausted_planning_time_budget_answers_the_best_so_far() {
    let problem = grid_problem();
    let full = plan(&problem, &PlanOptions::default(), &Cancel::never()).unwrap();
    assert!(!full.budget_exhausted && full.actions_exhaustive);
    assert_eq!(full.actions_evaluated, 625);
    let rushed = PlanOptions {
        planning_time: Some(Duration::ZERO),
        ..PlanOptions::default()
    };
    let p = plan(&problem, &rushed, &Cancel::never()).unwrap();
    assert!(p.budget_exhausted, "{p:?}");
    assert!(!p.actions_exhaustive, "the search was cut");
    assert!(p.actions_evaluated < 625, "{}", p.actions_evaluated);
    assert_eq!(p.follower_controls.len(), 4);
    assert!(
        p.cost_lower <= p.expected_cost && p.expected_cost <= p.cost_upper,
        "{p:?}"
    );
    assert!(p.cost_upper - p.cost_lower >= full.cost_upper - full.cost_lower);
}

/// When the search spends the whole budget, the chosen action's refinement prices one root
/// over the whole team (one node), not a problem per leader (six here), and stops; the
/// interval is still rigorous, so it contains the refined plan's.
#[test]
fn a_budget_spent_by_the_search_leaves_one_root_to_price() {
    let robots: Vec<(f64, f64, Role)> = (0..9)
        .map(|i| {
            let role = if i % 4 == 0 {
                Role::Follower
            } else {
                Role::Leader
            };
            (3.0 * (i % 3) as f64, 3.0 * (i / 3) as f64, role)
        })
        .collect();
    let mut t = team(&robots, &[(-2.0, 0.0), (8.0, 4.0)], 0.3, 0.04);
    correlate(&mut t, 0.02);
    let problem = PlanningProblem {
        team: t,
        range: 5.0,
        model: linear(),
        follower_actions: default_follower_actions(),
    };
    let full = plan(&problem, &PlanOptions::default(), &Cancel::never()).unwrap();
    assert!(
        full.uncertain_links > 12,
        "the chosen action has a bound tree"
    );
    let rushed = PlanOptions {
        planning_time: Some(Duration::ZERO),
        ..PlanOptions::default()
    };
    let p = plan(&problem, &rushed, &Cancel::never()).unwrap();
    assert!(p.budget_exhausted, "{p:?}");
    assert_eq!(p.actions_evaluated, 1, "{p:?}");
    // The one action's screening stopped at Jensen's pre-check (no node).
    assert_eq!(p.states_evaluated, 1, "one root: {p:?}");
    assert!(!p.cost_exact);
    assert!(p.cost_lower <= p.expected_cost && p.expected_cost <= p.cost_upper);
    if p.follower_controls == full.follower_controls {
        assert!(p.cost_lower <= full.cost_lower && full.cost_upper <= p.cost_upper);
    }
}

/// A budget that does not run out changes nothing.
#[test]
fn an_ample_planning_time_budget_gives_the_unbudgeted_plan() {
    let problem = grid_problem();
    let full = plan(&problem, &PlanOptions::default(), &Cancel::never()).unwrap();
    let ample = PlanOptions {
        planning_time: Some(Duration::from_secs(3600)),
        ..PlanOptions::default()
    };
    assert_eq!(plan(&problem, &ample, &Cancel::never()).unwrap(), full);
}

/// A plan on two threads is the plan on one, field by field: sixteen robots (d = 32, 14
/// leaders), whose chosen action's interval is refined by a bound tree that splits.
#[test]
fn a_plan_on_two_threads_equals_the_plan_on_one() {
    let robots: Vec<(f64, f64, Role)> = (0..16)
        .map(|i| {
            let role = if i % 8 == 0 {
                Role::Follower
            } else {
                Role::Leader
            };
            let wobble = 0.4 * ((i * 7 % 5) as f64 - 2.0) / 2.0;
            (
                3.0 * (i % 4) as f64 + wobble,
                3.0 * (i / 4) as f64 - wobble,
                role,
            )
        })
        .collect();
    let mut t = team(&robots, &[(-2.0, 0.0), (11.0, 4.0)], 0.3, 0.04);
    correlate(&mut t, 0.02);
    for model in [
        linear(),
        MeasurementModel::Range {
            noise_variance: 0.01,
        },
    ] {
        let problem = PlanningProblem {
            team: t.clone(),
            range: 5.0,
            model,
            // Two followers: 25 joint actions, searched exhaustively.
            follower_actions: default_follower_actions(),
        };
        // Monte Carlo links: cheap to predict in a debug build, and uncertain.
        let options = |threads| PlanOptions {
            delta: 1e-6,
            state_budget: 101,
            threads,
            ..monte_carlo()
        };
        let one = plan(&problem, &options(1), &Cancel::never()).unwrap();
        assert!(
            one.uncertain_links > 6,
            "{model:?}: the tree refines the plan"
        );
        let two = plan(&problem, &options(2), &Cancel::never()).unwrap();
        assert_eq!(two, one, "{model:?}");
    }
}
