use clap::Parser;

/// mimalloc instead of glibc's malloc for the server binary: a request allocates a few hundred
/// small, short-lived blocks (HTTP/2 frames, messages, the planner's matrices), where glibc's
/// malloc/free were ~15 % of the server's CPU (perf, docs/benchmarks.md).
#[global_allocator]
static GLOBAL: mimalloc::MiMalloc = mimalloc::MiMalloc;

fn main() -> std::process::ExitCode {
    match clamp_planner::cli::run(clamp_planner::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            std::process::ExitCode::FAILURE
        }
    }
}
