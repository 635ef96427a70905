//! Request deadlines from the `grpc-timeout` header (gRPC over HTTP/2 spec), parsed here
//! because tonic's own timer answers `CANCELLED` where clients expect `DEADLINE_EXCEEDED`.

use std::time::{Duration, Instant};

use tonic::metadata::MetadataMap;

/// Answer this much before the client's deadline so that our `DEADLINE_EXCEEDED` wins the
/// race against the transports' own timers (tonic's server and client timers both fire at
/// the deadline itself and answer `CANCELLED`): a tenth of the timeout, at most 20 ms.
pub fn safety_margin(timeout: Duration) -> Duration {
    (timeout / 10).min(Duration::from_millis(20))
}

/// Parses a `grpc-timeout` value: at most 8 digits and a unit `H M S m u n`.
pub fn parse_grpc_timeout(value: &str) -> Option<Duration> {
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

/// The request's budget: the client's `grpc-timeout` if it sent a valid one, else `default`.
pub fn request_timeout(metadata: &MetadataMap, default: Duration) -> Duration {
    metadata
        .get("grpc-timeout")
        .and_then(|v| v.to_str().ok())
        .and_then(parse_grpc_timeout)
        .unwrap_or(default)
}

/// When the server stops working on a request received at `start` with budget `timeout`.
pub fn deadline(start: Instant, timeout: Duration) -> Instant {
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
    fn malformed_grpc_timeouts_are_ignored() {
        for bad in ["", "S", "123456789S", "10x", "-5S", "1.5S", "१S"] {
            assert_eq!(parse_grpc_timeout(bad), None, "{bad:?}");
        }
    }

    #[test]
    fn missing_header_uses_the_default() {
        let metadata = MetadataMap::new();
        assert_eq!(
            request_timeout(&metadata, Duration::from_secs(30)),
            Duration::from_secs(30)
        );
    }

    #[test]
    fn deadline_leaves_a_margin_before_the_client_gives_up() {
        let start = Instant::now();
        let d = deadline(start, Duration::from_millis(100));
        assert_eq!(d - start, Duration::from_millis(90));
        let d = deadline(start, Duration::from_secs(10));
        assert_eq!(d - start, Duration::from_millis(9980));
    }
}
