//! What pruning costs the H = 3 look-ahead (docs/planner.md, "Looking ahead: H steps"):
//! on seeded variants of the paper's Table I team (prior variance, leader direction and
//! measurement model drawn per case), the exact H = 3 plan against plans whose light link
//! states are bounded instead of expanded.
//!
//! cargo run --release -p clamp-domain --example horizon_pruning -- [CASES]
//!
//! Per threshold: how often the first joint action is the exact one, the largest relative
//! difference of the expected cost, whether every pruned interval contains the exact value,
//! and a rigorous bound on the optimality gap: the pruned choice's exact value is at most its
//! interval's upper end, so gap ≤ upper_pruned − exact optimum.

use std::time::Instant;

use clamp_domain::cancel::Cancel;
use clamp_domain::link::Method;
use clamp_domain::measurement::MeasurementModel;
use clamp_domain::planner::{HorizonOptions, HorizonPlan, PlanOptions, plan_horizon};
use clamp_domain::table1;
use nalgebra::{Matrix2, Vector2};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn main() {
    let cases: usize = std::env::args()
        .nth(1)
        .map_or(8, |a| a.parse().expect("CASES is a count"));
    let thresholds = [1e-3, 1e-2];
    let options = PlanOptions {
        method: Method::Exact,
        ..PlanOptions::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    // Per threshold: agreements, max relative cost difference, all contained, max gap bound.
    let mut stats = vec![(0usize, 0.0f64, true, 0.0f64, 0.0f64); thresholds.len()];
    let mut exact_ms = 0.0;
    println!(
        "| case | model | variance | exact H=3 ms | exact first action | pruned 1e-3 | pruned 1e-2 |"
    );
    println!("|---|---|---|---|---|---|---|");
    for case in 0..cases {
        let variance = rng.random_range(0.02..0.3);
        let range_model = case % 2 == 1;
        let model = if range_model {
            MeasurementModel::Range {
                noise_variance: 0.03,
            }
        } else {
            MeasurementModel::RelativePosition {
                noise: Matrix2::identity() * 0.05,
            }
        };
        let mut problem = table1::problem(variance, model);
        let angle: f64 = rng.random_range(0.0..std::f64::consts::TAU);
        let leader = Vector2::new(angle.cos(), angle.sin());
        problem.team.robots[0].control = leader;
        let controls = vec![vec![leader]; 3];
        let run = |prune_below| {
            let start = Instant::now();
            let p: HorizonPlan = plan_horizon(
                &problem,
                &controls,
                3,
                &options,
                &HorizonOptions {
                    prune_below,
                    ..HorizonOptions::default()
                },
                &Cancel::never(),
            )
            .expect("plans");
            (p, start.elapsed().as_secs_f64() * 1e3)
        };
        let (exact, ms) = run(0.0);
        exact_ms += ms / cases as f64;
        let describe = |p: &HorizonPlan| {
            p.plan
                .follower_controls
                .iter()
                .map(|(i, u)| format!("r{}({:+.0},{:+.0})", i + 1, u.x, u.y))
                .collect::<Vec<_>>()
                .join(" ")
        };
        let mut cells = Vec::new();
        for (k, &threshold) in thresholds.iter().enumerate() {
            let (pruned, pms) = run(threshold);
            let same = pruned.plan.follower_controls == exact.plan.follower_controls;
            let x = exact.plan.expected_cost;
            let relative = (pruned.plan.expected_cost - x).abs() / x;
            let contains = if same {
                pruned.plan.cost_lower <= x * (1.0 + 1e-12)
                    && x <= pruned.plan.cost_upper * (1.0 + 1e-12)
            } else {
                // A different action's interval bounds that action, not the optimum.
                pruned.plan.cost_upper >= x * (1.0 - 1e-12)
            };
            let gap = (pruned.plan.cost_upper - x).max(0.0) / x;
            let s = &mut stats[k];
            s.0 += usize::from(same);
            s.1 = s.1.max(relative);
            s.2 &= contains;
            s.3 = s.3.max(gap);
            s.4 += pms / cases as f64;
            cells.push(format!(
                "{} {:.1} ms, Δ {:.1e}",
                if same { "same" } else { "DIFFERENT" },
                pms,
                relative
            ));
        }
        println!(
            "| {case} | {} | {variance:.3} | {ms:.0} | {} | {} | {} |",
            if range_model { "range" } else { "linear" },
            describe(&exact),
            cells[0],
            cells[1]
        );
    }
    println!(
        "\n| prune below | same first action | max relative cost difference | intervals contain the exact value | max gap bound (relative) | mean ms |"
    );
    println!("|---|---|---|---|---|---|");
    for (k, threshold) in thresholds.iter().enumerate() {
        let (same, relative, contains, gap, ms) = stats[k];
        println!(
            "| {threshold:e} | {same}/{cases} | {relative:.1e} | {contains} | {gap:.1e} | {ms:.0} |"
        );
    }
    println!("| 0 (exact) | | | | | {exact_ms:.0} |");
}
