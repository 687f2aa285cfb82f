//! Types and service traits generated from `proto/diar/v1/policy.proto` (package `diar.v1`).

#![allow(missing_docs, clippy::all, clippy::pedantic)]

tonic::include_proto!("diar.v1");

/// Encoded `FileDescriptorSet` of the proto, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("diar_descriptor");
