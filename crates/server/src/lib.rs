//! The tonic server of `clamp.v1.PlannerService`: configuration, admission, deadlines, error
//! mapping, metrics, health and the thin handlers (conversions live in `clamp_api::convert`).
//!
//! - [`config`]: flags, environment variables and embedded defaults;
//! - `errors`: every failure → `tonic::Status`, in one place;
//! - `deadline`: `grpc-timeout` parsing and the server-side deadline;
//! - `planner_service`: the thin `clamp.v1.PlannerService` handlers;
//! - `message_limit`: over-size messages → `RESOURCE_EXHAUSTED`;
//! - `grpc_protocol`: requests that are not gRPC (415, 405) and unary calls with more than
//!   one message, refused before anything reads them;
//! - `incoming`: the accepted connections, bounded in number and handshake time, and an
//!   accept loop that backs off when file descriptors run out;
//! - `server`: startup, health (and its plaintext listener), reflection and graceful
//!   shutdown;
//! - `tls`, `handshake`: the TLS material behind a reloadable handle, and the handshakes of
//!   accepted connections, each refusal logged and counted;
//! - `health_watch`: the health service, whose watches end when the server drains;
//! - [`telemetry`], `metrics`, `request_metrics`: logs/spans, Prometheus metrics, and the
//!   layer that counts every PlannerService call.

mod admission;
pub mod config;
mod deadline;
mod errors;
mod grpc_protocol;
mod handshake;
mod health_watch;
mod incoming;
mod message_limit;
mod metrics;
mod planner_service;
mod request_metrics;
mod server;
pub mod telemetry;
mod tls;

pub use admission::AdmissionState;
pub use config::{ServeConfig, parse_duration};
pub use planner_service::PlannerService;
pub use planner_service::predict_links;
pub use server::{RunningServer, ServeError, bind_and_start, runtime, start};
pub use tls::{TlsError, TlsReloader};
