//! `clamp-planner serve`: run the server until SIGTERM/SIGINT, then drain; with TLS, SIGHUP
//! reloads the certificate, key and client CA.

use clamp_server::{ServeConfig, telemetry};

#[derive(Debug, clap::Args)]
pub(crate) struct ServeArgs {
    #[command(flatten)]
    pub config: ServeConfig,
}

pub(super) fn run(args: ServeArgs) -> Result<(), Box<dyn std::error::Error>> {
    let config = args.config;
    telemetry::init(config.log_format, &config.log_level)?;
    let runtime = clamp_server::runtime(&config)?;
    runtime.block_on(async move {
        let server = clamp_server::bind_and_start(config, shutdown_signal()).await?;
        if let Some(tls) = server.tls() {
            reload_on_hangup(tls.clone());
        }
        server.wait().await?;
        Ok::<_, Box<dyn std::error::Error>>(())
    })?;
    // Ends connections still open after the drain, and bounds the wait for blocking work that
    // is still running: dropping the runtime instead would wait for it without limit. That
    // work was told to stop when its request was dropped and stops at its next cancellation
    // check (under a millisecond), so a short bound suffices; waiting `grace` again would
    // double the worst-case stop to 2 × grace, all of compose's 20 s stop_grace_period.
    runtime.shutdown_timeout(BLOCKING_STOP);
    Ok(())
}

/// How long `serve` waits, after the drain, for computations still running to stop.
const BLOCKING_STOP: std::time::Duration = std::time::Duration::from_secs(1);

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

/// Reloads the TLS material on every SIGHUP (`TlsReloader::reload` logs the outcome). Only
/// with TLS on: without it SIGHUP keeps its default action.
fn reload_on_hangup(tls: clamp_server::TlsReloader) {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{SignalKind, signal};
        match signal(SignalKind::hangup()) {
            Ok(mut hangups) => {
                tokio::spawn(async move {
                    while hangups.recv().await.is_some() {
                        tracing::info!("SIGHUP: reloading the TLS certificate, key and client CA");
                        let _ = tls.reload();
                    }
                });
            }
            Err(error) => {
                tracing::warn!(%error, "cannot listen for SIGHUP; TLS material is not reloaded");
            }
        }
    }
    #[cfg(not(unix))]
    let _ = tls;
}
