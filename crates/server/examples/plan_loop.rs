//! A loop of paper-team plans (conversion + `plan()`), for instruction counts that do not
//! depend on the machine's load (docs/benchmarks.md quotes them):
//!
//! ```text
//! cargo build --release --example plan_loop
//! PLANS=300 valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null \
//!     target/release/examples/plan_loop        # I refs ÷ 300 = instructions per plan
//! ```
//!
//! (The example uses the system allocator; the server binary uses mimalloc.)

use clamp_domain::cancel::Cancel;

fn main() {
    let plans: usize = std::env::var("PLANS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(300);
    let request = clamp_load::workload::paper_team();
    let limits = clamp_api::limits::Limits::DEFAULT;
    let mut total_cost = 0.0;
    for _ in 0..plans {
        let input = clamp_api::convert::plan_input(&request, &limits)
            .expect("the paper team is a valid request");
        let plan = clamp_domain::planner::plan(&input.problem, &input.options, &Cancel::never())
            .expect("the paper team plans");
        total_cost += plan.expected_cost;
    }
    // Printed so that the loop cannot be optimised away.
    println!(
        "{plans} plans, mean expected cost {}",
        total_cost / plans as f64
    );
}
