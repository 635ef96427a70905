//! A simulated CLAMP-LF world and the loop that drives a planner (Section V.B).
//!
//! `world` is the truth (positions, motion eq. 21, links by true distance, readings by
//! eqs. 22–23); `scenario` is the file format of a run.

mod output;
mod run;
mod scenario;
mod world;

pub use output::write_run_csv;
pub use run::{
    BackendError, InProcess, PlannerBackend, RunRecord, SimError, Simulation, StepRecord, run,
};
pub use scenario::{
    HorizonObjectiveSpec, LinkModelSpec, MapSpec, MeasurementSpec, MethodSpec, NodeRole, NodeSpec,
    Scenario, ScenarioError,
};
pub use world::World;
pub mod remote;
pub mod reproduce;
