//! Clients that stall or vanish, and connections that live long: a silent upload must not
//! keep its compute permit, a silent peer must not keep its connection, and an old connection
//! is closed gracefully so that its client re-resolves (the real server on 127.0.0.1, real
//! HTTP/2).

mod common;

use std::net::SocketAddr;
use std::time::{Duration, Instant};

use clamp_planner::proto::clamp_v1 as pb;
use clamp_planner::service::ServeConfig;
use clamp_planner::service::config::ConnectionOptions;
use common::*;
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
        limits: HOLDER_LIMITS,
        ..ServeConfig::default()
    }
}

/// A PredictConnectivity call whose client sends the headers and then no message: the upload
/// of a robot whose radio link dropped. It is admitted (it takes the permit) from its headers.
async fn stalled_call(channel: Channel) -> Result<pb::PredictConnectivityResponse, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel);
    grpc.ready().await.expect("the connection is ready");
    let silent = tonic::Request::new(tokio_stream::pending::<pb::PredictConnectivityRequest>());
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(
        "/clamp.v1.PlannerService/PredictConnectivity",
    );
    grpc.client_streaming(silent, path, tonic_prost::ProstCodec::default())
        .await
        .map(tonic::Response::into_inner)
}

fn small_request() -> pb::PredictConnectivityRequest {
    predict_request(
        paper_links(PAPER_CONTROLS),
        pb::PredictionMethod::MeanDistance,
    )
}

/// Small requests until one is shed, for at most `within`: the stalled call holds the only
/// permit.
async fn assert_the_permit_is_taken(
    server: &TestServer,
    within: Duration,
    stalled: &mut tokio::task::JoinHandle<Result<pb::PredictConnectivityResponse, tonic::Status>>,
) {
    let mut client = server.client.clone();
    let started = Instant::now();
    while started.elapsed() < within {
        match client.predict_connectivity(small_request()).await {
            Err(status) if status.code() == Code::ResourceExhausted => return,
            _ => tokio::time::sleep(Duration::from_millis(5)).await,
        }
    }
    let stalled = if stalled.is_finished() {
        format!("{:?}", stalled.await)
    } else {
        "still running".to_owned()
    };
    panic!("the stalled call did not take the permit within {within:?}: {stalled:?}");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_ends_after_the_body_idle_timeout_and_frees_its_permit() {
    let server = TestServer::start_with(one_permit(ConnectionOptions {
        body_idle_timeout: Duration::from_secs(3),
        ..ConnectionOptions::DEFAULT
    }))
    .await;
    // No client deadline: before the idle timeout, the server's 30 s default was not even
    // applied to the upload, and the permit was held for as long as the connection lived.
    let mut stalled = tokio::spawn(stalled_call(server.channel().await));
    // Admitted before the probes start (arriving while a probe holds the permit, it would be
    // shed itself).
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_the_permit_is_taken(&server, Duration::from_secs(2), &mut stalled).await;
    let status = tokio::time::timeout(Duration::from_secs(10), stalled)
        .await
        .expect("the stalled call is ended")
        .unwrap()
        .unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    assert!(
        status.message().contains("body_idle_timeout = 3000 ms"),
        "{}",
        status.message()
    );
    // The permit came back with the answer: the next request is computed, not shed.
    let mut client = server.client.clone();
    client
        .predict_connectivity(small_request())
        .await
        .expect("the permit is free");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_stalled_upload_ends_at_its_deadline_however_long_the_idle_timeout() {
    let server = TestServer::start_with(ServeConfig {
        default_timeout: Duration::from_secs(3),
        ..one_permit(ConnectionOptions {
            body_idle_timeout: Duration::from_secs(3600),
            ..ConnectionOptions::DEFAULT
        })
    })
    .await;
    let started = Instant::now();
    let mut stalled = tokio::spawn(stalled_call(server.channel().await));
    // Admitted before the probes start (arriving while a probe holds the permit, it would be
    // shed itself).
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert_the_permit_is_taken(&server, Duration::from_secs(2), &mut stalled).await;
    let status = tokio::time::timeout(Duration::from_secs(10), stalled)
        .await
        .expect("the stalled call ends at its deadline")
        .unwrap()
        .unwrap_err();
    assert_eq!(status.code(), Code::DeadlineExceeded, "{status:?}");
    // The server's own answer (the deadline covers the upload), shortly before the deadline.
    assert!(
        status.message().contains("(deadline 3000 ms)"),
        "{}",
        status.message()
    );
    assert!(started.elapsed() >= Duration::from_millis(2800));
    let mut client = server.client.clone();
    client
        .predict_connectivity(small_request())
        .await
        .expect("the permit is free");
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
        ..ConnectionOptions::DEFAULT
    }))
    .await;
    let mut peer = silent_http2_peer(server.addr).await;
    let (frames, closed) = frames_until_closed(&mut peer, Duration::from_secs(10)).await;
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
        ..ConnectionOptions::DEFAULT
    }))
    .await;
    // A call that outlives its connection's age: GOAWAY lets it finish (drain_grace).
    let mut client = pb::planner_service_client::PlannerServiceClient::new(server.channel().await);
    let holder = tokio::spawn(async move {
        client
            .predict_connectivity(monte_carlo_lasting(6, Duration::from_millis(1500)))
            .await
    });
    let mut peer = silent_http2_peer(server.addr).await;
    let (frames, _) = frames_until_closed(&mut peer, Duration::from_secs(2)).await;
    assert!(frames.contains(&GOAWAY), "no GOAWAY among {frames:?}");
    // A silent peer never acknowledges the GOAWAY's PING, so only its keepalive or its
    // going away ends it; it goes away here so that the drain does not wait for it.
    drop(peer);
    let answer = holder.await.unwrap().expect("the call in flight completes");
    assert_eq!(answer.into_inner().links.len(), 6);
    server.stop().await;
}
