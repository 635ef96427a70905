//! The gRPC service: proto ↔ domain conversion with validation, error mapping, the server.
