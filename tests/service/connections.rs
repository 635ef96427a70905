//! Clients that stall or vanish, and connections that live long: a silent upload must not
//! keep its compute permit, a silent peer must not keep its connection, and an old connection
//! is closed gracefully so that its client re-resolves (the real server on 127.0.0.1, real
//! HTTP/2).

use std::future::Future;
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use crate::common::*;
use clamp_api::pb;
use clamp_server::ServeConfig;
use clamp_server::config::ConnectionOptions;
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::TcpStream;
use tonic::Code;
use tonic::transport::Channel;

/// One compute permit, no queue, these connection options.
fn one_permit(connections: ConnectionOptions) -> ServeConfig {
    ServeConfig {
        max_concurrent_requests: 1,
        max_queued_requests: 0,
        connections,
        ..ServeConfig::default()
    }
}

/// A PredictConnectivity call whose client sends the headers and then no message: the upload
/// of a robot whose radio link dropped. It is admitted (it takes the permit) from its headers.
async fn stalled_call(channel: Channel) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
    streamed_call(channel, "PredictConnectivity", tokio_stream::pending()).await
}

/// A PredictConnectivity call whose one message goes out `chunk` bytes every `interval`,
/// each frame resetting the idle timer, and its answer. Over a raw HTTP/2 connection: tonic's
/// client sends a message whole, and a unary call's stream holds one message (the server
/// refuses a second).
async fn dripped_call(
    addr: SocketAddr,
    request: pb::PredictConnectivityRequest,
    chunk: usize,
    interval: Duration,
) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
    use prost::Message;
    use prost::bytes::Bytes;
    let payload = request.encode_to_vec();
    let mut message = vec![0];
    message.extend_from_slice(&(payload.len() as u32).to_be_bytes());
    message.extend_from_slice(&payload);
    let tcp = TcpStream::connect(addr).await.unwrap();
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    let connection = tokio::spawn(async move {
        let _ = connection.await;
    });
    let mut client = client.ready().await.unwrap();
    let post = tonic::codegen::http::Request::post(format!(
        "http://{addr}/clamp.v1.PlannerService/PredictConnectivity"
    ))
    .header("content-type", "application/grpc")
    .header("te", "trailers")
    .body(())
    .unwrap();
    let (response, mut body) = client.send_request(post, false).unwrap();
    let upload = tokio::spawn(async move {
        let mut ticks = tokio::time::interval(interval);
        let chunks: Vec<Bytes> = message.chunks(chunk).map(Bytes::copy_from_slice).collect();
        let last = chunks.len() - 1;
        for (i, data) in chunks.into_iter().enumerate() {
            ticks.tick().await;
            // The server may end the call mid-upload: its answer says why.
            if body.send_data(data, i == last).is_err() {
                return;
            }
        }
    });
    let answer = async {
        let response = response
            .await
            .map_err(|error| tonic::Status::unknown(error.to_string()))?;
        let (parts, mut body) = response.into_parts();
        // A trailers-only answer (an error) has its status in the headers.
        if let Some(status) = tonic::Status::from_header_map(&parts.headers) {
            return Err(status);
        }
        let mut received = Vec::new();
        while let Some(data) = body.data().await {
            let data = data.map_err(|error| tonic::Status::unknown(error.to_string()))?;
            let _ = body.flow_control().release_capacity(data.len());
            received.extend_from_slice(&data);
        }
        let trailers = body
            .trailers()
            .await
            .map_err(|error| tonic::Status::unknown(error.to_string()))?
            .unwrap_or_default();
        match tonic::Status::from_header_map(&trailers) {
            Some(status) if status.code() != Code::Ok => Err(status),
            _ => pb::PredictConnectivityResponse::decode(&received[5..])
                .map_err(|error| tonic::Status::internal(error.to_string())),
        }
    }
    .await;
    upload.abort();
    connection.abort();
    answer
}

/// Runs `call`, checks that it takes the only permit, that the server ends it with
/// DEADLINE_EXCEEDED naming `reason` and that the permit came back with that answer (the next
/// request is computed, not shed). How long the call lasted.
async fn held_until_ended(
    server: &TestServer,
    call: impl Future<Output = Result<pb::PredictConnectivityResponse, tonic::Status>> + Send + 'static,
    reason: &str,
) -> Duration {
    let started = Instant::now();
    let call = tokio::spawn(call);
    server.wait_for_admission(1, 0).await;
    // The server's bounds end it within seconds; this one is for a hang.
    let status = tokio::time::timeout(Duration::from_secs(60), call)
        .await
        .expect("the server ends the call")
        .unwrap()
        .unwrap_err();
    let elapsed = started.elapsed();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(status.message().contains(reason), "{}", status.message());
    server
        .client
        .clone()
        .predict_connectivity(small_request())
        .await
        .expect("the permit is free");
    elapsed
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_ends_after_the_body_idle_timeout_and_frees_its_permit() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        body_idle_timeout: Duration::from_secs(3),
        ..ConnectionOptions::default()
    }))
    .await;
    // No client deadline: before the idle timeout, the server's 30 s default was not even
    // applied to the upload, and the permit was held for as long as the connection lived.
    let call = stalled_call(server.channel().await);
    held_until_ended(&server, call, "body_idle_timeout = 3000 ms").await;
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_ends_at_its_deadline_however_long_the_idle_timeout() {
    let server = TestServer::start_with(ServeConfig {
        default_timeout: Duration::from_secs(3),
        ..one_permit(ConnectionOptions {
            body_idle_timeout: Duration::from_secs(3600),
            ..ConnectionOptions::default()
        })
    })
    .await;
    // The server's own answer (the deadline covers the upload), shortly before the deadline.
    let call = stalled_call(server.channel().await);
    let elapsed = held_until_ended(&server, call, "(deadline 3000 ms)").await;
    assert!(elapsed >= Duration::from_millis(2800), "{elapsed:?}");
    server.stop().await;
}

/// An HTTP/2 connection that says hello (preface and an empty SETTINGS frame) and then never
/// answers anything: a peer that vanished without closing its socket.
async fn silent_http2_peer(addr: SocketAddr) -> TcpStream {
    let mut tcp = TcpStream::connect(addr).await.unwrap();
    tcp.write_all(b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n")
        .await
        .unwrap();
    // Length 0, type SETTINGS (4), no flags, stream 0.
    tcp.write_all(&[0, 0, 0, 4, 0, 0, 0, 0, 0]).await.unwrap();
    tcp
}

const PING: u8 = 6;
const GOAWAY: u8 = 7;

/// The types of the frames the server sends, until it closes the connection (`true`) or
/// `limit` passes (`false`).
async fn frames_until_closed(tcp: &mut TcpStream, limit: Duration) -> (Vec<u8>, bool) {
    let mut types = Vec::new();
    let read_all = async {
        let mut header = [0u8; 9];
        loop {
            if tcp.read_exact(&mut header).await.is_err() {
                return;
            }
            let length = u32::from_be_bytes([0, header[0], header[1], header[2]]) as usize;
            types.push(header[3]);
            let mut payload = vec![0u8; length];
            if tcp.read_exact(&mut payload).await.is_err() {
                return;
            }
        }
    };
    let closed = tokio::time::timeout(limit, read_all).await.is_ok();
    (types, closed)
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_peer_that_answers_no_ping_is_disconnected() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        http2_keepalive_interval: Duration::from_millis(200),
        http2_keepalive_timeout: Duration::from_millis(200),
        ..ConnectionOptions::default()
    }))
    .await;
    let mut peer = silent_http2_peer(server.addr).await;
    // Closed within a few hundred milliseconds; the bound is for a hang.
    let (frames, closed) = frames_until_closed(&mut peer, Duration::from_secs(60)).await;
    assert!(frames.contains(&PING), "no PING among {frames:?}");
    assert!(
        closed,
        "the silent peer's connection stayed open: {frames:?}"
    );
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn an_old_connection_gets_goaway_and_its_call_in_flight_completes() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        max_connection_age: Duration::from_millis(300),
        ..holder_connections()
    }))
    .await;
    // A call that outlives its connection's age: GOAWAY lets it finish (drain_grace). It is
    // on a connection of its own, opened before the peer's below.
    let holder = Holder::start_on(server.channel().await);
    server.wait_for_admission(1, 0).await;
    let mut peer = silent_http2_peer(server.addr).await;
    let frames = frames_until_goaway(&mut peer, Duration::from_secs(60)).await;
    assert!(frames.contains(&GOAWAY), "no GOAWAY among {frames:?}");
    // A silent peer never acknowledges the GOAWAY's PING, so only its keepalive or its
    // going away ends it; it goes away here so that the drain does not wait for it.
    drop(peer);
    // The holder's connection is older than the peer's, so it is past its age too.
    assert!(!holder.is_finished(), "the call in flight was ended");
    let answer = holder
        .release()
        .await
        .expect("the call in flight completes");
    assert_eq!(answer.links.len(), 6);
    server.stop().await;
}

/// The types of the frames the server sends, until a GOAWAY (included), the connection's
/// close or `limit` (a bound for a hang).
async fn frames_until_goaway(tcp: &mut TcpStream, limit: Duration) -> Vec<u8> {
    let mut types = Vec::new();
    let read = async {
        let mut header = [0u8; 9];
        while !types.contains(&GOAWAY) {
            if tcp.read_exact(&mut header).await.is_err() {
                return;
            }
            let length = u32::from_be_bytes([0, header[0], header[1], header[2]]) as usize;
            types.push(header[3]);
            let mut payload = vec![0u8; length];
            if tcp.read_exact(&mut payload).await.is_err() {
                return;
            }
        }
    };
    let _ = tokio::time::timeout(limit, read).await;
    types
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_dripping_upload_ends_after_the_grace_although_each_frame_comes_in_time() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        // Ten times the interval between frames, so that a loaded machine cannot make the
        // idle bound fire instead.
        body_idle_timeout: Duration::from_secs(2),
        upload_grace: Duration::from_secs(3),
        ..ConnectionOptions::default()
    }))
    .await;
    // A 10 kB message, 200 bytes of it every 200 ms: far under 64 KiB/s, 10 s long.
    let call = dripped_call(
        server.addr,
        mean_distance_request(100),
        200,
        Duration::from_millis(200),
    );
    let elapsed = held_until_ended(
        &server,
        call,
        "under min_upload_rate = 65536 bytes/s after upload_grace = 3000 ms",
    )
    .await;
    assert!(elapsed >= Duration::from_millis(2900), "{elapsed:?}");
    server.stop().await;
}

/// The rate bound cuts slow uploads, not long ones: a message that keeps arriving faster
/// than the rate completes well past the grace.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_steady_upload_longer_than_the_grace_completes() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        upload_grace: Duration::from_millis(500),
        min_upload_rate: 5_000,
        ..ConnectionOptions::default()
    }))
    .await;
    // 1200 links (~120 kB), 6 kB every 100 ms, ~60 kB/s, for 2 s: four times the grace.
    let batch = mean_distance_request(1200);
    let started = Instant::now();
    let answer = dripped_call(server.addr, batch, 6_000, Duration::from_millis(100))
        .await
        .expect("a steady upload is not cut");
    assert!(started.elapsed() >= Duration::from_millis(1800));
    assert_eq!(answer.links.len(), 1200);
    server.stop().await;
}

/// The only metrics test of this process (one exporter per process): a client that goes
/// away mid-upload is CANCELLED in the request metrics, not a server error.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_client_gone_mid_upload_is_cancelled_and_an_unknown_method_is_never_shed() {
    let metrics_port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let metrics_addr: SocketAddr = ([127, 0, 0, 1], metrics_port).into();
    let server = TestServer::start_with(ServeConfig {
        metrics_addr: Some(metrics_addr),
        // Only the clients end these uploads (no idle or rate bound may end them first).
        ..one_permit(holder_connections())
    })
    .await;
    // A client resets its call mid-upload; another closes its connection mid-upload.
    let (reset, _connection) = partial_upload(server.addr).await;
    server.wait_for_admission(1, 0).await;
    // While the permit is taken, an unknown method is still UNIMPLEMENTED: only
    // PlannerService's own methods are admitted (and shed).
    let unknown = streamed_call(
        server.channel().await,
        "NoSuchMethod",
        tokio_stream::iter([small_request()]),
    )
    .await
    .unwrap_err();
    assert_eq!(unknown.code(), Code::Unimplemented, "{unknown:?}");
    let mut reset = reset;
    reset.send_reset(h2::Reason::CANCEL);
    wait_for_metric(metrics_addr, "CANCELLED", 1).await;
    server.wait_for_admission(0, 0).await;
    let (_upload, connection) = partial_upload(server.addr).await;
    server.wait_for_admission(1, 0).await;
    connection.abort();
    let body = wait_for_metric(metrics_addr, "CANCELLED", 2).await;
    assert!(!body.contains(r#"code="INTERNAL""#), "{body}");
    assert!(!body.contains(r#"code="UNKNOWN""#), "{body}");
    server.stop().await;
}

/// A PredictConnectivity call over a raw HTTP/2 connection whose message is announced as
/// 100 bytes and stops after 3: its stream, to reset, and its connection's task, to abort.
async fn partial_upload(
    addr: SocketAddr,
) -> (
    h2::SendStream<prost::bytes::Bytes>,
    tokio::task::JoinHandle<()>,
) {
    let tcp = TcpStream::connect(addr).await.unwrap();
    let (client, connection) = h2::client::handshake(tcp).await.unwrap();
    let connection = tokio::spawn(async move {
        let _ = connection.await;
    });
    let mut client = client.ready().await.unwrap();
    let request = tonic::codegen::http::Request::post(format!(
        "http://{addr}/clamp.v1.PlannerService/PredictConnectivity"
    ))
    .header("content-type", "application/grpc")
    .header("te", "trailers")
    .body(())
    .unwrap();
    let (_response, mut body) = client.send_request(request, false).unwrap();
    // Not compressed, 100 bytes long; then 3 of them.
    body.send_data(
        prost::bytes::Bytes::from_static(&[0, 0, 0, 0, 100, 10, 1, 2]),
        false,
    )
    .unwrap();
    (body, connection)
}

/// Scrapes until PredictConnectivity's `code` count reaches `count`; the last scrape.
async fn wait_for_metric(addr: SocketAddr, code: &str, count: u64) -> String {
    let line = format!(
        r#"clamp_requests_total{{service="clamp.v1.PlannerService",rpc="PredictConnectivity",code="{code}"}} {count}"#
    );
    let started = Instant::now();
    loop {
        let body = scrape(addr).await;
        if body.lines().any(|l| l == line) {
            return body;
        }
        // A bound for a hang, not for speed.
        assert!(
            started.elapsed() < Duration::from_secs(60),
            "no `{line}` in\n{body}"
        );
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

/// One GET of the exporter's text.
async fn scrape(addr: SocketAddr) -> String {
    let mut body = String::new();
    if let Ok(mut stream) = TcpStream::connect(addr).await {
        stream
            .write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\nConnection: close\r\n\r\n")
            .await
            .unwrap();
        stream.read_to_string(&mut body).await.unwrap();
    }
    body
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_zero_body_idle_timeout_means_no_idle_bound() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        body_idle_timeout: Duration::ZERO,
        ..ConnectionOptions::default()
    }))
    .await;
    // About 200 kB: a message that spans many frames and reads (a zero timer failed these).
    let request = mean_distance_request(3000);
    let answer = server
        .client
        .clone()
        .predict_connectivity(request)
        .await
        .expect("answered");
    assert_eq!(answer.into_inner().links.len(), 3000);
    server.stop().await;
}
