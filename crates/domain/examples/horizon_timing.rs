//! Times the H-step planner on the paper's Table I team (docs/planner.md, "Looking ahead: H
//! steps"): `cargo run --release -p clamp-domain --example horizon_timing`.
//!
//! The team is `fixtures::paper_team`'s (variance 0.1 m², relative-position noise 0.05·I, the
//! leader moving (0.7, 0.7) at every step), with the exact link probabilities. H = 1 and 2 are
//! exact (no pruning); H = 3 is shown exact when `HORIZON_EXACT3=1`, and with link states of
//! probability below 1e-2 and 1e-3 pruned (their mass bounded); H = 4 pruned below 1e-2.

use std::time::Instant;

use clamp_domain::cancel::Cancel;
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{HorizonOptions, PlanOptions, plan, plan_horizon};
use clamp_domain::table1;
use nalgebra::{Matrix2, Vector2};

fn main() {
    let mut problem = table1::problem(
        0.1,
        MeasurementModel::RelativePosition {
            noise: Matrix2::identity() * 0.05,
        },
    );
    let leader = Vector2::new(0.7, 0.7);
    problem.team.robots[0].control = leader;
    let options = PlanOptions {
        method: Method::Exact,
        ..PlanOptions::default()
    };
    let one_step = plan(&problem, &options, &Cancel::never()).expect("plans");
    println!(
        "plan (one step): {:?}, expected {:.9}",
        one_step.follower_controls, one_step.expected_cost
    );
    let mut runs: Vec<(usize, f64)> = vec![(1, 0.0), (2, 0.0), (3, 1e-2), (3, 1e-3), (4, 1e-2)];
    if std::env::var("HORIZON_EXACT3").is_ok_and(|v| v == "1") {
        runs.push((3, 0.0));
    }
    println!(
        "| H | prune below | ms/plan | nodes | link states | actions (pruned) | exact | expected | interval | first action |"
    );
    println!("|---|---|---|---|---|---|---|---|---|---|");
    for (horizon, prune_below) in runs {
        let controls = vec![vec![leader]; horizon];
        let horizon_options = HorizonOptions {
            prune_below,
            ..HorizonOptions::default()
        };
        let run = || {
            plan_horizon(
                &problem,
                &controls,
                horizon,
                &options,
                &horizon_options,
                &Cancel::never(),
            )
            .expect("plans")
        };
        let start = Instant::now();
        let p = run();
        let first = start.elapsed().as_secs_f64();
        let repeats = if first > 0.5 { 0 } else { 5 };
        let start = Instant::now();
        for _ in 0..repeats {
            run();
        }
        let ms = if repeats == 0 {
            first * 1e3
        } else {
            start.elapsed().as_secs_f64() * 1e3 / repeats as f64
        };
        let moves: Vec<String> = p
            .plan
            .follower_controls
            .iter()
            .map(|(i, u)| format!("r{}: ({:+.0}, {:+.0})", i + 1, u.x, u.y))
            .collect();
        println!(
            "| {horizon} | {prune_below:e} | {ms:.3} | {} | {} | {} ({}) | {} | {:.9} | [{:.9}, {:.9}] | {} |",
            p.nodes_expanded,
            p.plan.states_evaluated,
            p.plan.actions_evaluated,
            p.actions_pruned,
            p.plan.cost_exact,
            p.plan.expected_cost,
            p.plan.cost_lower,
            p.plan.cost_upper,
            moves.join(", ")
        );
    }
}
