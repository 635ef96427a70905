//! End-to-end tests against a real server on 127.0.0.1:0: both RPCs, validation and errors,
//! connections and admission, operations, the load generator and the simulator's gRPC back end.

mod api;
mod columnar;
mod common;
mod connections;
mod errors;
mod horizon;
mod load_generator;
mod ops;
mod planning_time;
mod refinement;
mod simulation_balanced;
mod simulation_grpc;
mod tls;
mod transport_limits;
mod validation_defects;
mod world;
