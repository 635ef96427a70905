//! CLAMP-LF planning: the one-step MDP (OS-MDP, eqs. 18–20) and the A-optimality baseline.
//!
//! - [`links`]: the possible links and their prediction under a joint action;
//! - [`cost`]: one link state's cost (eq. 19);
//! - [`states`]: the expectation over link states (eq. 20) with fixing, ordered
//!   enumeration and rigorous bounds;
//! - [`search`]: the argmin over joint actions, exhaustive or by coordinate descent.
//!
//! Decisions are written down in `docs/planner.md`.

mod bound_tree;
mod cost;
mod links;
mod search;
mod state_table;
mod states;

use nalgebra::Vector2;

use crate::belief::{Role, TeamBelief};
use crate::cancel::{Cancel, Interrupted};
use crate::link::Method;
use crate::measurement::MeasurementModel;

pub use cost::PredictedPrior;
pub use links::{LinkOutcome, LinkPredictor, LinkSpec, possible_links};
pub use state_table::StateCostTable;
pub use states::{CostEstimate, StateOptions, expected_cost, expected_cost_below};

/// What to plan for: the team's belief before the move and the world's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanningProblem {
    pub team: TeamBelief,
    /// Range ρ > 0 (eq. 3).
    pub range: f64,
    pub model: MeasurementModel,
    /// Candidate displacements, the same set for every follower.
    pub follower_actions: Vec<Vector2<f64>>,
}

/// The per-follower action set of the paper: North, South, East, West, Stay with 1 m steps
/// (Section V.B), in that order (the order matters for tie-breaking).
pub fn default_follower_actions() -> Vec<Vector2<f64>> {
    vec![
        Vector2::new(0.0, 1.0),
        Vector2::new(0.0, -1.0),
        Vector2::new(1.0, 0.0),
        Vector2::new(-1.0, 0.0),
        Vector2::new(0.0, 0.0),
    ]
}

/// Which policy chooses the followers' joint action.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Policy {
    /// OS-MDP: least expected cost over link states (eq. 20).
    #[default]
    ExpectedCost,
    /// A-optimality baseline [30]: links decided by predicted mean distances.
    MeanDistance,
}

/// How ties between joint actions of equal cost are broken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TieBreak {
    /// The first joint action in enumeration order.
    #[default]
    First,
    /// A uniform choice among the tied actions, seeded.
    Random { seed: u64 },
}

/// Planner options; [`Default`] gives the documented defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    pub policy: Policy,
    /// Link prediction for [`Policy::ExpectedCost`].
    pub method: Method,
    /// Predict links as if robots were independent (the paper's assumption) instead of using
    /// the joint belief's cross-covariances.
    pub assume_independent: bool,
    /// Links with probability < ε or > 1 − ε are fixed to 0 or 1.
    pub epsilon: f64,
    /// Largest link-state probability mass left unexplored (enumeration); the bound tree
    /// stops once its interval is ≤ δ·(C_none − C_all), the width that mass could cause.
    pub delta: f64,
    /// Most link states (enumeration) or bound-tree nodes for the chosen joint action; the
    /// search compares candidates on the tree's root (one node each).
    pub state_budget: usize,
    /// Most joint actions evaluated exhaustively; beyond, the joint action is searched.
    pub action_budget: usize,
    pub tie_break: TieBreak,
}

impl Default for PlanOptions {
    fn default() -> Self {
        Self {
            policy: Policy::ExpectedCost,
            method: Method::Exact,
            assume_independent: false,
            epsilon: 1e-9,
            delta: 1e-4,
            state_budget: 4096,
            action_budget: 625,
            tie_break: TieBreak::First,
        }
    }
}

/// A link between two nodes: robots are `0..n`, anchors `n..n+o`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedLink {
    pub a: usize,
    pub b: usize,
    /// P(connected) under the chosen joint action (0 or 1 for the baseline).
    pub probability: f64,
    pub mean_distance: f64,
}

/// The planner's answer and what it did to get it.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// One displacement per follower, in robot order.
    pub follower_controls: Vec<(usize, Vector2<f64>)>,
    /// Expected trace of the leaders' posterior covariance (eqs. 19–20).
    pub expected_cost: f64,
    /// Rigorous bounds on the exact expected cost of the chosen action.
    pub cost_lower: f64,
    pub cost_upper: f64,
    /// Every link state with non-zero mass was accounted for (no δ cut).
    pub cost_exact: bool,
    /// All joint actions were evaluated (false: searched).
    pub actions_exhaustive: bool,
    pub states_evaluated: u64,
    pub actions_evaluated: u64,
    /// Every possible link under the chosen action.
    pub links: Vec<PlannedLink>,
    /// Joint actions whose cost tied with the chosen one (including it).
    pub tied_actions: u32,
    /// Probability mass of the chosen action's link states not evaluated (ε-fixed link
    /// deviations plus any δ/budget cut); the interval accounts for it.
    pub unexplored_mass: f64,
    /// Links of the chosen action whose state was enumerated (not ε-fixed).
    pub uncertain_links: u32,
}

/// Why planning failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    #[error("the team has no leader")]
    NoLeader,
    #[error("the team has no follower")]
    NoFollower,
    #[error("no follower actions")]
    NoActions,
    #[error("invalid problem: {0}")]
    InvalidProblem(String),
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
}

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
    validate(problem)?;
    cancel.check()?;
    let team = &problem.team;
    let followers: Vec<usize> = team.followers().collect();
    let action_count = problem.follower_actions.len();
    let prior = PredictedPrior::new(crate::ekf::predicted_covariance(team), team.leaders());
    let state_options = StateOptions {
        epsilon: options.epsilon,
        delta: options.delta,
        state_budget: options.state_budget,
        screen: false,
    };
    // Candidates are compared on screened estimates; only the chosen one is refined.
    let screen_options = StateOptions {
        screen: true,
        ..state_options
    };
    let method = match options.policy {
        Policy::ExpectedCost => options.method,
        Policy::MeanDistance => Method::MeanDistance,
    };
    let mut predictor = LinkPredictor::new(
        team,
        problem.model,
        problem.range,
        method,
        options.assume_independent,
        &problem.follower_actions,
    );
    let stay = problem
        .follower_actions
        .iter()
        .position(|a| *a == Vector2::zeros())
        .unwrap_or(0);
    let all_stay = vec![stay; followers.len()];
    let exhaustive = (action_count as u128)
        .checked_pow(followers.len() as u32)
        .is_some_and(|total| total <= options.action_budget as u128);

    let mut table = shared_state_table(problem, options, &prior, &predictor, followers.len());
    let mut states_evaluated = table.as_ref().map_or(0, StateCostTable::states);
    let mut baseline_actions = 0u64;
    let mut table_actions = 0usize;
    let seen = {
        let evaluate = |joint: &[usize], bar: Option<f64>| {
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
            let estimate =
                evaluate_joint_below(&mut predictor, &prior, joint, &screen_options, bar, cancel)?;
            states_evaluated += estimate.states_evaluated;
            Ok(estimate)
        };
        if exhaustive {
            let mut memo = search::Memo::for_exhaustive(evaluate, followers.len(), action_count);
            memo.exhaustive(followers.len(), action_count)?;
            memo.seen
        } else {
            let mut memo = search::Memo::new(evaluate);
            let mut seeds = vec![all_stay.clone()];
            if options.policy == Policy::ExpectedCost {
                let (seed, evaluated) = baseline_descent(problem, &prior, &all_stay, cancel)?;
                baseline_actions = evaluated;
                seeds.push(seed);
            }
            for seed in seeds {
                memo.descend(&seed, action_count)?;
            }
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
    let links = (0..predictor.links().len())
        .map(|l| {
            let spec = predictor.links()[l];
            let outcome = predictor.outcome(l, &chosen);
            PlannedLink {
                a: spec.a,
                b: spec.b,
                probability: outcome.probability,
                mean_distance: outcome.mean_distance,
            }
        })
        .collect();
    let plan = Plan {
        follower_controls: followers
            .iter()
            .zip(&chosen)
            .map(|(&i, &a)| (i, problem.follower_actions[a]))
            .collect(),
        expected_cost: estimate.expected,
        cost_lower: estimate.lower,
        cost_upper: estimate.upper,
        cost_exact: estimate.exact,
        actions_exhaustive: exhaustive,
        states_evaluated,
        actions_evaluated: seen.len() as u64 + baseline_actions,
        links,
        tied_actions,
        unexplored_mass: estimate.unexplored_mass,
        uncertain_links: estimate.uncertain_links as u32,
    };
    tracing::debug!(
        actions = plan.actions_evaluated,
        states = plan.states_evaluated,
        exhaustive,
        exact = plan.cost_exact,
        "planned"
    );
    Ok(plan)
}

/// The table of every link state's cost, when it is shared by all joint actions (a linear
/// measurement model, `state_table.rs`) and pays for itself: its 2^L states cost about as
/// much as screening a few tens of joint actions one by one, so it is built when the
/// search evaluates at least 2^L / 8 of them (the paper team: 64 states, 25 actions), and
/// only when 2^L is within the caller's state budget.
fn shared_state_table(
    problem: &PlanningProblem,
    options: &PlanOptions,
    prior: &PredictedPrior,
    predictor: &LinkPredictor<'_>,
    followers: usize,
) -> Option<StateCostTable> {
    // Every relative-position link carries information (two rows), so the table has a
    // state per subset of all the links.
    let links = predictor.links();
    if !problem.model.is_linear() || links.len() > state_table::TABLE_MAX_LINKS {
        return None;
    }
    let states = 1u64 << links.len();
    // At least one sweep of the search: every follower tries every action.
    let actions = (followers * problem.follower_actions.len()) as u64;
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

/// The A-optimality baseline's coordinate descent from `start`: the OS-MDP search's seed.
fn baseline_descent(
    problem: &PlanningProblem,
    prior: &PredictedPrior,
    start: &[usize],
    cancel: &Cancel,
) -> Result<(Vec<usize>, u64), PlanError> {
    let mut predictor = LinkPredictor::new(
        &problem.team,
        problem.model,
        problem.range,
        Method::MeanDistance,
        true,
        &problem.follower_actions,
    );
    let options = StateOptions {
        epsilon: 0.0,
        delta: 0.0,
        state_budget: 1,
        screen: false,
    };
    let mut memo = search::Memo::new(|joint: &[usize], bar: Option<f64>| {
        cancel.check()?;
        evaluate_joint_below(&mut predictor, prior, joint, &options, bar, cancel)
    });
    let end = memo.descend(start, problem.follower_actions.len())?;
    Ok((end, memo.seen.len() as u64))
}

/// Shape and value checks the planner relies on (the service validates earlier too).
fn validate(problem: &PlanningProblem) -> Result<(), PlanError> {
    let team = &problem.team;
    let invalid = |m: &str| Err(PlanError::InvalidProblem(m.to_string()));
    if !team.robots.iter().any(|r| r.role == Role::Leader) {
        return Err(PlanError::NoLeader);
    }
    if !team.robots.iter().any(|r| r.role == Role::Follower) {
        return Err(PlanError::NoFollower);
    }
    if problem.follower_actions.is_empty() {
        return Err(PlanError::NoActions);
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
