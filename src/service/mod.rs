//! The gRPC service: proto ↔ domain conversion with validation, error mapping, the server.
//!
//! - [`config`]: flags, environment variables and embedded defaults;
//! - [`convert`]: proto → domain (validating, naming field paths) and domain → proto;
//! - [`errors`]: every failure → `tonic::Status`, in one place;
//! - [`deadline`]: `grpc-timeout` parsing and the server-side deadline;
//! - [`planner_service`]: the thin `clamp.v1.PlannerService` handlers;
//! - [`message_limit`]: over-size messages → `RESOURCE_EXHAUSTED`;
//! - [`server`]: startup, health, reflection, TLS and graceful shutdown;
//! - [`health_watch`]: the health service, whose watches end when the server drains;
//! - [`telemetry`], [`metrics`], [`request_metrics`]: logs/spans, Prometheus metrics, and the
//!   layer that counts every PlannerService call.

pub mod admission;
pub mod config;
pub mod convert;
pub mod deadline;
pub mod errors;
pub mod health_watch;
pub mod message_limit;
pub mod metrics;
pub mod planner_service;
pub mod request_metrics;
pub mod server;
pub mod telemetry;

pub use config::{ServeConfig, parse_duration};
pub use server::{RunningServer, ServeError, bind_and_start, runtime, start};
