//! Request deadlines from the `grpc-timeout` header (gRPC over HTTP/2 spec), parsed here
//! because tonic's own timer answers `CANCELLED` where clients expect `DEADLINE_EXCEEDED`.

use std::time::{Duration, Instant};

use tonic::body::Body;
use tonic::codegen::http;

use super::errors::ServiceError;

/// Answer this much before the client's deadline so that our `DEADLINE_EXCEEDED` wins the
/// race against the transports' own timers (tonic's server and client timers both fire at
/// the deadline itself and answer `CANCELLED`), leaving time to encode and send the status:
/// a tenth of the timeout, at most 100 ms.
pub(crate) fn safety_margin(timeout: Duration) -> Duration {
    (timeout / 10).min(Duration::from_millis(100))
}

/// Parses a `grpc-timeout` value: at most 8 digits and a unit `H M S m u n`.
pub(crate) fn parse_grpc_timeout(value: &str) -> Option<Duration> {
    if value.len() < 2 {
        return None;
    }
    let (digits, unit) = value.split_at(value.len() - 1);
    if digits.len() > 8 || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    let n: u64 = digits.parse().ok()?;
    Some(match unit {
        "H" => Duration::from_secs(n * 3600),
        "M" => Duration::from_secs(n * 60),
        "S" => Duration::from_secs(n),
        "m" => Duration::from_millis(n),
        "u" => Duration::from_micros(n),
        "n" => Duration::from_nanos(n),
        _ => return None,
    })
}

/// The client's `grpc-timeout`, carried as a request extension: tonic removes the header from
/// the `MetadataMap` a handler sees, so [`capture_client_timeout`] copies it first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct ClientTimeout(pub Duration);

/// When the request's headers reached the server (before its message was decoded).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Arrival(pub Instant);

/// A `grpc-timeout` header that does not parse, carried as a request extension so that the
/// PlannerService handler answers `INVALID_ARGUMENT` naming the header ([`check_timeout`]);
/// ignoring it silently gave the client the default timeout instead of the one it meant.
#[derive(Debug, Clone, PartialEq, Eq)]
pub(crate) struct MalformedTimeout(pub String);

/// Request mapper (a `tower` `map_request` layer on the server) that records the arrival time
/// and the client's `grpc-timeout` as [`Arrival`] and [`ClientTimeout`] extensions, or a
/// header that does not parse as [`MalformedTimeout`] (a request with one runs under the
/// default timeout until the handler refuses it).
pub(crate) fn capture_client_timeout(mut request: http::Request<Body>) -> http::Request<Body> {
    request.extensions_mut().insert(Arrival(Instant::now()));
    let Some(header) = request.headers().get("grpc-timeout") else {
        return request;
    };
    match header.to_str().ok().and_then(parse_grpc_timeout) {
        Some(timeout) => {
            request.extensions_mut().insert(ClientTimeout(timeout));
        }
        None => {
            let value = String::from_utf8_lossy(header.as_bytes()).into_owned();
            request.extensions_mut().insert(MalformedTimeout(value));
        }
    }
    request
}

/// `INVALID_ARGUMENT` naming `grpc-timeout` if the request's header did not parse.
pub(crate) fn check_timeout(extensions: &http::Extensions) -> Result<(), ServiceError> {
    match extensions.get::<MalformedTimeout>() {
        None => Ok(()),
        Some(MalformedTimeout(value)) => Err(ServiceError::invalid(
            "grpc-timeout",
            format!(
                "malformed {value:?} (expected at most 8 digits and a unit: H, M, S, m, u or n; \
                 e.g. 500m)"
            ),
        )),
    }
}

/// When the request arrived, if [`capture_client_timeout`] saw it.
pub(crate) fn arrival(extensions: &http::Extensions) -> Option<Instant> {
    extensions.get::<Arrival>().map(|a| a.0)
}

/// The request's budget: the client's `grpc-timeout` if it sent a valid one, else `default`.
pub(crate) fn request_timeout(extensions: &http::Extensions, default: Duration) -> Duration {
    extensions
        .get::<ClientTimeout>()
        .map_or(default, |timeout| timeout.0)
}

/// When the server stops working on a request received at `start` with budget `timeout`.
pub(crate) fn deadline(start: Instant, timeout: Duration) -> Instant {
    start + timeout.saturating_sub(safety_margin(timeout))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grpc_timeout_units_parse() {
        assert_eq!(parse_grpc_timeout("1H"), Some(Duration::from_secs(3600)));
        assert_eq!(parse_grpc_timeout("2M"), Some(Duration::from_secs(120)));
        assert_eq!(parse_grpc_timeout("3S"), Some(Duration::from_secs(3)));
        assert_eq!(parse_grpc_timeout("250m"), Some(Duration::from_millis(250)));
        assert_eq!(parse_grpc_timeout("7u"), Some(Duration::from_micros(7)));
        assert_eq!(
            parse_grpc_timeout("99999999n"),
            Some(Duration::from_nanos(99_999_999))
        );
    }

    #[test]
    fn malformed_grpc_timeouts_do_not_parse() {
        for bad in ["", "S", "123456789S", "10x", "-5S", "1.5S", "१S"] {
            assert_eq!(parse_grpc_timeout(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn captured_header_wins_over_the_default() {
        let request = http::Request::builder()
            .header("grpc-timeout", "250m")
            .body(Body::empty())
            .unwrap();
        let request = capture_client_timeout(request);
        assert_eq!(
            request_timeout(request.extensions(), Duration::from_secs(30)),
            Duration::from_millis(250)
        );
    }

    #[test]
    fn missing_header_uses_the_default() {
        let request = capture_client_timeout(http::Request::new(Body::empty()));
        assert_eq!(
            request_timeout(request.extensions(), Duration::from_secs(30)),
            Duration::from_secs(30)
        );
        assert_eq!(check_timeout(request.extensions()), Ok(()));
    }

    #[test]
    fn malformed_header_is_invalid_argument_naming_it() {
        let request = http::Request::builder()
            .header("grpc-timeout", "soon")
            .body(Body::empty())
            .unwrap();
        let request = capture_client_timeout(request);
        // Until the handler refuses it, the request runs under the default timeout.
        assert_eq!(
            request_timeout(request.extensions(), Duration::from_secs(30)),
            Duration::from_secs(30)
        );
        let error = check_timeout(request.extensions()).unwrap_err();
        assert_eq!(error.code(), tonic::Code::InvalidArgument);
        assert!(
            error
                .to_string()
                .starts_with("grpc-timeout: malformed \"soon\""),
            "{error}"
        );
    }

    #[test]
    fn deadline_leaves_a_margin_before_the_client_gives_up() {
        let start = Instant::now();
        let d = deadline(start, Duration::from_millis(100));
        assert_eq!(d - start, Duration::from_millis(90));
        let d = deadline(start, Duration::from_secs(10));
        assert_eq!(d - start, Duration::from_millis(9900));
    }
}
