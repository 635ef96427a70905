//! CLAMP-LF planning: the one-step MDP (OS-MDP, eqs. 18–20) and the A-optimality baseline.

use nalgebra::Vector2;

use crate::belief::TeamBelief;
use crate::cancel::{Cancel, Interrupted};
use crate::link::Method;
use crate::measurement::MeasurementModel;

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
    /// Largest link-state probability mass left unexplored.
    pub delta: f64,
    /// Most link states evaluated per joint action.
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
            action_budget: 3125,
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
    #[error(transparent)]
    Interrupted(#[from] Interrupted),
}

/// Chooses the followers' joint action (eq. 20 or the baseline), checking `cancel` as it goes.
pub fn plan(
    problem: &PlanningProblem,
    options: &PlanOptions,
    cancel: &Cancel,
) -> Result<Plan, PlanError> {
    let _ = (problem, options, cancel);
    todo!("planner issue")
}
