//! The planner on random fleet layouts (`fixtures::fleet_team`): per team size and measurement
//! model, the wall time per plan (p50, p95, max) and the widest interval relative to the
//! expected cost, over `LAYOUTS` seeded layouts (default 10, seeds 1000 on; `--first-seed`
//! for held-out ones), with how many intervals are wider than 1 % and the states evaluated.
//!
//! cargo run --release -p clamp-domain --features fixtures --example planner_fleet
//!   [-- --layouts N] [--first-seed S] [--planning-time-ms T] [--sizes 20,32,48] [--threads N]
//!
//! One thread per plan unless `--threads` says more; nothing else should be running: the
//! figures are wall-clock times.

use std::time::{Duration, Instant};

use clamp_domain::cancel::Cancel;
use clamp_domain::fixtures::{FLEET_SIZES, fleet_models, fleet_team};
use clamp_domain::planner::{PlanOptions, plan};

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * (sorted.len() as f64 - 1.0)).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let layouts: u64 = flag("--layouts").map_or(10, |v| v.parse().expect("--layouts N"));
    let planning_time = flag("--planning-time-ms")
        .map(|v| Duration::from_secs_f64(v.parse::<f64>().expect("--planning-time-ms T") / 1e3));
    let sizes: Vec<usize> = flag("--sizes").map_or(vec![20, 32, 48], |v| {
        v.split(',')
            .map(|s| s.parse().expect("--sizes 20,32"))
            .collect()
    });
    let threads: usize = flag("--threads").map_or(1, |v| v.parse().expect("--threads N"));
    let first_seed: u64 = flag("--first-seed").map_or(1000, |v| v.parse().expect("--first-seed S"));
    let options = PlanOptions {
        planning_time,
        threads,
        ..PlanOptions::default()
    };
    println!(
        "| nodes (L/F/A) | model | layouts | p50 ms | p95 ms | max ms | widest interval | > 1 % | states | exhausted | budget | threads |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|---:|");
    for (leaders, followers, anchors) in FLEET_SIZES {
        let nodes = leaders + followers + anchors;
        if !sizes.contains(&nodes) {
            continue;
        }
        for (name, model) in fleet_models() {
            let mut times = Vec::new();
            let mut widest = 0.0_f64;
            let (mut exhausted, mut over, mut states) = (0, 0, 0);
            for seed in first_seed..first_seed + layouts {
                let problem = fleet_team(leaders, followers, anchors, model, seed);
                let start = Instant::now();
                let p = plan(&problem, &options, &Cancel::never()).expect("plans");
                times.push(start.elapsed().as_secs_f64() * 1e3);
                let width = (p.cost_upper - p.cost_lower) / p.expected_cost;
                widest = widest.max(width);
                // The goal: 1 % of the expected cost (the tolerance, 1 % of the lower bound,
                // is within it), to rounding.
                over += usize::from(width > 0.01 * (1.0 + 1e-9));
                states += p.states_evaluated;
                exhausted += usize::from(p.budget_exhausted);
            }
            times.sort_by(f64::total_cmp);
            println!(
                "| {nodes} ({leaders}/{followers}/{anchors}) | {name} | {layouts} | {:.1} | {:.1} | {:.1} | {:.2} % | {over} | {states} | {exhausted} | {} | {threads} |",
                percentile(&times, 0.5),
                percentile(&times, 0.95),
                times[times.len() - 1],
                100.0 * widest,
                planning_time.map_or("none".to_string(), |t| format!("{t:?}")),
            );
        }
    }
}
