//! plan_horizon(): H = 2 against a brute force written out here, H = 1 against plan(),
//! pruned intervals, determinism, validation and cancellation.

use std::sync::Arc;
use std::sync::OnceLock;
use std::sync::atomic::AtomicBool;
use std::time::Duration;

use crate::support::{dense_h, team};
use clamp_domain::belief::{Role, TeamBelief};
use clamp_domain::cancel::{Cancel, Interrupted};
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{
    HorizonObjective, HorizonOptions, LinkPredictor, PlanError, PlanOptions, PlanningProblem,
    default_follower_actions, plan, plan_horizon, possible_links,
};
use clamp_domain::table1;
use nalgebra::{DMatrix, Matrix2, Vector2};

fn linear() -> MeasurementModel {
    MeasurementModel::RelativePosition {
        noise: Matrix2::identity() * 0.05,
    }
}

fn range_model() -> MeasurementModel {
    MeasurementModel::Range {
        noise_variance: 0.03,
    }
}

/// The exact link probabilities and every link state summed (no ε-fixing).
fn exact_options() -> PlanOptions {
    PlanOptions {
        method: Method::Exact,
        epsilon: 0.0,
        ..PlanOptions::default()
    }
}

fn paper_problem(model: MeasurementModel) -> PlanningProblem {
    let mut problem = table1::problem(0.1, model);
    problem.team.robots[0].control = Vector2::new(0.7, 0.7);
    problem
}

/// Leader r0, follower r1, anchors at (0, 0) and (4, 0): five links, 32 states, 5 actions.
fn small_problem(model: MeasurementModel) -> PlanningProblem {
    let mut t = team(
        &[(1.0, 1.0, Role::Leader), (3.5, 2.0, Role::Follower)],
        &[(0.0, 0.0), (4.0, 0.0)],
        0.2,
        0.04,
    );
    t.robots[0].control = Vector2::new(0.6, 0.8);
    PlanningProblem {
        team: t,
        range: 3.0,
        model,
        follower_actions: default_follower_actions(),
    }
}

/// Leader `steps` times the leader's own control (every team here has one leader).
fn leader_steps(problem: &PlanningProblem, steps: usize) -> Vec<Vec<Vector2<f64>>> {
    let leader = problem.team.leaders().next().unwrap();
    vec![vec![problem.team.robots[leader].control]; steps]
}

// ---- The brute force: plain matrices, every action, every state. ----

/// Every joint action in lexicographic order (last follower fastest).
fn joints(followers: usize, actions: usize) -> Vec<Vec<usize>> {
    let mut out = vec![vec![]];
    for _ in 0..followers {
        out = out
            .into_iter()
            .flat_map(|prefix| {
                (0..actions).map(move |a| {
                    let mut j = prefix.clone();
                    j.push(a);
                    j
                })
            })
            .collect();
    }
    out
}

/// Each robot's move under `joint`: a follower its action, a leader its `control`.
fn moves(t: &TeamBelief, actions: &[Vector2<f64>], joint: &[usize]) -> Vec<Vector2<f64>> {
    let mut f = 0;
    t.robots
        .iter()
        .map(|r| match r.role {
            Role::Leader => r.control,
            Role::Follower => {
                f += 1;
                actions[joint[f - 1]]
            }
        })
        .collect()
}

/// P + blockdiag(Qᵢ), written out.
fn predict_covariance(t: &TeamBelief) -> DMatrix<f64> {
    let mut p = t.covariance.clone();
    for (i, r) in t.robots.iter().enumerate() {
        for a in 0..2 {
            for b in 0..2 {
                p[(2 * i + a, 2 * i + b)] += r.motion_noise[(a, b)];
            }
        }
    }
    p
}

/// (H, R) of every possible link at the means `mean` (2n entries).
fn links_at(
    t: &TeamBelief,
    model: &MeasurementModel,
    mean: &[Vector2<f64>],
) -> Vec<(DMatrix<f64>, DMatrix<f64>)> {
    let n = t.robot_count();
    possible_links(n, t.anchors.len())
        .iter()
        .map(|s| {
            let (b, pb) = if s.b < n {
                (Some(s.b), mean[s.b])
            } else {
                (None, t.anchors[s.b - n].position)
            };
            dense_h(model, 2 * n, s.a, mean[s.a], b, pb)
        })
        .collect()
}

/// The prior's information P⁻¹ and each link's Hᵀ R⁻¹ H (computed once per joint action).
fn informations(
    prior: &DMatrix<f64>,
    links: &[(DMatrix<f64>, DMatrix<f64>)],
) -> (DMatrix<f64>, Vec<DMatrix<f64>>) {
    let y = prior.clone().try_inverse().expect("prior invertible");
    let per_link = links
        .iter()
        .map(|(h, r)| h.transpose() * r.clone().try_inverse().unwrap() * h)
        .collect();
    (y, per_link)
}

/// (P⁻¹ + Σ_{present} Hᵀ R⁻¹ H)⁻¹ from [`informations`].
fn posterior(information: &(DMatrix<f64>, Vec<DMatrix<f64>>), state: usize) -> DMatrix<f64> {
    let (prior, per_link) = information;
    let mut y = prior.clone();
    for (l, info) in per_link.iter().enumerate() {
        if state >> l & 1 == 1 {
            y += info;
        }
    }
    y.try_inverse().expect("posterior invertible")
}

fn leader_trace(t: &TeamBelief, p: &DMatrix<f64>) -> f64 {
    t.leaders()
        .map(|i| p[(2 * i, 2 * i)] + p[(2 * i + 1, 2 * i + 1)])
        .sum()
}

fn mass(probabilities: &[f64], state: usize) -> f64 {
    probabilities
        .iter()
        .enumerate()
        .map(|(l, &p)| if state >> l & 1 == 1 { p } else { 1.0 - p })
        .product()
}

/// One joint action's step from `t`: every robot's predicted mean, the information of the
/// prior and of each possible link there, and the links' probabilities.
struct Step {
    mean: Vec<Vector2<f64>>,
    information: (DMatrix<f64>, Vec<DMatrix<f64>>),
    probabilities: Vec<f64>,
}

/// [`Step`] of every joint action from `t` (its leader's control set), in lexicographic order.
fn steps_from(problem: &PlanningProblem, t: &TeamBelief) -> Vec<Step> {
    let actions = &problem.follower_actions;
    let mut predictor = LinkPredictor::new(
        t,
        problem.model,
        problem.range,
        Method::Exact,
        false,
        actions,
    );
    let prior = predict_covariance(t);
    joints(t.followers().count(), actions.len())
        .iter()
        .map(|joint| {
            let u = moves(t, actions, joint);
            let mean: Vec<Vector2<f64>> =
                (0..t.robot_count()).map(|i| t.position(i) + u[i]).collect();
            let links = links_at(t, &problem.model, &mean);
            let probabilities = predictor
                .joint_outcomes(joint, &Cancel::never())
                .unwrap()
                .1
                .to_vec();
            Step {
                information: informations(&prior, &links),
                mean,
                probabilities,
            }
        })
        .collect()
}

/// Every link state of `step` with non-zero mass: (its mass, its posterior covariance).
fn states_of(step: &Step) -> impl Iterator<Item = (f64, DMatrix<f64>)> + '_ {
    (0..1usize << step.probabilities.len())
        .map(|s| (mass(&step.probabilities, s), s))
        .filter(|&(m, _)| m != 0.0)
        .map(|(m, s)| (m, posterior(&step.information, s)))
}

/// Every joint action's one-step expected cost from `t` (its leader's control set), in
/// lexicographic order.
fn one_step_costs(problem: &PlanningProblem, t: &TeamBelief) -> Vec<f64> {
    steps_from(problem, t)
        .iter()
        .map(|step| states_of(step).map(|(m, p)| m * leader_trace(t, &p)).sum())
        .collect()
}

/// Every first joint action's two-step expected cost Q(a₁) = Σ_s p(s) min_{a₂} E[cost], the
/// means kept at their predicted values; the leader moves `second` at step 2.
fn two_step_costs(problem: &PlanningProblem, second: Vector2<f64>) -> Vec<f64> {
    two_step_costs_of(problem, second, HorizonObjective::FinalTrace)
}

/// [`two_step_costs`] of `objective`: with [`HorizonObjective::SumOfTraces`] each state's
/// trace after the first step is added to the second step's least expected trace.
fn two_step_costs_of(
    problem: &PlanningProblem,
    second: Vector2<f64>,
    objective: HorizonObjective,
) -> Vec<f64> {
    // The paper team's costs are shared by several tests: computed once (a debug build
    // takes tens of seconds for them).
    static PAPER: OnceLock<(Vec<f64>, Vec<f64>)> = OnceLock::new();
    let both = if *problem == paper_problem(linear()) && second == leader_steps(problem, 2)[1][0] {
        PAPER
            .get_or_init(|| two_step_costs_both(problem, second))
            .clone()
    } else {
        two_step_costs_both(problem, second)
    };
    match objective {
        HorizonObjective::FinalTrace => both.0,
        HorizonObjective::SumOfTraces => both.1,
    }
}

/// Every first joint action's two-step cost under both objectives: (final trace, sum).
fn two_step_costs_both(problem: &PlanningProblem, second: Vector2<f64>) -> (Vec<f64>, Vec<f64>) {
    let t = &problem.team;
    steps_from(problem, t)
        .iter()
        .map(|step| {
            let (mut last, mut sum) = (0.0, 0.0);
            for (m, covariance) in states_of(step) {
                let mut next = t.clone();
                for (i, mean) in step.mean.iter().enumerate() {
                    next.mean[2 * i] = mean.x;
                    next.mean[2 * i + 1] = mean.y;
                    if next.robots[i].role == Role::Leader {
                        next.robots[i].control = second;
                    }
                }
                next.covariance = covariance;
                let stage = leader_trace(t, &next.covariance);
                let best = one_step_costs(problem, &next)
                    .into_iter()
                    .fold(f64::INFINITY, f64::min);
                last += m * best;
                sum += m * (stage + best);
            }
            (last, sum)
        })
        .unzip()
}

/// The least cost and the first joint action within 1e-12 relative of it.
fn argmin(costs: &[f64]) -> (usize, f64) {
    let min = costs.iter().copied().fold(f64::INFINITY, f64::min);
    let first = costs
        .iter()
        .position(|&c| (c - min).abs() <= 1e-12 * min.abs())
        .unwrap();
    (first, costs[first])
}

/// The followers' moves of joint action number `index` (lexicographic).
fn controls_of(problem: &PlanningProblem, index: usize) -> Vec<(usize, Vector2<f64>)> {
    let t = &problem.team;
    let actions = &problem.follower_actions;
    let joint = &joints(t.followers().count(), actions.len())[index];
    t.followers()
        .zip(joint)
        .map(|(i, &a)| (i, actions[a]))
        .collect()
}

fn index_of(problem: &PlanningProblem, controls: &[(usize, Vector2<f64>)]) -> usize {
    let k = problem.follower_actions.len();
    controls.iter().fold(0, |acc, (_, u)| {
        acc * k
            + problem
                .follower_actions
                .iter()
                .position(|a| a == u)
                .unwrap()
    })
}

fn close(a: f64, b: f64, relative: f64) -> bool {
    (a - b).abs() <= relative * a.abs().max(b.abs())
}

fn assert_matches_brute_force(problem: &PlanningProblem) {
    assert_matches_brute_force_of(problem, HorizonObjective::FinalTrace);
    assert_matches_brute_force_of(problem, HorizonObjective::SumOfTraces);
}

fn assert_matches_brute_force_of(problem: &PlanningProblem, objective: HorizonObjective) {
    let steps = leader_steps(problem, 2);
    let costs = two_step_costs_of(problem, steps[1][0], objective);
    let (best, cost) = argmin(&costs);
    let p = plan_horizon(
        problem,
        &steps,
        2,
        &exact_options(),
        &HorizonOptions {
            objective,
            ..HorizonOptions::default()
        },
        &Cancel::never(),
    )
    .unwrap();
    assert_eq!(
        p.plan.follower_controls,
        controls_of(problem, best),
        "{costs:?}"
    );
    assert!(
        close(p.plan.expected_cost, cost, 1e-9),
        "{} vs brute force {cost}",
        p.plan.expected_cost
    );
    assert!(p.plan.cost_exact, "{p:?}");
    assert!(p.plan.cost_lower <= p.plan.expected_cost && p.plan.expected_cost <= p.plan.cost_upper);
    assert!(close(p.plan.cost_lower, cost, 1e-9) && close(p.plan.cost_upper, cost, 1e-9));
    // The look-ahead is not the one-step answer in disguise: a different cost.
    let one = plan(problem, &exact_options(), &Cancel::never()).unwrap();
    assert!(!close(one.expected_cost, p.plan.expected_cost, 1e-6));
}

#[test]
fn h2_matches_the_brute_force_on_the_paper_team() {
    assert_matches_brute_force(&paper_problem(linear()));
}

#[test]
fn h2_matches_the_brute_force_on_a_two_robot_team_with_two_anchors() {
    for model in [linear(), range_model()] {
        assert_matches_brute_force(&small_problem(model));
    }
}

#[test]
fn h1_is_the_one_step_plan() {
    for problem in [
        paper_problem(linear()),
        paper_problem(range_model()),
        small_problem(linear()),
        small_problem(range_model()),
    ] {
        for options in [exact_options(), PlanOptions::default()] {
            let one = plan(&problem, &options, &Cancel::never()).unwrap();
            let h = plan_horizon(
                &problem,
                &leader_steps(&problem, 1),
                1,
                &options,
                &HorizonOptions::default(),
                &Cancel::never(),
            )
            .unwrap();
            assert_eq!(h.plan.follower_controls, one.follower_controls);
            assert_eq!(h.plan.expected_cost, one.expected_cost);
            assert_eq!(
                (h.plan.cost_lower, h.plan.cost_upper),
                (one.cost_lower, one.cost_upper)
            );
            assert_eq!(h.plan.cost_exact, one.cost_exact);
            assert_eq!(h.nodes_expanded, 1);
            assert_eq!(h.plan.feasible_actions, one.feasible_actions);
            assert_eq!(h.plan.links, one.links);
            assert_eq!(h.plan.tied_actions, one.tied_actions);
            assert_eq!(h.plan.uncertain_links, one.uncertain_links);
            assert!(!h.plan.budget_exhausted);
        }
    }
}

#[test]
fn a_pruned_interval_contains_the_brute_force_value() {
    for problem in [paper_problem(linear()), small_problem(range_model())] {
        let steps = leader_steps(&problem, 2);
        for (objective, prune_below) in [
            (HorizonObjective::FinalTrace, 0.02),
            (HorizonObjective::FinalTrace, 0.1),
            (HorizonObjective::FinalTrace, 0.3),
            (HorizonObjective::SumOfTraces, 0.1),
        ] {
            let costs = two_step_costs_of(&problem, steps[1][0], objective);
            let p = plan_horizon(
                &problem,
                &steps,
                2,
                &exact_options(),
                &HorizonOptions {
                    objective,
                    prune_below,
                    ..HorizonOptions::default()
                },
                &Cancel::never(),
            )
            .unwrap();
            // The brute force's value of the action the pruned search chose.
            let truth = costs[index_of(&problem, &p.plan.follower_controls)];
            assert!(!p.plan.cost_exact, "{prune_below}: {p:?}");
            assert!(p.plan.cost_upper > p.plan.cost_lower, "{p:?}");
            assert!(
                p.plan.cost_lower <= truth * (1.0 + 1e-12)
                    && truth <= p.plan.cost_upper * (1.0 + 1e-12),
                "{prune_below}: {truth} outside [{}, {}]",
                p.plan.cost_lower,
                p.plan.cost_upper
            );
            assert!(
                p.plan.cost_lower <= p.plan.expected_cost
                    && p.plan.expected_cost <= p.plan.cost_upper
            );
        }
    }
}

#[test]
fn h3_pruned_interval_contains_the_exact_h3_value() {
    // One anchor: three links, so the exact H = 3 tree is small (5 · 8 · 5 · 8 · 5 leaves).
    let mut problem = small_problem(range_model());
    problem.team.anchors.truncate(1);
    problem.team.covariance = problem.team.covariance.clone() * 2.0;
    let steps = leader_steps(&problem, 3);
    let run = |prune_below| {
        plan_horizon(
            &problem,
            &steps,
            3,
            &exact_options(),
            &HorizonOptions {
                prune_below,
                ..HorizonOptions::default()
            },
            &Cancel::never(),
        )
        .unwrap()
    };
    let exact = run(0.0);
    assert!(exact.plan.cost_exact, "{exact:?}");
    let pruned = run(0.2);
    assert!(!pruned.plan.cost_exact);
    assert!(pruned.nodes_expanded < exact.nodes_expanded);
    assert_eq!(pruned.plan.follower_controls, exact.plan.follower_controls);
    assert!(
        pruned.plan.cost_lower <= exact.plan.expected_cost
            && exact.plan.expected_cost <= pruned.plan.cost_upper,
        "{} outside [{}, {}]",
        exact.plan.expected_cost,
        pruned.plan.cost_lower,
        pruned.plan.cost_upper
    );
}

#[test]
fn the_same_inputs_give_the_same_plan() {
    let problem = paper_problem(linear());
    let steps = leader_steps(&problem, 2);
    let options = HorizonOptions {
        prune_below: 0.05,
        ..HorizonOptions::default()
    };
    let run = || {
        plan_horizon(
            &problem,
            &steps,
            2,
            &PlanOptions::default(),
            &options,
            &Cancel::never(),
        )
        .unwrap()
    };
    let first = run();
    let second = run();
    assert_eq!(first, second);
    assert_eq!(
        first.plan.expected_cost.to_bits(),
        second.plan.expected_cost.to_bits()
    );
    assert!(first.nodes_expanded > 1 && first.plan.states_evaluated > 0);
}

#[test]
fn bad_horizons_and_leader_controls_are_invalid() {
    let problem = paper_problem(linear());
    let options = PlanOptions::default();
    let horizon_options = HorizonOptions::default();
    let never = Cancel::never();
    let u = Vector2::new(0.7, 0.7);
    let cases: [(Vec<Vec<Vector2<f64>>>, usize); 4] = [
        (vec![], 0),
        (vec![vec![u]], 2),
        (vec![vec![u, u], vec![u, u]], 2),
        (vec![vec![Vector2::new(f64::NAN, 0.0)]], 1),
    ];
    for (controls, horizon) in cases {
        let result = plan_horizon(
            &problem,
            &controls,
            horizon,
            &options,
            &horizon_options,
            &never,
        );
        assert!(
            matches!(result, Err(PlanError::InvalidProblem(_))),
            "{horizon}: {result:?}"
        );
    }
    let bad_prune = HorizonOptions {
        prune_below: 1.0,
        ..HorizonOptions::default()
    };
    let result = plan_horizon(&problem, &[vec![u]], 1, &options, &bad_prune, &never);
    assert!(matches!(result, Err(PlanError::InvalidProblem(_))));
}

#[test]
fn a_cancelled_horizon_plan_stops() {
    let problem = paper_problem(linear());
    let flag = Arc::new(AtomicBool::new(true));
    let cancel = Cancel::never().with_flag(flag);
    let result = plan_horizon(
        &problem,
        &leader_steps(&problem, 2),
        2,
        &PlanOptions::default(),
        &HorizonOptions::default(),
        &cancel,
    );
    assert!(
        matches!(result, Err(PlanError::Interrupted(Interrupted::Cancelled))),
        "{result:?}"
    );
}

#[test]
fn a_spent_planning_time_answers_a_rigorous_interval() {
    // H = 3 on the paper team takes seconds exactly; a zero budget stops after the first
    // root action and bounds every state it did not expand.
    let problem = paper_problem(linear());
    let steps = leader_steps(&problem, 2);
    let exact = plan_horizon(
        &problem,
        &steps,
        2,
        &exact_options(),
        &HorizonOptions::default(),
        &Cancel::never(),
    )
    .unwrap();
    assert!(!exact.plan.budget_exhausted);
    let costs = two_step_costs(&problem, steps[1][0]);
    for budget in [Duration::ZERO, Duration::from_micros(200)] {
        let cut = plan_horizon(
            &problem,
            &steps,
            2,
            &PlanOptions {
                planning_time: Some(budget),
                ..exact_options()
            },
            &HorizonOptions::default(),
            &Cancel::never(),
        )
        .unwrap();
        assert!(cut.plan.budget_exhausted, "{budget:?}: {cut:?}");
        assert!(!cut.plan.cost_exact);
        assert!(cut.plan.actions_evaluated < exact.plan.actions_evaluated);
        let truth = costs[index_of(&problem, &cut.plan.follower_controls)];
        assert!(
            cut.plan.cost_lower <= truth * (1.0 + 1e-12)
                && truth <= cut.plan.cost_upper * (1.0 + 1e-12),
            "{budget:?}: {truth} outside [{}, {}]",
            cut.plan.cost_lower,
            cut.plan.cost_upper
        );
    }
}

#[test]
fn a_team_over_the_action_budget_is_refused() {
    let problem = paper_problem(linear());
    let options = PlanOptions {
        action_budget: 24,
        ..PlanOptions::default()
    };
    let result = plan_horizon(
        &problem,
        &leader_steps(&problem, 2),
        2,
        &options,
        &HorizonOptions::default(),
        &Cancel::never(),
    );
    assert_eq!(
        result,
        Err(PlanError::TooManyJointActions {
            joint_actions: 25,
            budget: 24
        })
    );
}
