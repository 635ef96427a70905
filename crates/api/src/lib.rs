//! The `clamp.v1` contract (`proto/clamp/v1/planner.proto`) and the one place where its
//! messages meet the domain:
//!
//! - [`pb`]: the generated messages, `PlannerService` client and server;
//! - [`codec`]: prost over one contiguous slice;
//! - [`convert`]: proto → domain (validating, naming field paths) and domain → proto, both
//!   directions, for the server and for clients;
//! - [`limits`]: the request limits that validation enforces;
//! - [`status_code`]: gRPC codes by their canonical names;
//! - [`client_tls`]: the clients' TLS options (CA, client certificate, server name).

pub mod client_tls;
pub mod codec;
pub mod convert;
pub mod limits;
pub mod status_code;

/// `clamp.v1` messages, `PlannerService` client and server (with [`codec::SliceCodec`]).
#[allow(clippy::all, missing_docs, unreachable_pub)] // generated code
pub mod pb {
    tonic::include_proto!("clamp.v1");
}

/// Encoded `FileDescriptorSet` of every `clamp.v1` file, served by gRPC reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/clamp_descriptor.bin"));
