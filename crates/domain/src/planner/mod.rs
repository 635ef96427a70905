//! CLAMP-LF planning: the one-step MDP (OS-MDP, eqs. 18–20), the A-optimality baseline, and
//! the H-step look-ahead over the same model.
//!
//! Layered bottom to top; a module imports only from the layers below it:
//!
//! 1. `problem` (what a plan is asked) and `outcome` (what it answers: plan, errors,
//!    cost estimates, ties);
//! 2. kernels: `kalman` (leaders' trace, SPD inverse, one link's covariance update),
//!    `state_walk` (every state of a few links, depth first), `cost` (one link state's
//!    cost, eq. 19) and `links` (the possible links and their prediction under a joint
//!    action);
//! 3. the expectation over link states (eq. 20): `states` (ε-fixing, enumeration of few
//!    uncertain links, else the bound tree), `bound_tree` (rigorous intervals by branch
//!    and bound) and `state_table` (one table of every state's cost shared by all joint
//!    actions, linear model);
//! 4. `search`: the argmin over joint actions, exhaustive or by coordinate descent;
//! 5. `plan`: the whole plan;
//! 6. `horizon`: H steps ahead, expectimax over link states with `plan`'s kernels at every
//!    step and its expectation at the last (issue 26).
//!
//! Decisions are written down in `docs/planner.md`.

mod bound_tree;
mod cost;
mod horizon;
mod kalman;
mod links;
mod outcome;
mod plan;
mod problem;
mod search;
mod state_table;
mod state_walk;
mod states;

pub use cost::PredictedPrior;
pub use horizon::{HorizonObjective, HorizonOptions, HorizonPlan, plan_horizon, plan_horizon_in};
pub use links::{LinkOutcome, LinkPredictor, LinkSpec, possible_links};
pub use outcome::{CostEstimate, Plan, PlanError, PlannedLink};
pub use plan::{evaluate_joint, evaluate_joint_below, plan, plan_in};
pub use problem::{
    PlanOptions, PlanWorld, PlanningProblem, Policy, StateOptions, TieBreak,
    default_follower_actions,
};
pub use state_table::StateCostTable;
pub use states::{expected_cost, expected_cost_below};
