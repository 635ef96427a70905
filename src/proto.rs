//! Generated protobuf and gRPC code for `clamp.v1` (see `proto/clamp/v1/planner.proto`).

pub mod codec;

/// `clamp.v1` messages, `PlannerService` client and server (with [`codec::SliceCodec`]).
#[allow(clippy::all, missing_docs)] // generated code
pub mod clamp_v1 {
    tonic::include_proto!("clamp.v1");
}

/// Encoded `FileDescriptorSet` of every `clamp.v1` file, served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/clamp_descriptor.bin"));
