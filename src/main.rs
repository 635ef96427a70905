//! `clamp-planner`: serve, check health, simulate, reproduce the paper, load-test.

mod cli;

use clap::Parser;

/// mimalloc instead of glibc's malloc: a request allocates a few hundred small, short-lived
/// blocks (HTTP/2 frames, messages, the planner's matrices), and glibc's malloc/free were ~12 %
/// of the server's CPU on PlanFollowers (perf). Measured: 10–14 % less server CPU per plan,
/// RSS under a flood higher but flat (docs/benchmarks.md, "mimalloc"; docs/service.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    match cli::run(cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {}", cli::describe(error.as_ref()));
            std::process::ExitCode::FAILURE
        }
    }
}
