//! The one place where failures become gRPC statuses (no handler builds a `Status` itself).

use std::fmt;
use std::time::Duration;

use clamp_api::convert::RequestError;
use tonic::{Code, Status};

use clamp_domain::cancel::Interrupted;
use clamp_domain::planner::PlanError;

/// Everything a PlannerService request can fail with.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServiceError {
    /// Malformed input or a request over a configured limit, found while converting it.
    #[error(transparent)]
    Request(#[from] RequestError),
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
         wait for a permit exceeds max_queue_wait = {max}; retry with backoff"
    )]
    QueueWaitTooLong { limit: usize, max: Millis },
    /// Queued, and no compute permit came within `max_queue_wait`.
    #[error(
        "server overloaded: limit max_concurrent_requests = {limit} reached and no permit \
         freed within max_queue_wait = {max}; retry with backoff"
    )]
    QueueTimeout { limit: usize, max: Millis },
    /// The client's deadline (or the server's default timeout) passed before the answer.
    #[error("deadline exceeded after {elapsed} (deadline {deadline})")]
    DeadlineExceeded { elapsed: Millis, deadline: Millis },
    /// An admitted request's message stopped arriving (the client stalled or vanished
    /// mid-upload) for longer than `body_idle_timeout`.
    #[error(
        "the request's message stalled: no data for body_idle_timeout = {idle}; the call was \
         ended to free its compute permit"
    )]
    BodyStalled { idle: Millis },
    /// An admitted request's message arrived slower than `min_upload_rate` once
    /// `upload_grace` had passed (a client dripping its bytes keeps resetting the idle timer).
    #[error(
        "the request's message arrived too slowly: {received} bytes in {elapsed}, under \
         min_upload_rate = {rate} bytes/s after upload_grace = {grace}; the call was ended to \
         free its compute permit"
    )]
    UploadTooSlow {
        received: u64,
        elapsed: Millis,
        rate: u64,
        grace: Millis,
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

/// A duration in a message, in milliseconds to the microsecond: `50 ms`, `0.5 ms`,
/// `10001.234 ms`. Whole milliseconds alone would print a configured 500 µs bound as "0 ms".
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Millis(pub Duration);

impl fmt::Display for Millis {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let micros = self.0.as_micros();
        let (whole, fraction) = (micros / 1000, micros % 1000);
        if fraction == 0 {
            write!(f, "{whole} ms")
        } else {
            let digits = format!("{fraction:03}");
            write!(f, "{whole}.{} ms", digits.trim_end_matches('0'))
        }
    }
}

impl ServiceError {
    /// `INVALID_ARGUMENT` at `path` with `reason`.
    pub fn invalid(path: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Request(RequestError::invalid(path, reason))
    }

    /// The gRPC code this error is answered with.
    pub fn code(&self) -> Code {
        match self {
            Self::Request(RequestError::Invalid { .. }) => Code::InvalidArgument,
            Self::Request(RequestError::LimitExceeded { .. })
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
pub(crate) fn from_plan_error(
    error: PlanError,
    elapsed: Duration,
    deadline: Duration,
) -> ServiceError {
    match error {
        PlanError::NoLeader => {
            ServiceError::invalid("robots", "no leader (at least one robot needs ROLE_LEADER)")
        }
        PlanError::NoFollower => ServiceError::invalid(
            "robots",
            "no follower (at least one robot needs ROLE_FOLLOWER)",
        ),
        PlanError::NoActions => ServiceError::invalid("follower_actions", "no follower actions"),
        // Conversion names the robot's id first; this is the planner's own refusal.
        PlanError::NoFeasibleAction { robot } => ServiceError::invalid(
            format!("robots[{robot}]"),
            "the follower has no feasible move in the workspace",
        ),
        // Conversion validates every field first, so what reaches here is the planner's own
        // numerical refusal (e.g. a singular predicted covariance): about the request as a whole.
        PlanError::InvalidProblem(reason) => ServiceError::invalid("request", reason),
        // Looking ahead is exhaustive at every step: the team's joint actions against the
        // request's action budget.
        PlanError::TooManyJointActions {
            joint_actions,
            budget,
        } => ServiceError::Request(RequestError::LimitExceeded {
            path: "horizon".to_string(),
            limit: "action_budget",
            max: budget as u64,
            got: joint_actions,
        }),
        // The only numbers an update factors are the joint covariance and the noises; the
        // covariance is the one that can be singular to rounding.
        numerical @ PlanError::Numerical(_) => {
            ServiceError::invalid("covariance", numerical.to_string())
        }
        PlanError::Interrupted(interrupted) => from_interrupted(interrupted, elapsed, deadline),
    }
}

/// Maps a cooperative cancellation.
pub(crate) fn from_interrupted(
    interrupted: Interrupted,
    elapsed: Duration,
    deadline: Duration,
) -> ServiceError {
    match interrupted {
        Interrupted::DeadlineExceeded => ServiceError::DeadlineExceeded {
            elapsed: Millis(elapsed),
            deadline: Millis(deadline),
        },
        Interrupted::Cancelled => ServiceError::Cancelled,
    }
}

/// Text of a caught panic payload.
pub(crate) fn panic_message(payload: &(dyn std::any::Any + Send)) -> String {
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
        let status = Status::from(ServiceError::from(RequestError::LimitExceeded {
            path: "links".into(),
            limit: "max_links",
            max: 10,
            got: 11,
        }));
        assert_eq!(status.code(), Code::ResourceExhausted);
        assert!(
            status.message().contains("max_links = 10"),
            "{}",
            status.message()
        );
    }

    #[test]
    fn interruptions_map_to_deadline_and_cancelled() {
        let (elapsed, deadline) = (Duration::from_millis(5), Duration::from_millis(4));
        let exceeded = from_plan_error(
            PlanError::Interrupted(Interrupted::DeadlineExceeded),
            elapsed,
            deadline,
        );
        assert_eq!(exceeded.code(), Code::DeadlineExceeded);
        assert_eq!(
            exceeded.to_string(),
            "deadline exceeded after 5 ms (deadline 4 ms)"
        );
        assert_eq!(
            from_interrupted(Interrupted::Cancelled, Duration::ZERO, Duration::ZERO).code(),
            Code::Cancelled
        );
    }

    #[test]
    fn durations_print_in_milliseconds_to_the_microsecond() {
        let ms = |micros| Millis(Duration::from_micros(micros)).to_string();
        assert_eq!(ms(50_000), "50 ms");
        assert_eq!(ms(500), "0.5 ms");
        assert_eq!(ms(1_250), "1.25 ms");
        assert_eq!(ms(10_001_234), "10001.234 ms");
        assert_eq!(ms(7), "0.007 ms");
        assert_eq!(ms(0), "0 ms");
        // Nanoseconds are below the messages' resolution.
        assert_eq!(Millis(Duration::from_nanos(400)).to_string(), "0 ms");
    }

    #[test]
    fn a_sub_millisecond_bound_is_named_as_configured() {
        let shed = ServiceError::QueueTimeout {
            limit: 4,
            max: Millis(Duration::from_micros(500)),
        };
        assert!(
            shed.to_string().contains("max_queue_wait = 0.5 ms"),
            "{shed}"
        );
    }
}
