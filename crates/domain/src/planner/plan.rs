//! [`plan`]: the followers' joint action of least expected cost (eq. 20) or the baseline's,
//! from the link predictions, the expectation methods and the action search.

use std::time::Instant;

use nalgebra::Vector2;

use super::cost::PredictedPrior;
use super::links::LinkPredictor;
use super::outcome::{CostEstimate, Plan, PlanError, PlannedLink};
use super::problem::{PlanOptions, PlanWorld, PlanningProblem, Policy, StateOptions, TieBreak};
use super::search;
use super::state_table::{self, StateCostTable};
use super::states;
use crate::belief::Role;
use crate::cancel::Cancel;
use crate::link::Method;
use crate::measurement::MeasurementModel;
use crate::world::{LinkModel, Workspace};

/// The share of a planning-time budget the search may spend; the chosen action's refinement
/// has the rest. With the search allowed the whole budget, its pairwise moves spent it all on
/// the 48-node fleet layouts and the interval stayed the screened root's (4–25 % wide).
const SEARCH_SHARE: f64 = 0.5;

/// Joint actions priced from the shared state table between two deadline checks.
const TABLE_ACTIONS_PER_CHECK: usize = 16;

/// Chooses the followers' joint action (eq. 20 or the baseline), checking `cancel` as it goes.
///
/// Exhaustive over all |A|^M joint actions when that is ≤ `action_budget`; otherwise
/// coordinate descent from "all stay" and from the A-optimality baseline's own descent
/// (`actions_exhaustive = false`). Deterministic for given inputs.
pub fn plan(
    problem: &PlanningProblem,
    options: &PlanOptions,
    cancel: &Cancel,
) -> Result<Plan, PlanError> {
    plan_in(problem, &PlanWorld::default(), options, cancel)
}

/// [`plan`] in `world`: each follower chooses among its own candidate moves that are
/// feasible in the workspace (infeasible ones are never evaluated), links have the smaller
/// of their ends' ranges and, under [`LinkModel::LineOfSight`], need line of sight. A
/// follower without a feasible move is [`PlanError::NoFeasibleAction`].
pub fn plan_in(
    problem: &PlanningProblem,
    world: &PlanWorld,
    options: &PlanOptions,
    cancel: &Cancel,
) -> Result<Plan, PlanError> {
    // The budget counts from here; `checked_add`: an absurd budget is no budget. The search
    // stops at SEARCH_SHARE of it, leaving the rest to refine the chosen action's interval.
    let started = Instant::now();
    let stop_at = options
        .planning_time
        .and_then(|budget| started.checked_add(budget));
    let search_until = options
        .planning_time
        .and_then(|budget| started.checked_add(budget.mul_f64(SEARCH_SHARE)));
    let Prepared {
        followers,
        lists,
        radix,
        ranges,
    } = prepare(problem, world)?;
    cancel.check()?;
    let team = &problem.team;
    let sight = sight(world);
    let prior = PredictedPrior::new(crate::ekf::predicted_covariance(team), team.leaders());
    let state_options = StateOptions {
        epsilon: options.epsilon,
        delta: options.delta,
        state_budget: options.state_budget,
        screen: false,
        stop_at,
        threads: options.threads,
        interval_tolerance: options.interval_tolerance,
    };
    // Candidates are compared on screened estimates; only the chosen one is refined.
    let screen_options = StateOptions {
        screen: true,
        ..state_options
    };
    let method = method(options);
    let mut predictor = LinkPredictor::in_world(
        team,
        problem.model,
        ranges.clone(),
        method,
        options.assume_independent,
        lists.clone(),
        sight,
    );
    // Each follower's Stay (its first action if it has none).
    let all_stay: Vec<usize> = lists
        .iter()
        .map(|list| {
            list.iter()
                .position(|a| *a == Vector2::zeros())
                .unwrap_or(0)
        })
        .collect();
    let exhaustive =
        search::joint_count(&radix).is_some_and(|total| total <= options.action_budget);

    let sweep: usize = radix.iter().sum();
    let mut table = shared_state_table(problem, options, &prior, &predictor, sweep);
    let mut states_evaluated = table.as_ref().map_or(0, StateCostTable::states);
    let mut baseline_actions = 0u64;
    let mut table_actions = 0usize;
    let mut search_cut = false;
    let mut shared: Option<SharedMove> = None;
    let seen = {
        let evaluate = |joint: &[usize], bar: Option<f64>, movers: &[usize]| {
            if let Some(table) = &mut table {
                // A joint action costs ≤ 8 closed-form links and one contraction here, a
                // fraction of a microsecond once its links are cached: the clock is read every
                // TABLE_ACTIONS_PER_CHECK actions (≤ ~0.3 ms apart), not per action (measured:
                // 1 % of a paper-team plan). Monte Carlo links check before each prediction.
                if table_actions.is_multiple_of(TABLE_ACTIONS_PER_CHECK) {
                    cancel.check()?;
                }
                table_actions += 1;
                let probabilities = predictor.joint_probabilities(joint, cancel)?;
                return Ok(table.expected(probabilities, &state_options));
            }
            cancel.check()?;
            if movers.is_empty() {
                let estimate = evaluate_joint_below(
                    &mut predictor,
                    &prior,
                    joint,
                    &screen_options,
                    bar,
                    cancel,
                )?;
                states_evaluated += estimate.states_evaluated;
                return Ok(estimate);
            }
            let prefix = SharedMove::for_move(&mut shared, movers, joint, &followers, &predictor);
            let (jacobians, probabilities) = predictor.joint_outcomes(joint, cancel)?;
            let estimate = states::screened_cost_below(
                &prior,
                jacobians,
                probabilities,
                &screen_options,
                bar,
                prefix,
                cancel,
            )?;
            states_evaluated += estimate.states_evaluated;
            Ok(estimate)
        };
        if exhaustive {
            let mut memo = search::Memo::for_exhaustive(evaluate, &radix).until(search_until);
            memo.exhaustive(&radix)?;
            search_cut = memo.out_of_time;
            memo.seen
        } else {
            let mut memo = search::Memo::new(evaluate).until(search_until);
            let mut seeds = vec![all_stay.clone()];
            if options.policy == Policy::ExpectedCost {
                let baseline = LinkPredictor::in_world(
                    team,
                    problem.model,
                    ranges.clone(),
                    Method::MeanDistance,
                    true,
                    lists.clone(),
                    sight,
                );
                let (seed, evaluated, cut) =
                    baseline_descent(baseline, &radix, &prior, &all_stay, search_until, cancel)?;
                baseline_actions = evaluated;
                search_cut |= cut;
                seeds.push(seed);
            }
            for seed in seeds {
                memo.descend(&seed, &radix)?;
            }
            if options.policy == Policy::ExpectedCost && stop_at.is_some() {
                // A planning-time budget buys search quality: from the best descent optimum,
                // pairwise moves, nearest pairs first, until none improves or the budget
                // ends (docs/planner.md, "How good is the searched action"). Without a
                // budget the search is the descent alone, whose latency fleets plan for.
                let (best, _, _) = search::choose(&memo.seen, TieBreak::First);
                let positions: Vec<Vector2<f64>> =
                    followers.iter().map(|&i| team.position(i)).collect();
                let pairs = search::pairs_nearest_first(&positions);
                memo.polish_pairs(&best, &radix, &pairs, usize::MAX)?;
            }
            search_cut |= memo.out_of_time;
            memo.seen
        }
    };
    let (chosen, mut estimate, tied_actions) = search::choose(&seen, options.tie_break);
    if !estimate.exact {
        // The chosen action's interval is refined to the target (δ, the state budget).
        estimate = evaluate_joint_below(
            &mut predictor,
            &prior,
            &chosen,
            &state_options,
            None,
            cancel,
        )?;
        states_evaluated += estimate.states_evaluated;
    }
    let links = planned_links(&mut predictor, &chosen);
    let plan = Plan {
        follower_controls: followers
            .iter()
            .zip(&chosen)
            .zip(&lists)
            .map(|((&i, &a), list)| (i, list[a]))
            .collect(),
        feasible_actions: radix.clone(),
        expected_cost: estimate.expected,
        cost_lower: estimate.lower,
        cost_upper: estimate.upper,
        cost_exact: estimate.exact,
        actions_exhaustive: exhaustive && !search_cut,
        states_evaluated,
        actions_evaluated: seen.len() as u64 + baseline_actions,
        links,
        tied_actions,
        unexplored_mass: estimate.unexplored_mass,
        uncertain_links: estimate.uncertain_links as u32,
        budget_exhausted: search_cut || estimate.budget_exhausted,
    };
    tracing::debug!(
        actions = plan.actions_evaluated,
        states = plan.states_evaluated,
        exhaustive,
        exact = plan.cost_exact,
        budget_exhausted = plan.budget_exhausted,
        "planned"
    );
    Ok(plan)
}

/// The screened candidates of one move ([`states::SharedPrefix`]): the followers moved and
/// the other followers' actions (`usize::MAX` at the movers) that its shared run is for.
struct SharedMove {
    movers: Vec<usize>,
    held: Vec<usize>,
    prefix: states::SharedPrefix,
}

impl SharedMove {
    /// The shared run of the candidates moving `movers` from `joint`'s other actions: the
    /// one in `slot` if it is for them, otherwise a fresh one (`followers`: robot indices).
    fn for_move<'s>(
        slot: &'s mut Option<SharedMove>,
        movers: &[usize],
        joint: &[usize],
        followers: &[usize],
        predictor: &LinkPredictor<'_>,
    ) -> &'s mut states::SharedPrefix {
        let mut held = joint.to_vec();
        for &f in movers {
            held[f] = usize::MAX;
        }
        if slot
            .as_ref()
            .is_none_or(|s| s.movers[..] != *movers || s.held != held)
        {
            let moved_robots: Vec<usize> = movers.iter().map(|&f| followers[f]).collect();
            let moved = predictor
                .links()
                .iter()
                .map(|l| moved_robots.contains(&l.a) || moved_robots.contains(&l.b))
                .collect();
            *slot = Some(SharedMove {
                movers: movers.to_vec(),
                held,
                prefix: states::SharedPrefix { moved, start: None },
            });
        }
        &mut slot.as_mut().expect("set above").prefix
    }
}

/// Every possible link under the joint action `joint`, with its probability and mean distance.
pub(super) fn planned_links(
    predictor: &mut LinkPredictor<'_>,
    joint: &[usize],
) -> Vec<PlannedLink> {
    (0..predictor.links().len())
        .map(|l| {
            let spec = predictor.links()[l];
            let outcome = predictor.outcome(l, joint);
            PlannedLink {
                a: spec.a,
                b: spec.b,
                probability: outcome.probability,
                mean_distance: outcome.mean_distance,
            }
        })
        .collect()
}

/// What every plan of a problem starts from: its followers (robot order), each one's
/// feasible moves and their counts, and every node's range (robots, then anchors).
pub(super) struct Prepared {
    pub followers: Vec<usize>,
    pub lists: Vec<Vec<Vector2<f64>>>,
    pub radix: Vec<usize>,
    pub ranges: Vec<f64>,
}

/// Validates `problem` in `world` and gathers what [`plan_in`] and the H-step planner start
/// from; a follower without a feasible move is [`PlanError::NoFeasibleAction`].
pub(super) fn prepare(problem: &PlanningProblem, world: &PlanWorld) -> Result<Prepared, PlanError> {
    validate(problem, world)?;
    let team = &problem.team;
    let per_follower = world.follower_actions(problem);
    for (robot, feasible) in &per_follower {
        if feasible.is_empty() {
            return Err(if world.candidate_actions(problem, *robot).is_empty() {
                PlanError::NoActions
            } else {
                PlanError::NoFeasibleAction { robot: *robot }
            });
        }
    }
    let followers: Vec<usize> = per_follower.iter().map(|(i, _)| *i).collect();
    let lists: Vec<Vec<Vector2<f64>>> = per_follower.into_iter().map(|(_, l)| l).collect();
    let radix: Vec<usize> = lists.iter().map(Vec::len).collect();
    let ranges: Vec<f64> = (0..team.robot_count() + team.anchors.len())
        .map(|node| world.node_range(problem, node))
        .collect();
    Ok(Prepared {
        followers,
        lists,
        radix,
        ranges,
    })
}

/// The link prediction `options` ask for: theirs under [`Policy::ExpectedCost`], the
/// predicted mean distances under the baseline's.
pub(super) fn method(options: &PlanOptions) -> Method {
    match options.policy {
        Policy::ExpectedCost => options.method,
        Policy::MeanDistance => Method::MeanDistance,
    }
}

/// The table of every link state's cost, when it is shared by all joint actions (a linear
/// measurement model, `state_table.rs`) and pays for itself: its 2^L states cost about as
/// much as screening a few tens of joint actions one by one, so it is built when the
/// search evaluates at least 2^L / 8 of them (the paper team: 64 states, 25 actions), and
/// only when 2^L is within the caller's state budget.
pub(super) fn shared_state_table(
    problem: &PlanningProblem,
    options: &PlanOptions,
    prior: &PredictedPrior,
    predictor: &LinkPredictor<'_>,
    sweep: usize,
) -> Option<StateCostTable> {
    // Every relative-position link carries information (two rows), so the table has a
    // state per subset of all the links.
    let links = predictor.links();
    if !problem.model.is_linear() || links.len() > state_table::TABLE_MAX_LINKS {
        return None;
    }
    let states = 1u64 << links.len();
    // At least one sweep of the search: every follower tries every action.
    let actions = sweep as u64;
    if states > 8 * actions.max(1) || states > options.state_budget as u64 {
        return None;
    }
    let robots = problem.team.robot_count();
    let jacobians: Vec<_> = links
        .iter()
        .map(|spec| {
            let b = (spec.b < robots).then_some(spec.b);
            problem
                .model
                .jacobian(spec.a, b, Vector2::zeros(), Vector2::zeros())
        })
        .collect();
    StateCostTable::build(prior, &jacobians)
}

/// The expected cost of one joint action: predict every link, then take the expectation.
pub fn evaluate_joint(
    predictor: &mut LinkPredictor<'_>,
    prior: &PredictedPrior,
    joint: &[usize],
    options: &StateOptions,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    evaluate_joint_below(predictor, prior, joint, options, None, cancel)
}

/// [`evaluate_joint`] that may stop refining once the lower bound is beyond `bar`
/// ([`states::expected_cost_below`]).
pub fn evaluate_joint_below(
    predictor: &mut LinkPredictor<'_>,
    prior: &PredictedPrior,
    joint: &[usize],
    options: &StateOptions,
    bar: Option<f64>,
    cancel: &Cancel,
) -> Result<CostEstimate, PlanError> {
    // Per uncached link, not only per joint action: one Monte Carlo link can take seconds,
    // and a joint action may predict every link of the team.
    let (jacobians, probabilities) = predictor.joint_outcomes(joint, cancel)?;
    states::expected_cost_below(prior, jacobians, probabilities, options, bar, cancel)
}

/// The A-optimality baseline's coordinate descent from `start` (with `predictor`, a
/// mean-distance one): the OS-MDP search's seed.
fn baseline_descent(
    mut predictor: LinkPredictor<'_>,
    radix: &[usize],
    prior: &PredictedPrior,
    start: &[usize],
    stop_at: Option<Instant>,
    cancel: &Cancel,
) -> Result<(Vec<usize>, u64, bool), PlanError> {
    let options = StateOptions {
        epsilon: 0.0,
        delta: 0.0,
        state_budget: 1,
        screen: false,
        stop_at: None,
        threads: 1,
        interval_tolerance: 0.0,
    };
    let mut memo = search::Memo::new(|joint: &[usize], bar: Option<f64>, _: &[usize]| {
        cancel.check()?;
        evaluate_joint_below(&mut predictor, prior, joint, &options, bar, cancel)
    })
    .until(stop_at);
    let end = memo.descend(start, radix)?;
    Ok((end, memo.seen.len() as u64, memo.out_of_time))
}

/// The workspace whose obstacles block links, under line of sight with obstacles.
pub(super) fn sight(world: &PlanWorld) -> Option<&Workspace> {
    (world.link_model == LinkModel::LineOfSight && !world.workspace.obstacles.is_empty())
        .then_some(&world.workspace)
}

/// Shape and value checks the planner relies on (the service validates earlier too).
fn validate(problem: &PlanningProblem, world: &PlanWorld) -> Result<(), PlanError> {
    let team = &problem.team;
    let invalid = |m: &str| Err(PlanError::InvalidProblem(m.to_string()));
    if !team.robots.iter().any(|r| r.role == Role::Leader) {
        return Err(PlanError::NoLeader);
    }
    if !team.robots.iter().any(|r| r.role == Role::Follower) {
        return Err(PlanError::NoFollower);
    }
    let shared_used = team
        .followers()
        .any(|i| !matches!(world.robot_actions.get(i), Some(Some(_))));
    if shared_used && problem.follower_actions.is_empty() {
        return Err(PlanError::NoActions);
    }
    if world.robot_ranges.len() > team.robot_count()
        || world.robot_actions.len() > team.robot_count()
    {
        return invalid("more per-robot ranges or actions than robots");
    }
    let ranges_ok = world
        .robot_ranges
        .iter()
        .flatten()
        .all(|r| r.is_finite() && *r > 0.0);
    if !ranges_ok {
        return invalid("a robot's range must be finite and > 0");
    }
    let own_actions_finite = world
        .robot_actions
        .iter()
        .flatten()
        .flatten()
        .all(|a| a.iter().all(|v| v.is_finite()));
    if !own_actions_finite {
        return invalid("non-finite robot action");
    }
    let dim = 2 * team.robot_count();
    if team.mean.len() != dim || team.covariance.shape() != (dim, dim) {
        return invalid("mean/covariance size does not match the robots");
    }
    if !(problem.range.is_finite() && problem.range > 0.0) {
        return invalid("range must be finite and > 0");
    }
    let finite = team
        .mean
        .iter()
        .chain(team.covariance.iter())
        .all(|v| v.is_finite())
        && team.robots.iter().all(|r| {
            r.motion_noise
                .iter()
                .chain(r.control.iter())
                .all(|v| v.is_finite())
        })
        && team
            .anchors
            .iter()
            .all(|a| a.position.iter().all(|v| v.is_finite()))
        && problem
            .follower_actions
            .iter()
            .all(|a| a.iter().all(|v| v.is_finite()));
    if !finite {
        return invalid("non-finite value");
    }
    let noise_ok = match problem.model {
        MeasurementModel::RelativePosition { noise } => {
            (noise - noise.transpose()).abs().max() <= 1e-12 * noise.abs().max().max(1.0)
                && noise.cholesky().is_some()
        }
        MeasurementModel::Range { noise_variance } => {
            noise_variance.is_finite() && noise_variance > 0.0
        }
    };
    if !noise_ok {
        return invalid("measurement noise must be symmetric positive definite");
    }
    Ok(())
}
