//! Test helpers: the real server on 127.0.0.1:0 (real HTTP/2, no mocks) and the paper's team.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::Duration;

use clamp_api::pb;
use clamp_domain::table1;
use clamp_server::{RunningServer, ServeConfig};
use pb::planner_service_client::PlannerServiceClient;
use tokio::sync::oneshot;
use tonic::Code;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

pub(crate) struct TestServer {
    pub addr: SocketAddr,
    pub client: PlannerServiceClient<Channel>,
    shutdown: Option<oneshot::Sender<()>>,
    running: Option<RunningServer>,
}

impl TestServer {
    /// Starts a server with the defaults.
    pub(crate) async fn start() -> Self {
        Self::start_with(ServeConfig::default()).await
    }

    /// Starts a server with `config` (its `listen` is ignored: the port is ephemeral).
    pub(crate) async fn start_with(config: ServeConfig) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (tx, rx) = oneshot::channel::<()>();
        let running = clamp_server::start(config, listener, async {
            let _ = rx.await;
        })
        .await
        .expect("server starts");
        let addr = running.local_addr;
        let client = PlannerServiceClient::connect(format!("http://{addr}"))
            .await
            .expect("client connects");
        Self {
            addr,
            client,
            shutdown: Some(tx),
            running: Some(running),
        }
    }

    /// A new connection (its own HTTP/2 channel).
    pub(crate) async fn channel(&self) -> Channel {
        Channel::from_shared(format!("http://{}", self.addr))
            .unwrap()
            .connect()
            .await
            .expect("connects")
    }

    pub(crate) async fn health(&self) -> HealthClient<Channel> {
        HealthClient::new(self.channel().await)
    }

    /// Begins the drain.
    pub(crate) fn begin_shutdown(&mut self) {
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
    }

    /// Begins the drain and waits for the server to stop.
    pub(crate) async fn stop(mut self) {
        self.begin_shutdown();
        let running = self.running.take().unwrap();
        tokio::time::timeout(Duration::from_secs(20), running.wait())
            .await
            .expect("server stops within 20 s")
            .expect("server stops cleanly");
    }

    pub(crate) fn take_running(&mut self) -> RunningServer {
        self.running.take().unwrap()
    }
}

pub(crate) fn vec2(x: f64, y: f64) -> Option<pb::Vec2> {
    Some(pb::Vec2 { x, y })
}

pub(crate) fn cov2(xx: f64, xy: f64, yy: f64) -> Option<pb::Cov2> {
    Some(pb::Cov2 { xx, xy, yy })
}

/// Table I (`clamp_domain::table1`): anchor A, robots r1–r3, ρ = 5 m, Q = diag(0.04, 0.04).
pub(crate) const ANCHOR: [f64; 2] = table1::ANCHOR.1;
pub(crate) const RANGE: f64 = table1::RANGE;
pub(crate) const MOTION_NOISE: f64 = table1::MOTION_NOISE_VARIANCE;

/// Robot `i`'s Table I position.
pub(crate) fn robot_position(i: usize) -> [f64; 2] {
    table1::ROBOTS[i].2
}
/// Position variance of every robot before the move (a choice of these tests).
pub(crate) const POSITION_VARIANCE: f64 = 0.1;

/// A robot's node: its mean, covariance, a control of at most 1 m and the motion noise.
pub(crate) fn robot_node(i: usize, control: (f64, f64)) -> pb::NodeState {
    pb::NodeState {
        mean: vec2(robot_position(i)[0], robot_position(i)[1]),
        covariance: cov2(POSITION_VARIANCE, 0.0, POSITION_VARIANCE),
        control: vec2(control.0, control.1),
        motion_noise: cov2(MOTION_NOISE, 0.0, MOTION_NOISE),
    }
}

pub(crate) fn anchor_node() -> pb::NodeState {
    pb::NodeState {
        mean: vec2(ANCHOR[0], ANCHOR[1]),
        covariance: None,
        control: None,
        motion_noise: None,
    }
}

/// The six links of Table I, in its order, after each robot moves by `controls[i]`.
pub(crate) fn paper_links(controls: [(f64, f64); 3]) -> Vec<pb::LinkQuery> {
    let link = |a: pb::NodeState, b: pb::NodeState| pb::LinkQuery {
        a: Some(a),
        b: Some(b),
        range: RANGE,
        cross_covariance: None,
    };
    vec![
        link(anchor_node(), robot_node(0, controls[0])),
        link(anchor_node(), robot_node(1, controls[1])),
        link(anchor_node(), robot_node(2, controls[2])),
        link(robot_node(0, controls[0]), robot_node(1, controls[1])),
        link(robot_node(0, controls[0]), robot_node(2, controls[2])),
        link(robot_node(1, controls[1]), robot_node(2, controls[2])),
    ]
}

pub(crate) const PAPER_CONTROLS: [(f64, f64); 3] = [(0.6, 0.8), (0.0, -1.0), (-0.5, 0.5)];

pub(crate) fn predict_request(
    links: Vec<pb::LinkQuery>,
    method: pb::PredictionMethod,
) -> pb::PredictConnectivityRequest {
    pb::PredictConnectivityRequest {
        links,
        method: method as i32,
        series_degree: 0,
        monte_carlo_samples: 0,
        seed: 7,
        link_columns: None,
    }
}

/// The paper's team for PlanFollowers: r1 leads (moving towards the far corner), r2 and r3
/// follow; anchor A; independent robots with variance POSITION_VARIANCE.
pub(crate) fn paper_plan_request() -> pb::PlanFollowersRequest {
    let robot = |i: usize, id: &str, role: pb::Role, control: Option<pb::Vec2>| pb::Robot {
        id: id.to_owned(),
        role: role as i32,
        mean: vec2(robot_position(i)[0], robot_position(i)[1]),
        motion_noise: cov2(MOTION_NOISE, 0.0, MOTION_NOISE),
        control,
    };
    let n = 3;
    let mut covariance = vec![0.0; 4 * n * n];
    for k in 0..2 * n {
        covariance[k * 2 * n + k] = POSITION_VARIANCE;
    }
    pb::PlanFollowersRequest {
        robots: vec![
            robot(0, table1::ROBOTS[0].0, pb::Role::Leader, vec2(0.6, 0.8)),
            robot(1, table1::ROBOTS[1].0, pb::Role::Follower, None),
            robot(2, table1::ROBOTS[2].0, pb::Role::Follower, None),
        ],
        anchors: vec![pb::Anchor {
            id: table1::ANCHOR.0.to_owned(),
            position: vec2(ANCHOR[0], ANCHOR[1]),
        }],
        covariance,
        range: RANGE,
        ..Default::default()
    }
}

/// `links` links: Table I's six after PAPER_CONTROLS, repeated.
pub(crate) fn repeated_links(links: usize) -> Vec<pb::LinkQuery> {
    paper_links(PAPER_CONTROLS)
        .into_iter()
        .cycle()
        .take(links)
        .collect()
}

/// A MeanDistance PredictConnectivity request of `links` links (about 100 bytes each).
pub(crate) fn mean_distance_request(links: usize) -> pb::PredictConnectivityRequest {
    predict_request(repeated_links(links), pb::PredictionMethod::MeanDistance)
}

/// A Monte Carlo PredictConnectivity request of `links` links with `samples` samples each
/// (a million samples take seconds in a debug build, milliseconds in release).
pub(crate) fn monte_carlo_request(links: usize, samples: u32) -> pb::PredictConnectivityRequest {
    let mut request = predict_request(repeated_links(links), pb::PredictionMethod::MonteCarlo);
    request.monte_carlo_samples = samples;
    request
}

/// The default limits but any Monte Carlo sample count: for [`monte_carlo_lasting`].
pub(crate) const HOLDER_LIMITS: clamp_api::limits::Limits = clamp_api::limits::Limits {
    max_monte_carlo_samples: u32::MAX,
    ..clamp_api::limits::Limits::DEFAULT
};

/// A Monte Carlo request of `links` links that takes about `duration` to compute in this
/// build on this machine: a request that holds a permit for a while and then finishes, in a
/// debug build (where 10⁶ samples take seconds) as in a release one (milliseconds). The
/// server runs in the test's own process, so a probe timed here predicts its speed. The
/// sample count may exceed the default limit: serve with [`HOLDER_LIMITS`].
pub(crate) fn monte_carlo_lasting(
    links: usize,
    duration: Duration,
) -> pb::PredictConnectivityRequest {
    const PROBE_SAMPLES: u32 = 5_000;
    let probe = monte_carlo_request(6, PROBE_SAMPLES);
    let input = clamp_api::convert::predict_input(&probe, &HOLDER_LIMITS).expect("a valid probe");
    let mut predictions = Vec::new();
    let started = std::time::Instant::now();
    clamp_domain::link::predict_batch(&input.queries, input.method, &mut predictions);
    let per_sample = started.elapsed().as_secs_f64() / f64::from(6 * PROBE_SAMPLES);
    let samples = duration.as_secs_f64() / (links as f64 * per_sample.max(1e-12));
    monte_carlo_request(links, samples.clamp(1000.0, f64::from(u32::MAX)) as u32)
}

/// Work for minutes even in release: 1000 links × 10⁶ samples.
pub(crate) fn heavy_request() -> pb::PredictConnectivityRequest {
    monte_carlo_request(1000, 1_000_000)
}

/// The server's health status for `service` (`""`: the whole server).
pub(crate) async fn health_status(server: &TestServer, service: &str) -> ServingStatus {
    let response = server
        .health()
        .await
        .check(HealthCheckRequest {
            service: service.to_owned(),
        })
        .await
        .expect("health answers");
    ServingStatus::try_from(response.into_inner().status).unwrap()
}

/// Sends small requests until one is shed: proof that the heavy one holds the only permit.
pub(crate) async fn wait_until_shedding(server: &TestServer) -> tonic::Status {
    let mut client = server.client.clone();
    for _ in 0..500 {
        match client.predict_connectivity(small_request()).await {
            Err(status) if status.code() == Code::ResourceExhausted => return status,
            _ => tokio::time::sleep(Duration::from_millis(10)).await,
        }
    }
    panic!("the server never shed load");
}

/// One compute permit and no queue: a second request is shed at once.
pub(crate) fn single_permit() -> ServeConfig {
    ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: 0,
        ..ServeConfig::default()
    }
}

/// A request that holds the server's permit for about `duration`.
pub(crate) fn spawn_holder(
    server: &TestServer,
    duration: Duration,
) -> tokio::task::JoinHandle<Result<tonic::Response<pb::PredictConnectivityResponse>, tonic::Status>>
{
    let mut client = server.client.clone();
    tokio::spawn(async move {
        client
            .predict_connectivity(monte_carlo_lasting(6, duration))
            .await
    })
}

/// A request that takes microseconds once it has a permit.
pub(crate) fn small_request() -> pb::PredictConnectivityRequest {
    predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::MeanDistance,
    )
}
