//! The load generator behind `clamp-planner load`: a tonic client that drives one RPC of a
//! running server in a closed loop (optionally paced) and summarizes latency and throughput
//! with an HDR histogram, in the shape of ghz's report.
//!
//! - [`workload`]: the seeded requests (random links, the paper's team, generated teams);
//! - `driver`: connections, workers, bounds, pacing, per-call recording;
//! - `wire`: requests encoded once, sent as bytes;
//! - `summary`: percentiles, histogram, status codes; text and JSON output.

mod driver;
mod summary;
mod wire;
pub mod workload;

pub use driver::{Bound, LoadConfig, LoadError, run};
pub use summary::{Recording, RunInfo, Summary};
pub use workload::{MAX_LINKS, MAX_TEAM, Rpc, Team, Workload};
