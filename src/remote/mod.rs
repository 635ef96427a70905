//! A simulation back end that asks a running `clamp-planner serve` over gRPC, the way a
//! real fleet would: the client side of `PlanFollowers` (domain → request, response →
//! domain). The server side lives in [`crate::service::convert`]; this module only builds
//! what that side validates, so it does not re-validate.

use std::time::Duration;

use nalgebra::Vector2;
use tonic::transport::{Channel, Endpoint};

use crate::belief::{Role, TeamBelief};
use crate::link::Method;
use crate::measurement::MeasurementModel;
use crate::planner::{Plan, PlanOptions, PlannedLink, PlanningProblem, Policy, TieBreak};
use crate::proto::clamp_v1 as pb;
use crate::proto::clamp_v1::planner_service_client::PlannerServiceClient;
use crate::sim::{BackendError, PlannerBackend};

mod replicas;

/// Why the remote back end could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("invalid server address {url:?}: {reason}")]
    Address { url: String, reason: String },
    #[error("cannot connect to {url}: {reason}")]
    Connect { url: String, reason: String },
    #[error("cannot start the client runtime: {0}")]
    Runtime(#[from] std::io::Error),
}

/// A blocking `PlannerBackend` over a tonic channel; owns a small runtime, so it must not be
/// used from inside another tokio runtime's async context.
pub struct RemotePlanner {
    runtime: tokio::runtime::Runtime,
    client: PlannerServiceClient<Channel>,
    timeout: Duration,
    resent: u64,
}

impl RemotePlanner {
    /// Connects to `url` (e.g. `http://127.0.0.1:50051`); each plan is sent with a
    /// `grpc-timeout` of `timeout`.
    pub fn connect(url: &str, timeout: Duration) -> Result<Self, RemoteError> {
        Self::connect_balanced(&[url], timeout)
    }

    /// Connects to every one of `urls`, replicas of one service, and sends each plan to one
    /// of them: tonic's balanced channel (power of two choices by pending calls) over the
    /// replicas whose health watch says SERVING ([`replicas`]), as a Rust client of the
    /// headless Service would (docs/deployment.md): a replica that is not up yet, or has
    /// left, gets plans once it answers SERVING. An error if none can be reached at the
    /// start. With one URL, a plain channel.
    pub fn connect_balanced<S: AsRef<str>>(
        urls: &[S],
        timeout: Duration,
    ) -> Result<Self, RemoteError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let endpoints = urls
            .iter()
            .map(|url| {
                let url = url.as_ref();
                Endpoint::from_shared(url.to_owned())
                    .map(with_liveness)
                    .map_err(|e| RemoteError::Address {
                        url: url.into(),
                        reason: e.to_string(),
                    })
            })
            .collect::<Result<Vec<_>, _>>()?;
        // At least one must answer now, or the address list is most likely wrong.
        let mut connected = None;
        let mut first_failure = None;
        for (endpoint, url) in endpoints.iter().zip(urls) {
            match runtime.block_on(endpoint.connect()) {
                Ok(channel) => {
                    connected = Some(channel);
                    break;
                }
                Err(e) => {
                    first_failure.get_or_insert(RemoteError::Connect {
                        url: url.as_ref().into(),
                        reason: e.to_string(),
                    });
                }
            }
        }
        let Some(connected) = connected else {
            return Err(first_failure.unwrap_or_else(|| RemoteError::Address {
                url: String::new(),
                reason: "no server address given".into(),
            }));
        };
        let channel = if endpoints.len() == 1 {
            connected
        } else {
            // The balancer and the replicas' health watches are spawned on this runtime,
            // which runs them while a plan is awaited. Every replica is watched, those not
            // up yet too.
            let _runtime = runtime.enter();
            replicas::balanced_by_health(endpoints)
        };
        Ok(Self {
            runtime,
            client: PlannerServiceClient::new(channel),
            timeout,
            resent: 0,
        })
    }

    /// How many calls were sent again because their transport lost them (`ATTEMPTS`).
    pub fn resent(&self) -> u64 {
        self.resent
    }
}

/// Bounds on a replica that went silent without closing its connections (a partition, a
/// dead node): a connection attempt gives up after `CONNECT_TIMEOUT`, and an open
/// connection whose PINGs go unanswered for `KEEPALIVE_TIMEOUT` is closed (which also ends
/// its health watch, so the replica leaves the balancer).
const CONNECT_TIMEOUT: Duration = Duration::from_secs(2);
const KEEPALIVE_INTERVAL: Duration = Duration::from_secs(10);
const KEEPALIVE_TIMEOUT: Duration = Duration::from_secs(5);

fn with_liveness(endpoint: Endpoint) -> Endpoint {
    endpoint
        .connect_timeout(CONNECT_TIMEOUT)
        .http2_keep_alive_interval(KEEPALIVE_INTERVAL)
        .keep_alive_timeout(KEEPALIVE_TIMEOUT)
        .keep_alive_while_idle(true)
}

/// Attempts per plan. A call its connection lost is sent again: tonic's client does not move
/// a call to a new connection itself, and loses a few at each GOAWAY of a server's
/// `--max-connection-age` (docs/service.md, "Connections"). PlanFollowers is pure, so sending
/// it twice is harmless.
const ATTEMPTS: u32 = 3;

/// Whether the call failed in this client's transport rather than on the server: a status
/// the server sent is parsed from its headers and has no source; one raised by the client's
/// connection (cancelled under it, reset, closed) carries the transport error as its source.
fn lost_in_transport(status: &tonic::Status) -> bool {
    use std::error::Error;
    use tonic::Code;
    status.code() == Code::Unavailable
        || (status.source().is_some()
            && matches!(
                status.code(),
                Code::Cancelled | Code::Unknown | Code::Internal
            ))
}

impl PlannerBackend for RemotePlanner {
    fn plan(
        &mut self,
        problem: &PlanningProblem,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        let message = plan_request(problem, options)?;
        let started = std::time::Instant::now();
        let mut attempt = 1;
        let response = loop {
            // Every attempt within the one deadline: a timed-out call is not retried.
            let remaining = self.timeout.saturating_sub(started.elapsed());
            let mut request = tonic::Request::new(message.clone());
            request.set_timeout(remaining);
            // The client-side bound too: `set_timeout` is enforced inside a connection, and a
            // balanced channel with no SERVING replica waits for one without any deadline.
            let client = &mut self.client;
            let call =
                async { tokio::time::timeout(remaining, client.plan_followers(request)).await };
            let answer = self.runtime.block_on(call).unwrap_or_else(|_| {
                Err(tonic::Status::deadline_exceeded(format!(
                    "no answer within the {} ms deadline (no replica SERVING?)",
                    self.timeout.as_millis()
                )))
            });
            match answer {
                Ok(response) => break response,
                Err(status)
                    if attempt < ATTEMPTS
                        && lost_in_transport(&status)
                        && started.elapsed() < self.timeout =>
                {
                    attempt += 1;
                    self.resent += 1;
                    // The channel reconnects on the next call; a short pause lets a closing
                    // connection go first. On the runtime, so that the replicas' health
                    // watches run meanwhile and a gone one can leave the balancer.
                    let pause = async { tokio::time::sleep(Duration::from_millis(5)).await };
                    self.runtime.block_on(pause);
                }
                Err(status) => {
                    return Err(BackendError::Remote(format!(
                        "{:?}: {}",
                        status.code(),
                        status.message()
                    )));
                }
            }
        };
        plan_from_response(&problem.team, response.get_ref()).map_err(BackendError::Remote)
    }
}

fn vec2(v: Vector2<f64>) -> pb::Vec2 {
    pb::Vec2 { x: v.x, y: v.y }
}

fn cov2(m: &nalgebra::Matrix2<f64>) -> pb::Cov2 {
    pb::Cov2 {
        xx: m[(0, 0)],
        xy: m[(0, 1)],
        yy: m[(1, 1)],
    }
}

/// The `PlanFollowers` request that carries `problem` and `options` exactly.
pub fn plan_request(
    problem: &PlanningProblem,
    options: &PlanOptions,
) -> Result<pb::PlanFollowersRequest, BackendError> {
    let team = &problem.team;
    let dim = team.covariance.nrows();
    let mut request = pb::PlanFollowersRequest {
        robots: team
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| pb::Robot {
                id: r.id.clone(),
                role: match r.role {
                    Role::Leader => pb::Role::Leader,
                    Role::Follower => pb::Role::Follower,
                } as i32,
                mean: Some(vec2(team.position(i))),
                motion_noise: Some(cov2(&r.motion_noise)),
                control: Some(vec2(r.control)),
            })
            .collect(),
        anchors: team
            .anchors
            .iter()
            .map(|a| pb::Anchor {
                id: a.id.clone(),
                position: Some(vec2(a.position)),
            })
            .collect(),
        // Row-major, as the proto says (nalgebra stores columns).
        covariance: (0..dim)
            .flat_map(|r| (0..dim).map(move |c| (r, c)))
            .map(|(r, c)| team.covariance[(r, c)])
            .collect(),
        range: problem.range,
        follower_actions: problem.follower_actions.iter().map(|&u| vec2(u)).collect(),
        assume_independent: options.assume_independent,
        epsilon: Some(options.epsilon),
        delta: Some(options.delta),
        state_budget: options.state_budget as u64,
        action_budget: options.action_budget as u64,
        policy: match options.policy {
            Policy::ExpectedCost => pb::PlanningPolicy::ExpectedCost,
            Policy::MeanDistance => pb::PlanningPolicy::MeanDistance,
        } as i32,
        ..Default::default()
    };
    match problem.model {
        MeasurementModel::RelativePosition { noise } => {
            request.measurement_model = pb::MeasurementModel::RelativePosition as i32;
            request.relative_position_noise = Some(cov2(&noise));
        }
        MeasurementModel::Range { noise_variance } => {
            request.measurement_model = pb::MeasurementModel::Range as i32;
            request.range_noise_variance = noise_variance;
        }
    }
    let mut seed = None;
    request.prediction_method = match options.method {
        Method::Exact => pb::PredictionMethod::Exact,
        Method::Paper { degree } => {
            request.series_degree = degree;
            pb::PredictionMethod::Paper
        }
        Method::Series { degree } => {
            request.series_degree = degree;
            pb::PredictionMethod::Series
        }
        Method::MonteCarlo { samples, seed: s } => {
            request.monte_carlo_samples = samples;
            seed = Some(s);
            pb::PredictionMethod::MonteCarlo
        }
        Method::MeanDistance => pb::PredictionMethod::MeanDistance,
    } as i32;
    request.tie_break = match options.tie_break {
        TieBreak::First => pb::TieBreak::First,
        TieBreak::Random { seed: s } => {
            if seed.is_some_and(|m| m != s) {
                // The proto has one seed for both; refuse rather than plan something else.
                return Err(BackendError::Remote(
                    "Monte Carlo and tie-break seeds differ; the API carries one seed".into(),
                ));
            }
            seed = Some(s);
            pb::TieBreak::Random
        }
    } as i32;
    request.seed = seed.unwrap_or(0);
    Ok(request)
}

fn node_index(team: &TeamBelief, id: &str) -> Result<usize, String> {
    let n = team.robots.len();
    team.robots
        .iter()
        .position(|r| r.id == id)
        .or_else(|| team.anchors.iter().position(|a| a.id == id).map(|i| n + i))
        .ok_or_else(|| format!("response names unknown node {id:?}"))
}

/// The domain plan of a `PlanFollowers` response to a request about `team`. The API does
/// not carry `unexplored_mass` and `uncertain_links`: they come back as 0 (see
/// [`wire_view`]).
pub fn plan_from_response(
    team: &TeamBelief,
    response: &pb::PlanFollowersResponse,
) -> Result<Plan, String> {
    let vector = |v: &Option<pb::Vec2>| {
        v.as_ref()
            .map_or(Vector2::zeros(), |v| Vector2::new(v.x, v.y))
    };
    Ok(Plan {
        follower_controls: response
            .commands
            .iter()
            .map(|c| Ok((node_index(team, &c.robot_id)?, vector(&c.control))))
            .collect::<Result<_, String>>()?,
        expected_cost: response.expected_cost,
        cost_lower: response.expected_cost_lower,
        cost_upper: response.expected_cost_upper,
        cost_exact: response.cost_exact,
        actions_exhaustive: response.actions_exhaustive,
        states_evaluated: response.states_evaluated,
        actions_evaluated: response.actions_evaluated,
        links: response
            .links
            .iter()
            .map(|l| {
                Ok(PlannedLink {
                    a: node_index(team, &l.node_a)?,
                    b: node_index(team, &l.node_b)?,
                    probability: l.probability,
                    mean_distance: l.mean_distance,
                })
            })
            .collect::<Result<_, String>>()?,
        tied_actions: response.tied_actions,
        unexplored_mass: 0.0,
        uncertain_links: 0,
    })
}

/// What of a plan crosses the wire: `plan` with the fields the API does not carry zeroed,
/// for comparing an in-process plan with a remote one.
pub fn wire_view(plan: &Plan) -> Plan {
    Plan {
        unexplored_mass: 0.0,
        uncertain_links: 0,
        ..plan.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::service::config::Limits;
    use crate::service::convert::{plan_input, plan_response};
    use crate::sim::{MeasurementSpec, Scenario, Simulation};

    fn problem(range_model: bool) -> PlanningProblem {
        let measurement = if range_model {
            MeasurementSpec::Range {
                noise_variance: 0.02,
            }
        } else {
            MeasurementSpec::RelativePosition {
                noise: [[0.01, 0.002], [0.002, 0.03]],
            }
        };
        Simulation::new(&Scenario::table_one(measurement)).planning_problem()
    }

    #[test]
    fn request_decodes_on_the_server_to_the_same_problem_and_options() {
        for range_model in [false, true] {
            for options in [
                PlanOptions::default(),
                PlanOptions {
                    policy: Policy::MeanDistance,
                    method: Method::Paper { degree: 120 },
                    assume_independent: true,
                    tie_break: TieBreak::Random { seed: 9 },
                    ..PlanOptions::default()
                },
            ] {
                let problem = problem(range_model);
                let request = plan_request(&problem, &options).unwrap();
                let decoded = plan_input(&request, &Limits::default()).unwrap();
                assert_eq!(decoded.problem, problem);
                assert_eq!(decoded.options, options);
            }
        }
    }

    #[test]
    fn response_decodes_to_the_plan_it_encodes() {
        let problem = problem(false);
        let plan = Plan {
            follower_controls: vec![(1, Vector2::new(0.0, 1.0)), (2, Vector2::new(-1.0, 0.0))],
            expected_cost: 0.1,
            cost_lower: 0.09,
            cost_upper: 0.11,
            cost_exact: false,
            actions_exhaustive: true,
            states_evaluated: 7,
            actions_evaluated: 25,
            links: vec![PlannedLink {
                a: 0,
                b: 3,
                probability: 0.5,
                mean_distance: 4.0,
            }],
            tied_actions: 2,
            unexplored_mass: 1e-6,
            uncertain_links: 1,
        };
        let response = plan_response(&problem.team, &plan);
        assert_eq!(
            plan_from_response(&problem.team, &response).unwrap(),
            wire_view(&plan)
        );
    }

    #[test]
    fn only_calls_lost_in_the_transport_are_retried() {
        // Sent by the server: parsed from its headers, no source.
        for code in [
            tonic::Code::Cancelled,
            tonic::Code::Internal,
            tonic::Code::InvalidArgument,
        ] {
            assert!(!lost_in_transport(&tonic::Status::new(
                code,
                "from the server"
            )));
        }
        assert!(lost_in_transport(&tonic::Status::unavailable(
            "server shutting down"
        )));
        // Raised by the client's connection: the transport error is its source.
        let dropped = std::io::Error::new(std::io::ErrorKind::BrokenPipe, "connection closed");
        let status = tonic::Status::from_error(Box::new(dropped));
        assert_eq!(status.code(), tonic::Code::Unknown);
        assert!(lost_in_transport(&status));
    }

    #[test]
    fn conflicting_seeds_are_refused() {
        let options = PlanOptions {
            method: Method::MonteCarlo {
                samples: 10,
                seed: 1,
            },
            tie_break: TieBreak::Random { seed: 2 },
            ..PlanOptions::default()
        };
        assert!(plan_request(&problem(false), &options).is_err());
    }
}
