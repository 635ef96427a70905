//! Startup and shutdown: listener, TLS, health (also on the plaintext `--health-listen`),
//! reflection (v1 and v1alpha), PlannerService, and the drain sequence (health NOT_SERVING →
//! stop accepting → finish in-flight requests within the grace period).

use std::future::Future;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::net::TcpListener;
use tokio::sync::watch;
use tokio::task::JoinHandle;
use tokio_stream::Stream;
use tonic::transport::Server;
use tonic_health::ServingStatus;
use tonic_health::server::HealthReporter;

use clamp_api::pb::planner_service_server::{PlannerServiceServer, SERVICE_NAME};

use super::admission::{AdmissionLayer, AdmissionState};
use super::config::{ConnectionOptions, ServeConfig};
use super::deadline;
use super::grpc_protocol::{GrpcOnlyLayer, OneMessageLayer};
use super::handshake::Handshakes;
use super::health_watch;
use super::incoming::{Connection, Incoming};
use super::message_limit;
use super::metrics;
use super::planner_service::PlannerService;
use super::request_metrics::RequestMetricsLayer;
use super::tls::{TlsError, TlsReloader};

/// Why the server could not start or stopped with an error.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    #[error("cannot bind {addr}: {source}")]
    Bind {
        addr: SocketAddr,
        source: std::io::Error,
    },
    #[error("TLS: {0}")]
    Tls(#[from] TlsError),
    #[error("reflection: {0}")]
    Reflection(#[from] tonic_reflection::server::Error),
    #[error(transparent)]
    Metrics(#[from] metrics::MetricsError),
    #[error("transport: {0}")]
    Transport(#[from] tonic::transport::Error),
    #[error("server task failed: {0}")]
    Join(#[from] tokio::task::JoinError),
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// A started server.
pub struct RunningServer {
    /// The address actually bound (useful with port 0).
    pub local_addr: SocketAddr,
    /// The address of the plaintext health listener (`--health-listen`), if any.
    pub health_addr: Option<SocketAddr>,
    admission: AdmissionState,
    tls: Option<TlsReloader>,
    task: JoinHandle<Result<(), ServeError>>,
}

impl RunningServer {
    /// The TLS material's handle (`None` without TLS): [`TlsReloader::reload`] is what
    /// SIGHUP calls.
    pub fn tls(&self) -> Option<&TlsReloader> {
        self.tls.as_ref()
    }

    /// The admission layer's state (permits taken, requests queued).
    pub fn admission(&self) -> &AdmissionState {
        &self.admission
    }

    /// Waits until the server has drained and stopped.
    pub async fn wait(self) -> Result<(), ServeError> {
        self.task.await?
    }
}

/// Binds `config.listen` and starts the server (see [`start`]).
pub async fn bind_and_start<F>(
    config: ServeConfig,
    shutdown: F,
) -> Result<RunningServer, ServeError>
where
    F: Future<Output = ()> + Send + 'static,
{
    let listener = TcpListener::bind(config.listen)
        .await
        .map_err(|source| ServeError::Bind {
            addr: config.listen,
            source,
        })?;
    start(config, listener, shutdown).await
}

async fn set_status(health: &HealthReporter, status: ServingStatus) {
    health.set_service_status("", status).await;
    health.set_service_status(SERVICE_NAME, status).await;
}

/// Starts the server on an already-bound `listener`; when `shutdown` completes the server
/// drains: health turns NOT_SERVING, the listener is closed (new connections are refused),
/// in-flight requests get `config.drain_grace` to finish. Tests bind `127.0.0.1:0`.
pub async fn start<F>(
    config: ServeConfig,
    listener: TcpListener,
    shutdown: F,
) -> Result<RunningServer, ServeError>
where
    F: Future<Output = ()> + Send + 'static,
{
    let local_addr = listener.local_addr()?;
    let tls = TlsReloader::load(&config.tls)?;
    let health_listener = match config.health_listen {
        Some(addr) => Some(
            TcpListener::bind(addr)
                .await
                .map_err(|source| ServeError::Bind { addr, source })?,
        ),
        None => None,
    };
    let health_addr = health_listener
        .as_ref()
        .map(TcpListener::local_addr)
        .transpose()?;
    if let Some(addr) = config.metrics_addr {
        metrics::install(addr)?;
        if tls.is_some() {
            metrics::zero_tls_series();
        }
    }

    let health = HealthReporter::new();
    // The drain's signal: the sequence below sends `true` once health is NOT_SERVING.
    let (drain_tx, drain_rx) = watch::channel(false);
    let health_service = health_watch_service(&health, &drain_rx);
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(clamp_api::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(clamp_api::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;
    let max_message_bytes = config.limits.max_message_bytes;
    let planner_service = PlannerService::new(&config);
    let permits = planner_service.permits();
    let planner =
        PlannerServiceServer::new(planner_service).max_decoding_message_size(max_message_bytes);

    let (stream_window, connection_window) =
        flow_control_windows(config.max_concurrent_requests, config.max_queued_requests);
    let connections = config.connections;
    let mut builder = Server::builder()
        .tcp_nodelay(true)
        .initial_stream_window_size(stream_window)
        .initial_connection_window_size(connection_window)
        // A peer that vanished (a robot out of radio range) is found by its unanswered PING,
        // not left holding its connection and streams.
        .http2_keepalive_interval(non_zero(connections.http2_keepalive_interval))
        .http2_keepalive_timeout(Some(connections.http2_keepalive_timeout))
        // tonic's default is no limit (it overrides hyper's 200): 10,000 streams opened with
        // their headers only took ~105 MB on one connection.
        .max_concurrent_streams(connections.http2_max_concurrent_streams);
    if let Some(age) = non_zero(connections.max_connection_age) {
        // GOAWAY at `age`; calls in flight finish within their deadlines. Not
        // `max_connection_age_grace`: in tonic 0.14.9 it replaces the GOAWAY by an abrupt
        // close at age + grace (docs/service.md, "Connections").
        builder = builder.max_connection_age(age);
    }
    let router = builder
        .layer(
            tower::ServiceBuilder::new()
                // Outermost: it sees the final status of every call, shed ones included.
                .layer(RequestMetricsLayer::new(config.metrics_addr.is_some()))
                // Not gRPC (content-type, method): 415/405 before admission reads anything.
                .layer(GrpcOnlyLayer)
                .map_response(message_limit::over_size_as_resource_exhausted(
                    max_message_bytes,
                ))
                // Arrival and grpc-timeout first: the admission queue waits until the deadline.
                .map_request(deadline::capture_client_timeout)
                .layer(AdmissionLayer::new(permits.clone()))
                // Below admission, which would take its failure for a broken stream.
                .layer(OneMessageLayer)
                .into_inner(),
        )
        .add_service(health_service)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(planner);

    // Drain sequence, driven by `shutdown`.
    let drain_health = health.clone();
    tokio::spawn(async move {
        shutdown.await;
        tracing::info!("shutdown requested: health NOT_SERVING, closing the listener, draining");
        set_status(&drain_health, ServingStatus::NotServing).await;
        let _ = drain_tx.send(true);
    });
    let incoming = Handshakes::new(
        UntilDrain {
            listener: Some(Incoming::new(listener, &connections)),
            drain: Box::pin(drained(drain_rx.clone())),
        },
        tls.clone(),
        connections.http2_handshake_timeout,
    );
    let watch = match (&tls, non_zero(config.tls.tls_watch_interval)) {
        (Some(tls), Some(interval)) => Some(tokio::spawn(tls.clone().watch(interval))),
        _ => None,
    };
    let health_server = health_listener.map(|listener| {
        let service = health_watch_service(&health, &drain_rx);
        spawn_health_listener(listener, service, &connections)
    });

    set_status(&health, ServingStatus::Serving).await;
    tracing::info!(
        %local_addr,
        tls = tls.is_some(),
        mutual_tls = config.tls.tls_client_ca.is_some(),
        health_listen = ?health_addr,
        "clamp.v1.PlannerService serving"
    );

    let grace = config.drain_grace;
    let task = tokio::spawn(async move {
        let serve = router.serve_with_incoming_shutdown(incoming, drained(drain_rx.clone()));
        tokio::pin!(serve);
        tokio::select! {
            result = &mut serve => result?,
            () = async { drained(drain_rx).await; tokio::time::sleep(grace).await } => {
                tracing::warn!(?grace, "drain grace period over; giving up on remaining requests");
            }
        }
        if let Some(watch) = watch {
            watch.abort();
        }
        // The health listener answers NOT_SERVING through the whole drain and stops last.
        if let Some((stop, server)) = health_server {
            let _ = stop.send(());
            let _ = server.await;
        }
        // Keep the health reporter alive until the end so probes see NOT_SERVING, not errors.
        drop(health);
        tracing::info!("server stopped");
        Ok(())
    });
    Ok(RunningServer {
        local_addr,
        health_addr,
        admission: AdmissionState::new(permits),
        tls,
        task,
    })
}

/// The health service over `health`'s statuses, its watches ending at the drain.
fn health_watch_service(
    health: &HealthReporter,
    drain_rx: &watch::Receiver<bool>,
) -> tonic_health::pb::health_server::HealthServer<health_watch::DrainingHealth> {
    let drain = drain_rx.clone();
    health_watch::service(health.clone(), move || Box::pin(drained(drain.clone())))
}

/// Connections the plaintext health listener keeps open at once: a probe opens one per check
/// and closes it, so a few suffice; the bound keeps the second port from being a way around
/// `max_connections`.
const HEALTH_MAX_CONNECTIONS: usize = 64;

/// Serves `grpc.health.v1.Health` alone, in plaintext, on `listener` until told to stop (after
/// the main server has drained): the same statuses as the main listener's, for probes that
/// cannot speak TLS. Its connections are bounded like the main listener's.
fn spawn_health_listener(
    listener: TcpListener,
    service: tonic_health::pb::health_server::HealthServer<health_watch::DrainingHealth>,
    connections: &ConnectionOptions,
) -> (tokio::sync::oneshot::Sender<()>, JoinHandle<()>) {
    let options = ConnectionOptions {
        max_connections: HEALTH_MAX_CONNECTIONS.min(connections.max_connections),
        ..*connections
    };
    let incoming = Incoming::new(listener, &options);
    let (stop, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = tokio::spawn(async move {
        let result = Server::builder()
            .tcp_nodelay(true)
            .http2_keepalive_interval(non_zero(options.http2_keepalive_interval))
            .http2_keepalive_timeout(Some(options.http2_keepalive_timeout))
            .max_concurrent_streams(options.http2_max_concurrent_streams)
            .add_service(service)
            .serve_with_incoming_shutdown(incoming, async {
                let _ = stopped.await;
            })
            .await;
        if let Err(error) = result {
            tracing::error!(%error, "the health listener stopped");
        }
    });
    (stop, server)
}

/// The runtime `serve` runs the server on. PlannerService computations are the only users of
/// tokio's blocking pool, and each holds an admission permit while it runs, so the pool never
/// needs more threads than there are permits. Capping it there (tokio's default is 512) keeps
/// the thread count fixed under any load, and with it what the allocator caches per thread:
/// uncapped, a permit handed on just before its finishing thread turned idle made the pool
/// start another thread, and with the default 4 permits a 10,000-link flood ran on 11–13
/// threads, each keeping pages of its own batches (RSS 155–185 MB, against 115–137 MB capped;
/// docs/benchmarks.md, "The blocking pool capped at the permits"). A task spawned while every
/// thread is finishing waits microseconds in the pool's queue.
pub fn runtime(config: &ServeConfig) -> std::io::Result<tokio::runtime::Runtime> {
    tokio::runtime::Builder::new_multi_thread()
        .max_blocking_threads(config.max_concurrent_requests.max(1))
        .enable_all()
        .build()
}

/// HTTP/2 receive window of one stream (bytes): what a queued request may have buffered
/// unread while it waits for a permit. Large enough for a whole 1000-link request (168 kB as
/// columns, 182 kB as messages) to arrive in one window: through 64 kB it needed at least two
/// window updates on its way in, and both sides paid for the waits and wake-ups (server +
/// client CPU per 1000-link call −10 % columnar and −7…−22 % nested at 256 kB in interleaved
/// A/Bs; 512 kB measured no better).
const STREAM_WINDOW: u32 = 256 * 1024;
/// Connection window left for the streams being read, beyond what queued ones may hold.
const CONNECTION_HEADROOM: u32 = 1024 * 1024;

/// Flow-control windows (stream, connection). A queued request's body stays unread, so it
/// holds up to one stream window of the connection window it shares with every other stream
/// of its connection. With hyper's defaults (1 MB each) a few queued 300 kB requests took the
/// whole connection window and the admitted request on the same connection could never
/// finish arriving: every call on it stalled until its deadline (measured: 4 of 12,000 calls
/// answered OK at 64 workers). Small stream windows and a connection window that covers every
/// queued stream plus headroom keep the admitted streams flowing, and bound the unread bytes
/// of queued requests to `max_queued_requests` × 256 kB.
pub(crate) fn flow_control_windows(max_concurrent: usize, max_queued: usize) -> (u32, u32) {
    let streams = u32::try_from(max_concurrent.saturating_add(max_queued)).unwrap_or(u32::MAX);
    let connection = streams
        .saturating_mul(STREAM_WINDOW)
        .saturating_add(CONNECTION_HEADROOM)
        // The HTTP/2 maximum window size.
        .min((1 << 31) - 1);
    (STREAM_WINDOW, connection)
}

/// A configured duration, `None` when 0 (off).
fn non_zero(duration: Duration) -> Option<Duration> {
    (!duration.is_zero()).then_some(duration)
}

async fn drained(mut rx: watch::Receiver<bool>) {
    // An error means the sender is gone, which only happens after it sent `true`.
    let _ = rx.wait_for(|draining| *draining).await;
}

/// Accepted connections until drain begins; then the listener is dropped (closed), so new
/// connections are refused rather than left in the backlog. Each is bounded by
/// `max_connections` and `http2_handshake_timeout`, and the accept loop backs off when
/// descriptors run out ([`Incoming`]).
struct UntilDrain {
    listener: Option<Incoming>,
    drain: Pin<Box<dyn Future<Output = ()> + Send>>,
}

impl Stream for UntilDrain {
    type Item = std::io::Result<Connection>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        if self.listener.is_none() {
            return Poll::Ready(None);
        }
        if self.drain.as_mut().poll(cx).is_ready() {
            self.listener = None;
            return Poll::Ready(None);
        }
        let listener = self.listener.as_mut().expect("checked above");
        Pin::new(listener).poll_next(cx)
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicUsize, Ordering};
    use std::time::Duration;

    use super::*;

    /// Blocking tasks that each hold a thread for a while: how many ran at the same time.
    fn most_blocking_tasks_at_once(runtime: &tokio::runtime::Runtime, tasks: usize) -> usize {
        let running = Arc::new(AtomicUsize::new(0));
        let most = Arc::new(AtomicUsize::new(0));
        runtime.block_on(async {
            let handles: Vec<_> = (0..tasks)
                .map(|_| {
                    let (running, most) = (running.clone(), most.clone());
                    tokio::task::spawn_blocking(move || {
                        let now = running.fetch_add(1, Ordering::SeqCst) + 1;
                        most.fetch_max(now, Ordering::SeqCst);
                        std::thread::sleep(Duration::from_millis(30));
                        running.fetch_sub(1, Ordering::SeqCst);
                    })
                })
                .collect();
            for handle in handles {
                handle.await.expect("a blocking task panicked");
            }
        });
        most.load(Ordering::SeqCst)
    }

    fn serving_runtime(max_concurrent_requests: usize) -> tokio::runtime::Runtime {
        let config = ServeConfig {
            max_concurrent_requests,
            ..ServeConfig::default()
        };
        runtime(&config).unwrap()
    }

    #[test]
    fn the_blocking_pool_has_one_thread_per_permit() {
        assert_eq!(most_blocking_tasks_at_once(&serving_runtime(2), 6), 2);
        // The check can fail: tokio's default pool starts a thread for each of them.
        let uncapped = tokio::runtime::Builder::new_multi_thread().build().unwrap();
        assert!(most_blocking_tasks_at_once(&uncapped, 6) > 2);
    }

    #[test]
    fn a_zero_permit_configuration_still_gets_a_runtime() {
        assert_eq!(most_blocking_tasks_at_once(&serving_runtime(0), 3), 1);
    }
}
