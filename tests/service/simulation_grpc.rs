//! The CLAMP-LF loop driven through the real gRPC server, as a fleet would use it: every
//! plan that comes over the wire equals the in-process planner's, the leader's belief stays
//! healthy, and the OS-MDP is not worse than the A-optimality baseline.

use std::time::Duration;

use clamp_api::convert::client::wire_view;
use clamp_domain::planner::{
    HorizonOptions, HorizonPlan, Plan, PlanOptions, PlanWorld, PlanningProblem, Policy,
};
use clamp_server::{ServeConfig, start};
use clamp_sim::remote::RemotePlanner;
use clamp_sim::{
    BackendError, InProcess, MeasurementSpec, MethodSpec, PlannerBackend, Scenario, run,
};
use nalgebra::Vector2;

/// A server on 127.0.0.1:0, alive as long as this value.
struct TestServer {
    url: String,
    _shutdown: tokio::sync::oneshot::Sender<()>,
    _runtime: tokio::runtime::Runtime,
}

fn start_server() -> TestServer {
    start_server_with(ServeConfig::default())
}

fn start_server_with(config: ServeConfig) -> TestServer {
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()
        .unwrap();
    let (shutdown, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = runtime.block_on(async {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        start(config, listener, async {
            let _ = stopped.await;
        })
        .await
        .unwrap()
    });
    TestServer {
        url: format!("http://{}", server.local_addr),
        _shutdown: shutdown,
        _runtime: runtime,
    }
}

/// Plans through the server and checks each answer against the in-process planner.
struct Compared {
    remote: RemotePlanner,
    plans: usize,
}

impl PlannerBackend for Compared {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        let remote = self.remote.plan(problem, options)?;
        let local = InProcess.plan(problem, options)?;
        assert_eq!(remote, wire_view(&local), "plan {} differs", self.plans);
        self.plans += 1;
        Ok(remote)
    }
    fn plan_ahead(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
        leader_controls: &[Vec<Vector2<f64>>],
        horizon_options: &HorizonOptions,
    ) -> Result<HorizonPlan, BackendError> {
        let ahead = |backend: &mut dyn PlannerBackend| {
            backend.plan_ahead(problem, world, options, leader_controls, horizon_options)
        };
        let remote = ahead(&mut self.remote)?;
        let local = ahead(&mut InProcess)?;
        assert_eq!(
            remote.plan,
            wire_view(&local.plan),
            "plan {} differs",
            self.plans
        );
        assert_eq!(
            (remote.horizon, remote.nodes_expanded, remote.actions_pruned),
            (local.horizon, local.nodes_expanded, local.actions_pruned)
        );
        self.plans += 1;
        Ok(remote)
    }
}

fn scenario(range_model: bool, policy: Policy, seed: u64) -> Scenario {
    let measurement = if range_model {
        MeasurementSpec::Range {
            noise_variance: 0.01,
        }
    } else {
        MeasurementSpec::RelativePosition {
            noise: [[0.01, 0.0], [0.0, 0.01]],
        }
    };
    Scenario {
        steps: 20,
        seed,
        policy,
        method: MethodSpec::Paper { degree: 150 },
        ..Scenario::table_one(measurement)
    }
}

const SEEDS: [u64; 4] = [11, 12, 13, 14];

#[test]
fn grpc_loop_matches_in_process_plans_and_os_mdp_beats_a_optimality() {
    let server = start_server();
    let mut backend = Compared {
        remote: RemotePlanner::connect(&server.url, Duration::from_secs(30)).unwrap(),
        plans: 0,
    };
    for range_model in [false, true] {
        let mut mean_final = [0.0; 2];
        for (p, policy) in [Policy::ExpectedCost, Policy::MeanDistance]
            .into_iter()
            .enumerate()
        {
            for seed in SEEDS {
                let s = scenario(range_model, policy, seed);
                let record = run(&s, &mut backend, |_| {}).unwrap();
                assert_eq!(record.steps.len(), s.steps + 1);
                for step in &record.steps {
                    assert!(
                        step.leader_trace.is_finite() && step.leader_trace > 0.0,
                        "step {}: {}",
                        step.step,
                        step.leader_trace
                    );
                    assert!(step.covariance_positive_definite, "step {}", step.step);
                }
                mean_final[p] += record.final_leader_trace() / SEEDS.len() as f64;
            }
        }
        let [os_mdp, a_optimality] = mean_final;
        eprintln!("range model {range_model}: OS-MDP {os_mdp:.4}, A-optimality {a_optimality:.4}");
        assert!(
            os_mdp <= a_optimality,
            "range model {range_model}: OS-MDP {os_mdp} vs A-optimality {a_optimality}"
        );
    }
    assert_eq!(backend.plans, 2 * 2 * SEEDS.len() * 20);
}

/// `--horizon 2` through the server: every look-ahead plan equals the in-process one.
#[test]
fn a_two_step_look_ahead_loop_matches_in_process_plans() {
    let server = start_server();
    let mut backend = Compared {
        remote: RemotePlanner::connect(&server.url, Duration::from_secs(30)).unwrap(),
        plans: 0,
    };
    for range_model in [false, true] {
        let s = Scenario {
            steps: 4,
            horizon: 2,
            method: MethodSpec::Exact,
            ..scenario(range_model, Policy::ExpectedCost, 21)
        };
        let record = run(&s, &mut backend, |_| {}).unwrap();
        assert_eq!(record.steps.len(), s.steps + 1);
        assert!(
            record
                .steps
                .iter()
                .all(|step| step.covariance_positive_definite)
        );
    }
    assert_eq!(backend.plans, 2 * 4);
}

/// A server that sends GOAWAY every 20 ms: the remote back end resends the calls the closing
/// connections lose (tonic's client loses a few per GOAWAY, docs/service.md), so a long
/// simulation never fails on them.
#[test]
fn the_remote_back_end_rides_through_connection_age_goaways() {
    let server = start_server_with(ServeConfig {
        connections: clamp_server::config::ConnectionOptions {
            max_connection_age: Duration::from_millis(20),
            ..Default::default()
        },
        ..ServeConfig::default()
    });
    let mut remote = RemotePlanner::connect(&server.url, Duration::from_secs(30)).unwrap();
    let s = Scenario {
        steps: 1500,
        ..scenario(false, Policy::MeanDistance, 21)
    };
    let record = run(&s, &mut remote, |_| {}).expect("every plan of the run answered");
    assert_eq!(record.steps.len(), s.steps + 1);
}
