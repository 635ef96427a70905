//! Prints what the planner did per team size (the README's scaling table):
//! `cargo run --release --example planner_scaling`; `PLAN_BUDGET=N` overrides the state
//! budget (tree nodes) to show the time/width trade-off.

use std::time::Instant;

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::{SIZES, bench_options, paper_team, scaled_team, scaled_team_with};
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::plan;

fn main() {
    println!(
        "| nodes | L/F/A | links | uncertain (chosen) | actions evaluated | exhaustive | states evaluated | exact | interval width (rel.) | ms/plan |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let mut options = bench_options();
    if let Some(b) = std::env::var("PLAN_BUDGET")
        .ok()
        .and_then(|v| v.parse().ok())
    {
        options.state_budget = b;
    }
    let mut rows = vec![("paper".to_string(), paper_team())];
    rows.extend(
        SIZES
            .iter()
            .map(|&(l, f, a)| (format!("{l}/{f}/{a}"), scaled_team(l, f, a))),
    );
    // The goal's size on other layouts: denser and sparser grids, another jitter, and the
    // range model (eq. 23) instead of relative positions.
    for (label, spacing, seed) in [("3.0 m grid", 3.0, 7), ("4.0 m grid", 4.0, 11)] {
        rows.push((
            format!("4/8/8, {label}"),
            scaled_team_with(4, 8, 8, spacing, seed),
        ));
    }
    rows.push((
        "4/8/8, seed 2".to_string(),
        scaled_team_with(4, 8, 8, 3.5, 2),
    ));
    let mut range = scaled_team(4, 8, 8);
    range.model = MeasurementModel::Range {
        noise_variance: 0.05,
    };
    rows.push(("4/8/8, range model".to_string(), range));
    for (label, problem) in rows {
        let nodes = problem.team.robot_count() + problem.team.anchors.len();
        // One warm-up plan (also the result shown), then the mean of up to 5 timed plans.
        let start = Instant::now();
        let p = plan(&problem, &options, &Cancel::never()).expect("plans");
        let first = start.elapsed().as_secs_f64();
        let runs = if first > 1.0 { 1 } else { 5 };
        let start = Instant::now();
        for _ in 0..runs {
            plan(&problem, &options, &Cancel::never()).expect("plans");
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / runs as f64;
        let width = (p.cost_upper - p.cost_lower) / p.expected_cost;
        println!(
            "| {nodes} | {label} | {} | {} | {} | {} | {} | {} | {:.2e} | {:.3} |",
            p.links.len(),
            p.uncertain_links,
            p.actions_evaluated,
            p.actions_exhaustive,
            p.states_evaluated,
            p.cost_exact,
            width,
            ms
        );
    }
}
