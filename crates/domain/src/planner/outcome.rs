//! What a plan answers and what its parts share: the plan, its links, errors, one joint
//! action's cost estimate, and when two costs tie.
//!
//! Ties: two expected costs tie when |a − b| ≤ 1e-12 · max(|a|, |b|). The A-optimality
//! baseline's ties are exact (identical link sets give bitwise-identical costs); the
//! tolerance only absorbs rounding in the OS-MDP's sums.

use nalgebra::Vector2;

use crate::cancel::Interrupted;

/// A link between two nodes: robots are `0..n`, anchors `n..n+o`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannedLink {
    /// The robot end, `0..n`.
    pub a: usize,
    /// The other end, `b > a`: a robot `< n` or an anchor `n..n+o`.
    pub b: usize,
    /// P(connected) under the chosen joint action (0 or 1 for the baseline).
    pub probability: f64,
    /// Distance between the predicted means under the chosen joint action (m).
    pub mean_distance: f64,
}

/// The planner's answer and what it did to get it.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// One displacement per follower, in robot order.
    pub follower_controls: Vec<(usize, Vector2<f64>)>,
    /// Per follower (same order), how many of its candidate moves were feasible.
    pub feasible_actions: Vec<usize>,
    /// Expected trace of the leaders' posterior covariance (eqs. 19–20).
    pub expected_cost: f64,
    /// Rigorous bounds on the exact expected cost of the chosen action.
    pub cost_lower: f64,
    /// Upper end of that interval; `cost_lower` is the lower end.
    pub cost_upper: f64,
    /// Every link state with non-zero mass was accounted for (no δ cut).
    pub cost_exact: bool,
    /// All joint actions were evaluated (false: searched).
    pub actions_exhaustive: bool,
    /// Link states (or bound-tree nodes) evaluated over the whole plan, shared state table
    /// included.
    pub states_evaluated: u64,
    /// Joint actions evaluated, including the baseline descent that seeds a search.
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
    /// The planning-time budget ran out: the search or the chosen action's refinement
    /// stopped early; the action is the best found so far and its interval is rigorous.
    pub budget_exhausted: bool,
}

/// Why planning failed.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlanError {
    /// The team has no leader, so no cost to minimise (eq. 19).
    #[error("the team has no leader")]
    NoLeader,
    /// The team has no follower to plan for.
    #[error("the team has no follower")]
    NoFollower,
    /// The follower action set is empty.
    #[error("no follower actions")]
    NoActions,
    /// Robot `robot`, a follower, has no feasible move in the workspace.
    #[error("follower {robot} has no feasible move")]
    NoFeasibleAction {
        /// The robot's index (request order).
        robot: usize,
    },
    /// The H-step planner is exhaustive at every step, and a step has more joint actions than
    /// `PlanOptions::action_budget`.
    #[error(
        "the H-step planner evaluates every joint action: {joint_actions} exceed the action budget of {budget}"
    )]
    TooManyJointActions {
        /// The joint actions of the step (saturating at `u64::MAX`).
        joint_actions: u64,
        /// The action budget.
        budget: usize,
    },
    /// Sizes, values or noise of the problem are invalid; the message says which.
    #[error("invalid problem: {0}")]
    InvalidProblem(String),
    /// A Kalman update of a valid belief could not be factored in float64: the covariance
    /// is singular against measurement noise far below its own rounding (seen only at
    /// scales like variances of 1e-263 m² against a noise of 1e-302 m²).
    #[error("{0} in float64 (the covariance is too ill-conditioned against the measurement noise)")]
    Numerical(crate::ekf::EkfError),
    /// The deadline passed or the computation was cancelled.
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
}

/// The expected cost of one joint action and what it took.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostEstimate {
    /// Σ p·cost over the explored states, renormalised by their mass (inside the interval).
    pub expected: f64,
    /// Rigorous lower bound on the exact expected cost.
    pub lower: f64,
    /// Rigorous upper bound on the exact expected cost.
    pub upper: f64,
    /// All 2^k states of the uncertain links were evaluated (no δ/budget cut).
    pub exact: bool,
    /// Link states (enumeration) or bound-tree nodes evaluated.
    pub states_evaluated: u64,
    /// Probability mass not evaluated (ε-fixed deviations plus cut states).
    pub unexplored_mass: f64,
    /// Links whose state was enumerated or branched on (not ε-fixed).
    pub uncertain_links: usize,
    /// Refinement stopped early because the lower bound exceeded the caller's bar (see
    /// `expected_cost_below`): the interval is rigorous but wider than the target.
    pub pruned: bool,
    /// Refinement stopped because the planning-time budget ran out: the interval is
    /// rigorous but may be wider than the target.
    pub budget_exhausted: bool,
}

impl CostEstimate {
    /// A cost known exactly, from `states` link states.
    pub(super) fn exact(cost: f64, states: u64) -> Self {
        Self {
            expected: cost,
            lower: cost,
            upper: cost,
            exact: true,
            states_evaluated: states,
            unexplored_mass: 0.0,
            uncertain_links: 0,
            pruned: false,
            budget_exhausted: false,
        }
    }

    /// The estimate with its interval cut at zero. Every state's cost is the trace of a
    /// covariance, so the exact expected cost is ≥ 0; a negative end is the rounding of a
    /// belief that is positive semi-definite only up to validation's tolerance (the request
    /// fuzzer found costs of −2.5e-23).
    pub(super) fn non_negative(self) -> Self {
        Self {
            expected: self.expected.max(0.0),
            lower: self.lower.max(0.0),
            upper: self.upper.max(0.0),
            ..self
        }
    }
}

/// What an enumeration summed: Σ mass·cost and Σ mass over the evaluated states, and the mass
/// left out (ε-links' deviations plus any cut).
pub(super) struct Enumerated {
    /// Stopped early because the planning-time budget ran out.
    pub out_of_time: bool,
    pub weighted: f64,
    pub explored: f64,
    pub missing: f64,
    pub exact: bool,
    pub states: u64,
    pub uncertain_links: usize,
}

/// The interval [Σ p·c + m·C_all, Σ p·c + m·C_none] and the explored states' renormalised mean.
pub(super) fn enumerated_estimate(sums: Enumerated, cost_all: f64, cost_none: f64) -> CostEstimate {
    // C_all ≤ C_none, up to rounding: take the hull, so that the interval stays one.
    let (lower, upper) = (
        sums.weighted + sums.missing * cost_all,
        sums.weighted + sums.missing * cost_none,
    );
    let (lower, upper) = (lower.min(upper), lower.max(upper));
    let expected = if sums.explored > 0.0 {
        within(sums.weighted / sums.explored, lower, upper)
    } else {
        0.5 * (lower + upper)
    };
    CostEstimate {
        expected,
        lower,
        upper,
        // Exact means nothing was bounded instead of summed: no state cut, and no ε-fixed
        // link whose other state has mass (epsilon 0.4999999 fixed every link and reported
        // "exact" with a 9× wide interval).
        exact: sums.exact && sums.missing == 0.0,
        states_evaluated: sums.states,
        unexplored_mass: sums.missing,
        uncertain_links: sums.uncertain_links,
        pruned: false,
        budget_exhausted: sums.out_of_time,
    }
}

/// `value` limited to `[lo, hi]`. Not `f64::clamp`, which panics when rounding leaves `lo` a
/// hair above `hi` or a bound is NaN (the fuzzer found `min = 0.4700000000000001, max =
/// 0.47000000000000003`): then the result is `lo`, and a NaN bound is ignored.
pub(super) fn within(value: f64, lo: f64, hi: f64) -> f64 {
    value.min(hi).max(lo)
}

/// A link probability worth enumerating or branching on: min(p, 1 − p) is positive and at least ε.
pub(super) fn is_uncertain_probability(p: f64, epsilon: f64) -> bool {
    let q = p.min(1.0 - p);
    q >= epsilon && q > 0.0
}

/// Relative tolerance under which two expected costs tie.
pub(super) const TIE_TOLERANCE: f64 = 1e-12;

/// `a` and `b` tie: equal up to [`TIE_TOLERANCE`] relative (equal if either is not finite).
pub(super) fn ties(a: f64, b: f64) -> bool {
    if !(a.is_finite() && b.is_finite()) {
        return a == b;
    }
    (a - b).abs() <= TIE_TOLERANCE * a.abs().max(b.abs())
}

/// `lower` is above `bar` beyond the tie tolerance: an action with this lower bound can
/// neither beat nor tie one whose cost is ≤ `bar`.
pub(super) fn beyond(lower: f64, bar: f64) -> bool {
    lower > bar && !ties(lower, bar)
}
