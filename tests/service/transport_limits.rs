//! Transport bounds: the streams one connection may open, the time a connection gets to say
//! HTTP/2, the connections open at once, running out of file descriptors, requests that are
//! not gRPC, unary calls with two messages, and how abandoned health checks are counted. Raw
//! HTTP/2 and TCP clients, which do what tonic's client never does, against the real server
//! on 127.0.0.1 (or a real `clamp-planner serve` process where the test needs one of its own:
//! an open-file limit, a metrics exporter).

use std::io::BufRead;
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use clamp_server::ServeConfig;
use clamp_server::config::ConnectionOptions;
use prost::Message;
use prost::bytes::Bytes;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tokio::sync::mpsc;
use tokio::task::JoinHandle;
use tonic::Code;
use tonic::codegen::http;
use tonic_health::pb::HealthCheckRequest;

use crate::common::*;

const BINARY: &str = env!("CARGO_BIN_EXE_clamp-planner");

/// A bound for a hang, not a claim about speed (a loaded machine may take seconds).
pub(crate) const HANG: Duration = Duration::from_secs(60);

const HEALTH_CHECK: &str = "/grpc.health.v1.Health/Check";
const PREDICT: &str = "/clamp.v1.PlannerService/PredictConnectivity";
const PREFACE: &[u8; 24] = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n";

fn with_connections(connections: ConnectionOptions) -> ServeConfig {
    ServeConfig {
        connections,
        ..ServeConfig::default()
    }
}

/// `message` as one gRPC message: not compressed, its length, its bytes.
fn framed(message: &impl Message) -> Vec<u8> {
    let payload = message.encode_to_vec();
    let mut framed = vec![0];
    framed.extend_from_slice(&(payload.len() as u32).to_be_bytes());
    framed.extend_from_slice(&payload);
    framed
}

/// An empty HealthCheckRequest (the whole server's status), framed.
fn health_message() -> Vec<u8> {
    framed(&HealthCheckRequest::default())
}

/// An HTTP/2 connection of h2's client, and the task that drives it (abort it to close).
async fn h2_connection(addr: SocketAddr) -> (h2::client::SendRequest<Bytes>, JoinHandle<()>) {
    let tcp = TcpStream::connect(addr).await.unwrap();
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    let task = tokio::spawn(async move {
        let _ = connection.await;
    });
    (client, task)
}

fn request(method: http::Method, path: &str, content_type: Option<&str>) -> http::Request<()> {
    let mut builder = http::Request::builder()
        .method(method)
        .uri(format!("http://localhost{path}"))
        .header("te", "trailers");
    if let Some(content_type) = content_type {
        builder = builder.header("content-type", content_type);
    }
    builder.body(()).unwrap()
}

fn grpc_post(path: &str) -> http::Request<()> {
    request(http::Method::POST, path, Some("application/grpc"))
}

/// What the server answered a call: its HTTP status, and its `grpc-status` (from the
/// headers of a trailers-only answer, else from the trailers) and `grpc-message`.
#[derive(Debug)]
struct Answer {
    http: http::StatusCode,
    code: Option<Code>,
    message: String,
}

/// Sends `request` with `chunks` as its DATA frames (the last ends the stream) and reads the
/// whole answer.
async fn exchange(
    client: &h2::client::SendRequest<Bytes>,
    request: http::Request<()>,
    chunks: &[&[u8]],
) -> Result<Answer, h2::Error> {
    let mut client = client.clone().ready().await?;
    let (response, mut body) = client.send_request(request, chunks.is_empty())?;
    for (i, chunk) in chunks.iter().enumerate() {
        // A server that answers from the headers alone may have closed the stream already:
        // its answer says what happened.
        if body
            .send_data(Bytes::copy_from_slice(chunk), i + 1 == chunks.len())
            .is_err()
        {
            break;
        }
    }
    let response = tokio::time::timeout(HANG, response)
        .await
        .expect("the server answers")?;
    let http = response.status();
    let mut headers = response.headers().clone();
    let mut answer = response.into_body();
    if !headers.contains_key("grpc-status") {
        while let Some(data) = answer.data().await {
            let data = data?;
            let _ = answer.flow_control().release_capacity(data.len());
        }
        if let Some(trailers) = answer.trailers().await? {
            headers = trailers;
        }
    }
    let status = tonic::Status::from_header_map(&headers);
    Ok(Answer {
        http,
        code: status.as_ref().map(tonic::Status::code),
        message: status.map(|s| s.message().to_owned()).unwrap_or_default(),
    })
}

/// A health Check on `client`'s connection: whether it was answered SERVING's OK.
async fn health_answers(client: &h2::client::SendRequest<Bytes>) -> bool {
    let answer = exchange(client, grpc_post(HEALTH_CHECK), &[&health_message()]).await;
    matches!(
        answer,
        Ok(Answer {
            code: Some(Code::Ok),
            ..
        })
    )
}

/// A health Check over a connection of its own, made for it.
async fn health_on_a_fresh_connection(addr: SocketAddr) -> bool {
    let Ok(tcp) = TcpStream::connect(addr).await else {
        return false;
    };
    let Ok((client, connection)) = h2::client::handshake(tcp).await else {
        return false;
    };
    let task = tokio::spawn(async move {
        let _ = connection.await;
    });
    let answered = health_answers(&client).await;
    task.abort();
    answered
}

/// Retries a health Check on fresh connections until one is answered (the server having
/// noticed a connection close, say); panics after [`HANG`].
pub(crate) async fn wait_until_health_answers(addr: SocketAddr) {
    let started = Instant::now();
    while !health_on_a_fresh_connection(addr).await {
        assert!(started.elapsed() < HANG, "no health answer on {addr}");
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// Reads until the server closes `tcp` (end of stream or reset); the bytes it sent. Panics
/// if the connection is still open after [`HANG`].
async fn until_closed(tcp: &mut TcpStream) -> Vec<u8> {
    let mut received = Vec::new();
    let read = async {
        let mut buf = [0u8; 1024];
        loop {
            match tcp.read(&mut buf).await {
                Ok(0) | Err(_) => return,
                Ok(n) => received.extend_from_slice(&buf[..n]),
            }
        }
    };
    tokio::time::timeout(HANG, read)
        .await
        .expect("the server closes the connection");
    received
}

// ---------------------------------------------------------------------------------------
// Streams per connection.

const HEADERS: u8 = 1;
const RST_STREAM: u8 = 3;
const SETTINGS: u8 = 4;
const END_STREAM: u8 = 0x1;
const END_HEADERS: u8 = 0x4;
const ACK: u8 = 0x1;
const REFUSED_STREAM: u32 = 0x7;

fn frame(kind: u8, flags: u8, stream: u32, payload: &[u8]) -> Vec<u8> {
    let mut frame = (payload.len() as u32).to_be_bytes()[1..].to_vec();
    frame.extend_from_slice(&[kind, flags]);
    frame.extend_from_slice(&stream.to_be_bytes());
    frame.extend_from_slice(payload);
    frame
}

/// HPACK: a literal header field without indexing, its name by static table `index`, its
/// value as is (no Huffman; values under 127 bytes).
fn literal(block: &mut Vec<u8>, index: u8, value: &str) {
    if index < 15 {
        block.push(index);
    } else {
        block.extend_from_slice(&[15, index - 15]);
    }
    block.push(value.len() as u8);
    block.extend_from_slice(value.as_bytes());
}

/// The header block of a POST to `path` with the gRPC content type, in HPACK without the
/// dynamic table (so that every block stands alone).
fn grpc_headers(path: &str) -> Vec<u8> {
    // :method POST (static 3), :scheme http (static 6), indexed.
    let mut block = vec![0x80 | 3, 0x80 | 6];
    literal(&mut block, 4, path); // :path
    literal(&mut block, 1, "localhost"); // :authority
    literal(&mut block, 31, "application/grpc"); // content-type
    // te: trailers (a new name).
    block.extend_from_slice(&[0, 2]);
    block.extend_from_slice(b"te");
    block.push(8);
    block.extend_from_slice(b"trailers");
    block
}

/// How the server answered stream `id`: its response HEADERS, or a RST_STREAM and its code.
#[derive(Debug, PartialEq, Eq)]
enum StreamAnswer {
    Headers,
    Reset(u32),
}

/// Reads the server's frames (acknowledging its SETTINGS) until it answers stream `id`.
async fn answer_to(tcp: &mut TcpStream, id: u32) -> StreamAnswer {
    let read = async {
        loop {
            let mut header = [0u8; 9];
            tcp.read_exact(&mut header)
                .await
                .expect("the connection stays open");
            let length = u32::from_be_bytes([0, header[0], header[1], header[2]]) as usize;
            let (kind, flags) = (header[3], header[4]);
            let stream =
                u32::from_be_bytes([header[5], header[6], header[7], header[8]]) & !(1 << 31);
            let mut payload = vec![0u8; length];
            tcp.read_exact(&mut payload).await.unwrap();
            match kind {
                SETTINGS if flags & ACK == 0 => {
                    tcp.write_all(&frame(SETTINGS, ACK, 0, &[])).await.unwrap();
                }
                HEADERS if stream == id => return StreamAnswer::Headers,
                RST_STREAM if stream == id => {
                    let code = u32::from_be_bytes(payload[..4].try_into().unwrap());
                    return StreamAnswer::Reset(code);
                }
                _ => {}
            }
        }
    };
    tokio::time::timeout(HANG, read)
        .await
        .expect("the server answers the stream")
}

/// A server must say how many streams a client may open on one connection, and refuse the
/// ones past it: with no limit, 10,000 Health/Check streams opened with their headers only
/// took ~105 MB on one connection, and none was refused.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_server_advertises_its_stream_limit_and_refuses_streams_past_it() {
    let server = TestServer::start_with(with_connections(ConnectionOptions {
        http2_max_concurrent_streams: 4,
        ..ConnectionOptions::default()
    }))
    .await;
    // A well-behaved client learns the limit from the server's SETTINGS (read by the time
    // its first call is answered: they are the server's first frame).
    let (client, _connection) = h2_connection(server.addr).await;
    assert!(health_answers(&client).await);
    assert_eq!(client.current_max_send_streams(), 4);

    // A client that opens more anyway: four streams with their headers only, then a fifth
    // (a complete, if empty, Check: answered at once were it accepted).
    let mut tcp = TcpStream::connect(server.addr).await.unwrap();
    tcp.write_all(PREFACE).await.unwrap();
    tcp.write_all(&frame(SETTINGS, 0, 0, &[])).await.unwrap();
    let block = grpc_headers(HEALTH_CHECK);
    for id in [1, 3, 5, 7] {
        tcp.write_all(&frame(HEADERS, END_HEADERS, id, &block))
            .await
            .unwrap();
    }
    tcp.write_all(&frame(HEADERS, END_HEADERS | END_STREAM, 9, &block))
        .await
        .unwrap();
    assert_eq!(
        answer_to(&mut tcp, 9).await,
        StreamAnswer::Reset(REFUSED_STREAM)
    );
    // The four it accepted are served: the first one's message completes it.
    let data = frame(0, END_STREAM, 1, &health_message());
    tcp.write_all(&data).await.unwrap();
    assert_eq!(answer_to(&mut tcp, 1).await, StreamAnswer::Headers);
    // Its three other streams would hold the drain for its whole grace.
    drop(tcp);
    server.stop().await;
}

// ---------------------------------------------------------------------------------------
// Handshakes and connections.

/// Connections that never finished the HTTP/2 handshake were never closed (0 of 40 after
/// 60 s): with the open-file limit at 256, 300 of them made health fail.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_connection_that_does_not_finish_its_handshake_is_closed_after_the_timeout() {
    let server = TestServer::start_with(with_connections(ConnectionOptions {
        http2_handshake_timeout: Duration::from_millis(200),
        ..ConnectionOptions::default()
    }))
    .await;
    // Connected (preface sent) before the others, and then idle.
    let (client, _connection) = h2_connection(server.addr).await;
    let mut silent = TcpStream::connect(server.addr).await.unwrap();
    let mut half = TcpStream::connect(server.addr).await.unwrap();
    half.write_all(&PREFACE[..12]).await.unwrap();
    // Each is sent the server's SETTINGS (its side of the handshake), then closed.
    until_closed(&mut silent).await;
    until_closed(&mut half).await;
    // The idle connection is older than both, so its handshake timeout has passed too: a
    // connection that sent its preface stays open, however long it is idle.
    assert!(health_answers(&client).await);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn past_max_connections_a_new_connection_is_closed_and_the_open_ones_are_served() {
    // The test server's own client is the first connection.
    let server = TestServer::start_with(with_connections(ConnectionOptions {
        max_connections: 2,
        ..ConnectionOptions::default()
    }))
    .await;
    let (second, second_connection) = h2_connection(server.addr).await;
    assert!(health_answers(&second).await);
    // The third is closed at once, before the server says anything on it.
    let mut third = TcpStream::connect(server.addr).await.unwrap();
    third.write_all(PREFACE).await.unwrap();
    assert!(until_closed(&mut third).await.is_empty());
    // The first two are served.
    server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect("the first connection is served");
    assert!(health_answers(&second).await);
    // Once one closes, a new connection is served again.
    drop(second);
    second_connection.abort();
    wait_until_health_answers(server.addr).await;
    server.stop().await;
}

/// A `clamp-planner serve` process of the test's own, its log lines (JSON) on a channel;
/// killed when dropped.
pub(crate) struct Process {
    pub(crate) child: Child,
    pub(crate) addr: SocketAddr,
    logs: mpsc::UnboundedReceiver<String>,
}

pub(crate) fn free_addr() -> SocketAddr {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
}

impl Process {
    /// `serve` on a free port with `args`, run by `sh` after `shell` (e.g. a `ulimit`).
    async fn start(shell: &str, args: &[&str]) -> Self {
        let addr = free_addr();
        let process = Self::spawn(shell, addr, args);
        wait_until_health_answers(addr).await;
        process
    }

    /// `serve` on `addr` with `args`, not waited for (a TLS server's health answers on its
    /// `--health-listen` address, not in plaintext on `addr`).
    pub(crate) fn spawn(shell: &str, addr: SocketAddr, args: &[&str]) -> Self {
        let script = format!("{shell} exec \"$0\" \"$@\"");
        let mut child = Command::new("sh")
            .args([
                "-c",
                &script,
                BINARY,
                "serve",
                "--listen",
                &addr.to_string(),
            ])
            .args(["--log-format", "json"])
            .args(args)
            .env("CLAMP_LOG_LEVEL", "warn")
            .stdout(Stdio::null())
            .stderr(Stdio::piped())
            .spawn()
            .expect("serve starts");
        let stderr = child.stderr.take().unwrap();
        let (tx, logs) = mpsc::unbounded_channel();
        std::thread::spawn(move || {
            for line in std::io::BufReader::new(stderr).lines() {
                let Ok(line) = line else { return };
                if tx.send(line).is_err() {
                    return;
                }
            }
        });
        Self { child, addr, logs }
    }

    /// Waits for a log line containing `text`; panics after [`HANG`].
    pub(crate) async fn wait_for_log(&mut self, text: &str) -> String {
        let started = Instant::now();
        loop {
            let left = HANG.saturating_sub(started.elapsed());
            match tokio::time::timeout(left, self.logs.recv()).await {
                Ok(Some(line)) if line.contains(text) => return line,
                Ok(Some(_)) => {}
                Ok(None) | Err(_) => panic!("no log line containing {text:?} within {HANG:?}"),
            }
        }
    }

    /// Waits until, for each of `texts`, a log line containing it has been written, in any
    /// order (lines from concurrent tasks interleave); the lines in the order of `texts`.
    /// Panics after [`HANG`].
    pub(crate) async fn wait_for_logs(&mut self, texts: &[&str]) -> Vec<String> {
        let started = Instant::now();
        let mut found: Vec<Option<String>> = vec![None; texts.len()];
        while found.iter().any(Option::is_none) {
            let left = HANG.saturating_sub(started.elapsed());
            match tokio::time::timeout(left, self.logs.recv()).await {
                Ok(Some(line)) => {
                    for (slot, text) in found.iter_mut().zip(texts) {
                        if slot.is_none() && line.contains(text) {
                            *slot = Some(line.clone());
                        }
                    }
                }
                Ok(None) | Err(_) => {
                    let missing: Vec<&&str> = texts
                        .iter()
                        .zip(&found)
                        .filter(|(_, f)| f.is_none())
                        .map(|(t, _)| t)
                        .collect();
                    panic!("no log line containing {missing:?} within {HANG:?}")
                }
            }
        }
        found.into_iter().flatten().collect()
    }

    /// The CPU time (user + system) the process has used.
    fn cpu_time(&self) -> Duration {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", self.child.id())).unwrap();
        // After the command's name (in parentheses), fields 14 and 15: utime and stime.
        let fields: Vec<&str> = stat
            .rsplit_once(')')
            .unwrap()
            .1
            .split_whitespace()
            .collect();
        let ticks: u64 = fields[11].parse::<u64>().unwrap() + fields[12].parse::<u64>().unwrap();
        let per_second = Command::new("getconf").arg("CLK_TCK").output().unwrap();
        let per_second: u64 = String::from_utf8(per_second.stdout)
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        Duration::from_secs_f64(ticks as f64 / per_second as f64)
    }
}

impl Drop for Process {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// With `ulimit -n 256`, 300 sockets that sent nothing made `accept()` fail with EMFILE,
/// which the accept loop retried at once, for ever: both cores spinning, health failing, no
/// log line. Out of descriptors, new connections must be closed (refused) with a warning,
/// and the loop back off between attempts; once descriptors are free again, it serves.
#[cfg(target_os = "linux")]
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn out_of_file_descriptors_connections_are_refused_with_a_warning_not_a_busy_loop() {
    // More connections allowed than descriptors, and no handshake timeout to free them.
    let mut server = Process::start(
        "ulimit -n 64 &&",
        &[
            "--max-connections",
            "1000",
            "--http2-handshake-timeout",
            "1h",
        ],
    )
    .await;
    let addr = server.addr;
    let mut silent = Vec::new();
    for _ in 0..100 {
        silent.push(TcpStream::connect(addr).await.unwrap());
    }
    let first = server.wait_for_log("accept() failed").await;
    assert!(first.contains("WARN"), "{first}");
    let (cpu, wall) = (server.cpu_time(), Instant::now());
    // Warnings come at most once a second: new connections, each closed at once, until the
    // next one. Between them the accept loop must sleep, not spin.
    let next_warning = {
        let warned = server.wait_for_log("accept() failed");
        tokio::pin!(warned);
        loop {
            let refused = async {
                let mut refused = TcpStream::connect(addr).await.unwrap();
                assert!(until_closed(&mut refused).await.is_empty());
            };
            tokio::select! {
                line = &mut warned => break line,
                () = refused => {}
            }
        }
    };
    let (cpu, wall) = (server.cpu_time() - cpu, wall.elapsed());
    assert!(next_warning.contains("refused"), "{next_warning}");
    // Spinning takes a core or two the whole time; backing off, a few percent of one.
    assert!(
        cpu < wall / 2,
        "the server used {cpu:?} of CPU in {wall:?} while out of descriptors"
    );
    // Descriptors free again: served again.
    drop(silent);
    wait_until_health_answers(addr).await;
}

// ---------------------------------------------------------------------------------------
// Requests that are not gRPC calls, and unary calls with two messages.

/// The gRPC over HTTP/2 protocol: a content-type that does not start with
/// `application/grpc` gets HTTP 415, so that an HTTP client does not read a gRPC error (HTTP
/// 200) as success. These were served: admitted, shed or decoded like calls.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn requests_that_are_not_grpc_are_answered_415_or_405_before_admission() {
    let server = TestServer::start_with(ServeConfig {
        connections: holder_connections(),
        ..single_permit()
    })
    .await;
    // The only permit taken and no queue: a call that reached admission would be shed.
    let holder = Holder::start(&server);
    server.wait_for_admission(1, 0).await;
    let (client, _connection) = h2_connection(server.addr).await;
    let json = br#"{"links": []}"#;
    for content_type in [Some("application/json"), Some("text/plain"), None] {
        for path in [PREDICT, HEALTH_CHECK] {
            let post = request(http::Method::POST, path, content_type);
            let answer = exchange(&client, post, &[json]).await.unwrap();
            assert_eq!(answer.http, 415, "{content_type:?} to {path}: {answer:?}");
            assert_eq!(answer.code, Some(Code::InvalidArgument), "{answer:?}");
            let named = format!("content-type {:?}", content_type.unwrap_or(""));
            assert!(answer.message.contains(&named), "{answer:?}");
        }
    }
    // GET with the gRPC content type: 405, as grpc-go answers.
    let get = request(http::Method::GET, PREDICT, Some("application/grpc"));
    let answer = exchange(&client, get, &[&framed(&small_request())])
        .await
        .unwrap();
    assert_eq!(answer.http, 405, "{answer:?}");
    assert_eq!(answer.code, Some(Code::Internal), "{answer:?}");
    // A content subtype is gRPC: this one reaches admission and is shed.
    let proto = request(http::Method::POST, PREDICT, Some("application/grpc+proto"));
    let answer = exchange(&client, proto, &[&framed(&small_request())])
        .await
        .unwrap();
    assert_eq!(
        (answer.http, answer.code),
        (http::StatusCode::OK, Some(Code::ResourceExhausted)),
        "{answer:?}"
    );
    server.wait_for_admission(1, 0).await;
    holder.release().await.expect("the holder completes");
    server.stop().await;
}

/// A unary call whose request stream holds two messages was answered OK (tonic decoded the
/// second and dropped it). It is a protocol violation: `INTERNAL`, as grpc-go answers it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_unary_call_with_two_messages_is_refused() {
    let server = TestServer::start().await;
    let two = tokio_stream::iter([small_request(), small_request()]);
    let status = streamed_call(server.channel().await, "PredictConnectivity", two)
        .await
        .unwrap_err();
    assert_eq!(status.code(), Code::Internal, "{status:?}");
    assert!(
        status.message().contains("more than one request message"),
        "{status:?}"
    );
    // One message is answered, even split in odd places (inside its length prefix too).
    let one = tokio_stream::iter([small_request()]);
    let answer = streamed_call(server.channel().await, "PredictConnectivity", one).await;
    assert_eq!(answer.expect("one message is answered").links.len(), 6);
    let (client, _connection) = h2_connection(server.addr).await;
    let message = framed(&small_request());
    let split: [&[u8]; 3] = [&message[..2], &message[2..9], &message[9..]];
    let answer = exchange(&client, grpc_post(PREDICT), &split).await.unwrap();
    assert_eq!(answer.code, Some(Code::Ok), "{answer:?}");
    // Health/Check too, the second message in a frame of its own or in the first's.
    let check = health_message();
    for chunks in [
        vec![check.clone(), check.clone()],
        vec![[check.clone(), check].concat()],
    ] {
        let chunks: Vec<&[u8]> = chunks.iter().map(Vec::as_slice).collect();
        let answer = exchange(&client, grpc_post(HEALTH_CHECK), &chunks)
            .await
            .unwrap();
        assert_eq!(answer.code, Some(Code::Internal), "{answer:?}");
    }
    server.stop().await;
}

// ---------------------------------------------------------------------------------------
// Abandoned health checks in the metrics (a process of its own: one exporter per process).

/// The `code` labels of the counted Health/Check calls and their counts.
fn check_counts(page: &str) -> Vec<(String, u64)> {
    let prefix = r#"clamp_requests_total{service="grpc.health.v1.Health",rpc="Check",code=""#;
    page.lines()
        .filter_map(|line| line.strip_prefix(prefix))
        .filter_map(|rest| {
            let (code, count) = rest.split_once("\"} ")?;
            Some((code.to_owned(), count.trim().parse().ok()?))
        })
        .collect()
}

pub(crate) async fn scrape(addr: SocketAddr) -> String {
    let mut page = String::new();
    if let Ok(mut stream) = TcpStream::connect(addr).await {
        stream
            .write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
            .await
            .unwrap();
        let _ = stream.read_to_string(&mut page).await;
    }
    page
}

/// Health checks whose clients went away (the stream reset, or the connection closed, after
/// the headers) were counted `INTERNAL` and `UNKNOWN`, server errors; the client cancelled.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn abandoned_health_checks_are_counted_cancelled() {
    let metrics = free_addr();
    let server = Process::start("", &["--metrics-addr", &metrics.to_string()]).await;
    let not_ok = |page: &str| -> u64 {
        check_counts(page)
            .iter()
            .filter(|(code, _)| code != "OK")
            .map(|(_, count)| count)
            .sum()
    };
    // Three streams reset, on one connection; three abandoned with their connection.
    let (reset, _reset_connection) = h2_connection(server.addr).await;
    let (closed, closed_connection) = h2_connection(server.addr).await;
    let mut streams = Vec::new();
    for client in [&reset, &closed] {
        for _ in 0..3 {
            let mut client = client.clone().ready().await.unwrap();
            let (_response, stream) = client.send_request(grpc_post(HEALTH_CHECK), false).unwrap();
            streams.push(stream);
        }
    }
    // A call answered on each after them (counted OK): the server accepts a connection's
    // streams in order, so it has taken the three before by then. (A PING is no such
    // barrier: h2 sends it ahead of the streams' frames queued before it.)
    for client in [&reset, &closed] {
        assert!(health_answers(client).await);
    }
    for stream in &mut streams[..3] {
        stream.send_reset(h2::Reason::CANCEL);
    }
    drop(closed);
    closed_connection.abort();
    let started = Instant::now();
    let page = loop {
        let page = scrape(metrics).await;
        if not_ok(&page) >= 6 {
            break page;
        }
        assert!(
            started.elapsed() < HANG,
            "6 abandoned checks not counted: {:?}",
            check_counts(&page)
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    };
    let mut counts = check_counts(&page);
    counts.retain(|(code, _)| code != "OK");
    assert_eq!(counts, [("CANCELLED".to_owned(), 6)], "{page}");
    drop(streams);
}
