//! `clamp-planner simulate`: run one scenario, in process or against a running server.

use std::path::PathBuf;
use std::time::Duration;

use indicatif::{ProgressBar, ProgressStyle};

use clamp_sim::remote::RemotePlanner;
use clamp_sim::{InProcess, PlannerBackend, Scenario, StepRecord};

#[derive(Debug, clap::Args)]
pub(crate) struct SimulateArgs {
    /// Scenario file (TOML, or JSON if it ends in .json); see `scenarios/`.
    #[arg(long)]
    pub scenario: PathBuf,
    /// Plan through a running `clamp-planner serve` at this address (`HOST:PORT` or a URL
    /// such as `http://127.0.0.1:50051`) instead of in process; several (comma-separated or repeated) are replicas, balanced
    /// per plan.
    #[arg(long, value_delimiter = ',')]
    pub server: Vec<String>,
    /// Per-request deadline when planning through a server.
    #[arg(long, default_value = "30s", value_parser = clamp_server::parse_duration)]
    pub timeout: Duration,
    /// TLS towards `https://` servers.
    #[command(flatten)]
    pub tls: clamp_api::client_tls::ClientTlsArgs,
    /// Planning-time budget per step (overrides the scenario's `planning_time`); plans then
    /// depend on the machine's speed.
    #[arg(long, value_parser = clamp_server::parse_duration)]
    pub planning_time: Option<Duration>,
    /// Steps the followers' planner looks ahead (overrides the scenario's `horizon`; 1: the
    /// OS-MDP).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// Write the run as CSV here.
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Print one line per step instead of a progress bar.
    #[arg(long)]
    pub lines: bool,
}

fn describe(record: &StepRecord, ids: &[String]) -> String {
    let links: Vec<_> = record
        .links
        .iter()
        .map(|&(a, b)| format!("{}-{}", ids[a], ids[b]))
        .collect();
    format!(
        "step {:>3}  leader trace(P) {:.5}  links [{}]",
        record.step,
        record.leader_trace,
        links.join(" ")
    )
}

pub(super) fn run(args: SimulateArgs) -> Result<(), Box<dyn std::error::Error>> {
    let mut scenario = Scenario::from_path(&args.scenario)?;
    if let Some(budget) = args.planning_time {
        scenario.planning_time = Some(budget.as_secs_f64());
    }
    if let Some(horizon) = args.horizon {
        scenario.horizon = horizon;
        scenario.validate()?;
    }
    let mut backend: Box<dyn PlannerBackend> = if args.server.is_empty() {
        Box::new(InProcess)
    } else {
        let urls: Vec<String> = args.server.iter().map(|a| super::target_url(a)).collect();
        let tls = args.tls.read()?;
        Box::new(RemotePlanner::connect_balanced_with(
            &urls,
            args.timeout,
            &tls,
        )?)
    };
    let ids: Vec<String> = scenario
        .robots()
        .chain(scenario.anchors())
        .map(|n| n.id.clone())
        .collect();
    let bar = if args.lines {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(scenario.steps as u64).with_style(
            ProgressStyle::with_template("{bar:30} {pos}/{len} {msg}")
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
        )
    };
    let record = clamp_sim::run(&scenario, backend.as_mut(), |step| {
        if args.lines {
            println!("{}", describe(step, &ids));
        } else {
            bar.set_position(step.step as u64);
            bar.set_message(format!("leader trace(P) {:.5}", step.leader_trace));
        }
    })?;
    bar.finish_and_clear();
    println!(
        "{}: {} steps, final leader trace(P) {:.6}",
        if scenario.name.is_empty() {
            "run"
        } else {
            &scenario.name
        },
        scenario.steps,
        record.final_leader_trace()
    );
    if let Some(path) = &args.out {
        let file = std::fs::File::create(path)?;
        clamp_sim::write_run_csv(&record, std::io::BufWriter::new(file))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
