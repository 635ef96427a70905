//! Server configuration: embedded defaults, overridden by environment variables, overridden by
//! flags (clap resolves flag > env > default). Every field has a `CLAMP_*` variable.
//!
//! The `#[arg(default_value…)]` attributes are the one source of the defaults: [`Default`]
//! reads them through clap with the environment switched off, so `ServeConfig::default()`
//! is exactly `clamp-planner serve` with no flags and no `CLAMP_*` variables. (Request limits
//! take theirs from `Limits::DEFAULT` in the API crate, which validation also uses.)

use std::net::SocketAddr;
use std::path::PathBuf;
use std::time::Duration;

use clamp_api::limits::Limits;

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum LogFormat {
    /// Human-readable, coloured when on a terminal.
    Pretty,
    /// One JSON object per line, for log shippers.
    Json,
}

/// Optional TLS (rustls); mutual TLS when a client CA is given. SIGHUP reloads the three files
/// (docs/service.md, "TLS").
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct TlsOptions {
    /// PEM certificate chain; enables TLS together with `--tls-key`.
    #[arg(long, env = "CLAMP_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key.
    #[arg(long, env = "CLAMP_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// PEM CA bundle; clients must present a certificate it signed (mutual TLS).
    #[arg(long, env = "CLAMP_TLS_CLIENT_CA", requires = "tls_cert")]
    pub tls_client_ca: Option<PathBuf>,
    /// How often to check the three files for a change and reload them when they changed
    /// (a Kubernetes Secret volume, cert-manager), besides SIGHUP. 0: only on SIGHUP.
    #[arg(long, env = "CLAMP_TLS_WATCH_INTERVAL", default_value = "0s", value_parser = parse_duration, requires = "tls_cert")]
    pub tls_watch_interval: Duration,
}

/// How the server treats slow, silent and long-lived connections. Robots reach the service
/// over radio: a client can stall mid-upload or vanish without closing its connection, and
/// neither may hold a compute permit or a connection for long.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::Args)]
pub struct ConnectionOptions {
    /// Longest an admitted PlannerService request's message may go without a new frame
    /// before the call is ended with DEADLINE_EXCEEDED (its compute permit is held while the
    /// message arrives, so a stalled upload must not keep it until the deadline). 0: no bound.
    #[arg(long, env = "CLAMP_BODY_IDLE_TIMEOUT", default_value = "5s", value_parser = parse_duration)]
    pub body_idle_timeout: Duration,
    /// Time an admitted PlannerService request's message gets to arrive before
    /// `min_upload_rate` applies.
    #[arg(long, env = "CLAMP_UPLOAD_GRACE", default_value = "10s", value_parser = parse_duration)]
    pub upload_grace: Duration,
    /// Once `upload_grace` has passed, an admitted request's message must be arriving at
    /// this many bytes per second on average since its admission, else the call is ended
    /// with DEADLINE_EXCEEDED: a client dripping its message keeps resetting the idle timer.
    /// A rate, not a total time, so that large messages sharing a connection or crossing a
    /// long round trip are not cut. 0: no rate bound.
    // 64 KiB/s (512 kbit/s): a 16 MiB message (the size limit) may take 266 s, a robot's
    // kilobyte plan request the grace; a byte every half second fails after the grace.
    #[arg(long, env = "CLAMP_MIN_UPLOAD_RATE", default_value_t = 64 * 1024)]
    pub min_upload_rate: u64,
    /// Interval of the server's HTTP/2 PINGs on every connection (0: none); a peer that does
    /// not answer within `http2_keepalive_timeout` is disconnected.
    #[arg(long, env = "CLAMP_HTTP2_KEEPALIVE_INTERVAL", default_value = "30s", value_parser = parse_duration)]
    pub http2_keepalive_interval: Duration,
    /// How long a PING may go unanswered before the connection is closed (> 0).
    #[arg(long, env = "CLAMP_HTTP2_KEEPALIVE_TIMEOUT", default_value = "10s", value_parser = parse_positive_duration)]
    pub http2_keepalive_timeout: Duration,
    /// Age after which a connection is sent GOAWAY (calls in flight finish, within their
    /// deadlines), so that clients reconnect and re-resolve DNS: without it a client balancing
    /// over a headless Service never sees the replicas added after it connected. 0: never.
    #[arg(long, env = "CLAMP_MAX_CONNECTION_AGE", default_value = "0s", value_parser = parse_duration)]
    pub max_connection_age: Duration,
    /// Streams one connection may have open at once (HTTP/2 SETTINGS_MAX_CONCURRENT_STREAMS):
    /// a client queues its calls past it, and a stream opened anyway is refused
    /// (RST_STREAM REFUSED_STREAM). An open stream costs ~11 kB even with headers only, so
    /// this bounds a connection's memory; without it 10,000 streams opened with their headers
    /// only took ~105 MB on one connection.
    // 256: the order of Go's net/http2 (250), hyper's own default (200) and nginx (128), and
    // more than a client needs to fill the server's admission (permits and queue, 34 per core)
    // on up to 7 cores over one connection; past it its calls wait in its HTTP/2 layer.
    #[arg(long, env = "CLAMP_HTTP2_MAX_CONCURRENT_STREAMS", default_value_t = 256, value_parser = clap::value_parser!(u32).range(1..))]
    pub http2_max_concurrent_streams: u32,
    /// Time a new connection gets to deliver the 24-byte HTTP/2 connection preface (with TLS:
    /// to finish the TLS handshake, and to deliver its first 24 bytes); one that has not is
    /// closed. Without it a socket that sent nothing stayed open for ever (> 0).
    #[arg(long, env = "CLAMP_HTTP2_HANDSHAKE_TIMEOUT", default_value = "10s", value_parser = parse_positive_duration)]
    pub http2_handshake_timeout: Duration,
    /// Open connections at most, those still in their handshake included: past it a new
    /// connection is accepted and closed at once (a warning, at most once a second, says how
    /// many). With `http2_max_concurrent_streams` it bounds the memory connections can take.
    #[arg(long, env = "CLAMP_MAX_CONNECTIONS", default_value_t = 1024, value_parser = parse_positive_count)]
    pub max_connections: usize,
}

impl Default for ConnectionOptions {
    fn default() -> Self {
        ServeConfig::default().connections
    }
}

/// Everything `clamp-planner serve` needs; [`Default`] equals running with no flags.
#[derive(Debug, Clone, PartialEq, clap::Args)]
pub struct ServeConfig {
    /// Address of the gRPC listener.
    #[arg(long, env = "CLAMP_LISTEN", default_value = "127.0.0.1:50051")]
    pub listen: SocketAddr,
    /// Address of a plaintext listener serving `grpc.health.v1.Health` alone, with the main
    /// listener's statuses (NOT_SERVING from the drain on): for probes that cannot speak TLS
    /// (kubelet's gRPC probes). Off when absent.
    #[arg(long, env = "CLAMP_HEALTH_LISTEN")]
    pub health_listen: Option<SocketAddr>,
    /// Address of the Prometheus `/metrics` listener (off when absent).
    #[arg(long, env = "CLAMP_METRICS_ADDR")]
    pub metrics_addr: Option<SocketAddr>,
    /// PlannerService requests computed at once; more wait in the queue.
    #[arg(long, env = "CLAMP_MAX_CONCURRENT_REQUESTS", default_value_t = default_concurrency(), value_parser = parse_positive_count)]
    pub max_concurrent_requests: usize,
    /// PlannerService requests waiting (unread, within their deadline) for a compute permit;
    /// past them requests are shed at once with RESOURCE_EXHAUSTED. 0: no queue.
    #[arg(long, env = "CLAMP_MAX_QUEUED_REQUESTS", default_value_t = default_queue())]
    pub max_queued_requests: usize,
    /// Longest a PlannerService request waits for a compute permit: one whose expected wait
    /// (queue length × mean permit hold time ÷ permits) is longer is shed at once, and one
    /// still queued after it is shed then, both with RESOURCE_EXHAUSTED.
    #[arg(long, env = "CLAMP_MAX_QUEUE_WAIT", default_value = "50ms", value_parser = parse_duration)]
    pub max_queue_wait: Duration,
    /// Deadline applied when the client sends no `grpc-timeout` (e.g. 30s, 500ms).
    #[arg(long, env = "CLAMP_DEFAULT_TIMEOUT", default_value = "30s", value_parser = parse_duration)]
    pub default_timeout: Duration,
    /// Time in-flight requests get to finish after SIGTERM/SIGINT.
    #[arg(long, env = "CLAMP_DRAIN_GRACE", default_value = "10s", value_parser = parse_duration)]
    pub drain_grace: Duration,
    #[command(flatten)]
    pub limits: Limits,
    #[command(flatten)]
    pub connections: ConnectionOptions,
    #[command(flatten)]
    pub tls: TlsOptions,
    /// Log format.
    #[arg(long, env = "CLAMP_LOG_FORMAT", value_enum, default_value_t = LogFormat::Pretty)]
    pub log_format: LogFormat,
    /// Log filter (tracing `EnvFilter` syntax, e.g. `info` or `clamp_planner=debug`).
    #[arg(long, env = "CLAMP_LOG_LEVEL", default_value = "info")]
    pub log_level: String,
}

/// Two requests per core keep both cores busy while one request is being decoded/encoded.
pub fn default_concurrency() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get()) * 2
}

/// Thirty-two waiting requests per core (sixteen per permit): a burst that size is served in
/// order instead of refused, each waiting at most its deadline and `max_queue_wait` (the
/// latency bound; this count bounds memory). A queued
/// request holds no decoded message (the admission layer waits before reading the body),
/// only up to one 256 kB stream window of unread bytes: 8 MB per core at most.
pub fn default_queue() -> usize {
    std::thread::available_parallelism().map_or(2, |n| n.get()) * 32
}

/// `serve`'s arguments alone, to read their defaults.
#[derive(clap::Parser)]
struct Defaults {
    #[command(flatten)]
    config: ServeConfig,
}

impl Default for ServeConfig {
    /// The attributes' defaults, as `serve` with no flags reads them, ignoring `CLAMP_*`.
    fn default() -> Self {
        use clap::{CommandFactory, FromArgMatches};
        let command = Defaults::command().mut_args(|arg| arg.env(None));
        let matches = command
            .try_get_matches_from(["serve"])
            .expect("the embedded defaults parse");
        Defaults::from_arg_matches(&matches)
            .expect("the embedded defaults parse")
            .config
    }
}

/// The longest duration a setting takes: far beyond any sensible timeout, and far enough
/// from `Instant`'s range that adding it to now cannot overflow (a value near `u64::MAX`
/// seconds made every connection task panic).
pub const MAX_SETTING: Duration = Duration::from_secs(365 * 24 * 3600);

/// A count of at least 1.
pub fn parse_positive_count(text: &str) -> Result<usize, String> {
    match text.trim().parse::<usize>() {
        Ok(0) => Err("must be at least 1".to_owned()),
        Ok(n) => Ok(n),
        Err(error) => Err(format!("invalid count {text:?}: {error}")),
    }
}

/// A duration of more than 0.
pub fn parse_positive_duration(text: &str) -> Result<Duration, String> {
    let duration = parse_duration(text)?;
    if duration.is_zero() {
        return Err(format!("invalid duration {text:?}: must be more than 0"));
    }
    Ok(duration)
}

/// Parses a duration as humantime writes them (`250ms`, `10s`, `2m`, `1h 30m`), at most 365
/// days.
pub fn parse_duration(text: &str) -> Result<Duration, String> {
    let duration = humantime::parse_duration(text.trim())
        .map_err(|e| format!("invalid duration {text:?}: {e} (write e.g. 500ms, 10s, 2m)"))?;
    if duration > MAX_SETTING {
        return Err(format!("invalid duration {text:?}: at most 365 days"));
    }
    Ok(duration)
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Debug, Parser)]
    struct Wrapper {
        #[command(flatten)]
        config: ServeConfig,
    }

    #[test]
    fn no_flags_equal_the_embedded_defaults() {
        let parsed = Wrapper::parse_from(["serve"]).config;
        assert_eq!(parsed, ServeConfig::default());
        // The figures docs/service.md and the README promise.
        let d = ServeConfig::default();
        assert_eq!(d.listen.to_string(), "127.0.0.1:50051");
        assert_eq!(d.max_queue_wait, Duration::from_millis(50));
        assert_eq!(d.connections.body_idle_timeout, Duration::from_secs(5));
        assert_eq!(d.connections.min_upload_rate, 65536);
        assert_eq!(d.connections.http2_max_concurrent_streams, 256);
        assert_eq!(
            d.connections.http2_handshake_timeout,
            Duration::from_secs(10)
        );
        assert_eq!(d.connections.max_connections, 1024);
        assert_eq!(d.limits, Limits::DEFAULT);
    }

    #[test]
    fn tls_settings_need_a_certificate_and_the_health_listener_is_off_by_default() {
        assert_eq!(ServeConfig::default().health_listen, None);
        assert!(ServeConfig::default().tls.tls_watch_interval.is_zero());
        assert!(Wrapper::try_parse_from(["serve", "--tls-watch-interval", "30s"]).is_err());
        let tls = Wrapper::try_parse_from([
            "serve",
            "--tls-cert",
            "c.pem",
            "--tls-key",
            "k.pem",
            "--tls-watch-interval",
            "30s",
            "--health-listen",
            "0.0.0.0:50052",
        ])
        .unwrap()
        .config;
        assert_eq!(tls.tls.tls_watch_interval, Duration::from_secs(30));
        assert_eq!(tls.health_listen, Some("0.0.0.0:50052".parse().unwrap()));
    }

    #[test]
    fn durations_parse_with_units() {
        assert_eq!(parse_duration("250ms"), Ok(Duration::from_millis(250)));
        assert_eq!(parse_duration("1s 500ms"), Ok(Duration::from_millis(1500)));
        assert!(parse_duration("").is_err());
        assert_eq!(parse_duration("10s"), Ok(Duration::from_secs(10)));
        assert_eq!(parse_duration("2m"), Ok(Duration::from_secs(120)));
        // A unit is required: is "3" seconds or milliseconds?
        assert!(parse_duration("3").is_err());
        assert!(parse_duration("ten").is_err());
        assert!(parse_duration("5 parsecs").is_err());
        assert_eq!(
            parse_duration("8760h"),
            Ok(Duration::from_secs(365 * 24 * 3600))
        );
        let huge = parse_duration("5000000000000000h").unwrap_err();
        assert!(huge.contains("at most 365 days"), "{huge}");
    }

    #[test]
    fn settings_that_cannot_be_zero_are_refused_at_zero() {
        assert!(
            Wrapper::try_parse_from(["serve", "--http2-keepalive-timeout", "0s"])
                .unwrap_err()
                .to_string()
                .contains("must be more than 0")
        );
        assert!(
            Wrapper::try_parse_from(["serve", "--max-concurrent-requests", "0"])
                .unwrap_err()
                .to_string()
                .contains("must be at least 1")
        );
        for (flag, message) in [
            ("--http2-handshake-timeout", "must be more than 0"),
            ("--max-connections", "must be at least 1"),
            ("--http2-max-concurrent-streams", "not in 1.."),
        ] {
            let value = if flag.contains("timeout") { "0s" } else { "0" };
            let error = Wrapper::try_parse_from(["serve", flag, value])
                .unwrap_err()
                .to_string();
            assert!(error.contains(message), "{flag}: {error}");
        }
        // Zero is "off" for these.
        let off = Wrapper::try_parse_from([
            "serve",
            "--body-idle-timeout",
            "0s",
            "--min-upload-rate",
            "0",
            "--http2-keepalive-interval",
            "0s",
        ])
        .unwrap()
        .config
        .connections;
        assert!(off.body_idle_timeout.is_zero() && off.min_upload_rate == 0);
        assert!(off.http2_keepalive_interval.is_zero());
    }
}
