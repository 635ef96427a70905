//! gRPC status codes by their canonical names (`OK`, `RESOURCE_EXHAUSTED`, ...), as the gRPC
//! spec, grpc-go and ghz write them: one spelling for the server's metrics and the load
//! generator's summaries, so that their figures can be compared label for label.

use tonic::Code;

/// The canonical name of `code`, static so that recording it allocates nothing.
pub fn canonical_name(code: Code) -> &'static str {
    match code {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The spec's name is the Rust variant's name in upper snake case (`Ok` is `OK`).
    #[test]
    fn every_code_has_its_upper_snake_case_name() {
        for code in (0..=16).map(Code::from_i32) {
            let mut expected = String::new();
            for (i, c) in format!("{code:?}").chars().enumerate() {
                if c.is_uppercase() && i > 0 {
                    expected.push('_');
                }
                expected.push(c.to_ascii_uppercase());
            }
            assert_eq!(canonical_name(code), expected, "{code:?}");
        }
    }
}
