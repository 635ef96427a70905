//! A simulation back end that asks a running `clamp-planner serve` over gRPC, the way a
//! real fleet would. The conversions both ways are `clamp_api::convert::client`'s; this
//! module is the transport: connections, balancing over replicas, deadlines and resends.

use std::time::Duration;

use clamp_api::client_tls::ClientTls;
use tonic::transport::{Channel, Endpoint};

use clamp_api::convert::client::{
    horizon_plan_from_response, plan_from_response, plan_request_ahead, plan_request_in,
};
use clamp_api::pb::{self, planner_service_client::PlannerServiceClient};
use clamp_domain::planner::{
    HorizonOptions, HorizonPlan, Plan, PlanOptions, PlanWorld, PlanningProblem,
};
use nalgebra::Vector2;

use crate::{BackendError, PlannerBackend};

mod replicas;

/// Why the remote back end could not be used.
#[derive(Debug, thiserror::Error)]
pub enum RemoteError {
    #[error("invalid server address {url:?}: {reason}")]
    Address { url: String, reason: String },
    #[error("cannot connect to {url}")]
    Connect {
        url: String,
        /// What failed (its own causes, e.g. "Connection refused", follow as sources).
        #[source]
        source: tonic::transport::Error,
    },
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

    /// [`RemotePlanner::connect_balanced`] without TLS options (plaintext `http://` URLs).
    pub fn connect_balanced<S: AsRef<str>>(
        urls: &[S],
        timeout: Duration,
    ) -> Result<Self, RemoteError> {
        Self::connect_balanced_with(urls, timeout, &ClientTls::default())
    }

    /// Connects to every one of `urls`, replicas of one service, and sends each plan to one
    /// of them: tonic's balanced channel (power of two choices by pending calls) over the
    /// replicas whose health watch says SERVING (`replicas`), as a Rust client of the
    /// headless Service would (docs/deployment.md): a replica that is not up yet, or has
    /// left, gets plans once it answers SERVING. An error if none can be reached at the
    /// start. With one URL, a plain channel. `https://` URLs use `tls` (the server's CA, a
    /// client certificate for mutual TLS).
    pub fn connect_balanced_with<S: AsRef<str>>(
        urls: &[S],
        timeout: Duration,
        tls: &ClientTls,
    ) -> Result<Self, RemoteError> {
        let runtime = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let endpoints = urls
            .iter()
            .map(|url| {
                let url = url.as_ref();
                tls.endpoint(url)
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
                        source: e,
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
        self.plan_in(problem, &PlanWorld::default(), options)
    }

    fn plan_in(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
    ) -> Result<Plan, BackendError> {
        let message = plan_request_in(problem, world, options)
            .map_err(|error| BackendError::Remote(error.to_string()))?;
        let response = self.call(message)?;
        plan_from_response(&problem.team, &response).map_err(BackendError::Remote)
    }

    fn plan_ahead(
        &mut self,
        problem: &PlanningProblem,
        world: &PlanWorld,
        options: &PlanOptions,
        leader_controls: &[Vec<Vector2<f64>>],
        horizon_options: &HorizonOptions,
    ) -> Result<HorizonPlan, BackendError> {
        let message = plan_request_ahead(problem, world, options, leader_controls, horizon_options)
            .map_err(|error| BackendError::Remote(error.to_string()))?;
        let response = self.call(message)?;
        horizon_plan_from_response(&problem.team, &response).map_err(BackendError::Remote)
    }
}

impl RemotePlanner {
    /// One PlanFollowers call within the deadline, sent again when its transport lost it.
    fn call(
        &mut self,
        message: pb::PlanFollowersRequest,
    ) -> Result<pb::PlanFollowersResponse, BackendError> {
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
        Ok(response.into_inner())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
