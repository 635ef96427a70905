//! The fleet benchmark through gRPC: issue 22's random layouts (`fixtures::fleet_team`, as in
//! the domain's `planner_fleet` example) sent as `PlanFollowersRequest`s to the real server,
//! started in this process on a loopback port with its default configuration (so a lone plan
//! gets the cores other requests leave free: both, on this VM). The requests carry the
//! planner's default options (`PlanOptions::default()`, which the server's defaults for
//! absent fields equal). One request at a time; per team size and measurement model the wall
//! time per RPC (p50, p95, max), the widest interval relative to the expected cost, how many
//! are wider than 1 %, the states evaluated and how many answers were `budget_exhausted`:
//! the columns of `planner_fleet` (`fixtures::fleet_bench`).
//!
//! cargo run --release -p clamp-server --example plan_fleet
//!   [-- --layouts N] [--first-seed S] [--sizes 20,32,48] [--planning-time-ms T]
//!
//! With `--planning-time-ms` every request carries that `planning_time`.
//!
//! Nothing else should be running: the figures are wall-clock times.

use std::time::Instant;

use clamp_api::convert::client::plan_request;
use clamp_api::pb::planner_service_client::PlannerServiceClient;
use clamp_domain::fixtures::fleet_bench::{FleetRun, FleetSummary};
use clamp_domain::planner::PlanOptions;
use clamp_server::ServeConfig;

#[tokio::main]
async fn main() {
    let run = FleetRun::from_args();
    let options = PlanOptions {
        planning_time: run.planning_time,
        ..PlanOptions::default()
    };

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0")
        .await
        .expect("a loopback port");
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = clamp_server::start(ServeConfig::default(), listener, async {
        let _ = stopped.await;
    })
    .await
    .expect("the server starts");
    let mut client = PlannerServiceClient::connect(format!("http://{}", server.local_addr))
        .await
        .expect("the client connects");

    println!(
        "| nodes (L/F/A) | model | {} | budget |",
        FleetSummary::HEADER
    );
    println!("|---|---|{}|---|", FleetSummary::ALIGN);
    for row in run.rows() {
        let mut summary = FleetSummary::default();
        for seed in run.seeds() {
            let request = plan_request(&row.team(seed), &options).expect("a fleet layout encodes");
            let start = Instant::now();
            let plan = client
                .plan_followers(request)
                .await
                .expect("the server plans a fleet layout")
                .into_inner();
            summary.record(
                start.elapsed().as_secs_f64() * 1e3,
                (
                    plan.expected_cost_lower,
                    plan.expected_cost_upper,
                    plan.expected_cost,
                ),
                plan.states_evaluated,
                plan.budget_exhausted,
            );
        }
        println!(
            "| {} | {} | {} |",
            row.label(),
            summary.cells(),
            run.budget()
        );
    }
    let _ = stop.send(());
    server.wait().await.expect("the server stops cleanly");
}
