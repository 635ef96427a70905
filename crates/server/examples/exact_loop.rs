//! Exact on the load generator's PredictConnectivity batches (1000 links each), for instruction
//! counts that do not depend on the machine's load (docs/benchmarks.md quotes them):
//!
//! ```text
//! cargo build --release --example exact_loop
//! BATCHES=16 valgrind --tool=cachegrind --cache-sim=no --cachegrind-out-file=/dev/null \
//!     target/release/examples/exact_loop        # I refs ÷ (1000 × BATCHES) = per link
//! ```

use clamp_api::pb;
use clamp_api::{convert, limits::Limits};
use clamp_domain::link::{self, LinkPrediction};
use clamp_load::{Rpc, Team, Workload};

fn main() {
    let batches: usize = std::env::var("BATCHES")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(16);
    let Workload::PredictConnectivity(pool) = Workload::build(
        Rpc::PredictConnectivity,
        1000,
        pb::PredictionMethod::Exact,
        Team::Paper,
        1,
    ) else {
        unreachable!("asked for PredictConnectivity")
    };
    let inputs: Vec<_> = pool
        .iter()
        .map(|request| convert::predict_input(request, &Limits::DEFAULT).expect("valid"))
        .collect();
    let mut predictions: Vec<LinkPrediction> = Vec::with_capacity(1000);
    let mut total = 0.0;
    for i in 0..batches {
        let input = &inputs[i % inputs.len()];
        link::predict_batch(&input.queries, input.method, &mut predictions);
        total += predictions.iter().map(|p| p.probability).sum::<f64>();
    }
    // Printed so that the loop cannot be optimised away.
    println!(
        "{batches} batches, mean probability {}",
        total / (1000 * batches) as f64
    );
}
