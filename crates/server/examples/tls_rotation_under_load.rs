//! A certificate rotation under load: a closed loop of PredictConnectivity calls over TLS while
//! the server's certificate and key are renewed (a new key and certificate from the same CA,
//! as cert-manager renews them) and reloaded 10 times. Half the workers share two long-lived
//! connections, the other half open a new connection, and so make a new handshake, for
//! every call, so that handshakes land before, during and after every reload. Every call must
//! succeed; the example exits with an error otherwise.
//!
//! ```text
//! cargo run -p clamp-server --example tls_rotation_under_load [-- RELOADS CALLS_BETWEEN]
//! ```
//!
//! Prints the calls made (on shared connections and on new ones), the failures (0) and the
//! generations reloaded. The reload is `TlsReloader::reload`, what `serve` calls on SIGHUP.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use clamp_api::client_tls::ClientTls;
use clamp_api::pb;
use clamp_server::ServeConfig;
use clamp_server::config::TlsOptions;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, ExtendedKeyUsagePurpose, IsCa, KeyPair,
    KeyUsagePurpose,
};

const SHARED_WORKERS: usize = 4;
const RECONNECTING_WORKERS: usize = 4;

#[derive(Default)]
struct Counts {
    shared_ok: AtomicU64,
    reconnecting_ok: AtomicU64,
    failed: AtomicU64,
}

impl Counts {
    fn ok(&self) -> u64 {
        self.shared_ok.load(Ordering::Relaxed) + self.reconnecting_ok.load(Ordering::Relaxed)
    }
}

fn renew(dir: &Path, ca: &CertifiedIssuer<'_, KeyPair>) {
    let mut params = CertificateParams::new(vec!["planner.test".to_owned()]).unwrap();
    params.extended_key_usages = vec![ExtendedKeyUsagePurpose::ServerAuth];
    let key = KeyPair::generate().unwrap();
    let cert = params.signed_by(&key, ca).unwrap();
    // New files renamed into place, as a Secret volume or cert-manager updates them.
    for (name, contents) in [
        ("server.key", key.serialize_pem()),
        ("server.pem", cert.pem()),
    ] {
        let partial = dir.join(format!("{name}.partial"));
        std::fs::write(&partial, contents).unwrap();
        std::fs::rename(&partial, dir.join(name)).unwrap();
    }
}

fn request() -> pb::PredictConnectivityRequest {
    let node = |x: f64, y: f64| pb::NodeState {
        mean: Some(pb::Vec2 { x, y }),
        covariance: Some(pb::Cov2 {
            xx: 0.1,
            xy: 0.0,
            yy: 0.1,
        }),
        control: None,
        motion_noise: None,
    };
    pb::PredictConnectivityRequest {
        links: vec![pb::LinkQuery {
            a: Some(node(0.0, 0.0)),
            b: Some(node(3.0, 1.0)),
            range: 5.0,
            cross_covariance: None,
        }],
        method: pb::PredictionMethod::Exact as i32,
        ..Default::default()
    }
}

#[tokio::main]
async fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<u64> = std::env::args()
        .skip(1)
        .map(|a| a.parse())
        .collect::<Result<_, _>>()?;
    let reloads = args.first().copied().unwrap_or(10);
    let calls_between = args.get(1).copied().unwrap_or(200);

    let dir: PathBuf =
        std::env::temp_dir().join(format!("clamp-tls-rotation-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let mut ca_params = CertificateParams::new(Vec::<String>::new())?;
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    ca_params.key_usages = vec![KeyUsagePurpose::KeyCertSign];
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate()?)?;
    renew(&dir, &ca);

    let config = ServeConfig {
        tls: TlsOptions {
            tls_cert: Some(dir.join("server.pem")),
            tls_key: Some(dir.join("server.key")),
            ..TlsOptions::default()
        },
        ..ServeConfig::default()
    };
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await?;
    let (stop_server, stopped) = tokio::sync::oneshot::channel::<()>();
    let server = clamp_server::start(config, listener, async {
        let _ = stopped.await;
    })
    .await?;
    let tls = server.tls().expect("TLS is on").clone();
    let client = ClientTls {
        ca: Some(ca.pem().into_bytes()),
        identity: None,
        server_name: Some("planner.test".to_owned()),
    };
    let endpoint = client.endpoint(&format!("https://{}", server.local_addr))?;

    let counts = Arc::new(Counts::default());
    let stop = Arc::new(AtomicBool::new(false));
    let mut workers = Vec::new();
    let shared = [endpoint.connect().await?, endpoint.connect().await?];
    for i in 0..SHARED_WORKERS + RECONNECTING_WORKERS {
        let (counts, stop, endpoint) = (counts.clone(), stop.clone(), endpoint.clone());
        let channel = shared[i % shared.len()].clone();
        workers.push(tokio::spawn(async move {
            while !stop.load(Ordering::Relaxed) {
                let reconnecting = i >= SHARED_WORKERS;
                let channel = if reconnecting {
                    match endpoint.connect().await {
                        Ok(channel) => channel,
                        Err(error) => {
                            eprintln!("connect failed: {error:?}");
                            counts.failed.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                    }
                } else {
                    channel.clone()
                };
                let mut planner = pb::planner_service_client::PlannerServiceClient::new(channel);
                match planner.predict_connectivity(request()).await {
                    Ok(_) if reconnecting => {
                        counts.reconnecting_ok.fetch_add(1, Ordering::Relaxed);
                    }
                    Ok(_) => {
                        counts.shared_ok.fetch_add(1, Ordering::Relaxed);
                    }
                    Err(status) => {
                        eprintln!("call failed: {status:?}");
                        counts.failed.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }
        }));
    }

    let started = Instant::now();
    let (mut done, mut refused_reloads) = (0, 0);
    while done < reloads {
        // Progress, not time: `calls_between` calls between two reloads.
        let target = counts.ok() + calls_between;
        while counts.ok() < target && counts.failed.load(Ordering::Relaxed) == 0 {
            tokio::time::sleep(Duration::from_millis(1)).await;
        }
        renew(&dir, &ca);
        match tls.reload() {
            Ok(_) => done += 1,
            Err(_) => refused_reloads += 1,
        }
    }
    let target = counts.ok() + calls_between;
    while counts.ok() < target && counts.failed.load(Ordering::Relaxed) == 0 {
        tokio::time::sleep(Duration::from_millis(1)).await;
    }
    stop.store(true, Ordering::Relaxed);
    for worker in workers {
        worker.await?;
    }
    let _ = stop_server.send(());
    server.wait().await?;
    let _ = std::fs::remove_dir_all(&dir);

    let failed = counts.failed.load(Ordering::Relaxed);
    println!(
        "reloads: {done} (generation {}), refused reloads: {refused_reloads}",
        tls.generation()
    );
    println!(
        "calls: {} ok ({} on {} shared connections, {} on a new connection each), {failed} \
         failed, in {:.1} s",
        counts.ok(),
        counts.shared_ok.load(Ordering::Relaxed),
        shared.len(),
        counts.reconnecting_ok.load(Ordering::Relaxed),
        started.elapsed().as_secs_f64()
    );
    if failed > 0 {
        return Err(format!("{failed} calls failed during the rotation").into());
    }
    Ok(())
}
