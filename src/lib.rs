//! clamp-planner: connectivity prediction and CLAMP-LF follower planning as a service.
//!
//! The domain modules read like the paper and know nothing of gRPC:
//! - [`link`]: P(two nodes within range after a move), Sections II–III and Algorithm 1,
//!   plus an exact method, Monte Carlo and the mean-distance baseline;
//! - [`belief`], [`measurement`], [`ekf`]: the team's joint Gaussian belief, the measurement
//!   models (eqs. 22–25) and the EKF;
//! - [`planner`]: the one-step MDP (eqs. 18–20) and the A-optimality baseline;
//! - [`sim`]: a simulated CLAMP-LF world and the loop that drives a planner;
//!   [`remote`] is its gRPC back end (a client of the service).
//!
//! [`service`] converts protobuf messages to and from the domain, validating on the way in,
//! maps domain errors to gRPC statuses and wires the tonic server; [`cli`] is the command line.

pub mod belief;
pub mod cancel;
pub mod cli;
pub mod ekf;
pub mod link;
pub mod load;
pub mod measurement;
pub mod planner;
pub mod proto;
pub mod remote;
pub mod service;
pub mod sim;
pub mod status_code;
