//! `clamp-planner serve`: run the server until SIGTERM/SIGINT, then drain.

use crate::service::{self, ServeConfig, telemetry};

#[derive(Debug, clap::Args)]
pub struct ServeArgs {
    #[command(flatten)]
    pub config: ServeConfig,
}

pub fn run(args: ServeArgs) -> Result<(), Box<dyn std::error::Error>> {
    let config = args.config;
    let grace = config.drain_grace;
    telemetry::init(config.log_format, &config.log_level)?;
    let runtime = service::runtime(&config)?;
    runtime.block_on(async move {
        let server = service::bind_and_start(config, shutdown_signal()).await?;
        server.wait().await?;
        Ok::<_, Box<dyn std::error::Error>>(())
    })?;
    // Ends connections still open after the drain, and bounds the wait for blocking work that
    // is still running (computations stop at their next cancellation check, normally at once):
    // dropping the runtime instead would wait for it without limit.
    runtime.shutdown_timeout(grace);
    Ok(())
}

/// Completes on SIGTERM (container stop, Kubernetes) or SIGINT (Ctrl-C).
async fn shutdown_signal() {
    let interrupt = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::terminate()) {
            Ok(mut terminate) => {
                tokio::select! {
                    _ = interrupt => {}
                    _ = terminate.recv() => {}
                }
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGTERM; only SIGINT stops the server");
                let _ = interrupt.await;
            }
        }
    }
    #[cfg(not(unix))]
    let _ = interrupt.await;
}
