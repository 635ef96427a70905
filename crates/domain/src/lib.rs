//! The numerics of clamp-planner, read like the paper and knowing nothing of gRPC:
//!
//! - [`link`]: P(two nodes within range after a move), Sections II–III and Algorithm 1, plus an
//!   exact method, Monte Carlo and the mean-distance baseline;
//! - [`belief`], [`measurement`], [`ekf`]: the team's joint Gaussian belief, the measurement
//!   models (eqs. 22–25) and the EKF;
//! - [`planner`]: the one-step MDP (eqs. 18–20) and the A-optimality baseline;
//! - [`world`]: the map (boundary, obstacles), feasible moves and line-of-sight links;
//! - [`cancel`]: cooperative cancellation, so that a deadline stops a long computation;
//! - [`table1`]: the paper's Table I team, the set-up of its Section V;
//! - `fixtures` (feature `fixtures`): deterministic larger teams for benches and tests.

#![warn(missing_docs)]

pub mod belief;
pub mod cancel;
pub mod ekf;
pub mod link;
pub mod measurement;
pub mod planner;
pub mod table1;
pub mod world;

#[cfg(feature = "fixtures")]
pub mod fixtures;
