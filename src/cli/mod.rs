//! The `clamp-planner` command line: a thin layer over the library.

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
    /// Placeholder until the service lands.
    Version,
    /// Load-tests a running server (ghz-style summary).
    Load(load::LoadArgs),
}

/// Runs the parsed command line.
pub fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Version => {
            println!("clamp-planner {}", env!("CARGO_PKG_VERSION"));
            Ok(())
        }
        Command::Load(args) => load::run(args),
    }
}
