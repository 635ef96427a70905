//! Generated protobuf and gRPC code for `clamp.v1` (see `proto/clamp/v1/planner.proto`).

#![allow(clippy::all, missing_docs)]

pub mod codec;

/// `clamp.v1` messages, `PlannerService` client and server (with [`codec::SliceCodec`]).
pub mod clamp_v1 {
    tonic::include_proto!("clamp.v1");
}

/// Encoded `FileDescriptorSet` of every `clamp.v1` file, served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/clamp_descriptor.bin"));
