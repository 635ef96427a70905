//! Prints what the planner did per team size (the README's scaling table):
//! `cargo run --release --example planner_scaling`

#[path = "../benches/planner_teams.rs"]
mod planner_teams;

use std::time::Instant;

use clamp_planner::cancel::Cancel;
use clamp_planner::planner::plan;
use planner_teams::{SIZES, bench_options, paper_team, scaled_team};

fn main() {
    println!(
        "| nodes | L/F/A | links | uncertain (chosen) | actions evaluated | exhaustive | states evaluated | exact | interval width (rel.) | ms/plan |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    let options = bench_options();
    let mut rows = vec![("paper".to_string(), paper_team())];
    rows.extend(
        SIZES
            .iter()
            .map(|&(l, f, a)| (format!("{l}/{f}/{a}"), scaled_team(l, f, a))),
    );
    for (label, problem) in rows {
        let nodes = problem.team.robot_count() + problem.team.anchors.len();
        let runs = 5;
        let start = Instant::now();
        let mut result = None;
        for _ in 0..runs {
            result = Some(plan(&problem, &options, &Cancel::never()).expect("plans"));
        }
        let ms = start.elapsed().as_secs_f64() * 1e3 / runs as f64;
        let p = result.expect("ran");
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
