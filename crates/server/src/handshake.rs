//! TLS handshakes of the accepted connections, each on a task of its own and bounded by
//! `http2_handshake_timeout`, with the configuration current when it begins
//! ([`TlsReloader::current`]): a reload changes the handshakes that begin after it, never a
//! connection already open. A refused handshake is logged with the peer's address and the
//! reason (WARN; INFO for a peer that closed without a word, such as a TCP probe) and counted
//! in `clamp_tls_handshake_failures_total{reason}`; it never reaches tonic.

use std::io;
use std::net::SocketAddr;
use std::pin::Pin;
use std::task::{Context, Poll};
use std::time::Duration;

use tokio::io::{AsyncRead, AsyncWrite, ReadBuf};
use tokio::task::JoinSet;
use tokio_rustls::TlsAcceptor;
use tokio_rustls::rustls::{self, CertificateError};
use tokio_rustls::server::TlsStream;
use tokio_stream::Stream;
use tonic::transport::server::{Connected, TcpConnectInfo};

use super::incoming::Connection;
use super::metrics;
use super::tls::TlsReloader;

/// Why a TLS handshake was refused: the `reason` label of
/// `clamp_tls_handshake_failures_total`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Refusal {
    /// Mutual TLS and the client presented no certificate.
    NoClientCertificate,
    /// The client's certificate has expired.
    ClientCertificateExpired,
    /// The client's certificate was not issued by the client CA.
    ClientCertificateUntrusted,
    /// The client's certificate is unusable otherwise (not yet valid, wrong usage, bad
    /// encoding).
    ClientCertificateInvalid,
    /// The client ended the handshake with an alert: typically it refused the server's
    /// certificate (a CA it does not trust, a name it did not ask for).
    ClientAlert,
    /// The first bytes were not TLS (a plaintext HTTP/2 client, say).
    NotTls,
    /// Any other TLS protocol failure (no common version or cipher suite, no ALPN h2, …).
    Protocol,
    /// The handshake did not finish within `http2_handshake_timeout`.
    Timeout,
    /// The peer closed the connection during the handshake without an alert.
    Closed,
}

impl Refusal {
    pub(crate) const ALL: [Refusal; 9] = [
        Refusal::NoClientCertificate,
        Refusal::ClientCertificateExpired,
        Refusal::ClientCertificateUntrusted,
        Refusal::ClientCertificateInvalid,
        Refusal::ClientAlert,
        Refusal::NotTls,
        Refusal::Protocol,
        Refusal::Timeout,
        Refusal::Closed,
    ];

    pub(crate) fn label(self) -> &'static str {
        match self {
            Refusal::NoClientCertificate => "no_client_certificate",
            Refusal::ClientCertificateExpired => "client_certificate_expired",
            Refusal::ClientCertificateUntrusted => "client_certificate_untrusted",
            Refusal::ClientCertificateInvalid => "client_certificate_invalid",
            Refusal::ClientAlert => "client_alert",
            Refusal::NotTls => "not_tls",
            Refusal::Protocol => "protocol",
            Refusal::Timeout => "timeout",
            Refusal::Closed => "closed",
        }
    }

    /// The reason of a failed `accept`: tokio-rustls carries rustls' error inside the I/O
    /// error; without one the socket itself failed.
    fn of(error: &io::Error) -> Self {
        let Some(tls) = error
            .get_ref()
            .and_then(|inner| inner.downcast_ref::<rustls::Error>())
        else {
            return match error.kind() {
                io::ErrorKind::TimedOut => Refusal::Timeout,
                _ => Refusal::Closed,
            };
        };
        match tls {
            rustls::Error::NoCertificatesPresented => Refusal::NoClientCertificate,
            rustls::Error::InvalidCertificate(
                CertificateError::Expired | CertificateError::ExpiredContext { .. },
            ) => Refusal::ClientCertificateExpired,
            rustls::Error::InvalidCertificate(CertificateError::UnknownIssuer) => {
                Refusal::ClientCertificateUntrusted
            }
            rustls::Error::InvalidCertificate(_) => Refusal::ClientCertificateInvalid,
            rustls::Error::AlertReceived(_) => Refusal::ClientAlert,
            rustls::Error::InvalidMessage(rustls::InvalidMessage::InvalidContentType) => {
                Refusal::NotTls
            }
            _ => Refusal::Protocol,
        }
    }
}

/// A served connection: plaintext, or TLS over the accepted socket.
pub(crate) enum ServerIo {
    Plain(Connection),
    Tls(Box<TlsStream<Connection>>),
}

/// The connections of `inner`, through a TLS handshake when `tls` is set (each on its own
/// task: a slow peer does not hold up the others), else as they come. Ends when `inner` ends
/// (the drain), dropping the handshakes still running.
pub(crate) struct Handshakes<S> {
    inner: Option<S>,
    tls: Option<TlsReloader>,
    timeout: Duration,
    running: JoinSet<Option<TlsStream<Connection>>>,
}

impl<S> Handshakes<S> {
    pub(crate) fn new(inner: S, tls: Option<TlsReloader>, timeout: Duration) -> Self {
        Self {
            inner: Some(inner),
            tls,
            timeout,
            running: JoinSet::new(),
        }
    }
}

/// One handshake; `None` when refused (logged and counted here).
async fn handshake(
    acceptor: TlsAcceptor,
    connection: Connection,
    timeout: Duration,
    mutual: bool,
) -> Option<TlsStream<Connection>> {
    let peer = connection.peer_addr();
    let result = match tokio::time::timeout(timeout, acceptor.accept(connection)).await {
        Ok(result) => result,
        Err(_) => Err(io::Error::new(
            io::ErrorKind::TimedOut,
            format!(
                "TLS handshake not finished within http2_handshake_timeout = {} ms",
                timeout.as_millis()
            ),
        )),
    };
    match result {
        Ok(stream) => Some(stream),
        Err(error) => {
            refused(peer, Refusal::of(&error), &error, mutual);
            None
        }
    }
}

fn refused(peer: Option<SocketAddr>, reason: Refusal, error: &io::Error, mutual: bool) {
    metrics::record_tls_handshake_failure(reason.label());
    let peer = peer.map_or_else(|| "unknown".to_owned(), |peer| peer.to_string());
    let label = reason.label();
    if reason == Refusal::Closed {
        tracing::info!(%peer, reason = label, %error, mutual, "TLS handshake refused");
    } else {
        tracing::warn!(%peer, reason = label, %error, mutual, "TLS handshake refused");
    }
}

impl<S> Stream for Handshakes<S>
where
    S: Stream<Item = io::Result<Connection>> + Unpin,
{
    type Item = io::Result<ServerIo>;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = &mut *self;
        // New connections first: each starts its handshake at once.
        while let Some(inner) = this.inner.as_mut() {
            match Pin::new(inner).poll_next(cx) {
                Poll::Ready(Some(Ok(connection))) => match &this.tls {
                    None => return Poll::Ready(Some(Ok(ServerIo::Plain(connection)))),
                    Some(tls) => {
                        let acceptor = TlsAcceptor::from(tls.current());
                        this.running.spawn(handshake(
                            acceptor,
                            connection,
                            this.timeout,
                            tls.mutual(),
                        ));
                    }
                },
                Poll::Ready(Some(Err(error))) => return Poll::Ready(Some(Err(error))),
                Poll::Ready(None) => {
                    this.inner = None;
                    this.running.abort_all();
                }
                Poll::Pending => break,
            }
        }
        if this.inner.is_none() {
            return Poll::Ready(None);
        }
        loop {
            match this.running.poll_join_next(cx) {
                Poll::Ready(Some(Ok(Some(stream)))) => {
                    return Poll::Ready(Some(Ok(ServerIo::Tls(Box::new(stream)))));
                }
                // Refused (already reported), or the task was aborted.
                Poll::Ready(Some(Ok(None) | Err(_))) => {}
                // No handshake running: the listener's waker is registered.
                Poll::Ready(None) | Poll::Pending => return Poll::Pending,
            }
        }
    }
}

impl AsyncRead for ServerIo {
    fn poll_read(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        match self.get_mut() {
            ServerIo::Plain(io) => Pin::new(io).poll_read(cx, buf),
            ServerIo::Tls(io) => Pin::new(io.as_mut()).poll_read(cx, buf),
        }
    }
}

impl AsyncWrite for ServerIo {
    fn poll_write(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            ServerIo::Plain(io) => Pin::new(io).poll_write(cx, buf),
            ServerIo::Tls(io) => Pin::new(io.as_mut()).poll_write(cx, buf),
        }
    }

    fn poll_write_vectored(
        self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        bufs: &[io::IoSlice<'_>],
    ) -> Poll<io::Result<usize>> {
        match self.get_mut() {
            ServerIo::Plain(io) => Pin::new(io).poll_write_vectored(cx, bufs),
            ServerIo::Tls(io) => Pin::new(io.as_mut()).poll_write_vectored(cx, bufs),
        }
    }

    fn is_write_vectored(&self) -> bool {
        match self {
            ServerIo::Plain(io) => io.is_write_vectored(),
            ServerIo::Tls(io) => io.is_write_vectored(),
        }
    }

    fn poll_flush(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            ServerIo::Plain(io) => Pin::new(io).poll_flush(cx),
            ServerIo::Tls(io) => Pin::new(io.as_mut()).poll_flush(cx),
        }
    }

    fn poll_shutdown(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        match self.get_mut() {
            ServerIo::Plain(io) => Pin::new(io).poll_shutdown(cx),
            ServerIo::Tls(io) => Pin::new(io.as_mut()).poll_shutdown(cx),
        }
    }
}

impl Connected for ServerIo {
    type ConnectInfo = TcpConnectInfo;

    fn connect_info(&self) -> Self::ConnectInfo {
        match self {
            ServerIo::Plain(io) => io.connect_info(),
            ServerIo::Tls(io) => io.get_ref().0.connect_info(),
        }
    }
}

#[cfg(test)]
mod tests {
    use tokio_rustls::rustls::{AlertDescription, InvalidMessage};

    use super::*;

    fn wrapped(error: rustls::Error) -> io::Error {
        // As tokio-rustls hands rustls' errors on.
        io::Error::new(io::ErrorKind::InvalidData, error)
    }

    #[test]
    fn refusals_are_named_by_rustls_error_or_socket_failure() {
        let cases = [
            (
                wrapped(rustls::Error::NoCertificatesPresented),
                Refusal::NoClientCertificate,
            ),
            (
                wrapped(rustls::Error::InvalidCertificate(CertificateError::Expired)),
                Refusal::ClientCertificateExpired,
            ),
            (
                wrapped(rustls::Error::InvalidCertificate(
                    CertificateError::UnknownIssuer,
                )),
                Refusal::ClientCertificateUntrusted,
            ),
            (
                wrapped(rustls::Error::InvalidCertificate(
                    CertificateError::NotValidYet,
                )),
                Refusal::ClientCertificateInvalid,
            ),
            (
                wrapped(rustls::Error::AlertReceived(
                    AlertDescription::BadCertificate,
                )),
                Refusal::ClientAlert,
            ),
            (
                wrapped(rustls::Error::InvalidMessage(
                    InvalidMessage::InvalidContentType,
                )),
                Refusal::NotTls,
            ),
            (
                wrapped(rustls::Error::NoApplicationProtocol),
                Refusal::Protocol,
            ),
            (io::Error::from(io::ErrorKind::TimedOut), Refusal::Timeout),
            (
                io::Error::from(io::ErrorKind::UnexpectedEof),
                Refusal::Closed,
            ),
            (
                io::Error::from(io::ErrorKind::ConnectionReset),
                Refusal::Closed,
            ),
        ];
        for (error, reason) in cases {
            assert_eq!(Refusal::of(&error), reason, "{error}");
        }
        let labels: std::collections::HashSet<_> = Refusal::ALL.iter().map(|r| r.label()).collect();
        assert_eq!(labels.len(), Refusal::ALL.len());
    }
}
