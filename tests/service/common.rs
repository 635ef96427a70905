//! Test helpers: the real server on 127.0.0.1:0 (real HTTP/2, no mocks) and the paper's team.
#![allow(dead_code)]

use std::net::SocketAddr;
use std::time::Duration;

use clamp_api::client_tls::ClientTls;
use clamp_api::pb;
use clamp_domain::table1;
use clamp_server::{AdmissionState, RunningServer, ServeConfig};
use pb::planner_service_client::PlannerServiceClient;
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

pub(crate) struct TestServer {
    pub addr: SocketAddr,
    pub client: PlannerServiceClient<Channel>,
    /// The connection of `client` (for calls built by hand, such as [`Holder`]'s).
    channel: Channel,
    /// The clients' TLS options (none: plaintext), for [`TestServer::channel`].
    tls: ClientTls,
    /// The admission layer's counts, to wait on instead of sleeping.
    admission: AdmissionState,
    shutdown: Option<oneshot::Sender<()>>,
    running: Option<RunningServer>,
}

/// How long [`TestServer::wait_for_admission`] waits before it calls the server stuck: a
/// bound for a hang, not a claim about speed (a loaded machine may take seconds).
const ADMISSION_HANG: Duration = Duration::from_secs(60);

impl TestServer {
    /// Starts a server with the defaults.
    pub(crate) async fn start() -> Self {
        Self::start_with(ServeConfig::default()).await
    }

    /// Starts a server with `config` (its `listen` is ignored: the port is ephemeral).
    pub(crate) async fn start_with(config: ServeConfig) -> Self {
        Self::start_tls(config, ClientTls::default()).await
    }

    /// Starts a server with `config` whose clients connect with `tls` (`https://` when it is
    /// set, so `config` must serve TLS then).
    pub(crate) async fn start_tls(config: ServeConfig, tls: ClientTls) -> Self {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let (tx, rx) = oneshot::channel::<()>();
        let running = clamp_server::start(config, listener, async {
            let _ = rx.await;
        })
        .await
        .expect("server starts");
        let addr = running.local_addr;
        let admission = running.admission().clone();
        let channel = tls
            .endpoint(&url(addr, &tls))
            .unwrap()
            .connect()
            .await
            .expect("client connects");
        Self {
            addr,
            client: PlannerServiceClient::new(channel.clone()),
            channel,
            tls,
            admission,
            shutdown: Some(tx),
            running: Some(running),
        }
    }

    /// Waits until exactly `computing` PlannerService requests hold a compute permit and
    /// `queued` wait in the admission queue; panics with the counts last seen if that does
    /// not happen within [`ADMISSION_HANG`].
    pub(crate) async fn wait_for_admission(&self, computing: usize, queued: usize) {
        let started = std::time::Instant::now();
        loop {
            let seen = (self.admission.computing(), self.admission.queued());
            if seen == (computing, queued) {
                return;
            }
            assert!(
                started.elapsed() < ADMISSION_HANG,
                "waited {ADMISSION_HANG:?} for {computing} computing and {queued} queued; \
                 seen {} computing and {} queued",
                seen.0,
                seen.1
            );
            tokio::time::sleep(Duration::from_millis(2)).await;
        }
    }

    /// The admission layer's counts right now.
    pub(crate) fn admission(&self) -> &AdmissionState {
        &self.admission
    }

    /// One PredictConnectivity call on the shared client.
    pub(crate) async fn predict(
        &self,
        request: pb::PredictConnectivityRequest,
    ) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
        self.client
            .clone()
            .predict_connectivity(request)
            .await
            .map(tonic::Response::into_inner)
    }

    /// One PlanFollowers call on the shared client.
    pub(crate) async fn plan(
        &self,
        request: pb::PlanFollowersRequest,
    ) -> Result<pb::PlanFollowersResponse, tonic::Status> {
        self.client
            .clone()
            .plan_followers(request)
            .await
            .map(tonic::Response::into_inner)
    }

    /// A new connection (its own HTTP/2 channel).
    pub(crate) async fn channel(&self) -> Channel {
        self.tls
            .endpoint(&url(self.addr, &self.tls))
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

    /// The server's TLS handle, if it serves TLS.
    pub(crate) fn tls(&self) -> Option<&clamp_server::TlsReloader> {
        self.running.as_ref()?.tls()
    }

    /// The address of its plaintext health listener, if it has one.
    pub(crate) fn health_addr(&self) -> Option<SocketAddr> {
        self.running.as_ref()?.health_addr
    }

    pub(crate) fn take_running(&mut self) -> RunningServer {
        self.running.take().unwrap()
    }
}

/// The server's URL: `https://` for a client with TLS options.
fn url(addr: SocketAddr, tls: &ClientTls) -> String {
    let scheme = if tls.is_set() { "https" } else { "http" };
    format!("{scheme}://{addr}")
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
        ..Default::default()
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
        ..Default::default()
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

/// One compute permit and no queue: a second request is shed at once.
pub(crate) fn single_permit() -> ServeConfig {
    ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: 0,
        ..ServeConfig::default()
    }
}

/// A request that takes microseconds once it has a permit.
pub(crate) fn small_request() -> pb::PredictConnectivityRequest {
    predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::MeanDistance,
    )
}

/// A call to the PlannerService method `method` (a unary one) whose request body is the
/// messages of `messages`, sent as they come: tonic's client streaming, so that the test
/// decides when (and whether) the message goes out and the stream ends.
pub(crate) async fn streamed_call(
    channel: Channel,
    method: &str,
    messages: impl tokio_stream::Stream<Item = pb::PredictConnectivityRequest> + Send + 'static,
) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
    streamed_request(channel, method, tonic::Request::new(messages)).await
}

/// [`streamed_call`] with a request of the caller's (its metadata, its timeout).
async fn streamed_request(
    channel: Channel,
    method: &str,
    request: tonic::Request<
        impl tokio_stream::Stream<Item = pb::PredictConnectivityRequest> + Send + 'static,
    >,
) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.expect("the connection is ready");
    let path = format!("/clamp.v1.PlannerService/{method}");
    grpc.client_streaming(
        request,
        path.parse().unwrap(),
        tonic_prost::ProstCodec::default(),
    )
    .await
    .map(tonic::Response::into_inner)
}

/// A PredictConnectivity call that holds a compute permit for exactly as long as the test
/// wants: its headers go out at once, so it takes a permit (or a place in the queue) on
/// arrival, and its message only on [`Holder::release`]. Wait for it to be admitted with
/// [`TestServer::wait_for_admission`]. Dropping it resets the stream, which frees the permit.
///
/// The server must not cut the held upload: serve with [`holder_connections`].
pub(crate) struct Holder {
    /// `Some(message)`: send it; `None`: end the request stream. Dropped without `None`, the
    /// stream stays open, so only the reset on drop ends it (never an empty request).
    messages: mpsc::Sender<Option<pb::PredictConnectivityRequest>>,
    task: Option<JoinHandle<Result<pb::PredictConnectivityResponse, tonic::Status>>>,
}

impl Holder {
    /// Starts a holder on `server`'s client connection.
    pub(crate) fn start(server: &TestServer) -> Self {
        Self::start_on(server.channel.clone())
    }

    /// Starts a holder on `channel`.
    pub(crate) fn start_on(channel: Channel) -> Self {
        use tokio_stream::StreamExt;
        let (messages, received) = mpsc::channel(2);
        let body = tokio_stream::wrappers::ReceiverStream::new(received)
            .chain(tokio_stream::pending())
            .map_while(|message| message);
        let mut request = tonic::Request::new(body);
        // Longer than any test: the server's default timeout (30 s) must not end a hold that
        // a loaded machine stretches.
        request.set_timeout(Duration::from_secs(3600));
        let task = tokio::spawn(streamed_request(channel, "PredictConnectivity", request));
        Self {
            messages,
            task: Some(task),
        }
    }

    /// Whether its call has ended (it never does before [`Holder::release`] unless the
    /// server ended it).
    pub(crate) fn is_finished(&self) -> bool {
        self.task.as_ref().is_none_or(JoinHandle::is_finished)
    }

    /// Sends [`small_request`], ends the request stream and returns the answer.
    pub(crate) async fn release(
        mut self,
    ) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
        // The call may have ended already (the receiver is gone then): its answer says why.
        let _ = self.messages.send(Some(small_request())).await;
        let _ = self.messages.send(None).await;
        let task = self.task.take().expect("a holder is released once");
        task.await.expect("the holder's task does not panic")
    }
}

impl Drop for Holder {
    fn drop(&mut self) {
        if let Some(task) = self.task.take() {
            // Dropping the call's future makes hyper reset the stream (CANCEL).
            task.abort();
        }
    }
}

/// Connection options under which a [`Holder`] may hold its upload as long as it likes: no
/// idle bound on the request body, no upload rate bound (both 0 = off).
pub(crate) fn holder_connections() -> clamp_server::config::ConnectionOptions {
    clamp_server::config::ConnectionOptions {
        body_idle_timeout: Duration::ZERO,
        min_upload_rate: 0,
        ..clamp_server::config::ConnectionOptions::default()
    }
}
