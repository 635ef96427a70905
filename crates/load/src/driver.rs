//! The closed-loop driver: `concurrency` tasks, each sending its next request as soon as the
//! previous one answered, over `connections` shared HTTP/2 channels (tasks are spread over
//! them round-robin; one channel multiplexes its tasks' calls as concurrent streams). An
//! optional rate turns it into a paced loop: request i may not start before `start + i / rate`.
//! Every run is bounded by a request count or a duration, and every call by a timeout;
//! PlannerService requests go out pre-encoded ([`super::wire`]).

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use clamp_api::client_tls::ClientTls;
use prost::bytes::Bytes;
use thiserror::Error;
use tokio::time::Instant;
use tonic::client::Grpc;
use tonic::codegen::http::uri::PathAndQuery;
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

use super::summary::{Recording, RunInfo, Summary};
use super::wire::{PreEncoded, encode_all};
use super::workload::Workload;
use clamp_api::pb::{PlanFollowersResponse, PredictConnectivityResponse};
use clamp_api::status_code::canonical_name;

/// The longest run the generator accepts (a duration, or a request count at a paced rate):
/// every run must end, and a day bounds the arithmetic on instants as well.
pub(crate) const MAX_RUN: Duration = Duration::from_secs(24 * 3600);
/// The most workers: each keeps its own latency histograms (~260 kB each, 1 ns – 1 h at 3
/// significant digits), so this bounds the generator's memory to about a gigabyte.
pub(crate) const MAX_CONCURRENCY: usize = 4096;
/// The longest per-call deadline: the latency histogram's top (one hour).
pub(crate) const MAX_TIMEOUT: Duration = Duration::from_secs(3600);

/// Distinct error messages kept per worker; the rest are counted per code only, so a
/// server that puts request details in its messages cannot grow the summary without bound.
const MAX_DISTINCT_ERRORS: usize = 32;

/// When the run stops.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Bound {
    /// After this many calls in total.
    Requests(u64),
    /// No call starts after this much time from the start; calls in flight then complete.
    Duration(Duration),
}

/// A load run.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    /// `http://host:port` or `https://host:port`.
    pub target: String,
    /// TLS options for an `https://` target (none for `http://`).
    pub tls: ClientTls,
    pub workload: Workload,
    /// Closed-loop workers (at least 1).
    pub concurrency: usize,
    /// HTTP/2 connections shared by the workers (at least 1, at most `concurrency`).
    pub connections: usize,
    pub bound: Bound,
    /// Open-loop pacing in requests/s over all workers; `None` sends as fast as answered.
    pub rate: Option<f64>,
    /// Per-call deadline, sent as `grpc-timeout` and enforced on the client too.
    pub timeout: Duration,
}

#[derive(Debug, Error)]
pub enum LoadError {
    #[error("invalid target: {0}")]
    InvalidTarget(#[source] clamp_api::client_tls::ClientTlsError),
    #[error("cannot connect to {target}: {source}")]
    Connect {
        target: String,
        source: tonic::transport::Error,
    },
    #[error("invalid load configuration: {0}")]
    Config(String),
}

fn invalid(reason: impl Into<String>) -> LoadError {
    LoadError::Config(reason.into())
}

impl LoadConfig {
    fn validate(&self) -> Result<(), LoadError> {
        if !(self.target.starts_with("http://") || self.target.starts_with("https://")) {
            return Err(invalid(format!(
                "target `{}` must be http://HOST:PORT or https://HOST:PORT",
                self.target
            )));
        }
        if !(1..=MAX_CONCURRENCY).contains(&self.concurrency) {
            return Err(invalid(format!(
                "concurrency must be from 1 to {MAX_CONCURRENCY}"
            )));
        }
        if self.connections == 0 {
            return Err(invalid("connections must be at least 1"));
        }
        if self.timeout.is_zero() || self.timeout > MAX_TIMEOUT {
            return Err(invalid(format!(
                "timeout must be positive and at most {} s",
                MAX_TIMEOUT.as_secs()
            )));
        }
        match self.bound {
            Bound::Requests(0) => return Err(invalid("requests must be at least 1")),
            Bound::Duration(d) if d.is_zero() || d > MAX_RUN => {
                return Err(invalid(format!(
                    "duration must be positive and at most {} h",
                    MAX_RUN.as_secs() / 3600
                )));
            }
            _ => {}
        }
        if let Some(rate) = self.rate {
            if !(rate.is_finite() && rate > 0.0) {
                return Err(invalid("rate must be a positive number"));
            }
            // The last paced call starts at (n − 1) / rate: the run must still end.
            if let Bound::Requests(n) = self.bound
                && (n - 1) as f64 / rate > MAX_RUN.as_secs_f64()
            {
                return Err(invalid(format!(
                    "{n} requests at {rate} requests/s would take more than {} h",
                    MAX_RUN.as_secs() / 3600
                )));
            }
        }
        Ok(())
    }

    fn run_info(&self) -> RunInfo {
        let rpc = match &self.workload {
            Workload::PredictConnectivity(_) => "predict-connectivity",
            Workload::PlanFollowers(_) => "plan-followers",
            Workload::Health => "health",
        };
        RunInfo {
            rpc: rpc.to_owned(),
            target: self.target.clone(),
            concurrency: self.concurrency,
            connections: self.connections.min(self.concurrency),
            rate: self.rate,
            items: self
                .workload
                .items_per_request()
                .map(|(item, n)| (item.to_owned(), n)),
        }
    }
}

/// Shared by the workers: which call is next, and when the run ends.
struct Schedule {
    next: AtomicU64,
    start: Instant,
    bound: Bound,
    rate: Option<f64>,
}

impl Schedule {
    /// Claims the next call, waiting for its slot when paced; `None` when the run is over.
    async fn claim(&self) -> Option<u64> {
        let index = self.next.fetch_add(1, Ordering::Relaxed);
        if let Bound::Requests(n) = self.bound
            && index >= n
        {
            return None;
        }
        let not_before = match self.rate {
            // Past the longest run (validated: only a duration-bounded run gets there), the
            // slot is after the end.
            Some(rate) => match Duration::try_from_secs_f64(index as f64 / rate) {
                Ok(offset) if offset <= MAX_RUN => self.start + offset,
                _ => return None,
            },
            None => Instant::now(),
        };
        if let Bound::Duration(d) = self.bound
            && not_before >= self.start + d
        {
            return None;
        }
        // Sleep only when paced: tokio's timer has millisecond granularity, so even a
        // `sleep_until(now)` waits for the next tick, ~1 ms per call (it capped a closed-loop
        // worker at ~700 calls/s).
        if self.rate.is_some() {
            tokio::time::sleep_until(not_before).await;
        }
        match self.bound {
            Bound::Duration(d) if Instant::now() >= self.start + d => None,
            _ => Some(index),
        }
    }
}

/// Connects, runs the load and summarizes it.
pub async fn run(config: LoadConfig) -> Result<Summary, LoadError> {
    config.validate()?;
    let connections = config.connections.min(config.concurrency);
    let endpoint = config
        .tls
        .endpoint(&config.target)
        .map_err(LoadError::InvalidTarget)?
        .connect_timeout(Duration::from_secs(5))
        .tcp_nodelay(true);
    let mut channels = Vec::with_capacity(connections);
    for _ in 0..connections {
        // `connect()` per channel, so each is its own TCP connection.
        let channel = endpoint
            .connect()
            .await
            .map_err(|source| LoadError::Connect {
                target: config.target.clone(),
                source,
            })?;
        channels.push(channel);
    }

    let info = config.run_info();
    // The messages are not needed once encoded: a run of 100,000-link requests would hold
    // them twice.
    let workload = Arc::new(Encoded::of(&config.workload));
    drop(config.workload);
    let schedule = Arc::new(Schedule {
        next: AtomicU64::new(0),
        start: Instant::now(),
        bound: config.bound,
        rate: config.rate,
    });
    let workers: Vec<_> = (0..config.concurrency)
        .map(|i| {
            tokio::spawn(worker(
                channels[i % connections].clone(),
                Arc::clone(&workload),
                Arc::clone(&schedule),
                config.timeout,
            ))
        })
        .collect();
    let mut recording = Recording::new();
    for handle in workers {
        // A worker only ends by returning its recording; a panic there is a bug worth surfacing.
        let part = handle.await.expect("load worker panicked");
        recording.merge(&part);
    }
    recording.elapsed = match config.bound {
        // A paced run's workers stop at the first slot past the end, which may come before
        // it: the run still lasted its duration (3 calls at 1/s in 3 s are 1/s, not 1.5/s).
        Bound::Duration(d) => schedule.start.elapsed().max(d),
        Bound::Requests(_) => schedule.start.elapsed(),
    };
    Ok(Summary::new(info, &recording))
}

/// The workload's requests as the workers send them: PlannerService messages encoded once
/// ([`super::wire`]); a cloned `Bytes` is a reference count.
enum Encoded {
    PredictConnectivity(Vec<Bytes>),
    PlanFollowers(Vec<Bytes>),
    Health,
}

impl Encoded {
    fn of(workload: &Workload) -> Self {
        match workload {
            Workload::PredictConnectivity(pool) => Self::PredictConnectivity(encode_all(pool)),
            Workload::PlanFollowers(pool) => Self::PlanFollowers(encode_all(pool)),
            Workload::Health => Self::Health,
        }
    }
}

/// One unary PlannerService call of pre-encoded `request` bytes, answered by a `U`.
async fn planner_call<U>(
    planner: &mut Grpc<Channel>,
    path: &'static str,
    request: tonic::Request<Bytes>,
) -> Result<(), tonic::Status>
where
    U: prost::Message + Default + Send + 'static,
{
    planner
        .ready()
        .await
        .map_err(|error| tonic::Status::unavailable(format!("channel not ready: {error}")))?;
    let path = PathAndQuery::from_static(path);
    planner
        .unary(request, path, PreEncoded::<U>::default())
        .await
        .map(drop)
}

async fn worker(
    channel: Channel,
    workload: Arc<Encoded>,
    schedule: Arc<Schedule>,
    timeout: Duration,
) -> Recording {
    let mut planner = Grpc::new(channel.clone());
    let mut health = HealthClient::new(channel);
    let mut recording = Recording::new();
    while let Some(index) = schedule.claim().await {
        let started = Instant::now();
        let call = async {
            match workload.as_ref() {
                Encoded::PredictConnectivity(pool) => {
                    let request = pool[index as usize % pool.len()].clone();
                    planner_call::<PredictConnectivityResponse>(
                        &mut planner,
                        "/clamp.v1.PlannerService/PredictConnectivity",
                        with_timeout(request, timeout),
                    )
                    .await
                }
                Encoded::PlanFollowers(pool) => {
                    let request = pool[index as usize % pool.len()].clone();
                    planner_call::<PlanFollowersResponse>(
                        &mut planner,
                        "/clamp.v1.PlannerService/PlanFollowers",
                        with_timeout(request, timeout),
                    )
                    .await
                }
                Encoded::Health => {
                    let request = HealthCheckRequest {
                        service: String::new(),
                    };
                    health.check(with_timeout(request, timeout)).await.map(drop)
                }
            }
        };
        let result = match tokio::time::timeout(timeout, call).await {
            Ok(result) => result,
            Err(_) => Err(tonic::Status::deadline_exceeded("client-side timeout")),
        };
        let nanos = started.elapsed().as_nanos().clamp(1, u64::MAX as u128) as u64;
        let code = match &result {
            Ok(()) => tonic::Code::Ok,
            Err(status) => status.code(),
        };
        recording.record(canonical_name(code), nanos);
        if let Err(status) = result {
            let mut key = format!("{}: {}", canonical_name(code), status.message());
            if recording.errors.len() >= MAX_DISTINCT_ERRORS && !recording.errors.contains_key(&key)
            {
                key = format!("{}: (other messages)", canonical_name(code));
            }
            *recording.errors.entry(key).or_default() += 1;
        }
    }
    recording
}

fn with_timeout<T>(message: T, timeout: Duration) -> tonic::Request<T> {
    let mut request = tonic::Request::new(message);
    request.set_timeout(timeout);
    request
}
