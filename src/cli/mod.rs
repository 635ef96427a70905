//! The `clamp-planner` command line: a thin dispatcher; each subcommand lives in its own file.

mod health;
mod reproduce;
mod serve;
mod simulate;

use clap::{Parser, Subcommand};

pub mod load;

/// clamp-planner: connectivity prediction and CLAMP-LF follower planning over gRPC.
#[derive(Debug, Parser)]
#[command(name = "clamp-planner", version, about)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub enum Command {
    /// Run the gRPC server (clamp.v1.PlannerService, health, reflection).
    Serve(serve::ServeArgs),
    /// Check a server's health (grpc.health.v1.Health/Check); exit code 0 iff SERVING.
    Health(health::HealthArgs),
    /// Run a simulated CLAMP-LF scenario, planning in process or through a server.
    Simulate(simulate::SimulateArgs),
    /// Regenerate the paper's Fig. 2, Fig. 4 and Table II (Figs. 5-6) into docs/results.
    Reproduce(reproduce::ReproduceArgs),
    /// Load-tests a running server (ghz-style summary).
    Load(load::LoadArgs),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Serve(args) => serve::run(args),
        Command::Health(args) => health::run(args),
        Command::Simulate(args) => simulate::run(args),
        Command::Reproduce(args) => reproduce::run(args),
        Command::Load(args) => load::run(args),
    }
}
