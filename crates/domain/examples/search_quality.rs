//! How good is the searched joint action? On fleet layouts (`fixtures::fleet_team`) with 5 and
//! 6 followers (3,125 and 15,625 joint actions, past the default `action_budget` of 625, so
//! the planner searches by coordinate descent), the plan with the default options against
//! the exhaustive argmin (`action_budget` = every joint action), for both measurement models:
//! how often the search finds the argmin (the same action, or one whose cost ties it), and
//! the relative cost gap E[searched] / E[argmin] − 1 when it does not.
//!
//! cargo run --release -p clamp-domain --features fixtures --example search_quality
//!   [-- --layouts N] [--planning-time-ms T]
//!
//! With `--planning-time-ms` the searched plans get that budget, which the planner spends on
//! pairwise moves after the descent (docs/planner.md).
//!
//! Both plans refine their chosen action to the same target (δ, state budget), so the gap
//! compares two estimates of that precision; `rigorous` counts the misses whose intervals do
//! not overlap (the searched action is certainly worse).

use std::time::Duration;

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::{fleet_models, fleet_team};
use clamp_domain::planner::{PlanOptions, plan};

/// (leaders, followers, anchors): 5 and 6 followers.
const TEAMS: [(usize, usize, usize); 2] = [(3, 5, 4), (3, 6, 4)];

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let layouts: u64 = args
        .iter()
        .position(|a| a == "--layouts")
        .and_then(|i| args.get(i + 1))
        .map_or(20, |v| v.parse().expect("--layouts N"));
    let planning_time = args
        .iter()
        .position(|a| a == "--planning-time-ms")
        .and_then(|i| args.get(i + 1))
        .map(|v| Duration::from_secs_f64(v.parse::<f64>().expect("--planning-time-ms T") / 1e3));
    let search = PlanOptions {
        planning_time,
        ..PlanOptions::default()
    };
    println!(
        "| followers (joint actions) | model | layouts | argmin found | mean gap | max gap | \
         certainly worse | actions searched (mean) |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|");
    for (leaders, followers, anchors) in TEAMS {
        let actions = 5usize.pow(followers as u32);
        for (name, model) in fleet_models() {
            let (mut found, mut certainly_worse) = (0, 0);
            let (mut gap_sum, mut gap_max) = (0.0_f64, 0.0_f64);
            let mut searched_actions = 0u64;
            for seed in 0..layouts {
                let problem = fleet_team(leaders, followers, anchors, model, 2000 + seed);
                let searched = plan(&problem, &search, &Cancel::never()).expect("plans");
                assert!(!searched.actions_exhaustive, "searched, not exhausted");
                let exhaustive = PlanOptions {
                    action_budget: actions,
                    ..PlanOptions::default()
                };
                let best = plan(&problem, &exhaustive, &Cancel::never()).expect("plans");
                assert!(best.actions_exhaustive);
                searched_actions += searched.actions_evaluated;
                let gap = (searched.expected_cost / best.expected_cost - 1.0).max(0.0);
                let same = searched.follower_controls == best.follower_controls;
                if same || gap <= 1e-12 {
                    found += 1;
                } else {
                    gap_sum += gap;
                    gap_max = gap_max.max(gap);
                    if searched.cost_lower > best.cost_upper {
                        certainly_worse += 1;
                    }
                }
            }
            let misses = layouts as usize - found;
            let mean_gap = if misses > 0 {
                gap_sum / misses as f64
            } else {
                0.0
            };
            println!(
                "| {followers} ({actions}) | {name} | {layouts} | {found}/{layouts} | {:.3} % | \
                 {:.3} % | {certainly_worse} | {:.0} |",
                mean_gap * 100.0,
                gap_max * 100.0,
                searched_actions as f64 / layouts as f64
            );
        }
    }
}
