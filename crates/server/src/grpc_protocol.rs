//! What tonic's router lets through although it is not a gRPC call, checked before anything
//! reads or decodes a request:
//!
//! - [`GrpcOnlyLayer`]: a request whose content-type is not `application/grpc` (optionally
//!   followed by `+subtype` or `;parameters`) is answered HTTP 415 with `INVALID_ARGUMENT`,
//!   as the gRPC over HTTP/2 protocol asks and grpc-go answers; one whose method is not POST
//!   is answered HTTP 405 with `INTERNAL` (grpc-go's answer), `Allow: POST`. tonic served
//!   both (JSON, text/plain, no content-type at all, GET): admitted, shed or decoded like
//!   calls, and answered 200, which a plain HTTP client reads as success.
//! - [`OneMessageLayer`]: a unary call's request stream must hold exactly one message. tonic
//!   decoded the first and then decoded and dropped the rest, and answered OK. The body of a
//!   unary call fails as soon as a second message begins, before it is buffered or decoded,
//!   and the call is answered `INTERNAL`, as grpc-go answers this protocol violation
//!   (`received multiple request messages for non-client-streaming RPC`; gRPC's status code
//!   table says `UNIMPLEMENTED`, which would tell the client the method does not exist).

use std::future::Future;
use std::pin::Pin;
use std::task::{Context, Poll};

use http_body_util::{BodyStream, StreamBody};
use tokio_stream::Stream;
use tonic::Status;
use tonic::body::Body;
use tonic::codegen::http;
use tower::{Layer, Service};

use super::metrics;

/// What a unary call carrying a second request message is answered.
pub(crate) const SECOND_MESSAGE: &str =
    "a unary call carried more than one request message (cardinality violation)";

/// Whether `content_type` names gRPC: `application/grpc`, alone or followed by `+` or `;`.
pub(crate) fn is_grpc_content_type(content_type: &[u8]) -> bool {
    const GRPC: &[u8] = b"application/grpc";
    content_type.len() >= GRPC.len()
        && content_type[..GRPC.len()].eq_ignore_ascii_case(GRPC)
        && matches!(content_type.get(GRPC.len()), None | Some(b'+' | b';'))
}

/// The answer to a request that is not a gRPC call, or `None` for a gRPC call.
fn not_grpc<B>(request: &http::Request<B>) -> Option<http::Response<Body>> {
    let content_type = request
        .headers()
        .get(http::header::CONTENT_TYPE)
        .map_or(&b""[..], |value| value.as_bytes());
    if !is_grpc_content_type(content_type) {
        let shown = String::from_utf8_lossy(content_type);
        let status =
            Status::invalid_argument(format!("invalid gRPC request content-type {shown:?}"));
        let mut response = status.into_http();
        *response.status_mut() = http::StatusCode::UNSUPPORTED_MEDIA_TYPE;
        return Some(response);
    }
    if request.method() != http::Method::POST {
        let status = Status::internal(format!(
            "invalid gRPC request method {}: gRPC calls are POST",
            request.method()
        ));
        let mut response = status.into_http();
        *response.status_mut() = http::StatusCode::METHOD_NOT_ALLOWED;
        response
            .headers_mut()
            .insert(http::header::ALLOW, http::HeaderValue::from_static("POST"));
        return Some(response);
    }
    None
}

/// Answers requests that are not gRPC calls (415, 405) before the layers below see them.
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct GrpcOnlyLayer;

impl<S> Layer<S> for GrpcOnlyLayer {
    type Service = GrpcOnly<S>;

    fn layer(&self, inner: S) -> Self::Service {
        GrpcOnly { inner }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct GrpcOnly<S> {
    inner: S,
}

impl<S> Service<http::Request<Body>> for GrpcOnly<S>
where
    S: Service<http::Request<Body>, Response = http::Response<Body>>,
    S::Future: Unpin,
{
    type Response = http::Response<Body>;
    type Error = S::Error;
    type Future = Answer<S::Future>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        match not_grpc(&request) {
            Some(response) => Answer::Now(Some(response)),
            None => Answer::Inner(self.inner.call(request)),
        }
    }
}

/// The inner service's answer, or one given at once.
pub(crate) enum Answer<F> {
    Inner(F),
    Now(Option<http::Response<Body>>),
}

impl<F, E> Future for Answer<F>
where
    F: Future<Output = Result<http::Response<Body>, E>> + Unpin,
{
    type Output = F::Output;

    fn poll(self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Self::Output> {
        match self.get_mut() {
            Answer::Inner(future) => Pin::new(future).poll(cx),
            Answer::Now(response) => Poll::Ready(Ok(response
                .take()
                .expect("an answer is polled until ready once"))),
        }
    }
}

/// Fails the request body of a unary call (PlannerService's, `Health/Check`) when a second
/// message begins. Below the admission layer, so that admission does not take the failure
/// for a broken stream (it answers those `CANCELLED`).
#[derive(Debug, Clone, Copy, Default)]
pub(crate) struct OneMessageLayer;

impl<S> Layer<S> for OneMessageLayer {
    type Service = OneMessage<S>;

    fn layer(&self, inner: S) -> Self::Service {
        OneMessage { inner }
    }
}

#[derive(Debug, Clone)]
pub(crate) struct OneMessage<S> {
    inner: S,
}

impl<S> Service<http::Request<Body>> for OneMessage<S>
where
    S: Service<http::Request<Body>>,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = S::Future;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), Self::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: http::Request<Body>) -> Self::Future {
        // The unary methods are the ones the request metrics count.
        if metrics::counted_rpc(request.uri().path()).is_none() {
            return self.inner.call(request);
        }
        self.inner.call(request.map(|body| {
            Body::new(StreamBody::new(FirstMessage {
                frames: BodyStream::new(body),
                framing: Framing::default(),
                failure: None,
                ended: false,
            }))
        }))
    }
}

/// A unary call's request body: its frames up to the end of its first message; when more
/// data follows, the data up to that end and then [`SECOND_MESSAGE`].
struct FirstMessage {
    frames: BodyStream<Body>,
    framing: Framing,
    /// The error to report after the first message's last bytes went out.
    failure: Option<Status>,
    ended: bool,
}

impl Stream for FirstMessage {
    type Item = <BodyStream<Body> as Stream>::Item;

    fn poll_next(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<Option<Self::Item>> {
        let this = &mut *self;
        if let Some(failure) = this.failure.take() {
            return Poll::Ready(Some(Err(failure)));
        }
        if this.ended {
            return Poll::Ready(None);
        }
        let frame = match Pin::new(&mut this.frames).poll_next(cx) {
            Poll::Ready(Some(Ok(frame))) => frame,
            other => return other,
        };
        let second = frame
            .data_ref()
            .and_then(|data| this.framing.second_at(data));
        match second {
            None => Poll::Ready(Some(Ok(frame))),
            Some(at) => {
                this.ended = true;
                let failure = Status::internal(SECOND_MESSAGE);
                if at == 0 {
                    return Poll::Ready(Some(Err(failure)));
                }
                this.failure = Some(failure);
                Poll::Ready(Some(Ok(frame.map_data(|data| data.slice(..at)))))
            }
        }
    }
}

/// Where a gRPC request stream is in its first length-prefixed message (a flag byte, a
/// 4-byte big-endian length, the payload).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Framing {
    /// `read` bytes of the 5-byte prefix so far.
    Prefix { bytes: [u8; 5], read: usize },
    /// Payload bytes still to come.
    Payload(u64),
    /// The first message is complete.
    Complete,
}

impl Default for Framing {
    fn default() -> Self {
        Framing::Prefix {
            bytes: [0; 5],
            read: 0,
        }
    }
}

impl Framing {
    /// Follows the first message through `data`, the stream's next bytes; where in `data` a
    /// second message begins, if it does.
    fn second_at(&mut self, data: &[u8]) -> Option<usize> {
        let mut at = 0;
        while at < data.len() {
            match self {
                Framing::Prefix { bytes, read } => {
                    let take = (5 - *read).min(data.len() - at);
                    bytes[*read..*read + take].copy_from_slice(&data[at..at + take]);
                    *read += take;
                    at += take;
                    if *read == 5 {
                        let length = u32::from_be_bytes([bytes[1], bytes[2], bytes[3], bytes[4]]);
                        *self = match length {
                            0 => Framing::Complete,
                            n => Framing::Payload(u64::from(n)),
                        };
                    }
                }
                Framing::Payload(remaining) => {
                    let take = (*remaining).min((data.len() - at) as u64);
                    *remaining -= take;
                    at += take as usize;
                    if *remaining == 0 {
                        *self = Framing::Complete;
                    }
                }
                Framing::Complete => return Some(at),
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use http_body_util::BodyExt;
    use tonic::Code;

    use super::*;

    #[test]
    fn grpc_content_types_are_application_grpc_alone_or_with_a_subtype() {
        for yes in [
            &b"application/grpc"[..],
            b"application/grpc+proto",
            b"application/grpc+json",
            b"application/grpc;charset=utf-8",
            b"Application/GRPC",
        ] {
            assert!(
                is_grpc_content_type(yes),
                "{}",
                String::from_utf8_lossy(yes)
            );
        }
        for no in [
            &b""[..],
            b"application/json",
            b"text/plain",
            b"application/grpcx",
            b"application/grp",
            b"application/grpc-web",
            b" application/grpc",
        ] {
            assert!(!is_grpc_content_type(no), "{}", String::from_utf8_lossy(no));
        }
    }

    fn request(method: http::Method, content_type: Option<&str>) -> http::Request<()> {
        let mut builder = http::Request::builder()
            .method(method)
            .uri("/grpc.health.v1.Health/Check");
        if let Some(content_type) = content_type {
            builder = builder.header("content-type", content_type);
        }
        builder.body(()).unwrap()
    }

    fn answer(request: &http::Request<()>) -> Option<(u16, Code, Option<String>)> {
        let response = not_grpc(request)?;
        let status = Status::from_header_map(response.headers()).unwrap();
        let allow = response
            .headers()
            .get("allow")
            .map(|v| v.to_str().unwrap().to_owned());
        Some((response.status().as_u16(), status.code(), allow))
    }

    #[test]
    fn requests_that_are_not_grpc_get_415_or_405_and_grpc_calls_pass() {
        use http::Method;
        assert_eq!(
            answer(&request(Method::POST, Some("application/grpc"))),
            None
        );
        for content_type in [Some("application/json"), Some("text/plain"), None] {
            let refused = answer(&request(Method::POST, content_type));
            assert_eq!(
                refused,
                Some((415, Code::InvalidArgument, None)),
                "{content_type:?}"
            );
        }
        // Content-type first, as grpc-go checks.
        let get_json = answer(&request(Method::GET, Some("application/json")));
        assert_eq!(get_json, Some((415, Code::InvalidArgument, None)));
        let get = answer(&request(Method::GET, Some("application/grpc")));
        assert_eq!(get, Some((405, Code::Internal, Some("POST".to_owned()))));
    }

    /// `stream` split at `cuts`: where a second message is first seen (chunk, offset).
    fn second_seen(stream: &[u8], cuts: &[usize]) -> Option<(usize, usize)> {
        let mut framing = Framing::default();
        let mut bounds = vec![0];
        bounds.extend_from_slice(cuts);
        bounds.push(stream.len());
        bounds
            .windows(2)
            .enumerate()
            .find_map(|(i, w)| framing.second_at(&stream[w[0]..w[1]]).map(|at| (i, at)))
    }

    fn message(payload: &[u8]) -> Vec<u8> {
        let mut framed = vec![0];
        framed.extend_from_slice(&(payload.len() as u32).to_be_bytes());
        framed.extend_from_slice(payload);
        framed
    }

    #[test]
    fn the_framing_finds_where_a_second_message_begins_however_it_is_split() {
        let one = message(b"hello");
        let two = [one.clone(), message(b"again")].concat();
        // One message, in one chunk or split anywhere, also inside its prefix.
        for cuts in [&[][..], &[1], &[3], &[5], &[7], &[2, 4, 9]] {
            assert_eq!(second_seen(&one, cuts), None, "{cuts:?}");
        }
        // Two: seen where the second begins (10 bytes in), in whichever chunk holds it.
        assert_eq!(second_seen(&two, &[]), Some((0, 10)));
        assert_eq!(second_seen(&two, &[3]), Some((1, 7)));
        assert_eq!(second_seen(&two, &[10]), Some((1, 0)));
        assert_eq!(second_seen(&two, &[10, 11]), Some((1, 0)));
        assert_eq!(second_seen(&two, &[12]), Some((0, 10)));
        // An empty message is complete after its prefix.
        let empty_then_one = [message(b""), message(b"x")].concat();
        assert_eq!(second_seen(&message(b""), &[]), None);
        assert_eq!(second_seen(&empty_then_one, &[2]), Some((1, 3)));
    }

    #[tokio::test]
    async fn a_unary_body_yields_its_first_message_then_fails_at_the_second() {
        let two = [message(b"hello"), message(b"again")].concat();
        let mut service = OneMessageLayer.layer(tower::service_fn(
            |request: http::Request<Body>| async move {
                let mut body = request.into_body();
                let mut data = Vec::new();
                let error = loop {
                    match body.frame().await {
                        None => break None,
                        Some(Ok(frame)) => data.extend_from_slice(&frame.into_data().unwrap()),
                        Some(Err(status)) => break Some(status),
                    }
                };
                Ok::<_, std::convert::Infallible>((data, error))
            },
        ));
        let call = |path: &str, body: Vec<u8>| {
            http::Request::builder()
                .uri(path)
                .body(Body::new(http_body_util::Full::new(
                    tonic::codegen::Bytes::from(body),
                )))
                .unwrap()
        };
        let (data, error) = service
            .call(call("/grpc.health.v1.Health/Check", two.clone()))
            .await
            .unwrap();
        assert_eq!(data, message(b"hello"));
        let error = error.expect("the second message fails the body");
        assert_eq!(error.code(), Code::Internal);
        assert_eq!(error.message(), SECOND_MESSAGE);
        // One message goes through whole; a stream (Watch) is not a unary call.
        let (data, error) = service
            .call(call(
                "/clamp.v1.PlannerService/PlanFollowers",
                message(b"x"),
            ))
            .await
            .unwrap();
        assert_eq!((data, error.is_none()), (message(b"x"), true));
        let (data, error) = service
            .call(call("/grpc.health.v1.Health/Watch", two.clone()))
            .await
            .unwrap();
        assert_eq!((data, error.is_none()), (two, true));
    }
}
