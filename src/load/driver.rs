//! The closed-loop driver: `concurrency` tasks, each sending its next request as soon as the
//! previous one answered, over `connections` shared HTTP/2 channels (tasks are spread over
//! them round-robin; one channel multiplexes its tasks' calls as concurrent streams). An
//! optional rate turns it into a paced loop: request i may not start before `start + i / rate`.
//! Every run is bounded by a request count or a duration, and every call by a timeout.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

use thiserror::Error;
use tokio::time::Instant;
use tonic::transport::{Channel, Endpoint};
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_client::HealthClient;

use super::summary::{Recording, RunInfo, Summary, code_name};
use super::workload::Workload;
use crate::proto::clamp_v1::planner_service_client::PlannerServiceClient;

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
    /// `http://host:port`.
    pub target: String,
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
    #[error("invalid target `{target}`: {source}")]
    InvalidTarget {
        target: String,
        source: tonic::transport::Error,
    },
    #[error("cannot connect to {target}: {source}")]
    Connect {
        target: String,
        source: tonic::transport::Error,
    },
    #[error("invalid load configuration: {0}")]
    Config(&'static str),
}

impl LoadConfig {
    fn validate(&self) -> Result<(), LoadError> {
        if self.concurrency == 0 {
            return Err(LoadError::Config("concurrency must be at least 1"));
        }
        if self.connections == 0 {
            return Err(LoadError::Config("connections must be at least 1"));
        }
        if let Some(rate) = self.rate
            && !(rate.is_finite() && rate > 0.0)
        {
            return Err(LoadError::Config("rate must be a positive number"));
        }
        match self.bound {
            Bound::Requests(0) => Err(LoadError::Config("requests must be at least 1")),
            Bound::Duration(d) if d.is_zero() => {
                Err(LoadError::Config("duration must be positive"))
            }
            _ => Ok(()),
        }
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
        let not_before = match self.rate {
            Some(rate) => self.start + Duration::from_secs_f64(index as f64 / rate),
            None => Instant::now(),
        };
        match self.bound {
            Bound::Requests(n) if index >= n => return None,
            Bound::Duration(d) if not_before >= self.start + d => return None,
            _ => {}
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
    let endpoint = Endpoint::from_shared(config.target.clone())
        .map_err(|source| LoadError::InvalidTarget {
            target: config.target.clone(),
            source,
        })?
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

    let workload = Arc::new(config.workload.clone());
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
    recording.elapsed = schedule.start.elapsed();
    Ok(Summary::new(config.run_info(), &recording))
}

async fn worker(
    channel: Channel,
    workload: Arc<Workload>,
    schedule: Arc<Schedule>,
    timeout: Duration,
) -> Recording {
    let mut planner = PlannerServiceClient::new(channel.clone());
    let mut health = HealthClient::new(channel);
    let mut recording = Recording::new();
    while let Some(index) = schedule.claim().await {
        let started = Instant::now();
        let call = async {
            match workload.as_ref() {
                Workload::PredictConnectivity(pool) => {
                    let request = pool[index as usize % pool.len()].clone();
                    planner
                        .predict_connectivity(with_timeout(request, timeout))
                        .await
                        .map(drop)
                }
                Workload::PlanFollowers(pool) => {
                    let request = pool[index as usize % pool.len()].clone();
                    planner
                        .plan_followers(with_timeout(request, timeout))
                        .await
                        .map(drop)
                }
                Workload::Health => {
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
        // Latencies beyond the histogram's hour saturate at its top rather than being lost.
        recording.latencies.saturating_record(nanos);
        let code = match &result {
            Ok(()) => tonic::Code::Ok,
            Err(status) => status.code(),
        };
        *recording
            .status_codes
            .entry(code_name(code).to_owned())
            .or_default() += 1;
        if let Err(status) = result {
            let mut key = format!("{}: {}", code_name(code), status.message());
            if recording.errors.len() >= MAX_DISTINCT_ERRORS && !recording.errors.contains_key(&key)
            {
                key = format!("{}: (other messages)", code_name(code));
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
