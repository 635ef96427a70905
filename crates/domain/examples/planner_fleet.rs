//! The planner on random fleet layouts (`fixtures::fleet_team`): per team size and measurement
//! model, the wall time per plan (p50, p95, max) and the widest interval relative to the
//! expected cost, over `LAYOUTS` seeded layouts (default 10, seeds 1000 on; `--first-seed`
//! for held-out ones), with how many intervals are wider than 1 % and the states evaluated.
//!
//! cargo run --release -p clamp-domain --features fixtures --example planner_fleet
//!   [-- --layouts N] [--first-seed S] [--planning-time-ms T] [--sizes 20,32,48] [--threads N]
//!
//! One thread per plan unless `--threads` says more; nothing else should be running: the
//! figures are wall-clock times. The server's `plan_fleet` measures the same through gRPC.

use std::time::Instant;

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::fleet_bench::{FleetRun, FleetSummary};
use clamp_domain::planner::{PlanOptions, plan};

fn main() {
    let run = FleetRun::from_args();
    let threads: usize = run
        .flag("--threads")
        .map_or(1, |v| v.parse().expect("--threads N"));
    let options = PlanOptions {
        planning_time: run.planning_time,
        threads,
        ..PlanOptions::default()
    };
    println!(
        "| nodes (L/F/A) | model | {} | budget | threads |",
        FleetSummary::HEADER
    );
    println!("|---|---|{}|---|---:|", FleetSummary::ALIGN);
    for row in run.rows() {
        let mut summary = FleetSummary::default();
        for seed in run.seeds() {
            let problem = row.team(seed);
            let start = Instant::now();
            let p = plan(&problem, &options, &Cancel::never()).expect("plans");
            summary.record(
                start.elapsed().as_secs_f64() * 1e3,
                (p.cost_lower, p.cost_upper, p.expected_cost),
                p.states_evaluated,
                p.budget_exhausted,
            );
        }
        println!(
            "| {} | {} | {} | {threads} |",
            row.label(),
            summary.cells(),
            run.budget()
        );
    }
}
