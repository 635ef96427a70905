use clap::Parser;

fn main() -> std::process::ExitCode {
    match clamp_planner::cli::run(clamp_planner::cli::Cli::parse()) {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("error: {error}");
            std::process::ExitCode::FAILURE
        }
    }
}
