//! The fleet benchmark through gRPC: issue 22's random layouts (`fixtures::fleet_team`, as in
//! the domain's `planner_fleet` example) sent as `PlanFollowersRequest`s to the real server,
//! started in this process on a loopback port with its default configuration (so a lone plan
//! gets the cores other requests leave free: both, on this VM). The requests carry the
//! planner's default options (`PlanOptions::default()`, which the server's defaults for
//! absent fields equal). One request at a time; per team size and measurement model the wall
//! time per RPC (p50, p95, max), the widest interval relative to the expected cost, and how
//! many answers were `budget_exhausted`.
//!
//! cargo run --release -p clamp-server --example plan_fleet
//!   [-- --layouts N] [--sizes 20,32,48] [--planning-time-ms T]
//!
//! With `--planning-time-ms` every request carries that `planning_time`.
//!
//! Nothing else should be running: the figures are wall-clock times.

use std::time::{Duration, Instant};

use clamp_api::convert::client::plan_request;
use clamp_api::pb::planner_service_client::PlannerServiceClient;
use clamp_domain::fixtures::{FLEET_SIZES, fleet_models, fleet_team};
use clamp_domain::planner::PlanOptions;
use clamp_server::ServeConfig;

fn percentile(sorted: &[f64], q: f64) -> f64 {
    let rank = (q * (sorted.len() as f64 - 1.0)).round() as usize;
    sorted[rank.min(sorted.len() - 1)]
}

#[tokio::main]
async fn main() {
    let args: Vec<String> = std::env::args().collect();
    let flag = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1).cloned())
    };
    let layouts: u64 = flag("--layouts").map_or(10, |v| v.parse().expect("--layouts N"));
    assert!(layouts > 0, "--layouts N needs at least one layout");
    let planning_time = flag("--planning-time-ms")
        .map(|v| Duration::from_secs_f64(v.parse::<f64>().expect("--planning-time-ms T") / 1e3));
    let options = PlanOptions {
        planning_time,
        ..PlanOptions::default()
    };
    let sizes: Vec<usize> = flag("--sizes").map_or(vec![20, 32, 48], |v| {
        v.split(',')
            .map(|s| s.parse().expect("--sizes 20,32"))
            .collect()
    });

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
        "| nodes (L/F/A) | model | layouts | p50 ms | p95 ms | max ms | widest interval | exhausted | budget |"
    );
    println!("|---|---|---:|---:|---:|---:|---:|---:|---|");
    for (leaders, followers, anchors) in FLEET_SIZES {
        let nodes = leaders + followers + anchors;
        if !sizes.contains(&nodes) {
            continue;
        }
        for (name, model) in fleet_models() {
            let mut times = Vec::new();
            let mut widest = 0.0_f64;
            let mut exhausted = 0;
            for seed in 0..layouts {
                let problem = fleet_team(leaders, followers, anchors, model, 1000 + seed);
                let request = plan_request(&problem, &options).expect("a fleet layout encodes");
                let start = Instant::now();
                let plan = client
                    .plan_followers(request)
                    .await
                    .expect("the server plans a fleet layout")
                    .into_inner();
                times.push(start.elapsed().as_secs_f64() * 1e3);
                widest = widest.max(
                    (plan.expected_cost_upper - plan.expected_cost_lower) / plan.expected_cost,
                );
                exhausted += usize::from(plan.budget_exhausted);
            }
            times.sort_by(f64::total_cmp);
            println!(
                "| {nodes} ({leaders}/{followers}/{anchors}) | {name} | {layouts} | {:.1} | {:.1} | {:.1} | {:.2} % | {exhausted} | {} |",
                percentile(&times, 0.5),
                percentile(&times, 0.95),
                times[times.len() - 1],
                100.0 * widest,
                planning_time.map_or("none".to_string(), |t| format!("{t:?}")),
            );
        }
    }
    let _ = stop.send(());
    server.wait().await.expect("the server stops cleanly");
}
