//! TLS and mutual TLS against the real server, with certificates made here (rcgen): who is
//! served and who is refused, the log line and the metric of every refusal, the plaintext
//! health listener, and rotation (the reload function, SIGHUP to a real `serve` process, and a
//! change of the files) with a call in flight.

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use clamp_api::client_tls::ClientTls;
use clamp_server::ServeConfig;
use clamp_server::config::TlsOptions;
use rcgen::{
    BasicConstraints, CertificateParams, CertifiedIssuer, DnType, ExtendedKeyUsagePurpose, IsCa,
    KeyPair, KeyUsagePurpose,
};
use tonic::transport::Channel;
use tonic_health::pb::HealthCheckRequest;
use tonic_health::pb::health_check_response::ServingStatus;
use tonic_health::pb::health_client::HealthClient;

use crate::common::*;
use crate::transport_limits::{HANG, Process, free_addr, scrape, wait_until_health_answers};

/// The name the server's certificates carry (besides 127.0.0.1).
const SERVER_NAME: &str = "planner.test";

/// A certificate authority of the test's own.
struct Ca {
    issuer: CertifiedIssuer<'static, KeyPair>,
}

/// A certificate (PEM) and its key (PEM).
#[derive(Clone)]
struct Leaf {
    cert: String,
    key: String,
}

impl Ca {
    fn new(name: &str) -> Self {
        let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
        params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
        params.distinguished_name.push(DnType::CommonName, name);
        params.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let issuer = CertifiedIssuer::self_signed(params, KeyPair::generate().unwrap()).unwrap();
        Self { issuer }
    }

    fn pem(&self) -> String {
        self.issuer.pem()
    }

    fn sign(&self, mut params: CertificateParams, usage: ExtendedKeyUsagePurpose) -> Leaf {
        params.extended_key_usages = vec![usage];
        params.key_usages = vec![KeyUsagePurpose::DigitalSignature];
        let key = KeyPair::generate().unwrap();
        let cert = params.signed_by(&key, &self.issuer).unwrap();
        Leaf {
            cert: cert.pem(),
            key: key.serialize_pem(),
        }
    }

    /// A server certificate for [`SERVER_NAME`] and 127.0.0.1.
    fn server(&self) -> Leaf {
        let params =
            CertificateParams::new(vec![SERVER_NAME.to_owned(), "127.0.0.1".to_owned()]).unwrap();
        self.sign(params, ExtendedKeyUsagePurpose::ServerAuth)
    }

    /// A client certificate for robot `name`.
    fn client(&self, name: &str) -> Leaf {
        let mut params = CertificateParams::new(vec![format!("{name}.robots.test")]).unwrap();
        params.distinguished_name.push(DnType::CommonName, name);
        self.sign(params, ExtendedKeyUsagePurpose::ClientAuth)
    }

    /// A client certificate that expired in 2001.
    fn expired_client(&self, name: &str) -> Leaf {
        let mut params = CertificateParams::new(vec![format!("{name}.robots.test")]).unwrap();
        params.not_before = rcgen::date_time_ymd(2000, 1, 1);
        params.not_after = rcgen::date_time_ymd(2001, 1, 1);
        self.sign(params, ExtendedKeyUsagePurpose::ClientAuth)
    }
}

/// A directory of its own for one test's PEM files, removed at the end.
struct Files {
    dir: PathBuf,
}

impl Files {
    fn new() -> Self {
        static NEXT: AtomicUsize = AtomicUsize::new(0);
        let dir = std::env::temp_dir().join(format!(
            "clamp-tls-test-{}-{}",
            std::process::id(),
            NEXT.fetch_add(1, Ordering::Relaxed)
        ));
        std::fs::create_dir_all(&dir).unwrap();
        Self { dir }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.join(name)
    }

    fn write(&self, name: &str, contents: &str) -> PathBuf {
        let path = self.path(name);
        // A new file renamed into place, as a Secret volume or cert-manager updates it: a
        // reader never sees half a file.
        let partial = self.path(&format!("{name}.partial"));
        std::fs::write(&partial, contents).unwrap();
        std::fs::rename(&partial, &path).unwrap();
        path
    }

    /// The server's certificate and key as `server.pem`, `server.key`.
    fn server(&self, leaf: &Leaf) {
        self.write("server.pem", &leaf.cert);
        self.write("server.key", &leaf.key);
    }

    /// The server's TLS options over these files (`client_ca.pem` when `mutual`).
    fn options(&self, mutual: bool) -> TlsOptions {
        TlsOptions {
            tls_cert: Some(self.path("server.pem")),
            tls_key: Some(self.path("server.key")),
            tls_client_ca: mutual.then(|| self.path("client_ca.pem")),
            tls_watch_interval: Duration::ZERO,
        }
    }
}

impl Drop for Files {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// A client that trusts `ca`, with `identity` for mutual TLS, checking [`SERVER_NAME`].
fn client(ca: &Ca, identity: Option<&Leaf>) -> ClientTls {
    ClientTls {
        ca: Some(ca.pem().into_bytes()),
        identity: identity.map(|leaf| {
            (
                leaf.cert.clone().into_bytes(),
                leaf.key.clone().into_bytes(),
            )
        }),
        server_name: Some(SERVER_NAME.to_owned()),
    }
}

/// A health check on a new connection with `tls`: `Err` with the client's error if the
/// connection or the call failed. Under TLS 1.3 the server checks a client certificate after
/// the client has finished its side of the handshake, so a refusal may show on the call.
async fn check(addr: SocketAddr, tls: &ClientTls) -> Result<(), String> {
    let scheme = if tls.is_set() { "https" } else { "http" };
    let endpoint = tls
        .endpoint(&format!("{scheme}://{addr}"))
        .map_err(|e| e.to_string())?
        .connect_timeout(HANG)
        .timeout(HANG);
    let channel = endpoint.connect().await.map_err(|e| format!("{e:?}"))?;
    health_check(channel).await
}

async fn health_check(channel: Channel) -> Result<(), String> {
    let response = HealthClient::new(channel)
        .check(HealthCheckRequest::default())
        .await
        .map_err(|e| format!("{e:?}"))?;
    assert_eq!(response.into_inner().status, ServingStatus::Serving as i32);
    Ok(())
}

/// A server serving TLS with `files`, its client trusting `ca` (with `identity`).
async fn tls_server(files: &Files, mutual: bool, ca: &Ca, identity: Option<&Leaf>) -> TestServer {
    let config = ServeConfig {
        tls: files.options(mutual),
        connections: holder_connections(),
        ..ServeConfig::default()
    };
    TestServer::start_tls(config, client(ca, identity)).await
}

/// The server's CA, its certificate's files and, with `mutual`, a client CA.
struct Setup {
    files: Files,
    server_ca: Ca,
    client_ca: Ca,
}

fn setup(mutual: bool) -> Setup {
    let files = Files::new();
    let server_ca = Ca::new("server CA");
    let client_ca = Ca::new("client CA");
    files.server(&server_ca.server());
    if mutual {
        files.write("client_ca.pem", &client_ca.pem());
    }
    Setup {
        files,
        server_ca,
        client_ca,
    }
}

#[tokio::test]
async fn tls_serves_both_rpcs_to_a_client_that_trusts_the_ca() {
    let s = setup(false);
    let server = tls_server(&s.files, false, &s.server_ca, None).await;
    let predicted = server.predict(small_request()).await.unwrap();
    assert_eq!(predicted.links.len(), 6);
    server.plan(paper_plan_request()).await.unwrap();
    // A certificate of its CA is checked by IP address too.
    let by_address = ClientTls {
        server_name: None,
        ..client(&s.server_ca, None)
    };
    check(server.addr, &by_address).await.unwrap();
    server.stop().await;
}

#[tokio::test]
async fn mutual_tls_serves_a_client_certificate_of_the_client_ca() {
    let s = setup(true);
    let robot = s.client_ca.client("r1");
    let server = tls_server(&s.files, true, &s.server_ca, Some(&robot)).await;
    server.predict(small_request()).await.unwrap();
    check(server.addr, &client(&s.server_ca, Some(&robot)))
        .await
        .unwrap();
    server.stop().await;
}

/// A mutual-TLS server and a client that is served, for the refusal tests.
async fn mutual_server() -> (Setup, TestServer) {
    let s = setup(true);
    let robot = s.client_ca.client("r1");
    let server = tls_server(&s.files, true, &s.server_ca, Some(&robot)).await;
    (s, server)
}

#[tokio::test]
async fn mutual_tls_refuses_a_client_without_a_certificate() {
    let (s, server) = mutual_server().await;
    let refused = check(server.addr, &client(&s.server_ca, None)).await;
    assert!(refused.is_err(), "served without a client certificate");
    server.stop().await;
}

#[tokio::test]
async fn mutual_tls_refuses_a_certificate_of_another_ca() {
    let (s, server) = mutual_server().await;
    let stranger = Ca::new("another CA").client("r1");
    let refused = check(server.addr, &client(&s.server_ca, Some(&stranger))).await;
    assert!(refused.is_err(), "served with another CA's certificate");
    server.stop().await;
}

#[tokio::test]
async fn mutual_tls_refuses_an_expired_client_certificate() {
    let (s, server) = mutual_server().await;
    let expired = s.client_ca.expired_client("r1");
    let refused = check(server.addr, &client(&s.server_ca, Some(&expired))).await;
    assert!(refused.is_err(), "served with an expired certificate");
    server.stop().await;
}

#[tokio::test]
async fn a_client_expecting_another_server_name_refuses_the_server() {
    let s = setup(false);
    let server = tls_server(&s.files, false, &s.server_ca, None).await;
    let other_name = ClientTls {
        server_name: Some("elsewhere.test".to_owned()),
        ..client(&s.server_ca, None)
    };
    let refused = check(server.addr, &other_name).await.unwrap_err();
    assert!(refused.contains("NotValidForName"), "{refused}");
    server.stop().await;
}

#[tokio::test]
async fn a_plaintext_client_is_refused_by_a_tls_server() {
    let s = setup(false);
    let server = tls_server(&s.files, false, &s.server_ca, None).await;
    let refused = check(server.addr, &ClientTls::default()).await;
    assert!(refused.is_err(), "a TLS server answered plaintext");
    // And the TLS client is still served.
    check(server.addr, &client(&s.server_ca, None))
        .await
        .unwrap();
    server.stop().await;
}

/// Writes a new server certificate of `ca` (and, for mutual TLS, a new client CA).
fn rotate(files: &Files, ca: &Ca, client_ca: Option<&Ca>) {
    files.server(&ca.server());
    if let Some(client_ca) = client_ca {
        files.write("client_ca.pem", &client_ca.pem());
    }
}

/// The reload function (what SIGHUP calls): a client pinned to the new CA is refused before
/// it and served after it; a call in flight on a connection opened before it completes, and
/// that connection goes on serving; new connections of the old CA's clients are refused.
#[tokio::test]
async fn a_reload_rotates_new_handshakes_while_a_call_in_flight_completes() {
    let s = setup(true);
    let robot = s.client_ca.client("r1");
    let server = tls_server(&s.files, true, &s.server_ca, Some(&robot)).await;
    let tls = server_tls(&server);
    let (new_ca, new_client_ca) = (Ca::new("new server CA"), Ca::new("new client CA"));
    let new_robot = new_client_ca.client("r1");
    let pinned_to_new = client(&new_ca, Some(&new_robot));
    assert!(check(server.addr, &pinned_to_new).await.is_err());

    let in_flight = Holder::start_on(server.channel().await);
    server.wait_for_admission(1, 0).await;
    rotate(&s.files, &new_ca, Some(&new_client_ca));
    assert_eq!(tls.reload().unwrap(), 1);
    assert_eq!(tls.generation(), 1);

    check(server.addr, &pinned_to_new).await.unwrap();
    assert!(
        check(server.addr, &client(&s.server_ca, Some(&robot)))
            .await
            .is_err(),
        "a new connection with the old CA's material was served after the rotation"
    );
    let answer = in_flight
        .release()
        .await
        .expect("the call in flight completes");
    assert_eq!(answer.links.len(), 6);
    // The connection opened before the reload serves on.
    server.predict(small_request()).await.unwrap();
    server.stop().await;
}

/// The server's TLS handle (what the SIGHUP handler of `serve` calls).
fn server_tls(server: &TestServer) -> clamp_server::TlsReloader {
    server.tls().expect("the server serves TLS").clone()
}

#[tokio::test]
async fn a_failing_reload_keeps_the_previous_material() {
    let s = setup(false);
    let server = tls_server(&s.files, false, &s.server_ca, None).await;
    let tls = server_tls(&server);
    let served = client(&s.server_ca, None);

    // An unreadable key.
    std::fs::remove_file(s.files.path("server.key")).unwrap();
    let error = tls.reload().unwrap_err().to_string();
    assert!(
        error.contains("cannot read") && error.contains("server.key"),
        "{error}"
    );
    check(server.addr, &served).await.unwrap();

    // A key that is not the certificate's (a rotation caught half-way).
    let other = Ca::new("another CA").server();
    s.files.write("server.key", &other.key);
    let error = tls.reload().unwrap_err().to_string();
    assert!(
        error.contains("server.pem") && error.contains("server.key"),
        "{error}"
    );
    check(server.addr, &served).await.unwrap();

    // A certificate file that holds no certificate.
    s.files.write("server.pem", "not a certificate\n");
    assert!(
        tls.reload()
            .unwrap_err()
            .to_string()
            .contains("no PEM certificate")
    );
    check(server.addr, &served).await.unwrap();
    assert_eq!(tls.generation(), 0);
    server.stop().await;
}

#[tokio::test]
async fn a_change_of_the_files_is_reloaded_with_a_watch_interval() {
    let s = setup(false);
    let config = ServeConfig {
        tls: TlsOptions {
            tls_watch_interval: Duration::from_millis(20),
            ..s.files.options(false)
        },
        ..ServeConfig::default()
    };
    let server = TestServer::start_tls(config, client(&s.server_ca, None)).await;
    let tls = server_tls(&server);
    let new_ca = Ca::new("new server CA");
    rotate(&s.files, &new_ca, None);
    let started = Instant::now();
    while tls.generation() == 0 {
        assert!(started.elapsed() < HANG, "the change was never reloaded");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    check(server.addr, &client(&new_ca, None)).await.unwrap();
    // Unchanged files are not reloaded again.
    assert_eq!(tls.generation(), 1);
    server.stop().await;
}

/// `--health-listen`: `grpc.health.v1.Health` alone, in plaintext, beside a TLS listener,
/// with its statuses (NOT_SERVING from the drain on).
#[tokio::test]
async fn the_health_listener_answers_in_plaintext_and_turns_not_serving_at_drain() {
    let s = setup(true);
    let robot = s.client_ca.client("r1");
    let config = ServeConfig {
        tls: s.files.options(true),
        health_listen: Some("127.0.0.1:0".parse().unwrap()),
        connections: holder_connections(),
        ..ServeConfig::default()
    };
    let mut server = TestServer::start_tls(config, client(&s.server_ca, Some(&robot))).await;
    let health_addr = server.health_addr().expect("a health listener");
    check(health_addr, &ClientTls::default()).await.unwrap();
    let channel = Channel::from_shared(format!("http://{health_addr}"))
        .unwrap()
        .connect()
        .await
        .unwrap();
    // PlannerService is not on it.
    let planner = clamp_api::pb::planner_service_client::PlannerServiceClient::new(channel.clone())
        .predict_connectivity(small_request())
        .await
        .unwrap_err();
    assert_eq!(planner.code(), tonic::Code::Unimplemented, "{planner:?}");

    // A call in flight holds the drain, during which the health port says NOT_SERVING.
    let in_flight = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    server.begin_shutdown();
    let mut health = HealthClient::new(channel);
    let started = Instant::now();
    loop {
        let status = health
            .check(HealthCheckRequest::default())
            .await
            .expect("the health listener answers while draining")
            .into_inner()
            .status;
        if status == ServingStatus::NotServing as i32 {
            break;
        }
        assert!(started.elapsed() < HANG, "never NOT_SERVING");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
    in_flight.release().await.unwrap();
    let running = server.take_running();
    tokio::time::timeout(HANG, running.wait())
        .await
        .expect("the server stops")
        .unwrap();
    assert!(
        check(health_addr, &ClientTls::default()).await.is_err(),
        "the health listener outlived the server"
    );
}

/// PEM files of a process test, and the process's arguments for them.
fn tls_args(files: &Files, mutual: bool, health: SocketAddr, metrics: SocketAddr) -> Vec<String> {
    let mut args: Vec<String> = [
        "--tls-cert",
        files.path("server.pem").to_str().unwrap(),
        "--tls-key",
        files.path("server.key").to_str().unwrap(),
        "--health-listen",
        &health.to_string(),
        "--metrics-addr",
        &metrics.to_string(),
        "--log-level",
        "info",
    ]
    .map(str::to_owned)
    .to_vec();
    if mutual {
        args.push("--tls-client-ca".to_owned());
        args.push(files.path("client_ca.pem").to_str().unwrap().to_owned());
    }
    args
}

/// A `serve` process with TLS, once its health listener answers.
async fn tls_process(files: &Files, mutual: bool) -> (Process, SocketAddr) {
    let (health, metrics) = (free_addr(), free_addr());
    let args = tls_args(files, mutual, health, metrics);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let process = Process::spawn("", free_addr(), &args);
    wait_until_health_answers(health).await;
    (process, metrics)
}

/// The value of the counter `series` (e.g. `clamp_tls_reloads_total{result="ok"}`).
fn counter(page: &str, series: &str) -> Option<u64> {
    page.lines()
        .find_map(|line| line.strip_prefix(series)?.trim().parse().ok())
}

/// Waits until every one of `series` reads its value on the metrics page.
async fn wait_for_counters(metrics: SocketAddr, series: &[(&str, u64)]) -> String {
    let ranges: Vec<_> = series
        .iter()
        .map(|(name, value)| (*name, *value..=*value))
        .collect();
    wait_for_counter_ranges(metrics, &ranges).await
}

/// Waits until every one of `series` reads a value in its range on the metrics page.
async fn wait_for_counter_ranges(
    metrics: SocketAddr,
    series: &[(&str, std::ops::RangeInclusive<u64>)],
) -> String {
    let started = Instant::now();
    loop {
        let page = scrape(metrics).await;
        if series
            .iter()
            .all(|(name, range)| counter(&page, name).is_some_and(|value| range.contains(&value)))
        {
            return page;
        }
        assert!(
            started.elapsed() < HANG,
            "waited for {series:?}; the page reads:\n{}",
            page.lines()
                .filter(|line| line.starts_with("clamp_tls"))
                .collect::<Vec<_>>()
                .join("\n")
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

fn failures(reason: &str) -> String {
    format!("clamp_tls_handshake_failures_total{{reason=\"{reason}\"}}")
}

/// Every refused handshake leaves a WARN line naming the peer and the reason, and counts in
/// `clamp_tls_handshake_failures_total{reason}`.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_refused_handshake_is_logged_with_peer_and_reason_and_counted() {
    let s = setup(true);
    let (mut process, metrics) = tls_process(&s.files, true).await;
    let addr = process.addr;
    let robot = s.client_ca.client("r1");
    check(addr, &client(&s.server_ca, Some(&robot)))
        .await
        .unwrap();

    let refusals: [(&str, ClientTls); 5] = [
        ("no_client_certificate", client(&s.server_ca, None)),
        (
            "client_certificate_untrusted",
            client(&s.server_ca, Some(&Ca::new("another CA").client("r1"))),
        ),
        (
            "client_certificate_expired",
            client(&s.server_ca, Some(&s.client_ca.expired_client("r1"))),
        ),
        (
            "client_alert",
            ClientTls {
                server_name: Some("elsewhere.test".to_owned()),
                ..client(&s.server_ca, Some(&robot))
            },
        ),
        ("not_tls", ClientTls::default()),
    ];
    for (reason, tls) in &refusals {
        assert!(check(addr, tls).await.is_err(), "{reason}: served");
    }
    // tonic's channel may connect a second time for the call after its first connection was
    // refused: each refused connection counts, so at least one per client; no other reason.
    let expected: Vec<(String, std::ops::RangeInclusive<u64>)> = refusals
        .iter()
        .map(|(reason, _)| (failures(reason), 1..=u64::MAX))
        .chain(
            [
                "client_certificate_invalid",
                "protocol",
                "timeout",
                "closed",
            ]
            .map(|reason| (failures(reason), 0..=0)),
        )
        .collect();
    let expected: Vec<(&str, _)> = expected
        .iter()
        .map(|(s, range)| (s.as_str(), range.clone()))
        .collect();
    wait_for_counter_ranges(metrics, &expected).await;

    // Each handshake runs on its own task: the lines come in any order.
    let texts: Vec<String> = refusals
        .iter()
        .map(|(reason, _)| format!("\"reason\":\"{reason}\""))
        .collect();
    let texts: Vec<&str> = texts.iter().map(String::as_str).collect();
    for line in process.wait_for_logs(&texts).await {
        assert!(line.contains("\"level\":\"WARN\""), "{line}");
        assert!(line.contains("TLS handshake refused"), "{line}");
        assert!(line.contains("\"peer\":\"127.0.0.1:"), "{line}");
    }
}

/// SIGHUP to a real `serve`: a failing reload (a key that does not match) is logged and
/// counted and keeps the old material; a good one switches new handshakes to the new CA.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sighup_reloads_and_a_failing_reload_keeps_the_old_material() {
    let s = setup(false);
    let (mut process, metrics) = tls_process(&s.files, false).await;
    let addr = process.addr;
    let old = client(&s.server_ca, None);
    let new_ca = Ca::new("new server CA");
    let new = client(&new_ca, None);
    check(addr, &old).await.unwrap();
    assert!(check(addr, &new).await.is_err());

    // A rotation caught half-way: the new certificate, the old key.
    s.files.write("server.pem", &new_ca.server().cert);
    hangup(&process);
    wait_for_counters(
        metrics,
        &[
            ("clamp_tls_reloads_total{result=\"error\"}", 1),
            ("clamp_tls_reloads_total{result=\"ok\"}", 0),
        ],
    )
    .await;
    let line = process.wait_for_log("TLS reload failed").await;
    assert!(
        line.contains("\"level\":\"WARN\"") && line.contains("server.key"),
        "{line}"
    );
    check(addr, &old).await.unwrap();

    rotate(&s.files, &new_ca, None);
    hangup(&process);
    wait_for_counters(metrics, &[("clamp_tls_reloads_total{result=\"ok\"}", 1)]).await;
    process.wait_for_log("reloaded").await;
    check(addr, &new).await.unwrap();
    assert!(check(addr, &old).await.is_err());
}

fn hangup(process: &Process) {
    let status = std::process::Command::new("kill")
        .args(["-HUP", &process.child.id().to_string()])
        .status()
        .unwrap();
    assert!(status.success());
}

/// `clamp-planner health` over TLS and mutual TLS with the client flags, and in plaintext on
/// the health listener (the container HEALTHCHECK's way).
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_health_command_speaks_tls_with_the_client_flags() {
    let s = setup(true);
    let (process, _) = tls_process(&s.files, true).await;
    let robot = s.client_ca.client("r1");
    s.files.write("ca.pem", &s.server_ca.pem());
    s.files.write("robot.pem", &robot.cert);
    s.files.write("robot.key", &robot.key);
    let run = |args: &[&str]| {
        std::process::Command::new(env!("CARGO_BIN_EXE_clamp-planner"))
            .arg("health")
            .args(args)
            .output()
            .unwrap()
    };
    let addr = format!("https://{}", process.addr);
    let path = |name: &str| s.files.path(name).to_str().unwrap().to_owned();
    let (ca, cert, key) = (path("ca.pem"), path("robot.pem"), path("robot.key"));
    let served = run(&[
        "--addr",
        &addr,
        "--tls-ca",
        &ca,
        "--tls-cert",
        &cert,
        "--tls-key",
        &key,
        "--tls-server-name",
        SERVER_NAME,
        "--timeout",
        "60s",
    ]);
    assert!(
        served.status.success(),
        "{}",
        String::from_utf8_lossy(&served.stderr)
    );
    let without_cert = run(&[
        "--addr",
        &addr,
        "--tls-ca",
        &ca,
        "--tls-server-name",
        SERVER_NAME,
        "--timeout",
        "60s",
    ]);
    assert!(!without_cert.status.success());
    let no_ca = run(&["--addr", &addr]);
    let said = String::from_utf8_lossy(&no_ca.stderr);
    assert!(
        !no_ca.status.success() && said.contains("--tls-ca"),
        "{said}"
    );
}

/// `simulate --server https://…` and `load --target https://…` over mutual TLS with the
/// client flags: every plan and every call answered.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn simulate_and_load_speak_mutual_tls_with_the_client_flags() {
    let s = setup(true);
    let (process, _) = tls_process(&s.files, true).await;
    let robot = s.client_ca.client("r1");
    s.files.write("ca.pem", &s.server_ca.pem());
    s.files.write("robot.pem", &robot.cert);
    s.files.write("robot.key", &robot.key);
    let path = |name: &str| s.files.path(name).to_str().unwrap().to_owned();
    let target = format!("https://{}", process.addr);
    let tls_flags = [
        "--tls-ca".to_owned(),
        path("ca.pem"),
        "--tls-cert".to_owned(),
        path("robot.pem"),
        "--tls-key".to_owned(),
        path("robot.key"),
        "--tls-server-name".to_owned(),
        SERVER_NAME.to_owned(),
    ];
    let scenario = concat!(env!("CARGO_MANIFEST_DIR"), "/scenarios/table1-linear.toml");
    let run = |args: Vec<String>| {
        tokio::task::spawn_blocking(move || {
            std::process::Command::new(env!("CARGO_BIN_EXE_clamp-planner"))
                .args(args)
                .output()
                .unwrap()
        })
    };
    let mut simulate: Vec<String> = ["simulate", "--scenario", scenario, "--lines", "--server"]
        .map(str::to_owned)
        .to_vec();
    simulate.push(target.clone());
    simulate.extend(tls_flags.iter().cloned());
    let simulated = run(simulate).await.unwrap();
    let out = String::from_utf8_lossy(&simulated.stdout);
    assert!(
        simulated.status.success(),
        "{}",
        String::from_utf8_lossy(&simulated.stderr)
    );
    assert!(out.contains("step  20"), "{out}");

    let mut load: Vec<String> = [
        "load",
        "--rpc",
        "plan-followers",
        "--requests",
        "20",
        "--concurrency",
        "2",
        "--format",
        "json",
        "--target",
    ]
    .map(str::to_owned)
    .to_vec();
    load.push(target);
    load.extend(tls_flags.iter().cloned());
    let loaded = run(load).await.unwrap();
    let summary = String::from_utf8_lossy(&loaded.stdout);
    assert!(
        loaded.status.success(),
        "{}",
        String::from_utf8_lossy(&loaded.stderr)
    );
    assert!(summary.contains("\"OK\": 20"), "{summary}");
}

/// A connection closed before its ClientHello counts as `closed` (logged at INFO: a TCP probe
/// or a port scan), one that sends nothing until `--http2-handshake-timeout` as `timeout`
/// (WARN), each with its peer.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn closed_and_silent_connections_are_counted_as_closed_and_timeout() {
    use tokio::io::AsyncReadExt;
    let s = setup(false);
    let (health, metrics) = (free_addr(), free_addr());
    let mut args = tls_args(&s.files, false, health, metrics);
    args.extend(["--http2-handshake-timeout".to_owned(), "200ms".to_owned()]);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let mut process = Process::spawn("", free_addr(), &args);
    wait_until_health_answers(health).await;

    drop(tokio::net::TcpStream::connect(process.addr).await.unwrap());
    wait_for_counters(metrics, &[(&failures("closed"), 1)]).await;
    let line = process.wait_for_log("\"reason\":\"closed\"").await;
    assert!(
        line.contains("\"level\":\"INFO\"") && line.contains("\"peer\":\"127.0.0.1:"),
        "{line}"
    );

    let mut silent = tokio::net::TcpStream::connect(process.addr).await.unwrap();
    let mut rest = Vec::new();
    tokio::time::timeout(HANG, silent.read_to_end(&mut rest))
        .await
        .expect("the server closes a connection that sends nothing")
        .ok();
    wait_for_counters(
        metrics,
        &[(&failures("timeout"), 1), (&failures("closed"), 1)],
    )
    .await;
    let line = process.wait_for_log("\"reason\":\"timeout\"").await;
    assert!(line.contains("\"level\":\"WARN\""), "{line}");
}
