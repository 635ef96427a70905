//! What a plan is asked: the problem (team belief, range, measurement model, actions) and
//! the options (policy, link prediction, budgets, tie-break).

use std::time::{Duration, Instant};

use nalgebra::Vector2;

use crate::belief::{Role, TeamBelief};
use crate::link::Method;
use crate::measurement::MeasurementModel;
use crate::world::{LinkModel, Workspace};

/// What to plan for: the team's belief before the move and the world's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct PlanningProblem {
    /// The team's belief before the move.
    pub team: TeamBelief,
    /// Range ρ > 0 (eq. 3).
    pub range: f64,
    /// The sensor of every link (eq. 22 or 23), with its noise.
    pub model: MeasurementModel,
    /// Candidate displacements, the same set for every follower.
    pub follower_actions: Vec<Vector2<f64>>,
}

/// What a [`PlanningProblem`] leaves out, all optional (the default is the paper's world: an
/// empty plane, disk links, every follower with the shared actions and range): the map, the
/// link model, and each robot's own candidate moves and range.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PlanWorld {
    /// Where followers may move (a move is feasible when it stays inside the boundary and
    /// meets no obstacle) and what blocks line of sight.
    pub workspace: Workspace,
    /// When a link exists: within range, or within range and in line of sight.
    pub link_model: LinkModel,
    /// Per robot (request order), its own candidate moves, overriding the problem's
    /// `follower_actions`; `None`, or a robot past the end: the shared set. Leaders' are unused.
    pub robot_actions: Vec<Option<Vec<Vector2<f64>>>>,
    /// Per robot, its own range ρ (m); `None`, or past the end: the problem's. A link's range
    /// is the smaller of its two nodes' (anchors have the problem's).
    pub robot_ranges: Vec<Option<f64>>,
}

impl PlanWorld {
    /// Robot `i`'s candidate moves.
    pub fn candidate_actions<'a>(
        &'a self,
        problem: &'a PlanningProblem,
        i: usize,
    ) -> &'a [Vector2<f64>] {
        match self.robot_actions.get(i) {
            Some(Some(own)) => own,
            _ => &problem.follower_actions,
        }
    }

    /// Node `node`'s range (robots `0..n`, anchors after them).
    pub fn node_range(&self, problem: &PlanningProblem, node: usize) -> f64 {
        self.robot_ranges
            .get(node)
            .copied()
            .flatten()
            .unwrap_or(problem.range)
    }

    /// Per follower (robot order): its index and the candidate moves feasible from its mean
    /// in the workspace, in candidate order (all of them without a map).
    pub fn follower_actions(&self, problem: &PlanningProblem) -> Vec<(usize, Vec<Vector2<f64>>)> {
        let team = &problem.team;
        (0..team.robot_count())
            .filter(|&i| team.robots[i].role == Role::Follower)
            .map(|i| {
                let candidates = self.candidate_actions(problem, i);
                let from = team.position(i);
                let feasible = self
                    .workspace
                    .feasible_actions(from, candidates)
                    .into_iter()
                    .map(|a| candidates[a])
                    .collect();
                (i, feasible)
            })
            .collect()
    }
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
    /// A-optimality baseline 30: links decided by predicted mean distances.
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
    Random {
        /// Seed of the choice.
        seed: u64,
    },
}

/// Planner options; [`Default`] gives the documented defaults.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanOptions {
    /// Which policy chooses the joint action.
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
    /// How ties between joint actions of equal expected cost are broken.
    pub tie_break: TieBreak,
    /// Planning-time budget: once it has passed, the search evaluates no further joint
    /// action and the chosen one's refinement stops; the plan is the best action found so far
    /// with its rigorous interval (`Plan::budget_exhausted`). `None`: no budget (the
    /// caller's deadline, through [`crate::cancel::Cancel`], stays the hard limit).
    pub planning_time: Option<Duration>,
    /// The chosen action's refinement also stops once its interval is at most this fraction
    /// of its lower bound (0: δ alone decides). The default is the 1 % a fleet asked of every
    /// interval; measured on the fleet layouts, refining further (to 0.5 %, or to δ's width,
    /// often < 0.1 %) was most of a 32- or 48-node plan's time, for no change of action.
    pub interval_tolerance: f64,
    /// Threads one plan may use (≥ 1; the service gives a plan the cores other requests
    /// leave free). The plan is identical whatever the count: only the chosen action's
    /// refinement is split (two sibling bound-tree nodes priced at once).
    pub threads: usize,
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
            planning_time: None,
            interval_tolerance: 1e-2,
            threads: 1,
        }
    }
}

/// How far to enumerate link states (see [`PlanOptions`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StateOptions {
    /// Links with probability < ε or > 1 − ε are fixed to 0 or 1.
    pub epsilon: f64,
    /// Largest link-state mass left unexplored; the bound tree's target width is
    /// δ·(C_none − C_all).
    pub delta: f64,
    /// Most link states (enumeration) or bound-tree nodes.
    pub state_budget: usize,
    /// Screening (the joint-action search comparing candidates): the bound tree stops at
    /// its root — closed-form bounds and the second-order estimate — whatever the budget.
    /// The enumeration of few uncertain links is unaffected.
    pub screen: bool,
    /// Refinement stops at this instant (the plan's time budget) with the bounds it has,
    /// which stay rigorous; `None`: no time limit.
    pub stop_at: Option<Instant>,
    /// The bound tree also stops once its width is at most this fraction of its lower bound.
    pub interval_tolerance: f64,
    /// Threads the bound tree may use (≥ 1): its refinement prices two sibling nodes at
    /// once on two. The tree, its bounds and the answer do not depend on it.
    pub threads: usize,
}

impl StateOptions {
    /// The time budget has run out.
    pub fn out_of_time(&self) -> bool {
        self.stop_at.is_some_and(|at| Instant::now() >= at)
    }
}
