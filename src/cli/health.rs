//! `clamp-planner health`: one `grpc.health.v1.Health/Check` call, for container HEALTHCHECKs
//! and scripts (no grpcurl or grpc_health_probe needed in the image). Exit code 0 iff SERVING.

use std::time::Duration;

use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::{HealthCheckRequest, health_client::HealthClient};

use clamp_server::parse_duration;

#[derive(Debug, clap::Args)]
pub(crate) struct HealthArgs {
    /// Server address, `HOST:PORT` or a full `http://HOST:PORT` or `https://HOST:PORT` URI.
    #[arg(long, env = "CLAMP_HEALTH_ADDR", default_value = "127.0.0.1:50051")]
    pub addr: String,
    /// Service to check; the empty string means the whole server.
    #[arg(long, default_value = "")]
    pub service: String,
    /// Give up after this long (connect and call).
    #[arg(long, default_value = "3s", value_parser = parse_duration)]
    pub timeout: Duration,
    /// TLS towards an `https://` address.
    #[command(flatten)]
    pub tls: clamp_api::client_tls::ClientTlsArgs,
}

#[derive(Debug, thiserror::Error)]
enum HealthError {
    #[error("{0:?} reports {1}")]
    NotServing(String, &'static str),
    #[error("cannot reach {uri}")]
    Unreachable {
        uri: String,
        #[source]
        source: tonic::transport::Error,
    },
}

pub(super) fn run(args: HealthArgs) -> Result<(), Box<dyn std::error::Error>> {
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let status = runtime.block_on(check(&args))?;
    if status == ServingStatus::Serving {
        println!("SERVING");
        Ok(())
    } else {
        Err(HealthError::NotServing(args.service, status.as_str_name()).into())
    }
}

async fn check(args: &HealthArgs) -> Result<ServingStatus, Box<dyn std::error::Error>> {
    let uri = super::target_url(&args.addr);
    let channel = args
        .tls
        .endpoint(&uri)?
        .connect_timeout(args.timeout)
        .timeout(args.timeout)
        .connect()
        .await
        .map_err(|source| HealthError::Unreachable { uri, source })?;
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest {
            service: args.service.clone(),
        })
        .await?;
    Ok(ServingStatus::try_from(response.into_inner().status).unwrap_or(ServingStatus::Unknown))
}
