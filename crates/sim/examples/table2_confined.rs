//! Table II's two main columns (OS-MDP with the paper's probabilities and A-optimality, ties
//! first, 200 trials, seeds 1000 + trial, `Scenario::table_one` as `reproduce` sets it up)
//! with the followers confined to the paper's 10 m × 10 m environment, [0, 10]², against the
//! unconfined runs. Only the planner is confined (the followers' moves must end inside the
//! square, as the issue asks); the world and the leader are as in the reproduction.
//!
//! cargo run --release -p clamp-sim --example table2_confined [-- TRIALS]

use clamp_domain::cancel::Cancel;
use clamp_domain::planner::{Plan, PlanOptions, PlanWorld, PlanningProblem, Policy, TieBreak};
use clamp_domain::world::{Polygon, Workspace};
use clamp_sim::{
    BackendError, InProcess, MeasurementSpec, MethodSpec, PlannerBackend, Scenario, run,
};
use nalgebra::Vector2;

/// The in-process planner in the 10 m × 10 m square; counts the steps it confined.
struct Confined {
    world: PlanWorld,
    limited_steps: usize,
    steps: usize,
}

impl PlannerBackend for Confined {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        let plan = clamp_domain::planner::plan_in(problem, &self.world, options, &Cancel::never())?;
        self.steps += 1;
        if plan.feasible_actions.iter().any(|&k| k < 5) {
            self.limited_steps += 1;
        }
        Ok(plan)
    }

    fn plan_in(
        &mut self,
        problem: &PlanningProblem,
        _: &PlanWorld,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        self.plan(problem, options)
    }
}

fn mean_var(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (
        m,
        v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0),
    )
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let trials: usize = std::env::args().nth(1).map_or(Ok(200), |a| a.parse())?;
    let square = Polygon::rectangle(Vector2::new(0.0, 0.0), Vector2::new(10.0, 10.0))?;
    println!(
        "| model | variant | unconfined: mean (var) | confined: mean (var) | paired difference ± 95 % | steps confined |"
    );
    println!("|---|---|---|---|---|---|");
    let models = [
        (
            "linear",
            MeasurementSpec::RelativePosition {
                noise: [[0.01, 0.0], [0.0, 0.01]],
            },
        ),
        (
            "range",
            MeasurementSpec::Range {
                noise_variance: 0.01,
            },
        ),
    ];
    let variants = [
        (
            "OS-MDP (paper, ties first)",
            Policy::ExpectedCost,
            MethodSpec::Paper { degree: 150 },
        ),
        (
            "A-optimality (ties first)",
            Policy::MeanDistance,
            MethodSpec::MeanDistance,
        ),
    ];
    for (model_name, measurement) in models {
        for (label, policy, method) in variants {
            let mut confined = Confined {
                world: PlanWorld {
                    workspace: Workspace {
                        boundary: Some(square.clone()),
                        obstacles: Vec::new(),
                    },
                    ..PlanWorld::default()
                },
                limited_steps: 0,
                steps: 0,
            };
            let (mut free, mut boxed) = (Vec::new(), Vec::new());
            for trial in 0..trials {
                let scenario = Scenario {
                    name: format!("table2 trial {trial}"),
                    seed: 1000 + trial as u64,
                    policy,
                    method,
                    correlated_links: true,
                    tie_break: TieBreak::First,
                    ..Scenario::table_one(measurement)
                };
                free.push(run(&scenario, &mut InProcess, |_| {})?.final_leader_trace());
                boxed.push(run(&scenario, &mut confined, |_| {})?.final_leader_trace());
            }
            let (fm, fv) = mean_var(&free);
            let (bm, bv) = mean_var(&boxed);
            let d: Vec<f64> = boxed.iter().zip(&free).map(|(b, f)| b - f).collect();
            let (dm, dv) = mean_var(&d);
            let ci = 1.96 * (dv / trials as f64).sqrt();
            println!(
                "| {model_name} | {label} | {fm:.4} ({fv:.4}) | {bm:.4} ({bv:.4}) | {dm:+.4} ± {ci:.4} | {:.1} % |",
                100.0 * confined.limited_steps as f64 / confined.steps.max(1) as f64
            );
        }
    }
    println!("\n{trials} trials per row; confined minus unconfined, paired by seed.");
    Ok(())
}
