//! The one place where failures become gRPC statuses (no handler builds a `Status` itself).

use tonic::{Code, Status};

use crate::cancel::Interrupted;
use crate::planner::PlanError;

/// Everything a PlannerService request can fail with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// Malformed input: `path` names the offending field (e.g. `links[3].a.covariance`).
    #[error("{path}: {reason}")]
    InvalidArgument { path: String, reason: String },
    /// The request is larger than a configured limit.
    #[error("{path}: {got} exceeds the limit {limit} = {max}")]
    LimitExceeded {
        path: String,
        limit: &'static str,
        max: u64,
        got: u64,
    },
    /// Every compute permit taken and the wait queue full: shed at once.
    #[error(
        "server overloaded: limit max_concurrent_requests = {limit} reached and \
         max_queued_requests = {queue} waiting; retry with backoff"
    )]
    Overloaded { limit: usize, queue: usize },
    /// Every compute permit taken and the expected wait for one beyond `max_queue_wait`.
    /// The message is the same for every such request (no measured wait in it), so that
    /// clients and dashboards can group them.
    #[error(
        "server overloaded: limit max_concurrent_requests = {limit} reached and the expected \
         wait for a permit exceeds max_queue_wait = {max_ms} ms; retry with backoff"
    )]
    QueueWaitTooLong { limit: usize, max_ms: u128 },
    /// Queued, and no compute permit came within `max_queue_wait`.
    #[error(
        "server overloaded: limit max_concurrent_requests = {limit} reached and no permit \
         freed within max_queue_wait = {max_ms} ms; retry with backoff"
    )]
    QueueTimeout { limit: usize, max_ms: u128 },
    /// The client's deadline (or the server's default timeout) passed before the answer.
    #[error("deadline exceeded after {elapsed_ms} ms (deadline {deadline_ms} ms)")]
    DeadlineExceeded { elapsed_ms: u128, deadline_ms: u128 },
    /// An admitted request's message stopped arriving (the client stalled or vanished
    /// mid-upload) for longer than `body_idle_timeout`.
    #[error(
        "the request's message stalled: no data for body_idle_timeout = {idle_ms} ms; the call \
         was ended to free its compute permit"
    )]
    BodyStalled { idle_ms: u128 },
    /// An admitted request's message arrived slower than `min_upload_rate` once
    /// `upload_grace` had passed (a client dripping its bytes keeps resetting the idle timer).
    #[error(
        "the request's message arrived too slowly: {received} bytes in {elapsed_ms} ms, under \
         min_upload_rate = {rate} bytes/s after upload_grace = {grace_ms} ms; the call was \
         ended to free its compute permit"
    )]
    UploadTooSlow {
        received: u64,
        elapsed_ms: u128,
        rate: u64,
        grace_ms: u128,
    },
    /// The request's stream failed before its message arrived: the client reset it, its
    /// connection closed or stopped answering PINGs, or it broke the protocol.
    #[error("the request's stream failed before its message arrived: {reason}")]
    StreamFailed { reason: String },
    /// The client went away.
    #[error("request cancelled")]
    Cancelled,
    /// A bug: a panic in the computation, caught so the server stays up.
    #[error("internal error: {0}")]
    Internal(String),
}

impl ServiceError {
    /// `InvalidArgument` at `path` with `reason`.
    pub fn invalid(path: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::InvalidArgument {
            path: path.into(),
            reason: reason.into(),
        }
    }

    /// The gRPC code this error is answered with.
    pub fn code(&self) -> Code {
        match self {
            Self::InvalidArgument { .. } => Code::InvalidArgument,
            Self::LimitExceeded { .. }
            | Self::Overloaded { .. }
            | Self::QueueWaitTooLong { .. }
            | Self::QueueTimeout { .. } => Code::ResourceExhausted,
            Self::DeadlineExceeded { .. }
            | Self::BodyStalled { .. }
            | Self::UploadTooSlow { .. } => Code::DeadlineExceeded,
            Self::StreamFailed { .. } => Code::Cancelled,
            Self::Cancelled => Code::Cancelled,
            Self::Internal(_) => Code::Internal,
        }
    }
}

impl From<ServiceError> for Status {
    fn from(error: ServiceError) -> Self {
        Status::new(error.code(), error.to_string())
    }
}

/// Maps a planner failure. Validation has already ruled out `NoLeader`/`NoFollower`/`NoActions`,
/// but they are still mapped to `INVALID_ARGUMENT` rather than trusted away.
pub fn from_plan_error(error: PlanError, elapsed_ms: u128, deadline_ms: u128) -> ServiceError {
    match error {
        PlanError::NoLeader => {
            ServiceError::invalid("robots", "no leader (at least one robot needs ROLE_LEADER)")
        }
        PlanError::NoFollower => ServiceError::invalid(
            "robots",
            "no follower (at least one robot needs ROLE_FOLLOWER)",
        ),
        PlanError::NoActions => ServiceError::invalid("follower_actions", "no follower actions"),
        // Conversion validates every field first, so what reaches here is the planner's own
        // numerical refusal (e.g. a singular predicted covariance): about the request as a whole.
        PlanError::InvalidProblem(reason) => ServiceError::invalid("request", reason),
        PlanError::Interrupted(interrupted) => {
            from_interrupted(interrupted, elapsed_ms, deadline_ms)
        }
    }
}

/// Maps a cooperative cancellation.
pub fn from_interrupted(
    interrupted: Interrupted,
    elapsed_ms: u128,
    deadline_ms: u128,
) -> ServiceError {
    match interrupted {
        Interrupted::DeadlineExceeded => ServiceError::DeadlineExceeded {
            elapsed_ms,
            deadline_ms,
        },
        Interrupted::Cancelled => ServiceError::Cancelled,
    }
}

/// Text of a caught panic payload.
pub fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
    if let Some(text) = payload.downcast_ref::<&str>() {
        (*text).to_owned()
    } else if let Some(text) = payload.downcast_ref::<String>() {
        text.clone()
    } else {
        "panic with a non-text payload".to_owned()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn invalid_argument_names_the_field_path() {
        let status = Status::from(ServiceError::invalid(
            "links[3].range",
            "must be finite and > 0",
        ));
        assert_eq!(status.code(), Code::InvalidArgument);
        assert_eq!(status.message(), "links[3].range: must be finite and > 0");
    }

    #[test]
    fn limit_exceeded_is_resource_exhausted_naming_the_limit() {
        let status = Status::from(ServiceError::LimitExceeded {
            path: "links".into(),
            limit: "max_links",
            max: 10,
            got: 11,
        });
        assert_eq!(status.code(), Code::ResourceExhausted);
        assert!(
            status.message().contains("max_links = 10"),
            "{}",
            status.message()
        );
    }

    #[test]
    fn interruptions_map_to_deadline_and_cancelled() {
        assert_eq!(
            from_plan_error(PlanError::Interrupted(Interrupted::DeadlineExceeded), 5, 4).code(),
            Code::DeadlineExceeded
        );
        assert_eq!(
            from_interrupted(Interrupted::Cancelled, 0, 0).code(),
            Code::Cancelled
        );
    }
}
