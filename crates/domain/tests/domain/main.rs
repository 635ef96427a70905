//! The domain's integration tests, one binary: link prediction against independent
//! references and the paper, and the planner against brute force.

mod layering;
mod link_algorithm1;
mod link_paper_fidelity;
mod link_properties;
mod link_rank_one_cases;
mod link_reference_cases;
mod link_series_finite;
mod planner_bound_tree;
mod planner_degenerate_priors;
mod planner_expected_cost;
mod planner_horizon;
mod planner_plan;
mod planner_state_table;
mod planner_world;
mod support;
