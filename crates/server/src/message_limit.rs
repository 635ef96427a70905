//! Over-size request messages: tonic's decoder answers `OUT_OF_RANGE`; the gRPC status-code
//! guide and this service's contract say `RESOURCE_EXHAUSTED` naming the limit, so the server
//! rewrites exactly that status (a trailers-only response) and nothing else.

use tonic::Status;
use tonic::body::Body;
use tonic::codegen::http;

/// Marker of tonic's decode-size error (`tonic::codec::decode`).
const TONIC_TOO_LARGE: &str = "decoded message length too large";

/// The response rewrite, for `tower::ServiceBuilder::map_response`: tonic's over-size
/// `OUT_OF_RANGE` becomes `RESOURCE_EXHAUSTED` naming `max_message_bytes`; every other
/// response passes unchanged.
pub(crate) fn over_size_as_resource_exhausted(
    max_bytes: usize,
) -> impl Fn(http::Response<Body>) -> http::Response<Body> + Clone {
    move |response| match Status::from_header_map(response.headers()) {
        Some(status)
            if status.code() == tonic::Code::OutOfRange
                && status.message().contains(TONIC_TOO_LARGE) =>
        {
            Status::resource_exhausted(format!(
                "request message exceeds the limit max_message_bytes = {max_bytes} ({})",
                status.message()
            ))
            .into_http()
        }
        _ => response,
    }
}
