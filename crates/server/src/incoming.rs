//! The accepted connections, bounded. Without these bounds one client could take the process
//! down without sending a single request: sockets that never finish the HTTP/2 handshake were
//! never closed (0 of 40 after 60 s), and at `ulimit -n 256` 300 of them made `accept()` fail
//! with EMFILE, which tonic's accept loop retried at once, for ever: both cores spinning, no
//! log line, health failing.
//!
//! - At most `max_connections` connections are open at once, those still in their handshake
//!   included: past it a new connection is accepted and closed at once (a warning, at most
//!   once a second, counts them).
//! - A connection that has not delivered the 24-byte HTTP/2 connection preface within
//!   `http2_handshake_timeout` is closed ([`Connection`]). Under TLS the bytes counted are the
//!   encrypted ones and `handshake.rs` bounds the TLS handshake itself with the same timeout.
//! - When `accept()` fails for want of file descriptors, one descriptor held in reserve is
//!   let go to accept and close the connections waiting in the backlog (their clients see the
//!   connection closed at once rather than hang), the failure is logged (at most once a
//!   second) and the loop backs off before accepting again, instead of spinning.

use std::future::Future;
use std::io;
use std::pin::Pin;
use std::sync::{Arc, Mutex};
use std::task::{Context, Poll};
use std::time::{Duration, Instant};

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{OwnedSemaphorePermit, Semaphore};
use tokio::time::Sleep;
use tokio_stream::Stream;
use tonic::transport::server::{Connected, TcpConnectInfo};

use super::config::ConnectionOptions;

/// The HTTP/2 client connection preface, `PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n` (RFC 9113, 3.4).
pub(crate) const PREFACE_LEN: usize = 24;

/// How long the accept loop pauses after `accept()` failed with anything but a connection the
/// peer gave up on (EMFILE, ENFILE, ENOBUFS, ENOMEM): long enough not to spin, short enough
/// that a descriptor freed meanwhile is used soon.
pub(crate) const ACCEPT_BACKOFF: Duration = Duration::from_millis(100);

/// The shortest time between two warnings of one kind.
const WARN_INTERVAL: Duration = Duration::from_secs(1);

/// Connections closed for the limit in one poll before the accept loop lets other tasks run.
const ACCEPT_BUDGET: usize = 64;

/// Waiting connections closed with the reserve descriptor in one round of running out.
const REFUSE_BUDGET: usize = 64;

/// Events of one kind, warned about at most once per [`WARN_INTERVAL`], each warning saying
/// how many there were since the previous one.
#[derive(Debug, Default)]
pub(crate) struct RateLimited {
    last: Option<Instant>,
    pending: u64,
}

impl RateLimited {
    /// Counts one event at `now`; when a warning is due, the events it reports (this one and
    /// those since the last warning).
    pub(crate) fn event(&mut self, now: Instant) -> Option<u64> {
        self.pending += 1;
        if self
            .last
            .is_some_and(|last| now.saturating_duration_since(last) < WARN_INTERVAL)
        {
            return None;
        }
        self.last = Some(now);
        Some(std::mem::take(&mut self.pending))
    }
}

/// The listener's connections, within the bounds (see the module's documentation).
pub(crate) struct Incoming {
    listener: TcpListener,
    /// One permit per connection that may be open; a [`Connection`] holds its own.
    slots: Arc<Semaphore>,
    max_connections: usize,
    handshake_timeout: Duration,
    /// Held so that, out of descriptors, one can be let go to accept and close a waiting
    /// connection (`None` where it cannot be opened).
    reserve: Option<std::fs::File>,
    /// Set after a failed `accept()`: no accepting until it fires.
    backoff: Option<Pin<Box<Sleep>>>,
    over_limit: RateLimited,
    accept_failures: RateLimited,
    /// Shared by the connections (each warns about its own handshake timeout).
    handshake_timeouts: Arc<Mutex<RateLimited>>,
}

impl Incoming {
    pub(crate) fn new(listener: TcpListener, options: &ConnectionOptions) -> Self {
        warn_if_descriptors_run_out_first(options.max_connections);
        Self {
            listener,
            slots: Arc::new(Semaphore::new(options.max_connections)),
            max_connections: options.max_connections,
            handshake_timeout: options.http2_handshake_timeout,
            reserve: open_reserve(),
            backoff: None,
            over_limit: RateLimited::default(),
            accept_failures: RateLimited::default(),
            handshake_timeouts: Arc::default(),
        }
    }

    fn connection(&self, stream: TcpStream, slot: OwnedSemaphorePermit) -> Connection {
        // Small unary messages: do not wait for Nagle.
        let _ = stream.set_nodelay(true);
        Connection {
            stream,
            handshake: Some(Handshake {
                missing: PREFACE_LEN,
                timer: Box::pin(tokio::time::sleep(self.handshake_timeout)),
                timeout: self.handshake_timeout,
                warnings: self.handshake_timeouts.clone(),
            }),
            _slot: slot,
        }
    }

    /// Out of descriptors: lets the reserve go to accept and close connections waiting in the
    /// backlog, one at a time, so that their clients see them closed rather than wait for a
    /// descriptor. How many were closed.
    fn refuse_waiting(&mut self, cx: &mut Context<'_>) -> usize {
        let mut refused = 0;
        while refused < REFUSE_BUDGET {
            let Some(reserve) = self.reserve.take() else {
                break;
            };
            drop(reserve);
            let accepted = self.listener.poll_accept(cx);
            if let Poll::Ready(Ok((stream, _))) = accepted {
                drop(stream);
                refused += 1;
                self.reserve = open_reserve();
            } else {
                self.reserve = open_reserve();
                break;
            }
        }
        refused
    }

    /// `accept()` failed with `error`: refuse what waits if descriptors ran out, warn (rate
    /// limited), and back off.
    fn accept_failed(&mut self, error: &io::Error, cx: &mut Context<'_>) {
        let refused = if out_of_descriptors(error) {
            self.refuse_waiting(cx)
        } else {
            0
        };
        if let Some(failures) = self.accept_failures.event(Instant::now()) {
            tracing::warn!(
                %error,
                failures,
                refused,
                backoff_ms = ACCEPT_BACKOFF.as_millis() as u64,
                "accept() failed (out of file descriptors?): closing the connections waiting \
                 and backing off"
            );
        }
        self.backoff = Some(Box::pin(tokio::time::sleep(ACCEPT_BACKOFF)));
    }
}

impl Stream for Incoming {
    type Item = io::Result<Connection>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = &mut *self;
        for _ in 0..ACCEPT_BUDGET {
            if let Some(backoff) = this.backoff.as_mut() {
                if backoff.as_mut().poll(cx).is_pending() {
                    return Poll::Pending;
                }
                this.backoff = None;
            }
            match this.listener.poll_accept(cx) {
                Poll::Pending => return Poll::Pending,
                Poll::Ready(Ok((stream, _peer))) => {
                    if let Ok(slot) = this.slots.clone().try_acquire_owned() {
                        return Poll::Ready(Some(Ok(this.connection(stream, slot))));
                    }
                    drop(stream);
                    if let Some(closed) = this.over_limit.event(Instant::now()) {
                        tracing::warn!(
                            max_connections = this.max_connections,
                            closed,
                            "max_connections open: new connections are closed at once"
                        );
                    }
                }
                // The peer gave up before it was accepted: the next one.
                Poll::Ready(Err(error)) if peer_gone(&error) => {}
                // Never handed to tonic: its accept loop retries an error at once, for ever.
                Poll::Ready(Err(error)) => this.accept_failed(&error, cx),
            }
        }
        // The budget went on connections closed for the limit: let other tasks run first.
        cx.waker().wake_by_ref();
        Poll::Pending
    }
}

/// An accept error that concerns one connection only, not the listener.
fn peer_gone(error: &io::Error) -> bool {
    matches!(
        error.kind(),
        io::ErrorKind::ConnectionAborted
            | io::ErrorKind::ConnectionReset
            | io::ErrorKind::Interrupted
            | io::ErrorKind::WouldBlock
    )
}

/// EMFILE or ENFILE (the same numbers on Linux and the BSDs).
fn out_of_descriptors(error: &io::Error) -> bool {
    cfg!(unix) && matches!(error.raw_os_error(), Some(23 | 24))
}

fn open_reserve() -> Option<std::fs::File> {
    if cfg!(unix) {
        std::fs::File::open("/dev/null").ok()
    } else {
        None
    }
}

/// Warns at startup when the process's open-file limit is reached before `max_connections`:
/// then `accept()` runs out of descriptors first (each connection takes one; the runtime, the
/// listeners and the reserve take a few). Linux only (`/proc/self/limits`).
fn warn_if_descriptors_run_out_first(max_connections: usize) {
    let Some(limit) = open_file_limit() else {
        return;
    };
    // The runtime, the listeners, logging and the reserve descriptor.
    const OTHERS: u64 = 32;
    if (max_connections as u64).saturating_add(OTHERS) > limit {
        tracing::warn!(
            max_connections,
            open_file_limit = limit,
            "the open-file limit is below max_connections: past about {} connections, \
             connections are refused for want of descriptors (raise `ulimit -n` or lower \
             --max-connections)",
            limit.saturating_sub(OTHERS)
        );
    }
}

/// The soft limit on open files, where the platform says it.
fn open_file_limit() -> Option<u64> {
    let limits = std::fs::read_to_string("/proc/self/limits").ok()?;
    parse_open_file_limit(&limits)
}

fn parse_open_file_limit(limits: &str) -> Option<u64> {
    let line = limits.lines().find(|l| l.starts_with("Max open files"))?;
    line.trim_start_matches("Max open files")
        .split_whitespace()
        .next()?
        .parse()
        .ok()
}

/// An accepted connection: its socket, its place among `max_connections` (given back when
/// it is dropped, that is when hyper or the TLS acceptor is done with it), and, until the
/// peer has sent the connection preface's 24 bytes, the handshake's deadline: a read that
/// would wait past it fails instead, which ends the connection.
pub(crate) struct Connection {
    stream: TcpStream,
    handshake: Option<Handshake>,
    _slot: OwnedSemaphorePermit,
}

struct Handshake {
    /// Bytes of the preface still to come.
    missing: usize,
    timer: Pin<Box<Sleep>>,
    timeout: Duration,
    warnings: Arc<Mutex<RateLimited>>,
}

impl Connection {
    /// The peer's address, for the logs.
    pub(crate) fn peer_addr(&self) -> Option<std::net::SocketAddr> {
        self.stream.peer_addr().ok()
    }
}

impl Handshake {
    /// Counts `read` bytes; whether the preface's length has arrived.
    fn received(&mut self, read: usize) -> bool {
        self.missing = self.missing.saturating_sub(read);
        self.missing == 0
    }

    fn timed_out(&self) -> io::Error {
        let warned = self
            .warnings
            .lock()
            .ok()
            .and_then(|mut warnings| warnings.event(Instant::now()));
        if let Some(closed) = warned {
            tracing::warn!(
                closed,
                timeout_ms = self.timeout.as_millis() as u64,
                "closing connections that sent no HTTP/2 preface within http2_handshake_timeout"
            );
        }
        io::Error::new(
            io::ErrorKind::TimedOut,
            format!(
                "no HTTP/2 connection preface within http2_handshake_timeout = {} ms",
                self.timeout.as_millis()
            ),
        )
    }
}

impl AsyncRead for Connection {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        let this = self.get_mut();
        let Some(handshake) = this.handshake.as_mut() else {
            return Pin::new(&mut this.stream).poll_read(cx, buf);
        };
        let before = buf.filled().len();
        match Pin::new(&mut this.stream).poll_read(cx, buf) {
            Poll::Ready(Ok(())) => {
                let read = buf.filled().len() - before;
                // At end of stream the connection ends anyway.
                if read == 0 || handshake.received(read) {
                    this.handshake = None;
                }
                Poll::Ready(Ok(()))
            }
            Poll::Ready(Err(error)) => Poll::Ready(Err(error)),
            Poll::Pending => match handshake.timer.as_mut().poll(cx) {
                Poll::Ready(()) => Poll::Ready(Err(handshake.timed_out())),
                Poll::Pending => Poll::Pending,
            },
        }
    }
}

impl AsyncWrite for Connection {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write(cx, buf)
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.get_mut().stream).poll_write_vectored(cx, bufs)
    }

    fn is_write_vectored(&self) -> bool {
        self.stream.is_write_vectored()
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_flush(cx)
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.get_mut().stream).poll_shutdown(cx)
    }
}

impl Connected for Connection {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        self.stream.connect_info()
    }
}

#[cfg(test)]
mod tests {
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    use super::*;

    #[test]
    fn warnings_come_at_most_once_a_second_and_count_what_they_skipped() {
        let mut limit = RateLimited::default();
        let start = Instant::now();
        assert_eq!(limit.event(start), Some(1));
        assert_eq!(limit.event(start + Duration::from_millis(10)), None);
        assert_eq!(limit.event(start + Duration::from_millis(999)), None);
        assert_eq!(limit.event(start + Duration::from_millis(1000)), Some(3));
        assert_eq!(limit.event(start + Duration::from_millis(1500)), None);
        assert_eq!(limit.event(start + Duration::from_millis(2500)), Some(2));
    }

    #[test]
    fn the_open_file_limit_is_read_from_proc_limits() {
        let limits = "Limit                     Soft Limit           Hard Limit           Units     \n\
                      Max cpu time              unlimited            unlimited            seconds   \n\
                      Max open files            256                  524288               files     \n";
        assert_eq!(parse_open_file_limit(limits), Some(256));
        assert_eq!(parse_open_file_limit("Max processes 10 10 processes"), None);
    }

    fn options(max_connections: usize, handshake: Duration) -> ConnectionOptions {
        ConnectionOptions {
            max_connections,
            http2_handshake_timeout: handshake,
            ..ConnectionOptions::default()
        }
    }

    async fn next(incoming: &mut Incoming) -> Connection {
        std::future::poll_fn(|cx| Pin::new(&mut *incoming).poll_next(cx))
            .await
            .unwrap()
            .unwrap()
    }

    /// Reads until the end of the stream or an error; the bytes read.
    async fn until_closed(stream: &mut TcpStream) -> Vec<u8> {
        let mut bytes = Vec::new();
        let _ = tokio::time::timeout(Duration::from_secs(60), stream.read_to_end(&mut bytes))
            .await
            .expect("closed, not left open");
        bytes
    }

    /// Reads until an error; the bytes read before it and the error.
    async fn until_error(connection: &mut Connection) -> (usize, io::Error) {
        let mut buf = [0u8; 64];
        let mut read = 0;
        loop {
            match connection.read(&mut buf).await {
                Ok(0) => panic!("end of stream after {read} bytes, not an error"),
                Ok(n) => read += n,
                Err(error) => return (read, error),
            }
        }
    }

    #[tokio::test]
    async fn a_read_that_waits_past_the_handshake_timeout_fails_until_the_preface_is_in() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut incoming = Incoming::new(listener, &options(4, Duration::from_millis(100)));
        // The whole preface: reads may wait as long as they like afterwards.
        let mut whole = TcpStream::connect(addr).await.unwrap();
        whole.write_all(&[b'P'; PREFACE_LEN]).await.unwrap();
        let mut in_time = next(&mut incoming).await;
        let mut preface = [0u8; PREFACE_LEN];
        in_time.read_exact(&mut preface).await.unwrap();
        let waiting = tokio::spawn(async move {
            let mut byte = [0u8; 1];
            in_time.read_exact(&mut byte).await.map(|_| byte[0])
        });
        // Half the preface, then nothing: the read that waits for the rest fails. It was
        // accepted after the other, so that one's timeout has passed too by then.
        let mut half = TcpStream::connect(addr).await.unwrap();
        half.write_all(&[b'P'; 12]).await.unwrap();
        let mut late = next(&mut incoming).await;
        let (read, error) = until_error(&mut late).await;
        assert_eq!(read, 12);
        assert_eq!(error.kind(), io::ErrorKind::TimedOut, "{error}");
        assert!(
            error
                .to_string()
                .contains("http2_handshake_timeout = 100 ms"),
            "{error}"
        );
        whole.write_all(b"x").await.unwrap();
        assert_eq!(waiting.await.unwrap().unwrap(), b'x');
    }

    #[tokio::test]
    async fn past_max_connections_a_new_one_is_closed_until_one_is_dropped() {
        let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut incoming = Incoming::new(listener, &options(1, Duration::from_secs(3600)));
        let _first_client = TcpStream::connect(addr).await.unwrap();
        let first = next(&mut incoming).await;
        // The second is accepted and closed at once, while the accept loop waits for a third.
        let mut second = TcpStream::connect(addr).await.unwrap();
        let waiting = tokio::spawn(async move {
            let connection = next(&mut incoming).await;
            (connection, incoming)
        });
        assert!(until_closed(&mut second).await.is_empty());
        drop(first);
        let _third = TcpStream::connect(addr).await.unwrap();
        let (_third_connection, _incoming) = waiting.await.unwrap();
    }
}
