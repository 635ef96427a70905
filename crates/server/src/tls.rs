//! The server's TLS material (certificate chain, key, optional client CA) behind a handle
//! that swaps it at run time. tonic's own TLS (`ServerTlsConfig`) reads the files once and
//! hides its acceptor, so neither a certificate rotated by cert-manager (or any CA with
//! short-lived certificates) could be taken without a restart, nor a refused handshake be
//! logged; here the server owns the rustls `ServerConfig` and each handshake takes the one
//! current when it begins (`handshake.rs`).
//!
//! A reload (SIGHUP, [`TlsReloader::reload`], or a change of the files seen by
//! [`TlsReloader::watch`]) builds a whole new `ServerConfig` from the three files and swaps it
//! in only if every part of it is good; otherwise it logs why and the previous material
//! stays. Connections already open keep the session they negotiated.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, PoisonError, RwLock};
use std::time::Duration;

use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, PrivateKeyDer};
use tokio_rustls::rustls::server::WebPkiClientVerifier;
use tokio_rustls::rustls::{self, RootCertStore, ServerConfig};

use super::config::TlsOptions;
use super::metrics;

/// ALPN identifier of HTTP/2: gRPC clients (grpc-core, grpc-go, tonic) require it.
const ALPN_H2: &[u8] = b"h2";

/// Why TLS material could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum TlsError {
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// A file holds no usable PEM item of the kind expected.
    #[error("{path}: no PEM {what} in it ({reason})")]
    Pem {
        /// The file.
        path: String,
        /// `certificate` or `private key`.
        what: &'static str,
        /// The PEM parser's word.
        reason: String,
    },
    /// The client CA bundle is not a usable trust anchor.
    #[error("client CA {path}: {source}")]
    ClientCa {
        /// The file.
        path: String,
        /// rustls' word.
        source: rustls::server::VerifierBuilderError,
    },
    /// A certificate of the client CA bundle is not usable as a trust anchor.
    #[error("client CA {path}: {source}")]
    ClientCaCertificate {
        /// The file.
        path: String,
        /// rustls' word.
        source: rustls::Error,
    },
    /// The key does not fit the certificate (or rustls refused the pair).
    #[error("certificate {cert} with key {key}: {source}")]
    Identity {
        /// The certificate file.
        cert: String,
        /// The key file.
        key: String,
        /// rustls' word (e.g. "private key and certificate do not match").
        source: rustls::Error,
    },
}

/// The files TLS is read from.
#[derive(Debug, Clone)]
struct TlsFiles {
    cert: PathBuf,
    key: PathBuf,
    client_ca: Option<PathBuf>,
}

impl TlsFiles {
    fn paths(&self) -> impl Iterator<Item = &Path> {
        [Some(self.cert.as_path()), Some(self.key.as_path())]
            .into_iter()
            .chain([self.client_ca.as_deref()])
            .flatten()
    }

    /// The files' bytes as they are now (`None`: unreadable), to tell a change.
    fn contents(&self) -> Vec<Option<Vec<u8>>> {
        self.paths().map(|path| std::fs::read(path).ok()).collect()
    }

    /// A new rustls configuration from the files: the chain and key, the client verifier
    /// when a client CA is given, HTTP/2 by ALPN.
    fn load(&self) -> Result<ServerConfig, TlsError> {
        // The process's provider: ring, the one crypto back end in the tree (tonic's
        // `tls-ring`), as tonic's own TLS uses it.
        let builder = ServerConfig::builder();
        let builder = match &self.client_ca {
            None => builder.with_no_client_auth(),
            Some(path) => {
                let mut roots = RootCertStore::empty();
                for ca in certificates(path)? {
                    roots
                        .add(ca)
                        .map_err(|source| TlsError::ClientCaCertificate {
                            path: shown(path),
                            source,
                        })?;
                }
                let verifier = WebPkiClientVerifier::builder(Arc::new(roots))
                    .build()
                    .map_err(|source| TlsError::ClientCa {
                        path: shown(path),
                        source,
                    })?;
                builder.with_client_cert_verifier(verifier)
            }
        };
        let chain = certificates(&self.cert)?;
        let key = private_key(&self.key)?;
        let mut config =
            builder
                .with_single_cert(chain, key)
                .map_err(|source| TlsError::Identity {
                    cert: shown(&self.cert),
                    key: shown(&self.key),
                    source,
                })?;
        config.alpn_protocols = vec![ALPN_H2.to_vec()];
        Ok(config)
    }
}

fn shown(path: &Path) -> String {
    path.display().to_string()
}

fn read(path: &Path) -> Result<Vec<u8>, TlsError> {
    std::fs::read(path).map_err(|source| TlsError::Read {
        path: shown(path),
        source,
    })
}

/// Every certificate of a PEM file (at least one).
fn certificates(path: &Path) -> Result<Vec<CertificateDer<'static>>, TlsError> {
    let pem = read(path)?;
    let fail = |reason: String| TlsError::Pem {
        path: shown(path),
        what: "certificate",
        reason,
    };
    let chain = CertificateDer::pem_slice_iter(&pem)
        .collect::<Result<Vec<_>, _>>()
        .map_err(|error| fail(error.to_string()))?;
    if chain.is_empty() {
        return Err(fail("no CERTIFICATE block".to_owned()));
    }
    Ok(chain)
}

/// The first private key of a PEM file (PKCS#8, PKCS#1 or SEC1).
fn private_key(path: &Path) -> Result<PrivateKeyDer<'static>, TlsError> {
    let pem = read(path)?;
    PrivateKeyDer::from_pem_slice(&pem).map_err(|error| TlsError::Pem {
        path: shown(path),
        what: "private key",
        reason: error.to_string(),
    })
}

/// The server's current TLS configuration and how to reload it; cheap to clone (shared).
#[derive(Clone)]
pub struct TlsReloader {
    shared: Arc<Shared>,
}

struct Shared {
    files: TlsFiles,
    current: RwLock<Arc<ServerConfig>>,
    /// Reloads one at a time (SIGHUP and the file watch may coincide), and the files'
    /// contents the last one read, so that the watch reloads a change once, not every tick.
    reloads: Mutex<Reloads>,
}

struct Reloads {
    generation: u64,
    seen: Vec<Option<Vec<u8>>>,
}

impl std::fmt::Debug for TlsReloader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("TlsReloader")
            .field("files", &self.shared.files)
            .field("generation", &self.generation())
            .finish()
    }
}

impl TlsReloader {
    /// Loads the material `options` name; `None` when TLS is off (no `--tls-cert`).
    pub(crate) fn load(options: &TlsOptions) -> Result<Option<Self>, TlsError> {
        let (Some(cert), Some(key)) = (&options.tls_cert, &options.tls_key) else {
            return Ok(None);
        };
        let files = TlsFiles {
            cert: cert.clone(),
            key: key.clone(),
            client_ca: options.tls_client_ca.clone(),
        };
        let seen = files.contents();
        let config = files.load()?;
        Ok(Some(Self {
            shared: Arc::new(Shared {
                files,
                current: RwLock::new(Arc::new(config)),
                reloads: Mutex::new(Reloads {
                    generation: 0,
                    seen,
                }),
            }),
        }))
    }

    /// The configuration a handshake beginning now uses.
    pub(crate) fn current(&self) -> Arc<ServerConfig> {
        self.shared
            .current
            .read()
            .unwrap_or_else(PoisonError::into_inner)
            .clone()
    }

    /// Whether client certificates are required (mutual TLS).
    pub(crate) fn mutual(&self) -> bool {
        self.shared.files.client_ca.is_some()
    }

    /// Successful reloads since the start.
    pub fn generation(&self) -> u64 {
        self.shared
            .reloads
            .lock()
            .unwrap_or_else(PoisonError::into_inner)
            .generation
    }

    /// Reads the certificate, key and client CA again and, if all are good, makes new
    /// handshakes use them (connections already open are not touched); the new generation.
    /// On failure the previous material stays, and the failure is logged (WARN) and counted
    /// (`clamp_tls_reloads_total{result="error"}`).
    pub fn reload(&self) -> Result<u64, TlsError> {
        let mut reloads = self
            .shared
            .reloads
            .lock()
            .unwrap_or_else(PoisonError::into_inner);
        reloads.seen = self.shared.files.contents();
        match self.shared.files.load() {
            Ok(config) => {
                *self
                    .shared
                    .current
                    .write()
                    .unwrap_or_else(PoisonError::into_inner) = Arc::new(config);
                reloads.generation += 1;
                metrics::record_tls_reload(true);
                tracing::info!(
                    generation = reloads.generation,
                    cert = %self.shared.files.cert.display(),
                    "TLS certificate, key and client CA reloaded: new handshakes use them"
                );
                Ok(reloads.generation)
            }
            Err(error) => {
                metrics::record_tls_reload(false);
                tracing::warn!(
                    %error,
                    generation = reloads.generation,
                    "TLS reload failed: new handshakes keep the previous certificate, key and \
                     client CA"
                );
                Err(error)
            }
        }
    }

    /// Reloads whenever the files' contents change, checking every `interval`, until dropped
    /// (the server aborts it when it stops). A change that fails to load is logged once,
    /// and reloaded again when the files change again.
    pub(crate) async fn watch(self, interval: Duration) {
        let mut ticks = tokio::time::interval(interval);
        ticks.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Delay);
        ticks.tick().await;
        loop {
            ticks.tick().await;
            let files = self.shared.files.clone();
            let Ok(now) = tokio::task::spawn_blocking(move || files.contents()).await else {
                continue;
            };
            let changed = {
                let reloads = self
                    .shared
                    .reloads
                    .lock()
                    .unwrap_or_else(PoisonError::into_inner);
                reloads.seen != now
            };
            if changed {
                tracing::info!("TLS files changed: reloading");
                let _ = self.reload();
            }
        }
    }
}
