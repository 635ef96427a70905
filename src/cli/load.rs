//! `clamp-planner load`: drives a running server and prints a ghz-style summary.

use std::time::Duration;

use clap::{Args, ValueEnum};

use clamp_api::pb::PredictionMethod;
use clamp_load::{Bound, LoadConfig, MAX_LINKS, Rpc, Team, Workload};

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum RpcArg {
    PredictConnectivity,
    PlanFollowers,
    Health,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum MethodArg {
    Exact,
    Paper,
    Series,
    MonteCarlo,
    MeanDistance,
}

/// How PredictConnectivity requests carry their links.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub(crate) enum WireArg {
    /// One `LinkQuery` message per link (`links`).
    Nested,
    /// Packed columns (`link_columns`), answered as `prediction_columns`.
    Columnar,
}

#[derive(Debug, Clone, Copy, ValueEnum)]
pub(crate) enum FormatArg {
    Text,
    Json,
}

/// Load-tests a running server: closed loop at a fixed concurrency, bounded in time or count.
#[derive(Debug, Args)]
#[command(group(clap::ArgGroup::new("bound").required(true).args(["duration", "requests"])))]
pub(crate) struct LoadArgs {
    /// Server address, `http://HOST:PORT` or `https://HOST:PORT` (a bare `HOST:PORT` means
    /// http).
    #[arg(long)]
    pub target: String,
    /// TLS towards an `https://` target.
    #[command(flatten)]
    pub tls: clamp_api::client_tls::ClientTlsArgs,
    /// The RPC to drive; `health` is the empty-RPC baseline.
    #[arg(long, value_enum)]
    pub rpc: RpcArg,
    /// Concurrent workers, each waiting for its answer before sending again.
    #[arg(long, default_value_t = 1)]
    pub concurrency: usize,
    /// HTTP/2 connections the workers share round-robin.
    #[arg(long, default_value_t = 1)]
    pub connections: usize,
    /// Run for this long (`500ms`, `10s`, `2m`; at most 24h): no call starts after it.
    #[arg(long, value_parser = clamp_server::parse_duration)]
    pub duration: Option<Duration>,
    /// Stop after this many calls.
    #[arg(long)]
    pub requests: Option<u64>,
    /// Links per request (predict-connectivity only; at most 100000, the server's default
    /// limit).
    #[arg(long, default_value_t = 1000, value_parser = parse_links)]
    pub links: usize,
    /// Prediction method (predict-connectivity only).
    #[arg(long, value_enum, default_value_t = MethodArg::Exact)]
    pub method: MethodArg,
    /// Wire form of the links, the same links either way (predict-connectivity only).
    #[arg(long, value_enum, default_value_t = WireArg::Nested)]
    pub wire: WireArg,
    /// Team: `paper` (Table I) or a robot count for a generated team (plan-followers only).
    #[arg(long, default_value = "paper")]
    pub team: Team,
    /// Pace starts at this many requests/s over all workers (open loop); with --requests,
    /// the run may not last more than 24h.
    #[arg(long)]
    pub rate: Option<f64>,
    /// Planning-time budget of every PlanFollowers request (`planning_time`); absent: none.
    #[arg(long, value_parser = clamp_server::parse_duration)]
    pub planning_time: Option<Duration>,
    /// Steps every PlanFollowers request looks ahead (`horizon`; 1: the one-step planner).
    #[arg(long, default_value_t = 1)]
    pub horizon: u32,
    /// Per-call deadline, sent as grpc-timeout (at most 1h).
    #[arg(long, value_parser = clamp_server::parse_duration, default_value = "20s")]
    pub timeout: Duration,
    /// Seed of the generated requests.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Summary format: ghz-like text, or JSON (the same figures).
    #[arg(long, value_enum, default_value_t = FormatArg::Text)]
    pub format: FormatArg,
}

impl LoadArgs {
    /// The library configuration these arguments describe.
    pub(crate) fn config(&self) -> Result<LoadConfig, clamp_api::client_tls::ClientTlsError> {
        let rpc = match self.rpc {
            RpcArg::PredictConnectivity => Rpc::PredictConnectivity,
            RpcArg::PlanFollowers => Rpc::PlanFollowers,
            RpcArg::Health => Rpc::Health,
        };
        let method = match self.method {
            MethodArg::Exact => PredictionMethod::Exact,
            MethodArg::Paper => PredictionMethod::Paper,
            MethodArg::Series => PredictionMethod::Series,
            MethodArg::MonteCarlo => PredictionMethod::MonteCarlo,
            MethodArg::MeanDistance => PredictionMethod::MeanDistance,
        };
        let target = super::target_url(&self.target);
        let bound = match (self.requests, self.duration) {
            (Some(n), _) => Bound::Requests(n),
            (None, Some(d)) => Bound::Duration(d),
            // clap's required `bound` group rules this out; a zero count is rejected later.
            (None, None) => Bound::Requests(0),
        };
        let mut workload = Workload::build(rpc, self.links, method, self.team, self.seed);
        if self.wire == WireArg::Columnar {
            workload = workload.columnar();
        }
        if let Some(budget) = self.planning_time {
            workload = workload.with_planning_time(budget);
        }
        if self.horizon > 1 {
            workload = workload.with_horizon(self.horizon);
        }
        Ok(LoadConfig {
            target,
            tls: self.tls.read()?,
            workload,
            concurrency: self.concurrency,
            connections: self.connections,
            bound,
            rate: self.rate,
            timeout: self.timeout,
        })
    }
}

fn parse_links(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if n <= MAX_LINKS => Ok(n),
        _ => Err(format!(
            "links must be a count from 0 to {MAX_LINKS}, not `{s}`"
        )),
    }
}

/// Runs the load on a fresh multi-threaded runtime and prints the summary.
pub(crate) fn run(args: LoadArgs) -> Result<(), Box<dyn std::error::Error>> {
    let config = args.config()?;
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()?;
    let summary = runtime.block_on(clamp_load::run(config))?;
    match args.format {
        FormatArg::Text => print!("{}", summary.to_text()),
        FormatArg::Json => println!("{}", summary.to_json()),
    }
    Ok(())
}
