//! The `clamp-planner` command line: a thin dispatcher; each subcommand lives in its own file.

mod health;
#[cfg(feature = "simulator")]
mod reproduce;
mod serve;
#[cfg(feature = "simulator")]
mod simulate;

use clap::{Parser, Subcommand};

pub(crate) mod load;

/// clamp-planner: connectivity prediction and CLAMP-LF follower planning over gRPC.
#[derive(Debug, Parser)]
#[command(name = "clamp-planner", version, about)]
pub(crate) struct Cli {
    #[command(subcommand)]
    pub command: Command,
}

#[derive(Debug, Subcommand)]
pub(crate) enum Command {
    /// Run the gRPC server (clamp.v1.PlannerService, health, reflection).
    // Boxed: the server's configuration is most of the enum's size.
    Serve(Box<serve::ServeArgs>),
    /// Check a server's health (grpc.health.v1.Health/Check); exit code 0 iff SERVING.
    Health(health::HealthArgs),
    /// Run a simulated CLAMP-LF scenario, planning in process or through a server.
    #[cfg(feature = "simulator")]
    Simulate(simulate::SimulateArgs),
    /// Regenerate the paper's Fig. 2, Fig. 4 and Table II (Figs. 5-6) into docs/results.
    #[cfg(feature = "simulator")]
    Reproduce(reproduce::ReproduceArgs),
    /// Load-tests a running server (ghz-style summary).
    Load(load::LoadArgs),
}

/// Runs the parsed command line.
pub(crate) fn run(cli: Cli) -> Result<(), Box<dyn std::error::Error>> {
    match cli.command {
        Command::Serve(args) => serve::run(*args),
        Command::Health(args) => health::run(args),
        #[cfg(feature = "simulator")]
        Command::Simulate(args) => simulate::run(args),
        #[cfg(feature = "simulator")]
        Command::Reproduce(args) => reproduce::run(args),
        Command::Load(args) => load::run(args),
    }
}

/// An error with its chain of causes, `outer: cause: root cause`, each said once: a transport
/// error alone ("transport error") does not tell a refused port from an unknown host. A cause
/// whose text the message already holds (an error that prints its source) is not repeated.
pub(crate) fn describe(error: &(dyn std::error::Error + 'static)) -> String {
    let mut message = error.to_string();
    let mut cause = error.source();
    while let Some(inner) = cause {
        let text = inner.to_string();
        if !message.contains(&text) {
            message.push_str(": ");
            message.push_str(&text);
        }
        cause = inner.source();
    }
    message
}

/// A server address as a URL: `HOST:PORT` means `http://HOST:PORT`; a URL is kept as given.
/// Every subcommand that talks to a server takes either form.
pub(crate) fn target_url(address: &str) -> String {
    if address.contains("://") {
        address.to_owned()
    } else {
        format!("http://{address}")
    }
}

#[cfg(test)]
mod tests {
    use super::{describe, target_url};

    #[test]
    fn a_bare_address_means_http() {
        assert_eq!(target_url("127.0.0.1:50051"), "http://127.0.0.1:50051");
        assert_eq!(target_url("https://planner:443"), "https://planner:443");
    }

    #[derive(Debug, thiserror::Error)]
    enum Outer {
        #[error("cannot connect to {0}")]
        Quiet(&'static str, #[source] Middle),
        #[error("cannot connect: {0}")]
        Loud(#[source] Middle),
    }

    #[derive(Debug, thiserror::Error)]
    #[error("transport error")]
    struct Middle(#[source] std::io::Error);

    fn refused() -> Middle {
        Middle(std::io::Error::new(
            std::io::ErrorKind::ConnectionRefused,
            "Connection refused (os error 111)",
        ))
    }

    #[test]
    fn every_cause_is_said_once() {
        assert_eq!(
            describe(&Outer::Quiet("http://127.0.0.1:1", refused())),
            "cannot connect to http://127.0.0.1:1: transport error: Connection refused (os error 111)"
        );
        assert_eq!(
            describe(&Outer::Loud(refused())),
            "cannot connect: transport error: Connection refused (os error 111)"
        );
    }
}
