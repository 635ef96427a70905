//! TLS for the clients of the service, one helper for all of them (`clamp-planner health`,
//! `simulate --server`, `load --target`, the tests): the private CA that signed the server's
//! certificate, the client's own certificate and key for mutual TLS, and the name to check
//! the server's certificate against when it is not the URL's host.

use std::path::{Path, PathBuf};

use tonic::transport::{Certificate, ClientTlsConfig, Endpoint, Identity};

/// The flags `--tls-ca`, `--tls-cert`, `--tls-key`, `--tls-server-name` (environment
/// `CLAMP_CLIENT_TLS_*`, not the server's `CLAMP_TLS_*`: a container that runs the server and
/// its health check must not hand the server's key to the check).
#[derive(Debug, Clone, Default, PartialEq, Eq, clap::Args)]
pub struct ClientTlsArgs {
    /// PEM CA bundle that signed the server's certificate (needed for https://: no system
    /// roots are built in).
    #[arg(long, env = "CLAMP_CLIENT_TLS_CA")]
    pub tls_ca: Option<PathBuf>,
    /// PEM client certificate chain, for a server that requires one (mutual TLS).
    #[arg(long, env = "CLAMP_CLIENT_TLS_CERT", requires = "tls_key")]
    pub tls_cert: Option<PathBuf>,
    /// PEM private key of `--tls-cert`.
    #[arg(long, env = "CLAMP_CLIENT_TLS_KEY", requires = "tls_cert")]
    pub tls_key: Option<PathBuf>,
    /// Name the server's certificate must carry, when it is not the URL's host (e.g. the URL
    /// is an IP address or a port-forward).
    #[arg(long, env = "CLAMP_CLIENT_TLS_SERVER_NAME")]
    pub tls_server_name: Option<String>,
}

impl ClientTlsArgs {
    /// The files read.
    pub fn read(&self) -> Result<ClientTls, ClientTlsError> {
        let ca = self.tls_ca.as_deref().map(read).transpose()?;
        let identity = match (&self.tls_cert, &self.tls_key) {
            (Some(cert), Some(key)) => Some((read(cert)?, read(key)?)),
            _ => None,
        };
        Ok(ClientTls {
            ca,
            identity,
            server_name: self.tls_server_name.clone(),
        })
    }

    /// The endpoint for `url` with these options (files read now).
    pub fn endpoint(&self, url: &str) -> Result<Endpoint, ClientTlsError> {
        self.read()?.endpoint(url)
    }
}

fn read(path: &Path) -> Result<Vec<u8>, ClientTlsError> {
    std::fs::read(path).map_err(|source| ClientTlsError::Read {
        path: path.display().to_string(),
        source,
    })
}

/// Client TLS material as PEM bytes; all `None`: plaintext.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ClientTls {
    /// CA bundle that signed the server's certificate.
    pub ca: Option<Vec<u8>>,
    /// Client certificate chain and key (mutual TLS).
    pub identity: Option<(Vec<u8>, Vec<u8>)>,
    /// Name to check the server's certificate against instead of the URL's host.
    pub server_name: Option<String>,
}

/// Why a client could not be set up for its server.
#[derive(Debug, thiserror::Error)]
pub enum ClientTlsError {
    /// A PEM file could not be read.
    #[error("cannot read {path}: {source}")]
    Read {
        /// The file.
        path: String,
        /// Why.
        source: std::io::Error,
    },
    /// TLS options with a plaintext URL.
    #[error("{url}: TLS options (--tls-*) need an https:// address")]
    NotHttps {
        /// The URL.
        url: String,
    },
    /// An https URL without the CA to check the server's certificate against.
    #[error("{url}: https:// needs --tls-ca, the CA that signed the server's certificate")]
    NoCa {
        /// The URL.
        url: String,
    },
    /// The URL does not parse, or tonic refused the TLS settings.
    #[error("{url}: {source}")]
    Endpoint {
        /// The URL.
        url: String,
        /// tonic's word.
        source: tonic::transport::Error,
    },
}

impl ClientTls {
    /// Whether any TLS option is set.
    pub fn is_set(&self) -> bool {
        self.ca.is_some() || self.identity.is_some() || self.server_name.is_some()
    }

    /// tonic's client TLS configuration of these options.
    pub fn config(&self) -> ClientTlsConfig {
        let mut config = ClientTlsConfig::new();
        if let Some(ca) = &self.ca {
            config = config.ca_certificate(Certificate::from_pem(ca));
        }
        if let Some((cert, key)) = &self.identity {
            config = config.identity(Identity::from_pem(cert, key));
        }
        if let Some(name) = &self.server_name {
            config = config.domain_name(name.clone());
        }
        config
    }

    /// The endpoint for `url` (`http://…` or `https://…`): TLS for https, with these
    /// options; plaintext for http, where TLS options are refused rather than ignored.
    pub fn endpoint(&self, url: &str) -> Result<Endpoint, ClientTlsError> {
        let https = url.starts_with("https://");
        if !https && self.is_set() {
            return Err(ClientTlsError::NotHttps {
                url: url.to_owned(),
            });
        }
        if https && self.ca.is_none() {
            return Err(ClientTlsError::NoCa {
                url: url.to_owned(),
            });
        }
        let failed = |source| ClientTlsError::Endpoint {
            url: url.to_owned(),
            source,
        };
        let endpoint = Endpoint::from_shared(url.to_owned()).map_err(failed)?;
        if https {
            endpoint.tls_config(self.config()).map_err(failed)
        } else {
            Ok(endpoint)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plaintext_urls_refuse_tls_options_and_https_needs_a_ca() {
        let none = ClientTls::default();
        assert!(none.endpoint("http://127.0.0.1:1").is_ok());
        let named = ClientTls {
            server_name: Some("planner".into()),
            ..ClientTls::default()
        };
        assert!(matches!(
            named.endpoint("http://127.0.0.1:1"),
            Err(ClientTlsError::NotHttps { .. })
        ));
        assert!(matches!(
            none.endpoint("https://127.0.0.1:1"),
            Err(ClientTlsError::NoCa { .. })
        ));
    }

    #[test]
    fn a_missing_file_is_named() {
        let args = ClientTlsArgs {
            tls_ca: Some("/nonexistent/ca.pem".into()),
            ..ClientTlsArgs::default()
        };
        let error = args
            .endpoint("https://127.0.0.1:1")
            .unwrap_err()
            .to_string();
        assert!(error.contains("/nonexistent/ca.pem"), "{error}");
    }
}
